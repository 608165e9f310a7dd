/*
 * The node's two links, built on the HAL (rig_hal.h):
 *
 *  - UART: each message COBS-framed (SPEC 3) into a lock-free transmit queue
 *    (rig_txq_t) that the port drains into its UART (FIFO interrupt, DMA, or
 *    the main loop); a frame that does not fit is refused whole.
 *  - CAN: each message cut into SPEC 6 frames and queued on the controller in
 *    order; when the controller refuses a frame the rest of the message is
 *    not sent (SPEC 6.2 sender rules). The caller counts the tx_error.
 */
#ifndef RIG_LINK_H
#define RIG_LINK_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "rig_cobs.h"
#include "rig_hal.h"
#include "rig_ring.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The largest message the node sends (a SAMPLES batch of RIG_NODE_MAX_BATCH is 342 bytes). */
#ifndef RIG_UART_LINK_MAX_MESSAGE
#define RIG_UART_LINK_MAX_MESSAGE 512u
#endif

typedef struct {
    rig_txq_t txq;
    rig_uart_t uart;
    uint8_t scratch[RIG_COBS_MAX(RIG_UART_LINK_MAX_MESSAGE) + 1u];
    uint32_t frames_refused;
} rig_uart_link_t;

void rig_uart_link_init(rig_uart_link_t *l, rig_uart_t uart);
/* The rig_link_t the node sends through. */
rig_link_t rig_uart_link(rig_uart_link_t *l);
/* Move queued bytes into the UART as far as it takes them; returns bytes moved. Call from the
 * main loop or the UART's transmit interrupt (the queue's consumer side). */
size_t rig_uart_link_drain(rig_uart_link_t *l);

typedef struct {
    rig_can_t can;
    bool fd;
    uint32_t frames_sent;
    uint32_t frames_refused;
} rig_can_link_t;

void rig_can_link_init(rig_can_link_t *l, rig_can_t can, bool fd);
rig_link_t rig_can_link(rig_can_link_t *l);

#ifdef __cplusplus
}
#endif

#endif /* RIG_LINK_H */
