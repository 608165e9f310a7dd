/*
 * libFuzzer target: the node's CAN receive path (rig_can_rx_feed, reassembly of host -> node
 * messages) and, behind it, the node's command handling, on any sequence of frames. Input:
 * records of [4-byte identifier LE][1 byte: bit 0 extended, bit 1 FD (64 bytes, else 8)][data].
 * Checks: a completed message is never longer than RIG_CAN_RX_MAX and its size agrees with its
 * length field; every reply the node sends decodes as a valid message; nothing overflows (ASan).
 */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "rig_can.h"
#include "rig_node.h"

static uint32_t fake_now;
static uint32_t clk(void *ctx)
{
    (void)ctx;
    return fake_now += 17u;
}
static bool latch(void *ctx, uint16_t *c, bool *e)
{
    (void)ctx;
    *c = 0;
    *e = false;
    return true;
}
static bool accel(void *ctx, int32_t *raw, bool *sat)
{
    (void)ctx;
    *raw = 0;
    *sat = false;
    return true;
}
static bool sink(void *ctx, const uint8_t *msg, size_t len)
{
    (void)ctx;
    rig_header_t h;
    rig_msg_t m;
    if (rig_decode(msg, len, &h, &m) != RIG_OK) {
        abort(); /* the node sent something that is not a valid message */
    }
    return true;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static rig_can_rx_t rx;
    static rig_node_t node;
    rig_can_rx_init(&rx, 5);
    rig_node_config_t cfg;
    rig_node_config_defaults(&cfg, 5);
    rig_sensor_t s = {latch, accel, NULL};
    rig_node_ops_t ops = {NULL, NULL, NULL, NULL, NULL};
    rig_link_t link = {sink, NULL};
    rig_clock_t clock = {clk, 1000000u, NULL};
    if (!rig_node_init(&node, &cfg, s, ops, link, clock)) {
        abort();
    }
    while (size >= 5u) {
        uint32_t id = (uint32_t)data[0] | (uint32_t)data[1] << 8 | (uint32_t)data[2] << 16 | (uint32_t)data[3] << 24;
        bool ext = data[4] & 1u;
        size_t n = (data[4] & 2u) ? RIG_CAN_FD : RIG_CAN_CLASSIC;
        data += 5;
        size -= 5;
        if (size < n) {
            break;
        }
        const uint8_t *msg = NULL;
        size_t len = 0;
        if (rig_can_rx_feed(&rx, id, ext, data, n, &msg, &len) == RIG_CAN_RX_DONE) {
            if (len > RIG_CAN_RX_MAX || len != RIG_MIN_MESSAGE + rig_get_u16(msg + 4)) {
                abort();
            }
        }
        rig_node_feed_can(&node, id, ext, data, n, 0);
        rig_node_poll(&node);
        data += n;
        size -= n;
    }
    return 0;
}
