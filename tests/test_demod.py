"""Demodulation of one disc against closed forms and the Cramér–Rao bound."""

import math

import numpy as np
import pytest

from rig.estimator.demod import four_point, least_squares, unwrap

W = 100.0  # rad/s


def _disc(rng, odr=4000.0, dur=2.0, f1=1.5, f2=-0.7, dc=-50.0, slope=0.0, noise=0.0, phase0=0.3):
    t = np.arange(0, dur, 1 / odr) + rng.uniform(0, 1 / odr)
    phi = phase0 + W * t
    a = f1 * np.cos(phi) + f2 * np.sin(phi) + dc + slope * t + noise * rng.standard_normal(len(t))
    return t, phi, a, np.zeros(len(t), bool)


def test_least_squares_recovers_the_components(rng):
    t, phi, a, bad = _disc(rng)
    t_out = np.linspace(0.2, 1.8, 50)
    r = least_squares(t, phi, a, bad, t_out, turns=1.0, trend=False)
    assert r.valid.all()
    assert np.allclose(r.f1, 1.5, atol=1e-9) and np.allclose(r.f2, -0.7, atol=1e-9)
    assert np.allclose(r.dc, -50.0, atol=1e-9) and np.allclose(r.rate, W, rtol=1e-3)


def test_linear_drift_leaks_without_trend_and_cancels_with_it(rng):
    t, phi, a, bad = _disc(rng, slope=0.5)
    t_out = np.linspace(0.2, 1.8, 200)
    plain = least_squares(t, phi, a, bad, t_out, turns=1.0, trend=False)
    leak = np.hypot(plain.f1 - 1.5, plain.f2 + 0.7)
    assert leak.max() == pytest.approx(2 * 0.5 / W, rel=0.05)  # 2 * slope / w
    fitted = least_squares(t, phi, a, bad, t_out, turns=1.0, trend=True)
    assert np.allclose(fitted.f1, 1.5, atol=1e-9) and np.allclose(fitted.f2, -0.7, atol=1e-9)
    assert np.allclose(fitted.dc, -50.0 + 0.5 * t_out, atol=1e-9)  # DC at the window centre


@pytest.mark.parametrize("trend", [False, True])
def test_least_squares_noise_meets_its_bound(rng, trend):
    sigma = 0.01
    t, phi, a, bad = _disc(rng, dur=60.0, noise=sigma)
    t_out = np.arange(0.5, 59.5, 2 * math.pi / W)  # windows one turn apart: independent
    r = least_squares(t, phi, a, bad, t_out, turns=1.0, trend=trend)
    # Cramér–Rao: sigma^2 (H^T H)^-1 for each window; the fit's own covariance is that.
    bound = np.sqrt(np.mean(r.var_f1))
    assert np.std(r.f1) == pytest.approx(bound, rel=0.1)
    if not trend:  # whole turns, no trend: var(f) = 2 sigma^2 / N
        assert bound == pytest.approx(math.sqrt(2 * sigma**2 / np.mean(r.n)), rel=0.02)
    assert np.mean(r.sigma) == pytest.approx(sigma, rel=0.02)


def test_gap_or_flagged_sample_invalidates_only_its_windows(rng):
    t, phi, a, bad = _disc(rng)
    keep = (t < 1.0) | (t > 1.01)
    t, phi, a, bad = t[keep], phi[keep], a[keep], bad[keep]
    ib = int(np.searchsorted(t, 1.5))
    bad[ib] = True
    t_out = np.linspace(0.1, 1.9, 400)
    r = least_squares(t, phi, a, bad, t_out, turns=1.0)
    half = math.pi / W
    across_gap = (t_out > 1.0 - half + 1e-3) & (t_out < 1.01 + half - 1e-3)
    over_bad = np.abs(t_out - t[ib]) < half - 1e-3
    assert across_gap.sum() > 5 and not r.valid[across_gap].any()
    assert over_bad.sum() > 5 and not r.valid[over_bad].any()
    far = (np.abs(t_out - 1.005) > half + 3e-3) & (np.abs(t_out - t[ib]) > half + 3e-3)
    far &= (t_out > 0.1 + half) & (t_out < 1.9 - half)
    assert r.valid[far].all()


def test_four_point_at_the_four_angles_is_the_papers_method():
    # Four samples per turn, exactly at 0, pi/2, pi, 3pi/2: interpolation is exact.
    k = np.arange(400)
    phi = k * math.pi / 2
    t = phi / W
    a = 2.0 * np.cos(phi) + 3.0 * np.sin(phi) + 0.2 - 50.0
    r = four_point(t, phi, a, np.zeros(len(t), bool))
    assert np.allclose(r.value[r.component == 0], 2.0) and np.allclose(r.value[r.component == 1], 3.0)
    assert np.allclose(r.dc, 0.2 - 50.0)


def test_four_point_on_free_running_samples(rng):
    t, phi, a, bad = _disc(rng, odr=3917.0)
    r = four_point(t, phi, a, bad)
    assert r.valid.all()
    assert np.allclose(r.value[r.component == 0], 1.5, atol=1e-5)
    assert np.allclose(r.value[r.component == 1], -0.7, atol=1e-5)


def test_unwrap_across_a_long_gap_uses_the_rate():
    t = np.array([0.0, 0.001, 0.2, 0.201])  # 0.2 s gap: 3.18 turns at 100 rad/s
    true = 0.5 + W * t
    got = unwrap(np.mod(true, 2 * math.pi), t, rate_hint=W)
    assert np.allclose(got, true)
