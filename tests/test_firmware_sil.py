"""The software-in-the-loop node (firmware/ports/host/sil_node.c: the C core, drivers and register
models on Linux) streams to a pty; the Python host reads it as it reads a board: DEVICE_INFO,
an ACK for START, consecutive SAMPLES with the disc model's sinusoid, zero rejected frames."""

from __future__ import annotations

import math
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from rig.protocol.messages import Ack, Command, DeviceInfo, Opcode, SampleBatch, encode, unpack_sample_records
from rig.protocol.uart import UartDecoder, frame
from rig.transport.serial_link import SerialLink

ROOT = Path(__file__).resolve().parent.parent
BUILD = ROOT / "firmware" / "build" / "host"
SIL = BUILD / "ports" / "host" / "rig_sil_node"


@pytest.fixture(scope="module")
def sil() -> Path:
    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed")
    if not (BUILD / "CMakeCache.txt").exists():
        subprocess.run(["cmake", "-S", str(ROOT / "firmware"), "-B", str(BUILD)], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(BUILD), "-j", "--target", "rig_sil_node"], check=True,
                   capture_output=True)  # fmt: skip
    return SIL


def test_sil_node_streams_to_pty(sil: Path) -> None:
    proc = subprocess.Popen([str(sil), "--seconds", "20"], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        assert line.startswith("pty "), line
        link = SerialLink(line.split()[1])
        dec = UartDecoder()
        msgs: list = []

        def wait(pred, timeout=10.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                msgs.extend(m for _, m in dec.feed(link.read()))
                hit = [m for m in msgs if pred(m)]
                if hit:
                    return hit
            raise AssertionError(f"timed out: {msgs[-3:]}")

        # the boot DEVICE_INFO may have gone out before the pty was opened: ask for one
        link.write(frame(encode(Command(1, Opcode.GET_INFO), 6)))
        info = wait(lambda m: isinstance(m, DeviceInfo))[0]
        link.write(frame(encode(Command(1, Opcode.START), 7)))
        assert wait(lambda m: isinstance(m, Ack) and m.cmd_seq == 7)[0].result == 0
        wait(lambda m: isinstance(m, SampleBatch) and m.first_index >= 2000)
        batches = [m for m in msgs if isinstance(m, SampleBatch)]
        first = np.array([b.first_index for b in batches])
        n = np.array([b.n for b in batches])
        assert first[0] == 0 and np.all(first[1:] == first[:-1] + n[:-1])
        angle, raw, _ = unpack_sample_records(b"".join(b.records for b in batches))
        phi = angle / 65536 * 2 * math.pi
        design = np.column_stack([np.cos(phi), np.sin(phi), np.ones_like(phi)])
        (c, s, _), *_ = np.linalg.lstsq(design, raw * info.scale, rcond=None)
        assert abs(math.hypot(c, s) - 9.80665) < 0.1
        assert dec.frames_rejected == 0 and dec.bytes_skipped == 0
        link.close()
    finally:
        proc.terminate()
        proc.wait(timeout=5)
