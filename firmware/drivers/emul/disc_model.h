/*
 * A deterministic disc: constant rate, a phase accumulator (turn fraction in
 * Q32), an accelerometer on it that sees a 1 g in-plane field (gravity,
 * with the disc axis horizontal) plus the centripetal r w^2, and the encoder
 * reading the disc angle. Integer only (a Q30 quarter-wave table), so it
 * costs the same on a Cortex-M3 without an FPU as on the host, and two runs
 * give the same bits.
 *
 * Each rig_disc_step() is one data-ready edge: it writes the sample into the
 * ADXL355 model and the angle into the AS5047P model, then advances.
 */
#ifndef RIG_DISC_MODEL_H
#define RIG_DISC_MODEL_H

#include <stdbool.h>
#include <stdint.h>

#include "adxl355_emul.h"
#include "as5047p_emul.h"
#include "rig_sensors.h"

#ifdef __cplusplus
extern "C" {
#endif

extern const int32_t rig_sine_q30[257];

typedef struct {
    uint32_t phase;       /* disc angle, turn fraction Q32 */
    uint32_t step;        /* per sample */
    uint32_t mount;       /* sensitive axis vs encoder zero, turn fraction Q32 */
    int32_t amp_ug;       /* in-plane field, micro-g */
    int32_t offset_ug;    /* bias + centripetal, micro-g */
    int32_t bias_ug;
    float radius_m;
    float rate_rad_s;
    float odr_hz;
    uint32_t steps;
} rig_disc_t;

/* sin and cos of a Q32 turn fraction, Q30. */
int32_t rig_sin_q30(uint32_t phase);
int32_t rig_cos_q30(uint32_t phase);

void rig_disc_init(rig_disc_t *d, float rate_rad_s, float odr_hz, float radius_m, int32_t amp_ug, int32_t bias_ug,
                   uint32_t mount);
/* New rate or new sample rate (recomputes the step and the centripetal term). */
void rig_disc_set(rig_disc_t *d, float rate_rad_s, float odr_hz);
/* The value the accelerometer sees at the current phase, micro-g. */
int32_t rig_disc_accel_ug(const rig_disc_t *d);
void rig_disc_step(rig_disc_t *d, adxl355_emul_t *acc, as5047p_emul_t *enc);

/* The synthetic bench the emulated ports (host SIL, QEMU) run: 10 rev/s, r = 1 cm
 * (4.03 g centripetal), a 1 g in-plane field, 20 mg bias, the ADXL355 model at +-8 g
 * and 4 kHz behind its SPI, the AS5047P model behind its own. False if the
 * sensors do not come up. */
bool rig_disc_bench_init(rig_disc_t *d, adxl355_emul_t *acc, as5047p_emul_t *enc, rig_sensors_t *sensors,
                         rig_sensors_hooks_t hooks);

#ifdef __cplusplus
}
#endif

#endif
