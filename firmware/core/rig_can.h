/*
 * The CAN mapping of protocol/SPEC.md section 6 in C: the 29-bit identifier,
 * segmentation of a whole message into 8-byte (CAN 2.0) or 64-byte (CAN FD)
 * frames with the Cyphal-style tail byte, and a small reassembler for the
 * host -> node messages a node receives (COMMAND, TIMESYNC_REQ).
 *
 * `rig_can_frame` gives byte for byte what Python's rig.protocol.can.segment
 * gives (tests/test_can.c checks it against protocol/vectors/can/frames.json).
 */
#ifndef RIG_CAN_H
#define RIG_CAN_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "rig_protocol.h"

#ifdef __cplusplus
extern "C" {
#endif

#define RIG_CAN_CLASSIC 8u
#define RIG_CAN_FD 64u
#define RIG_CAN_TAIL_START 0x80u
#define RIG_CAN_TAIL_END 0x40u
#define RIG_CAN_TAIL_TOGGLE 0x20u
#define RIG_CAN_TID_MASK 0x1Fu
#define RIG_CAN_TO_NODE 0x80u
#define RIG_CAN_ID_INVALID 0xFFFFFFFFu

/* SPEC 6.1 identifier for a message of a known type whose header node field is `node`;
 * RIG_CAN_ID_INVALID for an unknown type or a node that cannot be carried. */
uint32_t rig_can_id(uint8_t type, uint8_t node);
/* Frames a message of `size` bytes takes. */
size_t rig_can_frame_count(size_t size, bool fd);
/* Frame i (0-based) of message msg (len bytes, a well-formed header whose length agrees):
 * writes 8 or 64 bytes into out and returns that size, 0 if i is out of range or the message
 * size or length field is wrong. */
size_t rig_can_frame(const uint8_t *msg, size_t len, bool fd, size_t i, uint8_t *out);

/* Reassembly of host -> node messages addressed to one node (SPEC 6.3, reduced to what a node
 * needs: per identifier one message in progress, toggle and length checks, leftovers dropped).
 * Each slot holds messages of up to RIG_CAN_RX_MAX bytes (COMMAND with an f32 is 15 bytes;
 * TIMESYNC_REQ 18); longer ones are counted as `length` and dropped. */
#ifndef RIG_CAN_RX_MAX
#define RIG_CAN_RX_MAX 128u
#endif
#define RIG_CAN_RX_SLOTS 4u /* COMMAND and TIMESYNC_REQ, to this node and to every node */

typedef enum {
    RIG_CAN_RX_PENDING = 0, /* frame taken, message not complete */
    RIG_CAN_RX_DONE,        /* a message is complete: *msg, *len */
    RIG_CAN_RX_NOT_MINE,    /* another node's, node -> host, or not this protocol: ignored, not counted */
    RIG_CAN_RX_DROPPED      /* a fault: counted in `errors` */
} rig_can_rx_result_t;

typedef struct {
    uint32_t id;
    bool active;
    bool have_last_tid;
    uint8_t tid;
    uint8_t last_tid;
    uint8_t toggle; /* the toggle the next frame must carry */
    uint8_t frame_len;
    uint16_t size;   /* expected message bytes */
    uint16_t got;    /* bytes taken so far (padding included) */
    uint8_t buf[RIG_CAN_RX_MAX + RIG_CAN_FD];
} rig_can_slot_t;

typedef struct {
    uint8_t node;
    rig_can_slot_t slot[RIG_CAN_RX_SLOTS];
    uint32_t errors;  /* toggle, missing start/end, length, too long */
    uint32_t frames;  /* frames taken for this node */
} rig_can_rx_t;

void rig_can_rx_init(rig_can_rx_t *rx, uint8_t node);
/* One received frame (extended identifier; `extended` false for an 11-bit one). On
 * RIG_CAN_RX_DONE *msg points to the message bytes (valid until the next call), *len its size;
 * the caller runs rig_decode on them. */
rig_can_rx_result_t rig_can_rx_feed(rig_can_rx_t *rx, uint32_t id, bool extended, const uint8_t *data, size_t n,
                                    const uint8_t **msg, size_t *len);

#ifdef __cplusplus
}
#endif

#endif /* RIG_CAN_H */
