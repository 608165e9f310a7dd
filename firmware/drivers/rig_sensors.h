/*
 * The disc's sensors bound to the node: the ADXL355 and AS5047P drivers behind
 * rig_sensor_t (the sample path) and rig_node_ops_t (SET_ODR, SET_RANGE,
 * SET_SPEED). Shared by every port; the port supplies the hooks that keep the
 * sample interrupt off the SPI bus while the main loop reconfigures the part,
 * and that tell it about a new rate (the QEMU and host ports pace their
 * synthetic data-ready with it) or a new disc speed (the motor).
 */
#ifndef RIG_SENSORS_H
#define RIG_SENSORS_H

#include <stdbool.h>
#include <stdint.h>

#include "adxl355.h"
#include "as5047p.h"
#include "rig_node.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    void (*irq_enable)(void *ctx, bool on);           /* data-ready interrupt on/off */
    void (*odr_changed)(void *ctx, float hz);         /* optional */
    rig_ack_result_t (*set_speed)(void *ctx, float rad_s); /* optional: the motor */
    void *ctx;
} rig_sensors_hooks_t;

typedef struct {
    adxl355_t acc;
    as5047p_t enc;
    uint8_t axis_reg; /* ADXL355_XDATA3: the sensitive axis in the disc plane */
    rig_sensors_hooks_t hooks;
    uint32_t reconfig_failures;
} rig_sensors_t;

/* Bring both parts up (reset, ids, configuration, magnet check). */
bool rig_sensors_init(rig_sensors_t *s, rig_spi_t acc_spi, rig_spi_t enc_spi, adxl_part_t part,
                      const adxl355_config_t *cfg, rig_sensors_hooks_t hooks);
rig_sensor_t rig_sensors_sample_path(rig_sensors_t *s);
rig_node_ops_t rig_sensors_ops(rig_sensors_t *s);
/* DEVICE_INFO fields that follow from the configuration: odr, scale, range, sensor_part, encoder_bits. */
void rig_sensors_fill_info(const rig_sensors_t *s, rig_device_info_t *info);

#ifdef __cplusplus
}
#endif

#endif
