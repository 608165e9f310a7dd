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


def unwrap_turns(angle: np.ndarray, t: np.ndarray, prev_angle: float | None = None,
                 prev_turns: int = 0, prev_t: float | None = None,
                 rate_hint: float | None = None) -> np.ndarray:
    """Whole turns N per sample, so that angle + 2 pi N is continuous (N integer: exact,
    so the phase is the same however the samples were chunked).

    Across a gap longer than a quarter turn the number of whole turns is
    taken from `rate_hint` (rad/s) times the gap; without a hint the
    nearest-branch rule applies.
    """
    if prev_angle is not None:
        angle = np.concatenate(([prev_angle], angle))
        t = np.concatenate(([prev_t], t))
    raw = np.diff(angle)
    d = (raw + math.pi) % TWO_PI - math.pi  # nearest branch, (-pi, pi]
    if rate_hint is not None and len(d):
        expect = rate_hint * np.diff(t)
        far = np.abs(expect) > HALF_PI
        if far.any():
            d[far] += TWO_PI * np.round((expect[far] - d[far]) / TWO_PI)
    wraps = np.rint((d - raw) / TWO_PI).astype(np.int64)
    turns = prev_turns + np.concatenate(([0], np.cumsum(wraps)))
    return turns[1:] if prev_angle is not None else turns


def unwrap(angle: np.ndarray, t: np.ndarray, prev_phase: float | None = None,
           prev_t: float | None = None, rate_hint: float | None = None) -> np.ndarray:
    """Unwrap encoder angles (rad, [0, 2pi)) into a continuous phase (see unwrap_turns)."""
    if prev_phase is None:
        return angle + TWO_PI * unwrap_turns(angle, t, rate_hint=rate_hint)
    prev_turns = math.floor(prev_phase / TWO_PI)
    prev_angle = prev_phase - TWO_PI * prev_turns
    return angle + TWO_PI * unwrap_turns(angle, t, prev_angle, prev_turns, prev_t, rate_hint)


# Model columns: (g, m) = g(phi) * tau^m, g in {c, s, 1}; tau = time from the window centre.
MODELS: dict[str, tuple[tuple[str, int], ...]] = {
    "const": (("c", 0), ("s", 0), ("1", 0)),
    "trend": (("c", 0), ("s", 0), ("1", 0), ("1", 1)),
    "linear": (("c", 0), ("s", 0), ("1", 0), ("1", 1), ("c", 1), ("s", 1)),
    "quad": (("c", 0), ("s", 0), ("1", 0), ("1", 1), ("1", 2)),
    "full": (("c", 0), ("s", 0), ("1", 0), ("1", 1), ("c", 1), ("s", 1), ("1", 2)),
    "quadratic": (("c", 0), ("s", 0), ("1", 0), ("1", 1), ("c", 1), ("s", 1), ("1", 2), ("c", 2), ("s", 2)),
}
ANCHOR_S = 0.25  # local time origins on this fixed grid keep sums well conditioned and chunk-independent
_PRODUCTS = ("cc", "cs", "ss", "c", "s", "1", "ac", "as", "a")


def _product(g1: str, g2: str) -> str:
    key = "".join(sorted((g1 + g2).replace("1", ""), key="acs".index)) or "1"
    return key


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
    h_f1: np.ndarray  # (H^T H)^-1 diagonal for f1, f2: the Cramér–Rao bound is sigma^2 times this
    h_f2: np.ndarray
    cov_f12: np.ndarray  # covariance of f1 and f2 (the fit's own)


def _window_bounds(t, phi, t_c, turns):
    phi_c = np.interp(t_c, t, phi)
    half = math.pi * turns
    i0 = np.searchsorted(phi, phi_c - half, side="left")
    i1 = np.searchsorted(phi, phi_c + half, side="left")
    inside = (t_c >= t[0]) & (t_c <= t[-1]) & (phi_c - half >= phi[0]) & (phi_c + half <= phi[-1])
    return i0, i1, inside


def _window_sums(cols: np.ndarray, i0: np.ndarray, i1: np.ndarray) -> np.ndarray:
    """Sum of cols[i0:i1] per window, each summed on its own (np.add.reduceat, in order):
    a window's sums depend only on its samples, never on where the arrays begin."""
    padded = np.vstack((cols, np.zeros((1, cols.shape[1]))))
    idx = np.empty(2 * len(i0), dtype=np.intp)
    idx[0::2], idx[1::2] = i0, i1
    out = np.add.reduceat(padded, idx, axis=0)[0::2]
    out[i1 <= i0] = 0.0
    return out


