/*
 * UART framing of the rig protocol (protocol/SPEC.md, section 3): each message
 * COBS-encoded and followed by one 0x00.
 *
 * Portable C11, no allocation. The streaming decoder keeps one frame in a
 * fixed 1030-byte buffer and gives every delimited frame exactly one verdict,
 * counted as the Python `UartDecoder` counts them (`counts`, `bytes_skipped`).
 */
#ifndef RIG_COBS_H
#define RIG_COBS_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "rig_protocol.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Largest COBS encoding of n bytes. */
#define RIG_COBS_MAX(n) ((n) + (n) / 254u + 1u)
/* Largest valid frame before its delimiter: 1024 + 5 = 1029 bytes (SPEC 3). */
#define RIG_UART_MAX_ENCODED RIG_COBS_MAX(RIG_MAX_MESSAGE)
/* Largest frame on the wire, delimiter included: 1030 bytes. */
#define RIG_UART_MAX_FRAME (RIG_UART_MAX_ENCODED + 1u)

/* COBS-encode len bytes (src and dst must not overlap). Returns the encoded size (len + 1 ..
 * RIG_COBS_MAX(len)), 0 if dst is too small. The encoding is the canonical one: no code byte
 * after a final full block. */
size_t rig_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t cap);

/* COBS-decode len bytes; dst may equal src (in place). Returns false, and leaves *out_len
 * unset, if the input is not a valid encoding (a zero byte, or a code byte announcing more
 * bytes than follow) or dst is too small. */
bool rig_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t cap, size_t *out_len);

/* Message bytes -> UART wire bytes: COBS + 0x00. Returns the frame size, 0 if dst is too small. */
size_t rig_uart_frame(const uint8_t *msg, size_t len, uint8_t *dst, size_t cap);

typedef struct {
    uint8_t buf[RIG_UART_MAX_FRAME]; /* the frame being received, then its decoded message */
    uint16_t len;                    /* bytes held, 0..RIG_UART_MAX_ENCODED */
    bool discarding;                 /* inside an oversize run, until the next delimiter */
    uint32_t counts[RIG_VERDICT_COUNT];
    uint32_t bytes_in;
    uint32_t bytes_skipped; /* every byte of a frame not accepted, its delimiter included */
} rig_uart_decoder_t;

void rig_uart_decoder_init(rig_uart_decoder_t *d);

/* Feed received bytes in any chunking. Consumes bytes until one frame gets a verdict, or all
 * are consumed; *used says how many. Returns that verdict (counted in d->counts), or
 * RIG_PENDING when no frame completed. On RIG_OK, *h and *msg hold the message, pointing into
 * d->buf until the next call; on the other message-level verdicts *h is filled as by
 * rig_decode when the message had a header (h, msg and used may not be NULL). Empty frames
 * (idle delimiters) get no verdict.
 * Typical loop:
 *     while (len) { size_t k; if (rig_uart_feed(d, p, len, &k, &h, &m) == RIG_OK) handle(&h, &m);
 *                   p += k; len -= k; } */
rig_verdict_t rig_uart_feed(rig_uart_decoder_t *d, const uint8_t *data, size_t len, size_t *used, rig_header_t *h,
                            rig_msg_t *msg);

/* End of stream: bytes waiting for a delimiter are a truncated frame (RIG_TRUNCATED, counted);
 * RIG_PENDING if there were none. The bytes left of an oversize run were counted already. */
rig_verdict_t rig_uart_finish(rig_uart_decoder_t *d);

/* Sum of the verdicts other than RIG_OK. */
uint32_t rig_uart_rejected(const rig_uart_decoder_t *d);

#ifdef __cplusplus
}
#endif

#endif /* RIG_COBS_H */
