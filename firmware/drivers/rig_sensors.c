#include "rig_sensors.h"

#define G_MS2 9.80665f

static bool latch_angle(void *ctx, uint16_t *count, bool *error)
{
    rig_sensors_t *s = ctx;
    return as5047p_angle(&s->enc, count, error);
}

static bool read_accel(void *ctx, int32_t *raw, bool *sat)
{
    rig_sensors_t *s = ctx;
    if (!adxl355_read_axis(&s->acc, s->axis_reg, raw)) {
        return false;
    }
    *sat = *raw >= 524287 || *raw <= -524288;
    return true;
}

rig_sensor_t rig_sensors_sample_path(rig_sensors_t *s)
{
    rig_sensor_t out = {latch_angle, read_accel, s};
    return out;
}

static bool reconfigure(rig_sensors_t *s, const adxl355_config_t *cfg)
{
    if (s->hooks.irq_enable) {
        s->hooks.irq_enable(s->hooks.ctx, false);
    }
    bool ok = adxl355_configure(&s->acc, cfg);
    if (s->hooks.irq_enable) {
        s->hooks.irq_enable(s->hooks.ctx, true);
    }
    if (!ok) {
        s->reconfig_failures++;
    }
    return ok;
}

static rig_ack_result_t set_odr(void *ctx, float hz, float *actual)
{
    rig_sensors_t *s = ctx;
    int code = adxl355_odr_code(hz, actual);
    if (code < 0) {
        return RIG_ACK_BAD_ARGUMENT;
    }
    adxl355_config_t cfg = s->acc.cfg;
    cfg.odr_code = (uint8_t)code;
    if (!reconfigure(s, &cfg)) {
        return RIG_ACK_NOT_ALLOWED;
    }
    if (s->hooks.odr_changed) {
        s->hooks.odr_changed(s->hooks.ctx, *actual);
    }
    return RIG_ACK_OK;
}

static rig_ack_result_t set_range(void *ctx, float ms2, float *range_ms2, float *scale)
{
    rig_sensors_t *s = ctx;
    int code = adxl355_range_code_for(s->acc.part, ms2);
    if (code < 0) {
        return RIG_ACK_BAD_ARGUMENT;
    }
    adxl355_config_t cfg = s->acc.cfg;
    cfg.range_code = (uint8_t)code;
    if (!reconfigure(s, &cfg)) {
        return RIG_ACK_NOT_ALLOWED;
    }
    *range_ms2 = (float)adxl355_range_g(s->acc.part, (uint8_t)code) * G_MS2;
    *scale = G_MS2 / (float)adxl355_lsb_per_g(s->acc.part, (uint8_t)code);
    return RIG_ACK_OK;
}

static rig_ack_result_t set_speed(void *ctx, float rad_s)
{
    rig_sensors_t *s = ctx;
    if (s->hooks.set_speed == NULL) {
        return RIG_ACK_UNSUPPORTED;
    }
    return s->hooks.set_speed(s->hooks.ctx, rad_s);
}

rig_node_ops_t rig_sensors_ops(rig_sensors_t *s)
{
    rig_node_ops_t ops = {set_odr, set_range, set_speed, NULL, s};
    return ops;
}

bool rig_sensors_init(rig_sensors_t *s, rig_spi_t acc_spi, rig_spi_t enc_spi, adxl_part_t part,
                      const adxl355_config_t *cfg, rig_sensors_hooks_t hooks)
{
    s->axis_reg = ADXL355_XDATA3;
    s->hooks = hooks;
    s->reconfig_failures = 0;
    return adxl355_init(&s->acc, acc_spi, part, cfg) && as5047p_init(&s->enc, enc_spi);
}

void rig_sensors_fill_info(const rig_sensors_t *s, rig_device_info_t *info)
{
    info->sensor_part = (uint8_t)s->acc.part;
    info->encoder_bits = AS5047P_BITS;
    info->odr_hz = 4000.0f / (float)(1u << s->acc.cfg.odr_code);
    info->range = (float)adxl355_range_g(s->acc.part, s->acc.cfg.range_code) * G_MS2;
    info->scale = G_MS2 / (float)adxl355_lsb_per_g(s->acc.part, s->acc.cfg.range_code);
}
