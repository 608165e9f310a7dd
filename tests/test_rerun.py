"""The rerun recording: a real .rrd that rerun itself accepts, with the expected entities."""

import shutil
import subprocess
import sys
from pathlib import Path

from rig.cli import main


def _rerun_cli() -> str:
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else shutil.which("rerun")


def test_replay_writes_a_valid_rrd_with_columns(tmp_path):
    cap, rrd = tmp_path / "c.rigcap", tmp_path / "out.rrd"
    assert main(["simulate", "--scenario", "sway", "--duration", "4", "--out", str(cap)]) == 0
    assert main(["replay", str(cap), "--rrd", str(rrd)]) == 0
    out = subprocess.run([_rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr

    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for ch in RrdReader(str(rrd)).stream():
        path = str(ch.entity_path)
        rows[path] = rows.get(path, 0) + ch.to_record_batch().num_rows
    for axis in "XYZ":
        assert rows.get(f"/disc/{axis}/accel", 0) > 0
    for ax in "xyz":
        assert rows.get(f"/fused/f{ax}", 0) > 0 and rows.get(f"/fourpoint/f{ax}", 0) > 0
    assert any(p.startswith("/link/") for p in rows)
    assert rows.get("/attitude/roll", 0) > 0 and rows.get("/disc/X/rate", 0) > 0
    # Every raw sample reached the recording.
    raw_rows = rows["/disc/Z/accel"]
    assert raw_rows > 4 * 3900 * 0.9


def _colourful_pixels_per_view(png):
    import matplotlib.image as mpimg

    img = mpimg.imread(str(png))[..., :3]
    h, w, _ = img.shape
    sat = img.max(axis=2) - img.min(axis=2) > 0.3  # plotted lines and points; the UI is grey
    rows = [(0.05, 0.33), (0.37, 0.64), (0.68, 0.95)]  # the blueprint's 2 + 3 + 4 views
    thirds = [(0, 1 / 3), (1 / 3, 2 / 3), (2 / 3, 1)]
    quarters = [(0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0)]
    cols = [[(0.0, 0.5), (0.5, 1.0)], thirds, quarters]
    return [int(sat[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)].sum())
            for (y0, y1), cs in zip(rows, cols, strict=True) for x0, x1 in cs]  # fmt: skip


def test_headless_screenshot_shows_every_view_plotted(tmp_path):
    """The real viewer, headless on loopback, renders the recording: every view has data."""
    from rig.screenshot import screenshot

    cap, rrd, png = tmp_path / "c.rigcap", tmp_path / "s.rrd", tmp_path / "s.png"
    assert main(["simulate", "--scenario", "sway", "--duration", "5", "--out", str(cap)]) == 0
    assert main(["replay", str(cap), "--rrd", str(rrd)]) == 0
    screenshot(rrd, png, "1600x1000")
    counts = _colourful_pixels_per_view(png)
    assert len(counts) == 9 and min(counts) > 500, counts


def test_spawned_viewer_listens_on_loopback_only():
    """`--viewer`: the viewer the rig starts takes data on 127.0.0.1, nowhere else."""
    import numpy as np
    import psutil

    from rig.viz import RerunSink

    sink = RerunSink(spawn=True, headless=True)
    try:
        sink._cols("fused/fx", np.arange(10) * 0.01, np.ones(10))
        sink.close()
        conns = [c for c in psutil.Process(sink.viewer.process.pid).net_connections(kind="inet")
                 if c.status == psutil.CONN_LISTEN]  # fmt: skip
        assert conns and all(c.laddr.ip == "127.0.0.1" for c in conns), conns
    finally:
        sink.viewer.process.terminate()
        sink.viewer.process.wait(timeout=10)
