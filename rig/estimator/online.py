"""Block-by-block estimator: the same code for live data, replay and reports.

Samples arrive per node in host time. Each update appends them to a bounded
per-node buffer, then computes every output-grid time whose windows are
complete on every disc, so output depends only on the samples, never on how
they were chunked. Memory is bounded by `history_s` per node.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..nodes import NodeSamples
from ..protocol.messages import DeviceInfo
from .demod import four_point, least_squares, unwrap

# Body axis -> the (disc axis, component) pairs that see it. Disc about Z sees
# (X, Y) as (f1, f2); about X sees (Y, Z); about Y sees (Z, X).
IN_PLANE = {2: (0, 1), 0: (1, 2), 1: (2, 0)}
AXIS_NAMES = ("x", "y", "z")


@dataclass
class Estimates:
    """Output rows on the grid: fused body values and per-disc terms."""

    t: np.ndarray
    f: np.ndarray  # (k, 3) least squares, fused
    f_sigma: np.ndarray  # (k, 3) 1-sigma of the fused value
    f4: np.ndarray  # (k, 3) four-point, fused
    w: np.ndarray  # (k, 3) gyro-free body rate, rad/s (NaN until calibrated)
    valid: np.ndarray  # (k,) bool
    dc: np.ndarray  # (k, 3) DC term per disc, in disc order of axis X, Y, Z
    disc_rate: np.ndarray  # (k, 3) encoder disc rate per disc axis

    @staticmethod
    def empty() -> Estimates:
        z3 = np.zeros((0, 3))
        return Estimates(np.zeros(0), z3, z3, z3, z3, np.zeros(0, bool), z3, z3)

    @staticmethod
    def concat(parts: list[Estimates]) -> Estimates:
        if not parts:
            return Estimates.empty()
        return Estimates(*(np.concatenate([getattr(p, k) for p in parts])
                           for k in Estimates.__dataclass_fields__))  # fmt: skip

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class _DiscBuffer:
    info: DeviceInfo
    segment: int
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    phase: np.ndarray = field(default_factory=lambda: np.zeros(0))  # unwrapped encoder angle
    a: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bad: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    rate: float = float("nan")
    a_ref: float | None = None  # fixed offset for the running sums: same result however chunked
    rest_bias: float = float("nan")  # bias from the rest calibration
    rest_acc: list = field(default_factory=list)

    def angle_offset(self, rate: np.ndarray) -> np.ndarray:
        """Sensitive-axis angle minus encoder angle, at the instant a value describes.

        The value describes t - filter_delay; the angle read at t is the true
        angle at t - encoder_latency; the axis sits mount_angle past the encoder zero.
        """
        i = self.info
        return i.mount_angle_rad + rate * (i.encoder_latency_s - i.filter_delay_s)


def _rotate(a: np.ndarray, b: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients fitted against the encoder angle -> against the sensitive axis angle."""
    c, s = np.cos(delta), np.sin(delta)
    return a * c - b * s, a * s + b * c


