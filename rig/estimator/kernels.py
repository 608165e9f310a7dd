"""Compiled inner loops of the least-squares demodulation (numba).

The window sums are the one place where the estimator touches every sample
several times (each sample sits in ~40 overlapping windows, under up to five
powers of time): as numpy passes they cost ~80 array passes per sample and
most of the host's time. Here they are one compiled pass per sample plus a
few additions per window, with the same fixed-block structure as before so
that a row does not depend on how the stream was cut (demod.least_squares).

`numba` compiles these on first use and caches the machine code next to this
file (`cache=True`), so only the first run on a machine pays the compile.
"""

from __future__ import annotations

import numpy as np
from numba import njit

BLOCK = 32  # samples per block, fixed in the stream (demod.least_squares)
N_BASE = 11  # cc, cs, ss, c, s, 1, ac, as, a, aa, bad (demod._BASE)
N_HH = 6  # the first six enter H^T H (powers up to top), the next three H^T a (up to top / 2)


@njit(cache=True, nogil=True)
def _accumulate(u, c, s, a, bad, lo, hi, top, acc):
    """acc[X, j] += sum over samples lo..hi-1 of u^j X, in sample order."""
    half = top // 2
    for i in range(lo, hi):
        ci, si, ai = c[i], s[i], a[i]
        b0, b1, b2 = ci * ci, ci * si, si * si
        b6, b7 = ai * ci, ai * si
        p = 1.0
        for j in range(top + 1):
            acc[0, j] += b0 * p
            acc[1, j] += b1 * p
            acc[2, j] += b2 * p
            acc[3, j] += ci * p
            acc[4, j] += si * p
            acc[5, j] += p
            if j <= half:
                acc[6, j] += b6 * p
                acc[7, j] += b7 * p
                acc[8, j] += ai * p
            p *= u[i]
        acc[9, 0] += ai * ai
        acc[10, 0] += bad[i]


