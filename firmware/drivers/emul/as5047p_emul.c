#include "as5047p_emul.h"

#include <string.h>

void as5047p_emul_init(as5047p_emul_t *e)
{
    memset(e, 0, sizeof *e);
    e->diaagc = AS5047P_DIAAGC_LF | 0x80u; /* loop finished, AGC mid-range */
    e->mag = 0x1000u;
    e->settings1 = 0x0001u;
}

uint16_t as5047p_emul_reading(const as5047p_emul_t *e)
{
    uint16_t zero = (uint16_t)((e->zposm & 0xFFu) << 6 | (e->zposl & 0x3Fu));
    return (uint16_t)((e->angle - zero) & 0x3FFFu);
}

static bool read_reg(as5047p_emul_t *e, uint16_t addr, uint16_t *v)
{
    switch (addr) {
    case AS5047P_NOP: *v = 0; return true;
    case AS5047P_ERRFL: *v = e->errfl; e->errfl = 0; return true;
    case AS5047P_PROG: *v = 0; return true;
    case AS5047P_ZPOSM: *v = e->zposm; return true;
    case AS5047P_ZPOSL: *v = e->zposl; return true;
    case AS5047P_SETTINGS1: *v = e->settings1; return true;
    case AS5047P_SETTINGS2: *v = e->settings2; return true;
    case AS5047P_DIAAGC: *v = e->diaagc; return true;
    case AS5047P_MAG: *v = e->mag; return true;
    case AS5047P_ANGLEUNC:
    case AS5047P_ANGLECOM: *v = as5047p_emul_reading(e); return true;
    default: return false;
    }
}

static uint16_t *writable(as5047p_emul_t *e, uint16_t addr)
{
    switch (addr) {
    case AS5047P_ZPOSM: return &e->zposm;
    case AS5047P_ZPOSL: return &e->zposl;
    case AS5047P_SETTINGS1: return &e->settings1;
    case AS5047P_SETTINGS2: return &e->settings2;
    default: return NULL;
    }
}

static uint16_t make_answer(as5047p_emul_t *e, uint16_t data)
{
    uint16_t f = (uint16_t)((data & 0x3FFFu) | (e->errfl ? AS5047P_EF : 0u));
    return (uint16_t)(f | as5047p_parity(f) << 15);
}

bool as5047p_emul_xfer(void *ctx, const uint8_t *tx, uint8_t *rx, size_t n)
{
    as5047p_emul_t *e = ctx;
    if (n != 2u) {
        e->errfl |= AS5047P_ERR_FRERR;
        if (rx != NULL) {
            memset(rx, 0, n);
        }
        return true; /* the bus does not know; the part flags a framing error */
    }
    e->frames++;
    uint16_t out = e->answer;
    if (e->corrupt_at != 0u && e->frames == e->corrupt_at) {
        out ^= 0x0001u;
    }
    if (rx != NULL) {
        rx[0] = (uint8_t)(out >> 8);
        rx[1] = (uint8_t)out;
    }
    uint16_t f = (uint16_t)(tx[0] << 8 | tx[1]);
    if (as5047p_parity(f) != 0u) {
        e->errfl |= AS5047P_ERR_PARERR;
        e->write_pending = false;
        e->answer = make_answer(e, 0);
        return true;
    }
    if (e->write_pending) { /* data frame of a write */
        e->write_pending = false;
        uint16_t *r = writable(e, e->write_addr);
        if (r != NULL) {
            *r = f & 0x3FFFu;
            e->answer = make_answer(e, *r);
        } else {
            e->errfl |= AS5047P_ERR_INVCOMM;
            e->answer = make_answer(e, 0);
        }
        return true;
    }
    uint16_t addr = f & 0x3FFFu;
    if (f & AS5047P_READ) {
        uint16_t v = 0;
        if (!read_reg(e, addr, &v)) {
            e->errfl |= AS5047P_ERR_INVCOMM;
        }
        e->answer = make_answer(e, v);
    } else {
        e->write_pending = true;
        e->write_addr = addr;
        e->answer = make_answer(e, 0);
    }
    return true;
}
