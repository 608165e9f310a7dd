/*
 * A register model of the AS5047P behind the SPI HAL: 16-bit frames with even
 * parity, the one-frame-late answer, EF and ERRFL (PARERR on a command with
 * bad parity, FRERR on a transfer that is not 16 bits, INVCOMM on an unknown
 * address; reading ERRFL clears it), DIAAGC, MAG, ANGLEUNC/ANGLECOM against
 * the zero position (ZPOSM/ZPOSL), writes answered with the new content.
 */
#ifndef RIG_AS5047P_EMUL_H
#define RIG_AS5047P_EMUL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "as5047p.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    uint16_t angle;        /* true 14-bit count, set by the test or the disc model */
    uint16_t errfl;
    uint16_t diaagc;
    uint16_t mag;
    uint16_t zposm, zposl, settings1, settings2;
    uint16_t answer;       /* what the next frame shifts out */
    bool write_pending;    /* the previous frame was a write command */
    uint16_t write_addr;
    uint32_t frames;
    uint32_t corrupt_at;   /* fault injection: flip a bit of the answer of frame number corrupt_at (1-based) */
} as5047p_emul_t;

void as5047p_emul_init(as5047p_emul_t *e);
bool as5047p_emul_xfer(void *ctx, const uint8_t *tx, uint8_t *rx, size_t n);
/* The count ANGLECOM reads for the true angle (zero position applied). */
uint16_t as5047p_emul_reading(const as5047p_emul_t *e);

#ifdef __cplusplus
}
#endif

#endif
