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
    # Every raw sample reached the recording.
    raw_rows = rows["/disc/Z/accel"]
    assert raw_rows > 4 * 3900 * 0.9
