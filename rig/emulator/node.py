"""One emulated disc MCU: a free-running accelerometer on a spinning disc, timestamped
against its own clock and the encoder, speaking the wire protocol.

It behaves as the firmware does (protocol/SPEC.md): DEVICE_INFO on power-up and
periodically, SAMPLES in batches, STATUS once a second, ACK for every command.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from ..protocol.messages import (
    ACCEL_BITS,
    BROADCAST_NODE,
    FLAG_SAT,
    Ack,
    AckResult,
    Command,
    Message,
    Opcode,
    SampleBatch,
    Status,
    TimesyncReq,
    TimesyncResp,
    encode,
    pack_sample_records,
)
from .config import ADXL355_ODRS, ADXL355_RANGES_G, DiscConfig, RigConfig
from .motion import G, Motion

TWO_PI = 2.0 * math.pi
EMIT_DELAY_S = 20e-6  # from the last sample of a batch to its first byte on the link
RAW_MAX = (1 << (ACCEL_BITS - 1)) - 1
# In-plane axes (e1, e2) of the disc spinning about each body axis: cyclic order.
IN_PLANE = {2: (0, 1), 0: (1, 2), 1: (2, 0)}


@dataclass
class Truth:
    """Per-sample ground truth of one node (true time, body motion, sensor error)."""

    t: np.ndarray
    f: np.ndarray
    w: np.ndarray
    sensor_error: np.ndarray  # bias + drift at the sample (noise excluded)
    fixed: np.ndarray  # the same sensor fixed along a body axis: the strapdown baseline


class DiscNode:
    def __init__(self, cfg: DiscConfig, rig: RigConfig, motion: Motion, rng: np.random.Generator,
                 record_truth: bool = False):
        self.cfg = cfg
        self.rig = rig
        self.motion = motion
        self.rng = rng
        self.record_truth = record_truth
        self.truth: list[Truth] = []
        self.streaming = rig.autostart
        self.seq = 0
        self.index = 0  # samples attempted while streaming
        self.frames_sent = 0
        self.samples_dropped = 0
        # Accelerometer sample clock: sample k of the current ODR segment at t_origin + k / odr.
        self.odr = cfg.odr_hz
        self.t_origin = self.rng.uniform(0.0, 1.0 / cfg.odr_hz)  # free-running: arbitrary phase
        self.k_next = 0
        # Disc angle: phase + rate * (t - t_seg) within the current speed segment.
        self.rate = cfg.rate
        self.t_seg = 0.0
        self.phase_seg = cfg.phase0
        self.range_g = cfg.sensor.range_g
        self.next_status = 0.0
        self.next_info = 0.0
        self.fixed_axis = (0, 1, 2)[(cfg.node - 1) % 3]

    # ------------------------------------------------------------ clocks and angle

    def ticks(self, t: np.ndarray | float) -> np.ndarray:
        c = self.cfg
        return np.floor((np.asarray(t) * (1.0 + c.clock_ppm * 1e-6) + c.clock_offset_s) * c.timestamp_hz)

    def wire_ticks(self, t: float) -> int:
        return int(self.ticks(t)) & 0xFFFFFFFF

    def disc_angle(self, t: np.ndarray) -> np.ndarray:
        return self.phase_seg + self.rate * (t - self.t_seg)

    def _sample_time(self, k: np.ndarray | int) -> np.ndarray:
        return self.t_origin + np.asarray(k) / (self.odr * (1.0 + self.cfg.odr_ppm * 1e-6))

    @property
    def scale(self) -> float:
        from .config import ADXL355_LSB_G

        return ADXL355_LSB_G[self.range_g] * G

    def info(self):
        info = self.cfg.device_info()
        info.odr_hz = self.odr
        info.scale = self.scale
        info.range = self.range_g * G
        return info

    # ------------------------------------------------------------ physics

    def _measure(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sensor reading (m/s^2), encoder counts (u16 on the wire) and flags at times t."""
        c, s = self.cfg, self.cfg.sensor
        f, w = self.motion.state(t)
        theta = self.disc_angle(t)
        phi = theta + c.mount_angle_rad
        e1, e2 = IN_PLANE[c.disc_axis]
        w_inertial = self.rate + w[:, c.disc_axis]
        error = s.bias + s.drift_slope * t
        reading = (
            f[:, e1] * np.cos(phi) + f[:, e2] * np.sin(phi) - c.radius_m * w_inertial**2
            + error + s.noise_std * self.rng.standard_normal(len(t))
        )  # fmt: skip
        enc = np.floor(np.mod(theta, TWO_PI) / TWO_PI * (1 << c.encoder_bits)).astype(np.int64)
        angle = (enc << (16 - c.encoder_bits)) & 0xFFFF
        raw = np.rint(reading / self.scale)
        limit = min(RAW_MAX, math.floor(self.range_g * G / self.scale))
        sat = np.abs(raw) >= limit
        raw = np.clip(raw, -limit, limit).astype(np.int64)
        flags = np.where(sat, FLAG_SAT, 0)
        if self.record_truth:
            fixed = f[:, self.fixed_axis] + error + s.noise_std * self.rng.standard_normal(len(t))
            self.truth.append(Truth(t.copy(), f, w, error, fixed))
        return raw, angle, flags

    # ------------------------------------------------------------ output

    def _msg(self, msg: Message) -> bytes:
        out = encode(msg, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        self.frames_sent += 1
        return out

    def status(self, t: float) -> Status:
        return Status(
            node=self.cfg.node, t_now=self.wire_ticks(t), uptime_ms=int(t * 1000) & 0xFFFFFFFF,
            samples_dropped=self.samples_dropped, frames_sent=self.frames_sent,
            disc_rate=self.rate, flags=1 if self.streaming else 0,
        )  # fmt: skip

    def next_batch_time(self) -> float:
        """True time at which the next full batch goes out."""
        return float(self._sample_time(self.k_next + self.cfg.batch_size - 1)) + EMIT_DELAY_S

    def advance(self, t_until: float) -> list[tuple[float, bytes]]:
        """Everything the node emits up to true time t_until, as (emit time, message bytes)."""
        out: list[tuple[float, bytes]] = []
        n = self.cfg.batch_size
        while True:
            t_batch = self.next_batch_time()
            t_periodic = min(self.next_status, self.next_info)
            if min(t_batch, t_periodic) > t_until:
                break
            if t_periodic <= t_batch:
                if self.next_info <= self.next_status:
                    out.append((self.next_info, self._msg(self.info())))
                    self.next_info += self.rig.info_period_s
                else:
                    out.append((self.next_status, self._msg(self.status(self.next_status))))
                    self.next_status += self.rig.status_period_s
                continue
            k = np.arange(self.k_next, self.k_next + n)
            self.k_next += n
            if not self.streaming:
                continue
            t = self._sample_time(k)
            raw, angle, flags = self._measure(t)
            ticks = self.ticks(t)
            batch = SampleBatch(
                node=self.cfg.node, seq=0, first_index=self.index & 0xFFFFFFFF,
                t0=int(ticks[0]) & 0xFFFFFFFF, span=int(ticks[-1] - ticks[0]),
                records=pack_sample_records(angle, raw, flags),
            )  # fmt: skip
            self.index += n
            out.append((float(t[-1]) + EMIT_DELAY_S, self._msg(batch)))
        return out

    # ------------------------------------------------------------ commands

    def handle(self, t: float, cmd: Command | TimesyncReq, cmd_seq: int) -> list[tuple[float, bytes]]:
        """React to a message from the host arriving at true time t."""
        if cmd.node not in (self.cfg.node, BROADCAST_NODE):
            return []
        if isinstance(cmd, TimesyncReq):
            resp = TimesyncResp(self.cfg.node, cmd.host_ns, self.wire_ticks(t), self.wire_ticks(t + 5e-6))
            return [(t + 5e-6, self._msg(resp))]
        extra: list[tuple[float, bytes]] = []
        result = self._apply(t, cmd, extra)
        ack = Ack(self.cfg.node, cmd.opcode, cmd_seq, result)
        return [(t + 10e-6, self._msg(ack))] + [(t + 20e-6, self._msg(m)) for m in extra]

    def _apply(self, t: float, cmd: Command, extra: list) -> int:
        op = cmd.opcode
        try:
            if op == Opcode.START:
                self.streaming = True
            elif op == Opcode.STOP:
                self.streaming = False
            elif op == Opcode.GET_INFO:
                extra.append(self.info())
            elif op == Opcode.GET_STATUS:
                extra.append(self.status(t))
            elif op == Opcode.RESET_COUNTERS:
                self.samples_dropped = 0
                self.frames_sent = 0
            elif op in (Opcode.SET_ODR, Opcode.SET_RANGE, Opcode.SET_SPEED):
                if len(cmd.args) != 4:
                    return AckResult.BAD_LENGTH
                (value,) = struct.unpack("<f", cmd.args)
                return self._set(t, op, value)
            else:
                return AckResult.UNKNOWN_OPCODE
        except ValueError:
            return AckResult.BAD_ARGUMENT
        return AckResult.OK

    def _set(self, t: float, op: int, value: float) -> int:
        if not math.isfinite(value):
            return AckResult.BAD_ARGUMENT
        if op == Opcode.SET_ODR:
            best = min(ADXL355_ODRS, key=lambda r: abs(r - value))
            if abs(best - value) > 0.01 * best:
                return AckResult.BAD_ARGUMENT
            # The new rate starts at the next sample; samples already taken keep their times.
            self.t_origin = float(self._sample_time(self.k_next))
            self.k_next = 0
            self.odr = best
        elif op == Opcode.SET_RANGE:
            fits = [g for g in ADXL355_RANGES_G if g * G >= value * 0.999]
            if not fits or value <= 0:
                return AckResult.BAD_ARGUMENT
            self.range_g = fits[0]
        else:
            if not 0.0 <= value <= 3000.0:  # AS5047P is rated to 28 krpm
                return AckResult.BAD_ARGUMENT
            self.phase_seg = float(self.disc_angle(np.asarray(t)))
            self.t_seg = t
            self.rate = value
        return AckResult.OK
