"""Recording the bench procedures: on the emulated rig (offline, as fast as it runs) or
on a live rig through the host's Session.

Static positions need a person (or a fixture) to turn the rig: on a live rig
they are recorded with `rig run --record`, holding each position for a few
seconds; the holds are found in the data. The speed sweep is automatic: the
host commands each disc's speed (SET_SPEED) in steps and waits at each.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..capture import CaptureWriter, Kind
from ..emulator.config import RigConfig
from ..emulator.motion import Motion, Static
from ..emulator.rig import EmulatedRig, UartTiming
from ..emulator.scenarios import DIAGONAL, SIX_POSITIONS, Positions
from ..protocol.messages import Command, Opcode, decode, encode
from ..protocol.uart import frame

SWEEP_FACTORS = (0.5, 0.7, 0.9, 1.1)  # of each disc's own speed
STEP_S = 0.25


@dataclass
class SpeedStep:
    t: float  # s from the start
    node: int
    rate: float  # rad/s


def sweep_schedule(
    cfg_rates: dict[int, float], factors: Sequence[float] = SWEEP_FACTORS, hold_s: float = 1.5, settle_s: float = 2.0
) -> tuple[list[SpeedStep], float]:
    """Speed steps for every node (factor x its own speed), then back to its own speed; duration."""
    steps = []
    per = hold_s + settle_s
    for i, k in enumerate(factors):
        steps += [SpeedStep(i * per, n, k * w) for n, w in sorted(cfg_rates.items())]
    end = len(factors) * per
    steps += [SpeedStep(end, n, w) for n, w in sorted(cfg_rates.items())]
    return steps, end


def record_emulated(
    path: str | Path,
    motion: Motion,
    cfg: RigConfig,
    duration: float,
    seed: int,
    steps: Sequence[SpeedStep] = (),
    meta: dict | None = None,
    record_truth: bool = False,
) -> EmulatedRig:
    """Run the emulated rig into a capture, sending SET_SPEED at the given times (recorded as
    UART_TX, as a live host records what it sends)."""
    rig = EmulatedRig(cfg, motion, seed=seed, record_truth=record_truth)
    timing = UartTiming(cfg.baud)
    pending = sorted(steps, key=lambda s: s.t)
    seq = 0
    with CaptureWriter(path, {"rig": __version__, "source": "calibrate --emulate", "link": "uart",
                              "baud": cfg.baud, "seed": seed, **(meta or {})}) as cap:  # fmt: skip
        t, first = 0.0, True
        while t < duration:
            t_next = min(t + STEP_S, duration)
            if pending and pending[0].t < t_next:
                t_next = max(pending[0].t, t)
            for em in rig.advance(t_next):
                wire = (b"\x00" if first else b"") + frame(em.message)
                first = False
                cap.write(Kind.UART_RX, 0, timing.arrival(em.t_emit, len(wire)), wire)
            t = t_next
            while pending and pending[0].t <= t:
                step = pending.pop(0)
                raw = encode(Command(step.node, Opcode.SET_SPEED, struct.pack("<f", step.rate)), seq)
                seq = (seq + 1) & 0xFF
                cap.write(Kind.UART_TX, 0, t, frame(raw))
                header, msg = decode(raw)
                rig.receive(t, header, msg)
    return rig


def emulate_procedures(
    out_dir: str | Path,
    cfg: RigConfig,
    seed: int = 0,
    hold_s: float = 1.5,
    move_s: float = 1.0,
    settle_s: float = 2.0,
    factors: Sequence[float] = SWEEP_FACTORS,
    record_truth: bool = False,
) -> tuple[Path, Path, EmulatedRig]:
    """Record the static positions and the speed sweep on the emulated rig: (static, sweep)
    captures, and the emulated rig of the static run (its truth, with `record_truth`)."""
    out_dir = Path(out_dir)
    static_path, sweep_path = out_dir / "static.rigcap", out_dir / "sweep.rigcap"
    motion = Positions(SIX_POSITIONS, hold=hold_s + 0.5, move=move_s)
    rig = record_emulated(static_path, motion, cfg, motion.duration + 0.2, seed, meta={"procedure": "six-position"},
                          record_truth=record_truth)  # fmt: skip
    rates = {d.node: d.rate for d in cfg.discs}
    steps, end = sweep_schedule(rates, factors, hold_s, settle_s)
    record_emulated(sweep_path, Static(*DIAGONAL), cfg, end, seed + 1, steps[: -len(rates)],
                    meta={"procedure": "speed-sweep", "orientation_deg": list(DIAGONAL)})  # fmt: skip
    return static_path, sweep_path, rig


def record_live_sweep(
    session,
    path_note: str,
    rates: dict[int, float],
    factors: Sequence[float] = SWEEP_FACTORS,
    hold_s: float = 2.0,
    settle_s: float = 2.0,
) -> None:
    """The speed sweep on a connected rig: SET_SPEED per node and wait, then back to each speed.

    `session` is a host Session already recording (its capture gets every byte, the
    commands included); `rates` each node's speed now (from its STATUS)."""
    steps, end = sweep_schedule(rates, factors, hold_s, settle_s)
    t0 = session.now()
    try:
        for step in steps[: -len(rates)]:
            while session.now() - t0 < step.t:
                session.poll()
            session.command(Command(step.node, Opcode.SET_SPEED, struct.pack("<f", step.rate)))
        while session.now() - t0 < end:
            session.poll()
    finally:
        for n, w in rates.items():  # leave every disc at its own speed, whatever happened
            if math.isfinite(w):
                session.command(Command(n, Opcode.SET_SPEED, struct.pack("<f", w)))
    if session.capture is not None:
        session.capture.event(session.now(), what="note", detail=f"speed sweep done: {path_note}")
