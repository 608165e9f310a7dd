/*
 * The HAL under the portable core and the drivers: small interfaces of function
 * pointers that each port (host, QEMU, the STM32G431 board) fills in, as
 * libcanard and nanopb take their platform from the caller. The core and the
 * drivers never touch a register; everything platform-specific comes through
 * one of these.
 *
 * Contexts: the sample path (rig_node_data_ready) runs in the data-ready
 * interrupt; everything else in the main loop. The SPI bus of the sensors
 * belongs to the sample path while streaming.
 */
#ifndef RIG_HAL_H
#define RIG_HAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* SPI: one transfer of n bytes framed by chip select (CS low, n bytes full duplex, CS high).
 * rx may be NULL. Returns false on a bus error (the driver counts it). A host test binds it to
 * a register model (drivers/emul), a board to its SPI peripheral. */
typedef struct {
    bool (*xfer)(void *ctx, const uint8_t *tx, uint8_t *rx, size_t n);
    void *ctx;
} rig_spi_t;

/* GPIO: a level input or output (chip selects, the sensor's DRDY and SYNC pins). */
typedef struct {
    bool (*read)(void *ctx);
    void (*write)(void *ctx, bool level);
    void *ctx;
} rig_gpio_t;

/* The timestamp timer: a free-running 32-bit tick counter at hz (wraps mod 2^32). The value a
 * data-ready edge latched (timer input capture, or read first thing in the external interrupt)
 * is passed to rig_node_data_ready; now() is the main loop's clock. */
typedef struct {
    uint32_t (*now)(void *ctx);
    uint32_t hz;
    void *ctx;
} rig_clock_t;

/* UART: non-blocking. write() takes up to n bytes and returns how many it took (0 when its
 * transmit buffer is full); read() returns up to n received bytes (0 when none). */
typedef struct {
    size_t (*write)(void *ctx, const uint8_t *data, size_t n);
    size_t (*read)(void *ctx, uint8_t *data, size_t n);
    void *ctx;
} rig_uart_t;

/* CAN: queue one extended data frame (len 8, or 64 with FD and bit-rate switching) in FIFO order;
 * false when the transmit queue is full or the controller is bus-off. */
typedef struct {
    bool (*send)(void *ctx, uint32_t id, const uint8_t *data, uint8_t len);
    void *ctx;
} rig_can_t;

/* Where the node's messages go: one whole message (header, payload, CRC) per call, queued whole
 * or not at all. false = not sent; the node counts a tx_error. rig_link.h makes one from a UART
 * (COBS framing into a transmit queue) or a CAN controller (SPEC 6 segmentation). */
typedef struct {
    bool (*send)(void *ctx, const uint8_t *msg, size_t len);
    void *ctx;
} rig_link_t;

/* Non-volatile storage of one small record (the node's calibration, rig_node_set_store). read()
 * copies the stored n bytes (false: nothing readable); write() replaces the record with n bytes
 * (false: not stored). write() may stall the CPU (a flash page erase): the node calls it only
 * while not streaming. A port without non-volatile memory has none: the node keeps it in RAM. */
typedef struct {
    bool (*read)(void *ctx, uint8_t *data, size_t n);
    bool (*write)(void *ctx, const uint8_t *data, size_t n);
    void *ctx;
} rig_store_t;

#ifdef __cplusplus
}
#endif

#endif /* RIG_HAL_H */