class OnlineEstimator:
    def __init__(self, out_rate_hz: float = 200.0, turns: float = 2.0, trend: bool = True,
                 history_s: float = 0.5, rest_s: float = 1.0):
        self.dt_out = 1.0 / out_rate_hz
        self.turns = turns
        self.trend = trend
        self.history_s = history_s
        self.rest_s = rest_s  # the first rest_s of output calibrate the rate (body at rest)
        self.discs: dict[int, _DiscBuffer] = {}  # by disc axis
        self.next_k: int | None = None  # next grid index to output
        self.t_first: float | None = None

    def add(self, ns: NodeSamples, info: DeviceInfo) -> None:
        axis = info.disc_axis
        buf = self.discs.get(axis)
        if buf is None or buf.segment != ns.segment or buf.info.node != info.node:
            buf = self.discs[axis] = _DiscBuffer(info, ns.segment)
        buf.info = info
        if len(ns.t) == 0:
            return
        if buf.a_ref is None:
            buf.a_ref = float(ns.accel[0])
        prev = (buf.phase[-1], buf.t[-1]) if len(buf.t) else (None, None)
        hint = buf.rate if math.isfinite(buf.rate) else None
        phase = unwrap(ns.angle, ns.t, prev[0], prev[1], hint)
        buf.phase = np.concatenate((buf.phase, phase))
        buf.t = np.concatenate((buf.t, ns.t))
        buf.a = np.concatenate((buf.a, ns.accel))
        buf.bad = np.concatenate((buf.bad, ns.bad))
        n = min(len(buf.t), 64)
        if n >= 2 and buf.t[-1] > buf.t[-n]:
            buf.rate = float((buf.phase[-1] - buf.phase[-n]) / (buf.t[-1] - buf.t[-n]))
        if self.t_first is None:
            self.t_first = float(ns.t[0])

    def _ready_until(self) -> float:
        ends = []
        for buf in self.discs.values():
            if len(buf.t) < 8 or not math.isfinite(buf.rate) or buf.rate <= 0:
                return -math.inf
            # LS needs half a window after t; four-point's newest estimate of a
            # component can be 3/4 turn old: wait for whichever is later.
            ends.append(buf.t[-1] - max(1.05 * math.pi * self.turns, 1.6 * math.pi) / buf.rate)
        return min(ends) if len(ends) == 3 else -math.inf

    def update(self, min_rows: int = 1) -> Estimates:
        """Every grid time that became computable since the last update (if >= min_rows)."""
        t_ready = self._ready_until()
        if not math.isfinite(t_ready):
            return Estimates.empty()
        if self.next_k is None:
            t_start = max(buf.t[0] + math.pi * self.turns / buf.rate for buf in self.discs.values())
            self.next_k = math.ceil(t_start / self.dt_out)
        k_end = math.floor(t_ready / self.dt_out)
        if k_end - self.next_k + 1 < max(min_rows, 1):
            return Estimates.empty()
        t_out = np.arange(self.next_k, k_end + 1) * self.dt_out
        self.next_k = k_end + 1
        est = self._compute(t_out)
        self._trim(t_out[-1])
        return est

    def _compute(self, t_out: np.ndarray) -> Estimates:
        k = len(t_out)
        f_parts: list[list] = [[], [], []]  # per body axis: (value, var)
        f4_parts: list[list] = [[], [], []]
        valid = np.ones(k, dtype=bool)
        dc = np.full((k, 3), np.nan)
        disc_rate = np.full((k, 3), np.nan)
        w = np.full((k, 3), np.nan)
        for axis, buf in self.discs.items():
            # Only the samples these outputs can touch: cost follows new data, not history.
            margin = 2.5 * math.pi * self.turns / buf.rate + 0.01
            i0, i1 = np.searchsorted(buf.t, [t_out[0] - margin, t_out[-1] + margin])
            t, ph, a, bad = buf.t[i0:i1], buf.phase[i0:i1], buf.a[i0:i1] - buf.a_ref, buf.bad[i0:i1]
            ls = least_squares(t, ph, a, bad, t_out, self.turns, self.trend)
            fp = four_point(t, ph, a, bad)
            delta = buf.angle_offset(ls.rate)
            f1, f2 = _rotate(ls.f1, ls.f2, delta)
            e1, e2 = IN_PLANE[axis]
            f_parts[e1].append((f1, ls.var_f1))
            f_parts[e2].append((f2, ls.var_f2))
            p4 = [_interp(t_out, fp.t[(fp.component == c) & fp.valid],
                          fp.value[(fp.component == c) & fp.valid]) for c in (0, 1)]  # fmt: skip
            q1, q2 = _rotate(p4[0], p4[1], delta)
            f4_parts[e1].append(q1)
            f4_parts[e2].append(q2)
            valid &= ls.valid
            dc[:, axis] = ls.dc + buf.a_ref
            disc_rate[:, axis] = ls.rate
            w[:, axis] = self._rate(buf, t_out, dc[:, axis], ls.rate, ls.valid)
        f = np.full((k, 3), np.nan)
        f_sigma = np.full((k, 3), np.nan)
        f4 = np.full((k, 3), np.nan)
        for body in range(3):
            vals = np.stack([v for v, _ in f_parts[body]])
            wts = 1.0 / np.stack([var for _, var in f_parts[body]])
            f[:, body] = np.sum(vals * wts, axis=0) / np.sum(wts, axis=0)
            f_sigma[:, body] = np.sqrt(1.0 / np.sum(wts, axis=0))
            f4[:, body] = np.mean(np.stack(f4_parts[body]), axis=0)
        valid &= np.all(np.isfinite(f), axis=1)
        return Estimates(t_out, f, f_sigma, f4, w, valid, dc, disc_rate)

    def _rate(self, buf: _DiscBuffer, t_out, dc, rate, ok) -> np.ndarray:
        """Gyro-free rate about the disc axis from the absolute centripetal term.

        dc = b - r (w_disc + W)^2, with b from a rest calibration at the start
        (W = 0 there), so W = sqrt((b - dc) / r) - w_disc.
        """
        r = buf.info.radius_m
        if not math.isfinite(buf.rest_bias):
            limit = (self.t_first or 0.0) + self.rest_s
            cal = ok & (t_out < limit)
            buf.rest_acc.extend((dc[cal] + r * rate[cal] ** 2).tolist())
            if len(buf.rest_acc) >= 10 and t_out[-1] >= limit:
                buf.rest_bias = float(np.mean(buf.rest_acc))
                buf.rest_acc = []
            return np.full(len(t_out), np.nan)
        return np.sqrt(np.maximum(buf.rest_bias - dc, 0.0) / r) - rate

    def _trim(self, t_done: float) -> None:
        for buf in self.discs.values():
            i = int(np.searchsorted(buf.t, t_done - self.history_s))
            if i > 0:
                for name in ("t", "phase", "a", "bad"):
                    setattr(buf, name, getattr(buf, name)[i:])


def _interp(t_out: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    if len(t) < 2:
        return np.full(len(t_out), np.nan)
    out = np.interp(t_out, t, v)
    out[(t_out < t[0]) | (t_out > t[-1])] = np.nan
    return out
