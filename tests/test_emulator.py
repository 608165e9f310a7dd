"""The emulated nodes: determinism, sampling modes, sensor errors, configuration."""

import math

import numpy as np
import pytest

from rig.config import ConfigError, load_rig
from rig.emulator.config import DriftConfig, default_rig, paper_rig
from rig.emulator.motion import Static
from rig.emulator.rig import EmulatedRig
from rig.protocol.uart import UartDecoder, frame


def _bytes(rig, steps):
    out = b""
    for t in steps:
        out += b"".join(frame(e.message) for e in rig.advance(t))
    return out


def test_output_does_not_depend_on_how_it_is_stepped():
    cfg = default_rig()
    cfg.discs[0].sensor.drift = DriftConfig("random_walk", sigma=1e-3)
    cfg.discs[1].sensor.drift = DriftConfig("gauss_markov", sigma=1e-3, tau=5.0)
    cfg.discs[2].clock_jitter_s = 1e-6
    a = _bytes(EmulatedRig(cfg, Static(), seed=5), [3.0])
    b = _bytes(EmulatedRig(cfg, Static(), seed=5), np.arange(0.013, 3.0, 0.013).tolist() + [3.0])
    assert a == b
    c = _bytes(EmulatedRig(cfg, Static(), seed=6), [3.0])
    assert a != c


def test_encoder_synchronous_sampling_lands_on_the_four_angles():
    rig = EmulatedRig(paper_rig(), Static(), seed=1)
    dec = UartDecoder()
    from rig.nodes import NodeTracker

    tr = NodeTracker()
    samples = tr.ingest(dec.feed(_bytes(rig, [2.0])), 0.0)
    for ns in samples:
        quarter = ns.angle / (math.pi / 2)
        assert np.allclose(quarter, np.round(quarter))  # exactly 0, pi/2, pi, 3pi/2
        assert len(np.unique(np.round(quarter) % 4)) == 4


def test_the_truth_holds_bias_and_drift():
    cfg = default_rig()
    rig = EmulatedRig(cfg, Static(), seed=2, record_truth=True)
    rig.advance(4.0)
    tt = rig.truth_table()
    for d in cfg.discs:
        sel = tt.node == d.node
        expect = d.sensor.bias + d.sensor.drift.slope * tt.t[sel]
        assert np.allclose(tt.sensor_error[sel], expect)


def test_saturation_is_flagged():
    cfg = default_rig(rate=200.0)  # r w^2 = 200 m/s^2 > 8 g
    rig = EmulatedRig(cfg, Static(), seed=2)
    from rig.nodes import NodeTracker

    tr = NodeTracker()
    samples = tr.ingest(UartDecoder().feed(_bytes(rig, [0.5])), 0.0)
    assert all(ns.bad.all() for ns in samples)


def test_shipped_examples_load(tmp_path):
    for name in ("paper", "prototype"):
        cfg = load_rig(f"examples/{name}.toml")
        assert sorted(d.disc_axis for d in cfg.discs) == [0, 1, 2]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[rig]\nbaud = 'fast'\n", "expected an integer"),
        ("[rgi]\n", "unknown key 'rgi'"),
        ("[[disc]]\n[[disc]]\n", "exactly three"),
        ("[defaults]\nrate = 100\nradius = 1\n[[disc]]\n[[disc]]\n[[disc]]\n", "unknown key 'radius'"),
        ("[defaults.sensor]\nrange_g = 3.0\n[[disc]]\n[[disc]]\n[[disc]]\n", "range 3.0 g"),
        ("[[disc]]\naxis='Z'\n[[disc]]\naxis='Z'\n[[disc]]\n", "X, Y and Z"),
        ("[[disc]]\nsensor = { drift = { kind = 'wobbly' } }\n[[disc]]\n[[disc]]\n", "wobbly"),
        ("this is = not toml [", "not valid TOML"),
    ],
)
def test_bad_config_names_the_key(tmp_path, text, message):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_rig(p)
