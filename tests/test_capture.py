"""Capture files: append-only, torn tails survive, damage is reported."""

import pytest

from rig.capture import CaptureError, CaptureReader, CaptureWriter, Kind


def _write(path, n=100):
    with CaptureWriter(path, {"test": True}) as w:
        for i in range(n):
            w.write(Kind.UART_RX, 0, i * 0.01, bytes([i % 251]) * (i + 1))
        w.event(1.5, what="gap", seconds=0.2)


def test_round_trip(tmp_path):
    p = tmp_path / "c.rigcap"
    _write(p)
    r = CaptureReader(p)
    recs = list(r)
    assert r.meta == {"test": True} and len(recs) == 101 and r.truncated_tail == 0
    assert recs[5].payload == bytes([5]) * 6 and recs[5].t_host == pytest.approx(0.05)
    assert recs[-1].kind == Kind.EVENT


def test_torn_tail_reads_back_to_the_last_whole_record(tmp_path):
    p = tmp_path / "c.rigcap"
    _write(p)
    data = p.read_bytes()
    for cut in (1, 7, 20):
        p.write_bytes(data[:-cut])
        r = CaptureReader(p)
        recs = list(r)
        assert len(recs) == 100 and r.truncated_tail > 0
        assert recs[-1].payload == bytes([99]) * 100


def test_damaged_record_is_reported_not_skipped(tmp_path):
    p = tmp_path / "c.rigcap"
    _write(p)
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(CaptureError, match="damaged"):
        list(CaptureReader(p))


def test_not_a_capture(tmp_path):
    p = tmp_path / "x"
    p.write_bytes(b"hello world, not a capture")
    with pytest.raises(CaptureError, match="not a rig capture"):
        CaptureReader(p)
