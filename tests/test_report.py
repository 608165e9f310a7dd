"""`rig report`: the table, the bound, the JSON and the plots, from a real simulate run."""

import json

import pytest

from rig.cli import main


@pytest.fixture(scope="module")
def paper_capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper")
    cap, truth = d / "p.rigcap", d / "p.csv"
    assert main(["simulate", "--scenario", "paper", "--duration", "12", "--seed", "1", "--out", str(cap),
                 "--truth", str(truth)]) == 0  # fmt: skip
    return d, cap, truth


def test_report_prints_the_table_and_writes_json_and_plots(paper_capture, capsys):
    d, cap, truth = paper_capture
    capsys.readouterr()
    assert main(["report", str(cap), "--truth", str(truth), "--plots", str(d / "plots"),
                 "--json", str(d / "r.json")]) == 0  # fmt: skip
    out = capsys.readouterr().out
    for word in ("four_point", "least_squares", "fixed_triad", "absolute+ZARU", "incremental", "attitude"):
        assert word in out
    rep = json.loads((d / "r.json").read_text())
    assert rep["estimator"] == {"model": "quadratic", "turns": 3.0, "out_rate_hz": 200.0}
    for ax in "xyz":
        r = rep[f"f{ax}"]
        assert abs(r["least_squares"]["mean"]) < 2e-3 and abs(r["four_point"]["mean"]) < 2e-3
        assert abs(r["fixed_triad"]["mean"]) > 0.15  # the triad keeps the Table 1 bias
        assert 0.003 < r["crb_std"] < 0.01 and r["four_point_bound"] == pytest.approx(0.005, rel=0.3)
    pngs = sorted((d / "plots").glob("*.png"))
    assert {p.name for p in pngs} == {"accel.png", "sensor_error.png", "rate.png", "noise.png", "attitude.png"}
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < p.stat().st_size < 200_000 for p in pngs)


def test_report_options_change_the_estimator(paper_capture, capsys):
    d, cap, truth = paper_capture
    assert main(["report", str(cap), "--truth", str(truth), "--model", "const", "--turns", "2",
                 "--json", str(d / "c.json")]) == 0  # fmt: skip
    const = json.loads((d / "c.json").read_text())
    assert const["estimator"]["model"] == "const"
    # [cos, sin, 1] over 8 samples: 2 sigma^2 / 8 per disc, fused sigma / (2 sqrt 2) (sigma ~ 0.01)
    assert const["fx"]["crb_std"] == pytest.approx(0.01 / (2 * 2**0.5), rel=0.25)


def test_report_errors_are_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path / "none.rigcap"), "--truth", str(tmp_path / "t.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
