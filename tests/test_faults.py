"""Fault injection across the pipeline (marker `faults`): on the byte stream and on the
device. For each: nothing crashes or hangs, what was lost is counted exactly, the
estimates over the damage are marked invalid, and accuracy returns afterwards. The
suite prints a table (what was injected, what was counted, how long recovery took)."""

import numpy as np
import pytest

from rig.emulator.config import default_rig
from rig.emulator.motion import Static
from rig.emulator.rig import EmulatedRig, UartTiming
from rig.evaluate import compare
from rig.pipeline import Pipeline
from rig.protocol.messages import SampleBatch, decode
from rig.protocol.uart import UartDecoder, frame

pytestmark = pytest.mark.faults
DURATION = 8.0
FAULT_AT = 4.0


def _run(inject_wire=None, inject_device=None, seed=5):
    """Emulate DURATION s, damage it, push it through the pipeline. Returns what was sent
    (per node: sample indices of each SAMPLES message) and the pipeline."""
    rig = EmulatedRig(default_rig(), Static(6.0, -4.0), seed=seed, record_truth=True)
    timing = UartTiming(rig.cfg.baud)
    rng = np.random.default_rng(seed)
    p = Pipeline()
    sent = []  # (node, first_index, n, t_emit, damaged?)
    wire = []
    t, injected = 0.0, False
    while t < DURATION:
        t = round(t + 0.05, 6)
        if inject_device is not None and not injected and t >= FAULT_AT:
            inject_device(rig, t)
            injected = True
        for em in rig.advance(t):
            w = frame(em.message)
            h, m = decode(em.message)
            w2 = inject_wire(w, em.t_emit, rng) if inject_wire is not None else w
            sent.append((h.node, getattr(m, "first_index", None), getattr(m, "n", 0), em.t_emit, w2 != w))
            p.feed_uart(w2, timing.arrival(em.t_emit, len(w)))
            wire.append(w2)
    p.finish()
    p.wire = b"".join(wire)
    return rig, sent, p


def _arrived(wire: bytes):
    """(node, first_index) of every SAMPLES message in the damaged stream, by a decoder
    of its own (the tracker's gap accounting is what is under test)."""
    return {(h.node, m.first_index) for h, m in UartDecoder().feed(wire) if isinstance(m, SampleBatch)}


def _recovery(p, t_fault):
    """Seconds from the fault until the estimates are valid again and stay valid."""
    e = p.estimates()
    after = e.t >= t_fault
    bad = np.flatnonzero(after & ~e.valid)
    return float(e.t[bad[-1]] - t_fault) if len(bad) else 0.0


def _recovers(rig, p, within: float) -> float:
    """Valid again within `within` s of the fault, and accurate (fused mean error < 2e-3)
    from then on; returns the recovery time."""
    rec = _recovery(p, FAULT_AT)
    assert rec < within
    assert _accuracy_after(rig, p, FAULT_AT + rec + 0.2) < 2e-3
    return rec


def _accuracy_after(rig, p, t_from):
    """The worst per-axis mean error of the fused estimate after t_from."""
    e = p.estimates()
    keep = e.t > t_from
    assert keep.sum() > 200

    def cut(v):
        return v[keep] if isinstance(v, np.ndarray) and len(v) == len(e.t) else v

    late = compare(type(e)(*(cut(getattr(e, k)) for k in e.__dataclass_fields__)), rig.truth_table())
    return max(abs(late[f"f{a}"]["least_squares"]["mean"]) for a in "xyz")


def _window(t_emit, a, b):
    return a <= t_emit < b