@njit(cache=True, nogil=True)
def window_sums(t, cos_phi, sin_phi, a, bad, i0, i1, anchor, origin, top):
    """Per window r, the sums over samples [i0[r], i1[r]) of u^j X, u = t - anchor[r],
    for the base columns X of demod._BASE: (windows, N_BASE, top + 1), entries a
    column does not need left zero. Rows come grouped by anchor (equal anchors
    adjacent); cos_phi, sin_phi: of the phase. Sample j sits at stream position
    origin + j (origin < 0: not known, each window summed on its own); a window's sum is its
    head up to the first block edge, the sums of the whole BLOCK-sample blocks
    inside it (each block summed once per anchor group) and its tail: each piece a
    function of the window's samples and of where the fixed edges fall only."""
    k = len(i0)
    out = np.zeros((k, N_BASE, top + 1))
    g = 0
    while g < k:
        e = g
        while e < k and anchor[e] == anchor[g]:
            e += 1
        s0, s1 = i0[g], i1[g]
        for r in range(g, e):
            s0 = min(s0, i0[r])
            s1 = max(s1, i1[r])
        n = s1 - s0
        if n > 0:
            u = t[s0:s1] - anchor[g]
            c = cos_phi[s0:s1]
            s = sin_phi[s0:s1]
            av = a[s0:s1]
            bv = bad[s0:s1]
            edge0 = (-(origin + s0)) % BLOCK  # first block edge, relative to s0
            nb = max((n - edge0) // BLOCK, 0) if origin >= 0 else 0  # origin < 0: every window summed directly
            blocks = np.zeros((nb, N_BASE, top + 1))
            for b in range(nb):
                lo = edge0 + b * BLOCK
                _accumulate(u, c, s, av, bv, lo, lo + BLOCK, top, blocks[b])
            head = np.zeros((N_BASE, top + 1))
            mid = np.zeros((N_BASE, top + 1))
            tail = np.zeros((N_BASE, top + 1))
            for r in range(g, e):
                lo, hi = i0[r] - s0, i1[r] - s0
                if hi <= lo:
                    continue
                ja = max(-((edge0 - lo) // BLOCK), 0)  # first whole block at or after lo
                jb = min((hi - edge0) // BLOCK, nb) if hi >= edge0 else 0  # one past the last inside
                head[:] = 0.0
                if jb > ja:
                    mid[:] = 0.0
                    tail[:] = 0.0
                    _accumulate(u, c, s, av, bv, lo, edge0 + ja * BLOCK, top, head)
                    for b in range(ja, jb):
                        mid += blocks[b]
                    _accumulate(u, c, s, av, bv, edge0 + jb * BLOCK, hi, top, tail)
                    out[r] = head + mid + tail
                else:
                    _accumulate(u, c, s, av, bv, lo, hi, top, head)
                    out[r] = head
        g = e
    return out


@njit(cache=True, nogil=True)
def solve_windows(w, d, ok, m_x, m_q, r_x, r_q, binom):
    """The least-squares fit of every window from its sums w (windows, N_BASE, top + 1)
    of u^j X: shifted to tau = u + d (d = anchor - centre: sum tau^q X =
    sum_j C(q, j) d^(q-j) sum u^j X), the normal equations H^T H x = H^T a
    assembled (entry [i, j] is tau-sum m_q[i, j] of base column m_x[i, j]; H^T a
    likewise from r_x, r_q) and solved by Cholesky after scaling to a unit
    diagonal. Returns x (windows, p); the entries [0, 0], [1, 1], [2, 2], [0, 1]
    of (H^T H)^-1; x . H^T a (for the residual); and ok, cleared where H^T H is not
    positive definite. Rows with ok False are left NaN."""
    k = w.shape[0]
    nx, top1 = w.shape[1], w.shape[2]
    p = len(r_x)
    x_out = np.full((k, p), np.nan)
    inv_out = np.full((k, 4), np.nan)
    xr_out = np.full(k, np.nan)
    ok_out = ok.copy()
    tau = np.zeros((nx, top1))
    dpow = np.zeros(top1)
    m = np.zeros((p, p))
    r = np.zeros(p)
    sc = np.zeros(p)
    linv = np.zeros((p, p))
    for row in range(k):
        if not ok[row]:
            continue
        dpow[0] = 1.0
        for q in range(1, top1):
            dpow[q] = dpow[q - 1] * d[row]
        for xi in range(nx):
            for q in range(top1):
                acc = 0.0
                for j in range(q + 1):
                    acc += binom[q, j] * dpow[q - j] * w[row, xi, j]
                tau[xi, q] = acc
        for i in range(p):
            r[i] = tau[r_x[i], r_q[i]]
            for j in range(p):
                m[i, j] = tau[m_x[i, j], m_q[i, j]]
        good = True
        for i in range(p):
            if not m[i, i] > 0.0:
                good = False
                break
            sc[i] = 1.0 / np.sqrt(m[i, i])
        if not good:
            ok_out[row] = False
            continue
        for i in range(p):
            for j in range(p):
                m[i, j] *= sc[i] * sc[j]
        # Cholesky, in place in the lower triangle: m = L L^T.
        for j in range(p):
            s = m[j, j]
            for c in range(j):
                s -= m[j, c] * m[j, c]
            if not s > 1e-14:  # singular to working precision
                good = False
                break
            m[j, j] = np.sqrt(s)
            for i in range(j + 1, p):
                s = m[i, j]
                for c in range(j):
                    s -= m[i, c] * m[j, c]
                m[i, j] = s / m[j, j]
        if not good:
            ok_out[row] = False
            continue
        # L^-1 by forward substitution; (H^T H)^-1 = S L^-T L^-1 S.
        for c in range(p):
            for i in range(p):
                if i < c:
                    linv[i, c] = 0.0
                    continue
                s = 1.0 if i == c else 0.0
                for j in range(c, i):
                    s -= m[i, j] * linv[j, c]
                linv[i, c] = s / m[i, i]
        xr = 0.0
        for i in range(p):
            acc = 0.0
            for j in range(p):
                g = 0.0
                for c in range(max(i, j), p):
                    g += linv[c, i] * linv[c, j]
                acc += g * sc[j] * r[j]
            x_out[row, i] = sc[i] * acc
            xr += x_out[row, i] * r[i]
        xr_out[row] = xr
        for slot, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1))):
            g = 0.0
            for c in range(max(i, j), p):
                g += linv[c, i] * linv[c, j]
            inv_out[row, slot] = sc[i] * sc[j] * g
    return x_out, inv_out, xr_out, ok_out


@njit(cache=True, nogil=True)
def _qmul(p, q, out):
    """Hamilton product p q of quaternions w x y z (as online.qmul)."""
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    out[0] = pw * qw - px * qx - py * qy - pz * qz
    out[1] = pw * qx + px * qw + py * qz - pz * qy
    out[2] = pw * qy - px * qz + py * qw + pz * qx
    out[3] = pw * qz + px * qy - py * qx + pz * qw


@njit(cache=True, nogil=True)
def attitude_steps(q_group, p_run, n_run, inc, scan):
    """Attitude after each increment: q = q_group p, p the product of the group's
    increments so far, taken in row order; every `scan` rows q becomes the new
    q_group (renormalised) and p starts again. Returns (attitudes, each normalised;
    q_group, p_run, n_run after the last row)."""
    n = inc.shape[0]
    out = np.empty((n, 4))
    qg = q_group.copy()
    p = p_run.copy()
    tmp = np.empty(4)
    q = np.empty(4)
    for i in range(n):
        _qmul(p, inc[i], tmp)
        p[:] = tmp
        n_run += 1
        _qmul(qg, p, q)
        norm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        for c in range(4):
            out[i, c] = q[c] / norm
        if n_run == scan:
            qg[:] = out[i]
            p[:] = 0.0
            p[0] = 1.0
            n_run = 0
    return out, qg, p, n_run


@njit(cache=True, nogil=True)
def unwrap_turns(angle, t, prev_angle, prev_t, prev_turns, has_prev, rate_hint):
    """Whole turns per sample (demod.unwrap_turns; rate_hint NaN: none), integers: exact."""
    n = len(angle)
    out = np.empty(n, np.int64)
    turns = prev_turns
    two_pi = 2.0 * np.pi
    for i in range(n):
        if i == 0 and not has_prev:
            out[0] = turns
            continue
        a0, t0 = (prev_angle, prev_t) if i == 0 else (angle[i - 1], t[i - 1])
        raw = angle[i] - a0
        d = (raw + np.pi) % two_pi - np.pi  # nearest branch, (-pi, pi]
        if rate_hint == rate_hint:  # a hint: across a long gap the turns come from it
            expect = rate_hint * (t[i] - t0)
            if abs(expect) > 0.5 * np.pi:
                d += two_pi * np.round((expect - d) / two_pi)
        turns += np.int64(np.rint((d - raw) / two_pi))
        out[i] = turns
    return out


@njit(cache=True, nogil=True)
def table_cos_sin(angle, scale, cos_t, sin_t):
    """cos and sin of angles that are whole table steps (angle * scale an integer index
    to within 1e-6); ok False (and nothing else to trust) if one is not."""
    n = len(angle)
    c = np.empty(n)
    s = np.empty(n)
    m = len(cos_t)
    for i in range(n):
        k = angle[i] * scale
        j = np.rint(k)
        if not (abs(k - j) < 1e-6 and 0 <= j < m):
            return c, s, False
        c[i] = cos_t[np.int64(j)]
        s[i] = sin_t[np.int64(j)]
    return c, s, True


_warm = False


def warm_up() -> None:
    """Compile (or load from the cache) before the first real data arrives."""
    global _warm
    if _warm:
        return
    _warm = True
    t = np.arange(80) * 1e-3
    phi = t * 100.0
    i0, i1 = np.array([0, 5], np.int64), np.array([70, 80], np.int64)
    w = window_sums(t, np.cos(phi), np.sin(phi), np.zeros(80), np.zeros(80), i0, i1, np.zeros(2), 0, 4)
    ix = np.zeros((3, 3), np.int64)
    solve_windows(w, np.zeros(2), np.ones(2, np.bool_), ix, ix, ix[0], ix[0], np.ones((5, 5)))
    one = np.array([1.0, 0.0, 0.0, 0.0])
    attitude_steps(one, one, 0, np.tile(one, (3, 1)), 64)
    unwrap_turns(phi, t, 0.0, 0.0, 0, True, 100.0)
    table_cos_sin(phi % (2 * np.pi), 1.0, np.zeros(8), np.zeros(8))
