"""Bench calibration on the emulator with known truth (rig/calibration).

The rig is examples/bench.toml: built values differ from the drawing the nodes
report by realistic amounts (radius -3..+2.5 %, mounting 2.5..4 deg, net delay
0.6..1.05 ms, tilt 0.8..1.2 deg, scale -0.6..+1 %, biases 0.2..0.3 m/s^2).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rig.calibration import calfile
from rig.calibration.bench import emulate_procedures
from rig.calibration.calfile import CalibrationFile, CalibrationFileError, NodeCalibration
from rig.calibration.calibrate import calibrate, split_delay
from rig.cli import main
from rig.config import ConfigError, load_rig
from rig.emulator.scenarios import lookup
from rig.emulator.simulate import simulate
from rig.estimator.online import OnlineEstimator
from rig.evaluate import truth_at
from rig.report import replay

BENCH = Path(__file__).resolve().parent.parent / "examples" / "bench.toml"
# Tolerances on the recovered parameters (README "Calibration": measured errors are 3-10x smaller).
TOLERANCE = {"radius_m": 2e-6, "mount_angle_rad": 5e-4, "tilt_rad": 2e-4, "delay_s": 5e-6, "scale_factor": 3e-4,
             "bias": 3e-3}  # fmt: skip
MAX_SIGMAS = 3.5
# The tilt rests on two holds (disc axis up, then down): a bias drift between them cannot show in
# the residuals, so its stated sigma is optimistic by up to ~1.5x when drift dominates (README).
MAX_SIGMAS_OF = {"tilt_rad": 5.0}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal")
    cfg = load_rig(BENCH)
    static, sweep, rig = emulate_procedures(out, cfg, seed=5, record_truth=True)
    cal = calibrate(static, sweep)
    return cfg, cal, rig, out, static, sweep


def _truth(cfg, rig) -> dict[int, dict[str, float]]:
    out = {}
    for i, d in enumerate(cfg.discs):
        tr = rig.truth(i)
        out[d.node] = {
            "radius_m": d.radius_m, "mount_angle_rad": d.mount_angle_rad, "tilt_rad": d.tilt_rad,
            "delay_s": d.encoder.latency_s - d.sensor.filter_delay_s, "scale_factor": 1.0 + d.sensor.scale_error,
            # bias + drift over the static run, in the calibrated output's units (the emulated sensor adds
            # its bias after its scale error: raw x calibrated LSB carries bias / (1 + scale_error))
            "bias": float(np.mean(tr.sensor_error)) / (1.0 + d.sensor.scale_error),
        }  # fmt: skip
    return out


def test_drawing_differs_from_truth(bench):
    cfg, *_ = bench
    for d in cfg.discs:
        info = d.device_info()
        assert info.radius_m == 0.005 and info.mount_angle_rad == 0.0 and info.tilt_rad == 0.0
        assert abs(d.radius_m / info.radius_m - 1) >= 0.02 and abs(d.mount_angle_rad) >= math.radians(2)


def test_every_parameter_recovered(bench):
    cfg, cal, rig, *_ = bench
    truth = _truth(cfg, rig)
    assert sorted(cal.nodes) == [1, 2, 3]
    for node, want in truth.items():
        got = cal.nodes[node]
        for key, true in want.items():
            err = got.value[key] - true
            assert abs(err) <= TOLERANCE[key], f"node {node} {key}: error {err:.3g} > {TOLERANCE[key]}"
            assert abs(err) <= MAX_SIGMAS_OF.get(key, MAX_SIGMAS) * got.sigma[key], (
                f"node {node} {key}: error {err:.3g} is {abs(err) / got.sigma[key]:.1f} sigma ({got.sigma[key]:.3g})"
            )
            assert 0 < got.sigma[key] < TOLERANCE[key]
        # The split of the net delay: the phase is right, neither delay negative.
        v = got.value
        assert v["encoder_latency_s"] >= 0 and v["filter_delay_s"] >= 0
        assert v["encoder_latency_s"] - v["filter_delay_s"] == pytest.approx(v["delay_s"], abs=1e-12)


def _truth_informed(cfg) -> CalibrationFile:
    nodes = {}
    for d in cfg.discs:
        info = d.device_info()
        v = {
            "radius_m": d.radius_m,
            "mount_angle_rad": d.mount_angle_rad,
            "tilt_rad": d.tilt_rad,
            "delay_s": d.encoder.latency_s - d.sensor.filter_delay_s,
            "scale_factor": 1 + d.sensor.scale_error,
            "scale": d.sensor.lsb() / (1 + d.sensor.scale_error),
            "bias": d.sensor.bias,
            "filter_delay_s": d.sensor.filter_delay_s,
            "encoder_latency_s": d.encoder.latency_s,
            "range": info.range,
        }
        nodes[d.node] = NodeCalibration(d.node, info.serial, "XYZ"[d.disc_axis], v, dict.fromkeys(v, 0.0))  # fmt: skip
    return CalibrationFile(nodes, {})


def test_estimate_after_calibration_matches_true_constants(bench):
    cfg, cal, _, out, *_ = bench
    motion, _ = lookup("sway")
    capture = out / "sway.rigcap"
    truth = simulate(motion, cfg, 10.0, seed=9, capture=capture).truth
    err = {}
    for name, c in (("uncalibrated", None), ("calibrated", cal), ("truth", _truth_informed(cfg))):
        est, _ = replay(capture, OnlineEstimator(), c)
        ok = est.valid & (est.t > truth.t[0] + 0.5) & (est.t < truth.t[-1]) & np.all(np.isfinite(est.w), axis=1)
        assert ok.sum() > 1000
        f, w = truth_at(truth, est.t[ok])
        err[name] = (float(np.sqrt(np.mean((est.f[ok] - f) ** 2))), float(np.sqrt(np.mean((est.w[ok] - w) ** 2))))
    (fu, wu), (fc, wc), (ft, wt) = err["uncalibrated"], err["calibrated"], err["truth"]
    assert fc <= 1.10 * ft and wc <= 1.10 * wt, err
    assert fu > 3 * ft and wu > 2 * wt, err  # the drawing's constants really are wrong enough to matter


def test_file_round_trip_and_apply(bench, tmp_path):
    cfg, cal, *_ = bench
    path = tmp_path / "cal.toml"
    cal.write(path)
    back = calfile.read(path)
    assert back.provenance["rig_serials"] == cal.provenance["rig_serials"]
    assert [c["procedure"] for c in back.provenance["capture"]] == ["static", "sweep"]
    for node, n in cal.nodes.items():
        assert back.nodes[node].value == n.value and back.nodes[node].sigma == n.sigma
    d = cfg.discs[0]
    info = d.device_info()
    got, factor = back.apply(info)
    assert got.radius_m == back.nodes[d.node].value["radius_m"] and got.node == info.node
    assert factor == pytest.approx(1 / (1 + d.sensor.scale_error), rel=3e-4)
    other = d.device_info()
    other.serial += 1
    same, factor = back.apply(other)
    assert same is other and factor == 1.0 and d.node in back.mismatched


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("format = 1", "format = 2"), "format 2"),
    (lambda s: s.replace("radius_m_sigma", "radius_sigma", 1), "unknown key 'radius_sigma'"),
    (lambda s: s.replace("tilt_rad = ", "tilt_rad = 'x' #", 1), "tilt_rad: expected a finite number"),
    (lambda s: s.replace("g_local = 9.80665\n", ""), "missing key 'g_local'"),
    (lambda s: s + "[[node]]\nnode = 1\n", "node 1 appears twice"),
])  # fmt: skip
def test_file_read_is_strict(bench, tmp_path, edit, message):
    path = tmp_path / "cal.toml"
    path.write_text(edit(bench[1].dumps()))
    with pytest.raises(CalibrationFileError, match=message):
        calfile.read(path)


def test_split_delay_never_negative():
    assert split_delay(-0.0006, 0.0005) == (0.0006, 0.0)
    assert split_delay(0.0002, 0.0005) == (0.0005, pytest.approx(0.0007))


def test_cli(bench, tmp_path, capsys):
    _, _, _, out, static, sweep = bench
    cal = tmp_path / "cal.toml"
    assert main(["calibrate", "--static", str(static), "--sweep", str(sweep), "-o", str(cal)]) == 0
    assert "radius_m" in capsys.readouterr().out and cal.is_file()
    assert main(["replay", str(out / "sway.rigcap"), "--calibration", str(cal), "--estimates",
                 str(tmp_path / "e.csv")]) == 0  # fmt: skip
    # errors: exit 2, a message naming what is wrong
    cases = [
        (["calibrate", "--static", str(tmp_path / "none.rigcap"), "--sweep", str(sweep)], "none.rigcap: no such file"),
        (["calibrate", "--static", str(static), "--sweep", str(static)], "speed sweep"),
        (["calibrate", "--static", str(sweep), "--sweep", str(sweep)], "static positions lack"),
        (["calibrate", "--static", str(static)], "needs --static CAPTURE and --sweep CAPTURE"),
        (["replay", str(static), "--calibration", str(tmp_path / "no.toml")], "no.toml: no such file"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err


def test_short_capture_is_refused(tmp_path, capsys):
    cfg = load_rig(BENCH)
    motion, _ = lookup("static")
    simulate(motion, cfg, 0.8, seed=1, capture=tmp_path / "short.rigcap")
    assert (
        main(["calibrate", "--static", str(tmp_path / "short.rigcap"), "--sweep", str(tmp_path / "short.rigcap")]) == 2
    )
    assert "no hold of 1 s" in capsys.readouterr().err


def test_config_reported_and_calibration_keys(tmp_path):
    text = BENCH.read_text().replace('# calibration = "cal.toml"', 'calibration = "cal.toml"')
    path = tmp_path / "rig.toml"
    path.write_text(text)
    cfg = load_rig(path)
    assert cfg.calibration == str((tmp_path / "cal.toml").resolve())
    assert cfg.discs[1].reported.filter_delay_s == 0.0005 and cfg.discs[1].sensor.filter_delay_s == 0.0009
    path.write_text(text.replace("[defaults.reported]", "[defaults.reported]\nradius = 0.005"))
    with pytest.raises(ConfigError, match="reported: unknown key 'radius'"):
        load_rig(path)
    path.write_text(text.replace("tilt_rad = 0.0\n", "tilt_rad = 'none'\n", 1))
    with pytest.raises(ConfigError, match="tilt_rad: expected a finite number"):
        load_rig(path)
