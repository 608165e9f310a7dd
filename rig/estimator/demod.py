"""Demodulation of one disc from angle-tagged samples (seed-method.md).

The sensor reads  a = f1 cos(phi) + f2 sin(phi) + dc + noise,  with phi the
sensitive axis' angle in the disc plane and dc = bias + drift - r w^2.

* `least_squares`: fit of [cos, sin, 1] over windows of whole revolutions
  centred on each output time, from running sums (no per-window loop).
* `four_point`: the paper's method. Free-running samples never fall on the
  four angles, so the signal is interpolated (cubic, in angle) at each
  quarter-turn crossing, and opposite crossings are differenced.

All functions take arrays of one contiguous segment of one node: host time t
(increasing), unwrapped phase phi (increasing: the disc spins one way),
acceleration a, and `bad` flags.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi


def unwrap(angle: np.ndarray, t: np.ndarray, prev_phase: float | None = None,
           prev_t: float | None = None, rate_hint: float | None = None) -> np.ndarray:
    """Unwrap encoder angles (rad, [0, 2pi)) into a continuous phase.

    Across a gap longer than a quarter turn the number of whole turns is
    taken from `rate_hint` (rad/s) times the gap; without a hint np.unwrap's
    nearest-branch rule applies.
    """
    if prev_phase is not None:
        angle = np.concatenate(([prev_phase], angle))
        t = np.concatenate(([prev_t], t))
    d = np.diff(angle)
    d = (d + math.pi) % TWO_PI - math.pi  # nearest branch, (-pi, pi]
    if rate_hint is not None and len(d):
        expect = rate_hint * np.diff(t)
        far = np.abs(expect) > HALF_PI
        if far.any():
            d[far] += TWO_PI * np.round((expect[far] - d[far]) / TWO_PI)
    out = np.concatenate(([angle[0]], angle[0] + np.cumsum(d)))
    return out[1:] if prev_phase is not None else out


@dataclass
class LsResult:
    t: np.ndarray
    f1: np.ndarray
    f2: np.ndarray
    dc: np.ndarray
    var_f1: np.ndarray
    var_f2: np.ndarray
    var_dc: np.ndarray
    sigma: np.ndarray  # residual std: the sample noise
    rate: np.ndarray  # disc rate over the window, rad/s
    n: np.ndarray
    valid: np.ndarray


def _window_bounds(t, phi, t_out, turns):
    phi_c = np.interp(t_out, t, phi)
    half = math.pi * turns
    i0 = np.searchsorted(phi, phi_c - half, side="left")
    i1 = np.searchsorted(phi, phi_c + half, side="left")
    inside = (t_out >= t[0]) & (t_out <= t[-1]) & (phi_c - half >= phi[0]) & (phi_c + half <= phi[-1])
    return i0, i1, inside


def least_squares(t: np.ndarray, phi: np.ndarray, a: np.ndarray, bad: np.ndarray,
                  t_out: np.ndarray, turns: float = 1.0, trend: bool = True,
                  max_gap_s: float = 0.0) -> LsResult:
    """Fit [cos phi, sin phi, 1] (+ a linear trend in time) over `turns` revolutions
    centred on each t_out.

    Without the trend a DC term that changes linearly (drift, or the
    centripetal term while the body's rate changes) leaks into the in-phase
    coefficients by about 2*slope/w; the trend column removes that exactly.
    `max_gap_s` (default: 3 median sample periods) is the longest time step
    a window may contain and still be valid.
    """
    t_out = np.asarray(t_out, dtype=np.float64)
    k = len(t_out)
    p = 4 if trend else 3
    if len(t) < 8 or k == 0:
        nan = np.full(k, np.nan)
        return LsResult(t_out, nan, nan.copy(), nan.copy(), nan.copy(), nan.copy(), nan.copy(),
                        nan.copy(), nan.copy(), np.zeros(k, dtype=np.int64), np.zeros(k, bool))
    origin = float(t_out[0])  # local time keeps the running sums well conditioned
    u = t - origin
    c, s = np.cos(phi), np.sin(phi)
    dt = np.diff(t)
    if max_gap_s <= 0:
        max_gap_s = 3.0 * float(np.median(dt)) if len(dt) else 0.0
    gaps = np.concatenate(([0.0], (dt > max_gap_s).astype(np.float64)))
    cols = [c * c, c * s, s * s, c, s, a * c, a * s, a, a * a, bad.astype(np.float64), gaps]
    if trend:
        cols += [u * c, u * s, u, u * u, u * a]
    cs = np.zeros((len(t) + 1, len(cols)))
    np.cumsum(np.stack(cols, axis=1), axis=0, out=cs[1:])
    i0, i1, inside = _window_bounds(t, phi, t_out, turns)
    w = cs[i1] - cs[i0]
    n = (i1 - i0).astype(np.float64)
    scc, scs, sss, sc, ss, sac, sas, sa, saa, nbad, _ = w[:, :11].T
    # Steps inside the window and the two steps across its edges: a window
    # whose edge falls in a gap is missing part of its turn.
    ngap = cs[np.minimum(i1 + 1, len(t)), 10] - cs[i0, 10]
    m = np.zeros((k, p, p))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = scc, scs, sc
    m[:, 1, 1], m[:, 1, 2] = sss, ss
    m[:, 2, 2] = n
    r = np.zeros((k, p))
    r[:, 0], r[:, 1], r[:, 2] = sac, sas, sa
    if trend:
        # Sums of tau = t - t_out from sums of u = t - origin: tau = u - T.
        T = t_out - origin
        suc, sus, su, suu, sua = w[:, 11:].T
        m[:, 0, 3] = suc - T * sc
        m[:, 1, 3] = sus - T * ss
        m[:, 2, 3] = su - T * n
        m[:, 3, 3] = suu - 2 * T * su + T * T * n
        r[:, 3] = sua - T * sa
    m = m + np.triu(m, 1).transpose(0, 2, 1)  # symmetric
    ok = inside & (n >= 2 * p) & (nbad == 0) & (ngap == 0)
    m[~ok] = np.eye(p)
    inv = np.linalg.inv(m)
    x = np.einsum("kij,kj->ki", inv, r)
    rss = np.maximum(saa - np.einsum("ki,ki->k", x, r), 0.0)
    sigma2 = rss / np.maximum(n - p, 1)
    i_last = np.clip(i1 - 1, 0, len(t) - 1)
    i_first = np.clip(i0, 0, len(t) - 1)
    rate = (phi[i_last] - phi[i_first]) / np.maximum(t[i_last] - t[i_first], 1e-12)
    res = LsResult(
        t=t_out, f1=x[:, 0], f2=x[:, 1], dc=x[:, 2],
        var_f1=sigma2 * inv[:, 0, 0], var_f2=sigma2 * inv[:, 1, 1], var_dc=sigma2 * inv[:, 2, 2],
        sigma=np.sqrt(sigma2), rate=rate, n=(i1 - i0), valid=ok,
    )  # fmt: skip
    for name in ("f1", "f2", "dc", "var_f1", "var_f2", "var_dc", "sigma", "rate"):
        getattr(res, name)[~ok] = np.nan
    return res


@dataclass
class FourPointResult:
    """One estimate per quarter-turn crossing k (from crossings k and k-2)."""

    t: np.ndarray  # midpoint of the two crossings
    component: np.ndarray  # 0: f1, 1: f2
    value: np.ndarray  # the component's estimate
    dc: np.ndarray  # (a_k + a_{k-2}) / 2: bias + centripetal
    valid: np.ndarray


def _lagrange4(x: np.ndarray, y: np.ndarray, xq: np.ndarray) -> np.ndarray:
    """Cubic Lagrange interpolation through 4 nodes per row (x, y of shape (k, 4))."""
    out = np.zeros(len(xq))
    for j in range(4):
        lj = np.ones(len(xq))
        for m in range(4):
            if m != j:
                lj *= (xq - x[:, m]) / (x[:, j] - x[:, m])
        out += lj * y[:, j]
    return out


def four_point(t: np.ndarray, phi: np.ndarray, a: np.ndarray, bad: np.ndarray,
               max_gap_s: float = 0.0) -> FourPointResult:
    empty = np.zeros(0)
    if len(t) < 8:
        return FourPointResult(empty, empty.astype(np.int64), empty, empty, empty.astype(bool))
    k_lo = math.ceil(phi[1] / HALF_PI)
    k_hi = math.floor(phi[-3] / HALF_PI)
    if k_hi - k_lo < 2:
        return FourPointResult(empty, empty.astype(np.int64), empty, empty, empty.astype(bool))
    ks = np.arange(k_lo, k_hi + 1)
    target = ks * HALF_PI
    j = np.searchsorted(phi, target, side="left")  # phi[j-1] < target <= phi[j]
    j = np.clip(j, 2, len(t) - 2)
    idx = j[:, None] + np.arange(-2, 2)[None, :]
    a_k = _lagrange4(phi[idx], a[idx], target)
    t_k = np.interp(target, phi, t)
    dt = np.diff(t)
    if max_gap_s <= 0:
        max_gap_s = 3.0 * float(np.median(dt))
    ok_k = ~bad[idx].any(axis=1) & (t[idx[:, -1]] - t[idx[:, 0]] <= 3 * max_gap_s)
    # Pair crossing k with k-2 (half a turn earlier).
    ak, ak2 = a_k[2:], a_k[:-2]
    kk = ks[2:]
    sign = np.where(kk % 4 < 2, 1.0, -1.0)  # k%4: 0 -> +f1, 1 -> +f2, 2 -> -f1, 3 -> -f2
    value = sign * (ak - ak2) / 2.0
    return FourPointResult(
        t=(t_k[2:] + t_k[:-2]) / 2.0,
        component=(kk % 2).astype(np.int64),
        value=value,
        dc=(ak + ak2) / 2.0,
        valid=ok_k[2:] & ok_k[:-2],
    )
