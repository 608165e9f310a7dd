"""Configuration of an emulated rig: discs, their sensors, clocks and link.

Defaults describe an ADXL355/AS5047P-class prototype. Everything the host
needs travels to it in DEVICE_INFO (see `DiscConfig.device_info`), never by
sharing these objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..protocol.messages import DeviceInfo, SensorPart
from .motion import G

# Body axis each disc spins about, in disc order 1, 2, 3 (seed-method.md).
DISC_AXES = (2, 0, 1)  # Z, X, Y
# ADXL355 output data rates, Hz (datasheet, ODR_LPF register).
ADXL355_ODRS = tuple(4000.0 / 2**k for k in range(11))
ADXL355_RANGES_G = (2.0, 4.0, 8.0)
ADXL355_LSB_G = {2.0: 3.9e-6, 4.0: 7.8e-6, 8.0: 15.6e-6}


@dataclass
class SensorConfig:
    bias: float = 0.0  # m/s^2, constant within a run
    drift_slope: float = 0.0  # m/s^2 per s, linear drift
    noise_std: float = 0.01  # m/s^2, white noise per sample
    range_g: float = 8.0
    part: int = SensorPart.ADXL355

    @property
    def scale(self) -> float:
        return ADXL355_LSB_G[self.range_g] * G

    @property
    def range(self) -> float:
        return self.range_g * G


@dataclass
class DiscConfig:
    node: int
    disc_axis: int  # 0 X, 1 Y, 2 Z
    sensor: SensorConfig = field(default_factory=SensorConfig)
    rate: float = 100.0  # disc rate relative to the body, rad/s
    phase0: float = 0.0  # disc angle at t = 0, rad
    radius_m: float = 0.005
    mount_angle_rad: float = 0.0
    odr_hz: float = 4000.0
    odr_ppm: float = 0.0  # accelerometer oscillator error
    clock_ppm: float = 0.0  # MCU crystal error
    clock_offset_s: float = 0.0  # MCU clock reading at true t = 0
    timestamp_hz: int = 1_000_000
    encoder_bits: int = 14
    batch_size: int = 32
    serial: int = 0

    def device_info(self) -> DeviceInfo:
        return DeviceInfo(
            node=self.node,
            sensor_part=self.sensor.part,
            disc_axis=self.disc_axis,
            encoder_bits=self.encoder_bits,
            batch_size=self.batch_size,
            timestamp_hz=self.timestamp_hz,
            odr_hz=self.odr_hz,
            scale=self.sensor.scale,
            range=self.sensor.range,
            radius_m=self.radius_m,
            mount_angle_rad=self.mount_angle_rad,
            serial=self.serial or 0x5249_4700 + self.node,
        )


@dataclass
class RigConfig:
    discs: list[DiscConfig]
    baud: int = 3_000_000
    status_period_s: float = 1.0
    info_period_s: float = 5.0
    autostart: bool = True  # stream from power-up, as the firmware does by default


# The paper's Table 1 (seed-method.md): bias, drift slope, noise std for a1, a2, a3.
PAPER_SENSORS = ((0.2, 0.002, 0.01), (-0.5, 0.005, 0.01), (0.5, 0.003, 0.01))


def default_rig(
    sensors: tuple[tuple[float, float, float], ...] = PAPER_SENSORS,
    rate: float = 100.0,
    odr_hz: float = 4000.0,
) -> RigConfig:
    """Three discs with the paper's sensor errors on ADXL355-class parts.

    Each MCU gets its own clock offset and crystal error, each disc its own
    phase and a slightly different sensor clock, so nothing lines up.
    """
    discs = []
    for i, (axis, (b, d, n)) in enumerate(zip(DISC_AXES, sensors, strict=True)):
        discs.append(
            DiscConfig(
                node=i + 1,
                disc_axis=axis,
                sensor=SensorConfig(bias=b, drift_slope=d, noise_std=n),
                rate=rate * (1.0 + 0.013 * i),  # discs are not speed-locked to each other
                phase0=1.1 * i,
                odr_hz=odr_hz,
                odr_ppm=(-35.0, 12.0, 48.0)[i],
                clock_ppm=(20.0, -15.0, 5.0)[i],
                clock_offset_s=(12.5, 401.25, 3.75)[i],
            )
        )
    return RigConfig(discs=discs)