BYTE_FAULTS = {
    "bit flips (BER 1e-4, 1 s)": lambda w, t, rng: _flip(w, rng, 1e-4) if _window(t, FAULT_AT, FAULT_AT + 1) else w,
    "dropped bytes (1 %, 1 s)": lambda w, t, rng: bytes(b for b in w if rng.random() > 0.01)
    if _window(t, FAULT_AT, FAULT_AT + 1) else w,
    "inserted garbage (0.5 %, 1 s)": lambda w, t, rng: _garbage(w, rng, 0.005)
    if _window(t, FAULT_AT, FAULT_AT + 1) else w,
    "truncated frames (every 7th, 1 s)": lambda w, t, rng: w[: len(w) // 2]
    if _window(t, FAULT_AT, FAULT_AT + 1) and rng.random() < 1 / 7 else w,
    "burst (50 ms of noise)": lambda w, t, rng: bytes(rng.integers(0, 256, len(w), dtype=np.uint8))
    if _window(t, FAULT_AT, FAULT_AT + 0.05) else w,
}  # fmt: skip


def _flip(w, rng, ber):
    a = bytearray(w)
    for i in np.flatnonzero(rng.random(len(a) * 8) < ber):
        a[i // 8] ^= 1 << (i % 8)
    return bytes(a)


def _garbage(w, rng, rate):
    out = bytearray()
    for b in w:
        if rng.random() < rate:
            out += bytes(rng.integers(0, 256, int(rng.integers(1, 8)), dtype=np.uint8))
        out.append(b)
    return bytes(out)


@pytest.mark.parametrize("name", list(BYTE_FAULTS))
def test_byte_stream_fault(name, fault_table):
    rig, sent, p = _run(inject_wire=BYTE_FAULTS[name])
    s = p.summary()
    damaged = [x for x in sent if x[4]]
    assert damaged, "the fault must hit something"
    # Exact accounting: the samples the tracker says it lost (from gaps in the sample
    # index) are exactly those of SAMPLES messages that did not arrive, whichever way
    # they were lost (hit, or merged with a hit neighbour when a delimiter was hit),
    # except a node's very last message, whose loss no later message can reveal.
    arrived = _arrived(p.wire)
    last = {}
    for node, first, *_ in (x for x in sent if x[1] is not None):
        last[node] = first
    expect = sum(n for node, first, n, *_ in sent
                 if first is not None and (node, first) not in arrived and first != last[node])  # fmt: skip
    assert s["samples_lost"] == expect, (s["samples_lost"], expect)
    assert s["frames_rejected"] >= 1
    rec = _recovers(rig, p, 2.0)  # the fault's length plus a window
    fault_table.append((name, f"{len(damaged)} messages hit", f"{s['frames_rejected']} rejected, "
                       f"{s['samples_lost']} samples lost, {s['bytes_skipped']} bytes skipped", f"{rec:.2f} s"))


def test_mcu_reset_mid_stream(fault_table):
    rig, sent, p = _run(inject_device=lambda rig, t: rig.nodes[1].reset(t))
    s = p.summary()
    node2 = s["nodes"]["2"]
    assert node2["restarts"] == 1 and node2["messages_lost"] == 0
    rec = _recovers(rig, p, 3.0)
    fault_table.append(("MCU reset (node 2)", "sample index, seq and timer restart", f"restarts {node2['restarts']}",
                       f"{rec:.2f} s"))  # fmt: skip


def test_clock_step(fault_table):
    rig, sent, p = _run(inject_device=lambda rig, t: rig.nodes[0].step_clock(0.05))
    s = p.summary()
    n1 = s["nodes"]["1"]
    assert n1["clock_steps"] == 1 and n1["samples_lost"] == 0
    rec = _recovers(rig, p, 3.0)
    fault_table.append(("clock step +50 ms (node 1)", "device time jumps", f"clock steps {n1['clock_steps']}",
                       f"{rec:.2f} s"))  # fmt: skip


def test_encoder_dropout(fault_table):
    def inject(rig, t):
        rig.nodes[2].encoder_faults.append((t, t + 0.3))

    rig, sent, p = _run(inject_device=inject)
    s = p.summary()
    n3 = s["nodes"]["3"]
    assert 0.25 * 4000 < n3["samples_flagged"] < 0.35 * 4000 + 64
    e = p.estimates()
    during = (e.t > FAULT_AT + 0.05) & (e.t < FAULT_AT + 0.25)
    assert during.any() and not e.valid[during].any()
    rec = _recovers(rig, p, 1.5)
    fault_table.append(("encoder dropout 0.3 s (node 3)", "error flag, garbage angles",
                       f"{n3['samples_flagged']} samples flagged", f"{rec:.2f} s"))  # fmt: skip


def test_disc_stall_and_restart(fault_table):
    rig = EmulatedRig(default_rig(), Static(6.0, -4.0), seed=5, record_truth=True)
    timing = UartTiming(rig.cfg.baud)
    p = Pipeline()
    t = 0.0
    while t < DURATION + 2:
        t = round(t + 0.05, 6)
        if abs(t - FAULT_AT) < 1e-9:
            rig.nodes[0].motor.set_speed(t, 0.0)
        if abs(t - (FAULT_AT + 1.5)) < 1e-9:
            rig.nodes[0].motor.set_speed(t, 100.0)
        for em in rig.advance(t):
            w = frame(em.message)
            p.feed_uart(w, timing.arrival(em.t_emit, len(w)))
    p.finish()
    e = p.estimates()
    stalled = (e.t > FAULT_AT + 1.0) & (e.t < FAULT_AT + 1.5)
    assert stalled.any() and not e.valid[stalled].any()
    rec = _recovers(rig, p, 4.0)
    fault_table.append(("disc 1 stalls 1.5 s, restarts", "speed 0 then 100 rad/s", "rows invalid while stalled",
                       f"{rec:.2f} s"))  # fmt: skip


def test_can_bus_errors_are_counted_and_survived(fault_table):
    from rig.emulator import links
    from rig.host import Session

    # CAN 2.0 through python-can's socketcand client is CPU-heavy at 4 kHz (26 frames a
    # batch); at 1 kHz a loaded CI machine keeps up.
    rig = EmulatedRig(default_rig(odr_hz=1000.0), Static(), seed=2)
    el = links.start("socketcand", rig)
    link = el.open_host_link()
    p = Pipeline()
    session = Session(link, p, t0=el.emulator.t0, status_line=False)
    session.start_streaming()
    session.run(1.5)
    el.emulator.inject_bus_errors(25)
    session.run(2.5)
    link.close()
    el.close()
    p.finish()
    s = p.summary()
    assert s["rejected_by_verdict"].get("bus_error") == 25
    e = p.estimates()
    late = (e.t > e.t[-1] - 1.5) & (e.t < e.t[-1] - 0.2)
    assert late.sum() > 100 and e.valid[late].mean() > 0.95  # streaming carried on
    fault_table.append(("CAN bus errors (socketcand)", "25 error frames", "bus_error 25", "none needed"))


def test_a_node_speaking_another_protocol_version_is_named(capsys, fault_table):
    from rig.cli import _print_link_summary
    from rig.protocol.messages import MsgType, Status, pack_message

    p = Pipeline()
    p.feed_uart(frame(pack_message(MsgType.STATUS, 3, 0, Status(3).payload(), version=2)), 0.1)
    s = p.summary()
    assert s["unknown_versions"] == {"3": 2} and s["rejected_by_verdict"] == {"unknown_version": 1}
    _print_link_summary(s)
    assert "node 3 speaks protocol version 2, this host speaks 1" in capsys.readouterr().err
    fault_table.append(("node speaks protocol 2", "one STATUS, version 2", "unknown_version 1, node named", "-"))


def test_a_capture_of_another_format_version_is_refused(tmp_path, capsys):
    from rig.cli import main

    p = tmp_path / "future.rigcap"
    p.write_bytes(b"RIGCAP\x00\x02" + b"\x02\x00\x00\x00{}")
    assert main(["replay", str(p)]) == 2
    assert "capture format 0.2, this rig reads 0.1" in capsys.readouterr().err
