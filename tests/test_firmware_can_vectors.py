"""protocol/vectors/can/frames.json, which the C CAN segmentation is checked against (CTest `can`,
firmware/tests/test_can.c), is what Python's `rig.protocol.can.segment` makes of the golden
vectors today: both codecs are pinned to the same frames."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rig.protocol.can import segment

ROOT = Path(__file__).resolve().parent.parent
FRAMES = ROOT / "protocol" / "vectors" / "can" / "frames.json"


def test_frames_json_is_current() -> None:
    p = subprocess.run([sys.executable, str(FRAMES.parent / "generate.py"), "--check"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


def test_frames_json_matches_segment() -> None:
    doc = json.loads(FRAMES.read_text())
    assert len(doc["messages"]) > 100
    kinds = {m["name"].split("/")[0] for m in doc["messages"]}
    assert {"samples", "device_info", "status", "timesync", "command", "ack"} <= kinds
    for m in doc["messages"]:
        msg = bytes.fromhex(m["message"])
        for fd, key in ((False, "classic"), (True, "fd")):
            frames = segment(msg, fd=fd)
            assert [d.hex() for _, d in frames] == m[key], m["name"]
            assert all(i == m["id"] for i, _ in frames)