def least_squares(t: np.ndarray, phi: np.ndarray, a: np.ndarray, bad: np.ndarray,
                  t_out: np.ndarray, turns: float = 1.0, trend: bool = True,
                  max_gap_s: float = 0.0, model: str | None = None,
                  t_shift: float = 0.0) -> LsResult:
    """Fit over `turns` revolutions centred on each t_out + t_shift.

    Models (columns; tau = time from the window centre):
      const  [cos, sin, 1]
      trend  [cos, sin, 1, tau]                       (`trend=True`, the default)
      linear [cos, sin, 1, tau, tau cos, tau sin]     every term may change linearly
    Without the trend a DC term that changes linearly (drift, or the
    centripetal term while the body's rate changes) leaks into the in-phase
    coefficients by about 2*slope/w; the trend column removes that exactly.
    The linear model also follows a linear change of the in-plane components
    themselves, which the window would otherwise smear unevenly when samples
    sit asymmetrically in it. The values are those at the window centre.
    `max_gap_s` (default: 3 median sample periods) is the longest time step a
    window may contain and still be valid. `t_shift` moves every window
    (e.g. by the sensor's filter delay, so the value describes t_out).
    """
    model = model or ("trend" if trend else "const")
    if model not in MODELS:
        raise ValueError(f"model {model!r}: one of {', '.join(MODELS)}")
    spec = MODELS[model]
    p = len(spec)
    t_out = np.asarray(t_out, dtype=np.float64)
    k = len(t_out)
    if len(t) < 8 or k == 0:
        nan = np.full(k, np.nan)
        return LsResult(t_out, *(nan.copy() for _ in range(9)), np.zeros(k, bool), *(nan.copy() for _ in range(3)))
    t_c = t_out + t_shift
    if max_gap_s <= 0:
        max_gap_s = 3.0 * float(np.median(np.diff(t)))
    i0, i1, inside = _window_bounds(t, phi, t_c, turns)
    i1 = np.maximum(i1, i0)
    top = 2 * max(m for _, m in spec)  # highest power of tau in H^T H
    m = np.zeros((k, p, p))
    r = np.zeros((k, p))
    saa = np.zeros(k)
    nbad = np.zeros(k)
    steps = np.concatenate(([0.0], (np.diff(t) > max_gap_s).astype(np.float64), [0.0]))
    csteps = np.concatenate(([0.0], np.cumsum(steps)))  # integer counts: exact
    # Steps inside the window and the two across its edges: a window whose
    # edge falls in a gap is missing part of its turn.
    ngap = csteps[np.minimum(i1 + 1, len(steps))] - csteps[i0]
    binom = [[math.comb(q, j) for j in range(q + 1)] for q in range(top + 1)]
    # Rows are grouped by a local time origin on a fixed grid: per group, one pass of
    # per-sample columns over the samples its windows touch.
    anchor = np.floor(t_c / ANCHOR_S) * ANCHOR_S
    starts = np.flatnonzero(np.concatenate(([True], anchor[1:] != anchor[:-1])))
    ends = np.concatenate((starts[1:], [k]))
    for g0, g1 in zip(starts, ends, strict=True):
        rows = slice(g0, g1)
        s0, s1 = int(i0[rows].min()), int(i1[rows].max())
        u = t[s0:s1] - anchor[g0]
        c, s = np.cos(phi[s0:s1]), np.sin(phi[s0:s1])
        aa = a[s0:s1]
        base = {"cc": c * c, "cs": c * s, "ss": s * s, "c": c, "s": s, "1": np.ones(len(u)),
                "ac": aa * c, "as": aa * s, "a": aa}  # fmt: skip
        cols, where = [], {}
        upow = [np.ones(len(u))]
        for _ in range(top):
            upow.append(upow[-1] * u)
        for name in _PRODUCTS:
            for q in range(top + 1 if not name.startswith("a") else top // 2 + 1):
                where[(name, q)] = len(cols)
                cols.append(base[name] * upow[q])
        cols += [aa * aa, bad[s0:s1].astype(np.float64)]
        w = _window_sums(np.stack(cols, axis=1), i0[rows] - s0, i1[rows] - s0)
        D = t_c[rows] - anchor[g0]  # window centre in the group's local time: tau = u - D
        negd = [(-D) ** j for j in range(top + 1)]

        def tau_sum(name: str, q: int, w=w, negd=negd, where=where) -> np.ndarray:
            # sum of tau^q X = sum_j C(q, j) (-D)^(q-j) sum u^j X
            return sum(binom[q][j] * negd[q - j] * w[:, where[(name, j)]] for j in range(q + 1))

        for i, (gi, mi) in enumerate(spec):
            for j in range(i, p):
                gj, mj = spec[j]
                m[rows, i, j] = tau_sum(_product(gi, gj), mi + mj)
            r[rows, i] = tau_sum(_product("a", gi), mi)
        saa[rows], nbad[rows] = w[:, -2], w[:, -1]
    m = m + np.triu(m, 1).transpose(0, 2, 1)  # symmetric
    n = (i1 - i0).astype(np.float64)
    ok = inside & (n >= p + 1) & (nbad == 0) & (ngap == 0)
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
        h_f1=inv[:, 0, 0].copy(), h_f2=inv[:, 1, 1].copy(), cov_f12=sigma2 * inv[:, 0, 1],
    )  # fmt: skip
    for name in ("f1", "f2", "dc", "var_f1", "var_f2", "var_dc", "sigma", "rate", "h_f1", "h_f2", "cov_f12"):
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
    k: np.ndarray  # crossing index k (phase k pi/2 of the unwrapped encoder angle)
    rate: np.ndarray  # disc rate between crossings k-2 and k, rad/s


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
    none = FourPointResult(empty, empty.astype(np.int64), empty, empty, empty.astype(bool),
                           empty.astype(np.int64), empty)  # fmt: skip
    if len(t) < 8:
        return none
    k_lo = math.ceil(phi[1] / HALF_PI)
    k_hi = math.floor(phi[-3] / HALF_PI)
    if k_hi - k_lo < 2:
        return none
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
        k=kk.astype(np.int64),
        rate=math.pi / np.maximum(t_k[2:] - t_k[:-2], 1e-12),
    )
