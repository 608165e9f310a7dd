"""`rig simulate` then `rig replay`, the formats they write, and their errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from rig.cli import main
from rig.emulator.motion import G, write_trajectory
from rig.emulator.truth import TruthTable
from rig.evaluate import compare
from rig.pipeline import read_estimates_csv

EST_HEAD = "t,fx,fy,fz,wx,wy,wz,valid"


def _sim_replay(tmp_path, *motion, duration="6"):
    cap, truth, est, summ = (tmp_path / n for n in ("c.rigcap", "truth.csv", "est.csv", "s.json"))
    assert main(["simulate", *motion, "--duration", duration, "--seed", "3", "--out", str(cap),
                 "--truth", str(truth), "--raw-uart", str(tmp_path / "c.uart")]) == 0  # fmt: skip
    assert main(["replay", str(cap), "--estimates", str(est), "--summary", str(summ)]) == 0
    return cap, truth, est, json.loads(summ.read_text())


def test_simulate_then_replay_static_any_orientation(tmp_path):
    _, truth, est, summary = _sim_replay(tmp_path, "--scenario", "static:40,-25,10")
    assert est.read_text().splitlines()[0].startswith(EST_HEAD)
    tab = np.loadtxt(est, delimiter=",", skiprows=1)
    assert set(np.unique(tab[:, 7])) <= {0.0, 1.0} and tab[:, 7].mean() > 0.9
    for key in ("frames_ok", "frames_rejected", "bytes_skipped", "samples", "samples_lost"):
        assert key in summary and all(key in n for n in summary["nodes"].values() if key != "bytes_skipped"
                                      and key != "frames_rejected")  # fmt: skip
    assert summary["frames_rejected"] == 0 and summary["samples_lost"] == 0
    cmp = compare(read_estimates_csv(est), TruthTable.read_csv(truth))
    for ax in "xyz":
        assert abs(cmp[f"f{ax}"]["least_squares"]["mean"]) < 1e-3


def test_trajectory_with_slowly_varying_force(tmp_path):
    t = np.linspace(0, 8, 81)
    f = np.column_stack([0.5 * np.sin(0.4 * t), 0.3 * np.cos(0.3 * t), G + 0.2 * np.sin(0.2 * t)])
    traj = tmp_path / "traj.csv"
    write_trajectory(traj, t, f, np.zeros_like(f))
    _, truth, est, _ = _sim_replay(tmp_path, "--trajectory", str(traj), duration="8")
    cmp = compare(read_estimates_csv(est), TruthTable.read_csv(truth))
    for ax in "xyz":
        assert abs(cmp[f"f{ax}"]["least_squares"]["mean"]) < 1e-3
        assert cmp[f"f{ax}"]["least_squares"]["std"] < 2e-3
        assert abs(cmp[f"f{ax}"]["fixed_triad"]["mean"]) > 0.1  # the triad keeps its bias


def test_raw_uart_dump_replays_to_the_same_decode(tmp_path):
    cap, _, est, summary = _sim_replay(tmp_path, "--scenario", "static")
    summ2 = tmp_path / "s2.json"
    assert main(["replay", "--raw-uart", str(tmp_path / "c.uart"), "--summary", str(summ2),
                 "--estimates", str(tmp_path / "e2.csv")]) == 0  # fmt: skip
    s2 = json.loads(summ2.read_text())
    assert s2["frames_ok"] == summary["frames_ok"] and s2["samples"] == summary["samples"]
    assert s2["time_alignment"] == "first-sample"


def test_four_point_method_fills_the_first_columns(tmp_path):
    cap, _, est, _ = _sim_replay(tmp_path, "--scenario", "static", duration="3")
    out = tmp_path / "e4.csv"
    assert main(["replay", str(cap), "--estimates", str(out), "--method", "four-point"]) == 0
    head = out.read_text().splitlines()[0].split(",")
    tab = np.loadtxt(out, delimiter=",", skiprows=1)
    ok = tab[:, 7] == 1
    assert np.allclose(tab[ok, 1:4], tab[ok][:, [head.index(c) for c in ("fx_4p", "fy_4p", "fz_4p")]])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("t,fx,fy\n0,1,2\n", "header must start with"),
        ("t,fx,fy,fz,wx,wy,wz\n0,0,0,9.8,0,0,0\n", "at least two rows"),
        ("t,fx,fy,fz,wx,wy,wz\n0,0,0,9.8,0,0,0\n1,0,0,9.8,0,0,0\n0.5,0,0,9.8,0,0,0\n", "time must increase"),
        ("t,fx,fy,fz,wx,wy,wz\n0,0,0,9.8,0,0,0\n1,0,x,9.8,0,0,0\n", "traj.csv"),
    ],
)
def test_bad_trajectory_is_a_clear_error(tmp_path, capsys, content, message):
    traj = tmp_path / "traj.csv"
    traj.write_text(content)
    rc = main(["simulate", "--trajectory", str(traj), "--duration", "1", "--out", str(tmp_path / "c")])
    assert rc == 2
    assert message in capsys.readouterr().err


def test_unknown_scenario_and_missing_capture(tmp_path, capsys):
    assert main(["simulate", "--scenario", "nope", "--duration", "1", "--out", str(tmp_path / "c")]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "missing.rigcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_help_lists_the_commands():
    out = subprocess.run([sys.executable, "-m", "rig.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for cmd in ("simulate", "replay", "run", "emulate"):
        assert cmd in out.stdout
