"""A live session: read a link, record every chunk, run the pipeline, talk to the nodes.

It keeps each node's clock synchronised (a TIMESYNC_REQ to every node once a
second, SPEC 5.4), sends commands and waits for their ACKs, and survives a
link that goes away: it records the gap, reopens the link until it is back,
and carries on.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from .capture import CaptureWriter, Kind
from .pipeline import Pipeline
from .protocol.messages import BROADCAST_NODE, Ack, AckResult, Command, Opcode, TimesyncReq, encode
from .protocol.messages import VERSION as PROTOCOL_VERSION
from .transport.can_link import CanLink, CanLinkError, frame_flags, pack_frame
from .transport.serial_link import MultiSerialLink, SerialLink, SerialLinkError

STATUS_LINE_PERIOD = 0.5
TIMESYNC_PERIOD = 1.0
RECONNECT_PERIOD = 0.5
ACK_TIMEOUT = 0.5  # s; SPEC 5.5 asks for 200 ms at least (more on a loaded CAN bus)
LINK_ERRORS = (SerialLinkError, CanLinkError)


class CommandError(RuntimeError):
    pass


class CommandTimeout(CommandError):
    pass


class CommandNack(CommandError):
    def __init__(self, acks: list[Ack]):
        bad = [a for a in acks if a.result != AckResult.OK]
        super().__init__("; ".join(
            f"node {a.node} refused {Opcode(a.opcode).name if a.opcode in Opcode._value2member_map_ else a.opcode}: "
            f"{AckResult(a.result).name.lower().replace('_', ' ')}" for a in bad))  # fmt: skip
        self.acks = acks


@dataclass
class LinkEvent:
    t: float
    what: str  # "lost" or "back"
    detail: str


class Session:
    def __init__(self, link: SerialLink | MultiSerialLink | CanLink, pipeline: Pipeline,
                 capture: CaptureWriter | None = None,
                 clock: Callable[[], float] = time.monotonic, t0: float | None = None,
                 status_line: bool = True, reopen: Callable[[], SerialLink | CanLink] | None = None,
                 timesync: bool = True):
        self.link: SerialLink | CanLink | None = link
        self.kind = link.kind
        self.pipeline = pipeline
        self.capture = capture
        self.clock = clock
        self.t0 = clock() if t0 is None else t0
        self.seq = 0
        self.status_line = status_line and sys.stderr.isatty()
        self.reopen = reopen
        self.timesync = timesync
        self.events: list[LinkEvent] = []
        self._last_line = 0.0
        self._next_sync = 0.0
        self._next_reopen = 0.0
        self._rates: dict[int, tuple[float, int]] = {}

    def now(self) -> float:
        return self.clock() - self.t0

    # ------------------------------------------------------------ sending

    def send(self, cmd: Command | TimesyncReq) -> int:
        """Send a message to the nodes; returns the seq it went out with."""
        seq = self.seq
        raw = encode(cmd, seq)
        self.seq = (self.seq + 1) & 0xFF
        if self.link is None:
            raise CommandError("the link is down")
        if self.capture is not None:
            self.capture.write(Kind.UART_TX if self.kind == "uart" else Kind.CAN_TX, 0, self.now(), raw)
        try:
            self.link.send_message(raw)
        except LINK_ERRORS as e:
            self._lost(str(e))
            raise CommandError(str(e)) from e
        return seq

    def start_streaming(self) -> None:
        for op in (Opcode.GET_INFO, Opcode.START):
            self.send(Command(BROADCAST_NODE, op))

    def command(self, cmd: Command, timeout: float = ACK_TIMEOUT, expect: set[int] | None = None) -> list[Ack]:
        """Send a command and wait for its ACKs: from `cmd.node`, or for a broadcast from
        every node in `expect` (default: every node heard so far). Raises CommandTimeout
        when an ACK does not come, CommandNack when one refuses."""
        seen = {n: len(st.acks) for n, st in self.pipeline.tracker.nodes.items()}
        seq = self.send(cmd)
        if cmd.node != BROADCAST_NODE:
            expect = {cmd.node}
        elif expect is None:
            expect = set(self.pipeline.tracker.nodes)
        end = self.now() + timeout
        got: dict[int, Ack] = {}
        while self.now() < end:
            self.poll()
            for n, st in self.pipeline.tracker.nodes.items():
                for a in st.acks[seen.get(n, 0):]:
                    if a.cmd_seq == seq and a.opcode == cmd.opcode:
                        got[n] = a
            if expect and expect <= set(got):
                break
        acks = [got[n] for n in sorted(got)]
        missing = sorted(expect - set(got)) if expect else []
        if not acks or missing:
            who = f"node {cmd.node}" if cmd.node != BROADCAST_NODE else (
                f"nodes {missing}" if missing else "any node")  # fmt: skip
            raise CommandTimeout(f"no ACK from {who} within {timeout * 1000:.0f} ms")
        if any(a.result != AckResult.OK for a in acks):
            raise CommandNack(acks)
        return acks

    # ------------------------------------------------------------ receiving

    def _lost(self, detail: str) -> None:
        t = self.now()
        self.events.append(LinkEvent(t, "lost", detail))
        if self.capture is not None:
            self.capture.event(t, what="link_lost", detail=detail)
        if self.link is not None:
            try:
                self.link.close()
            except Exception:  # already gone
                pass
        self.link = None
        self._next_reopen = t
        if self.status_line:
            sys.stderr.write(f"\nlink lost at t={t:.1f}s: {detail}; reconnecting\n")
        if self.reopen is None:
            raise CommandError(f"link lost: {detail}")

    def _try_reopen(self) -> None:
        t = self.now()
        if t < self._next_reopen:
            time.sleep(min(0.05, self._next_reopen - t))
            return
        self._next_reopen = t + RECONNECT_PERIOD
        try:
            self.link = self.reopen()
        except LINK_ERRORS:
            return
        self.events.append(LinkEvent(self.now(), "back", ""))
        if self.capture is not None:
            self.capture.event(self.now(), what="link_back")
        if self.status_line:
            sys.stderr.write(f"link back at t={self.now():.1f}s\n")
        self.start_streaming()

    def poll(self) -> int:
        if self.link is None:
            self._try_reopen()
            return 0
        if self.timesync and self.now() >= self._next_sync:
            self._next_sync = self.now() + TIMESYNC_PERIOD
            try:
                self.send(TimesyncReq(BROADCAST_NODE, int(self.now() * 1e9)))
            except CommandError:
                return 0
        try:
            data = self.link.read()
        except LINK_ERRORS as e:
            self._lost(str(e))
            return 0
        if not data:
            return 0
        t = self.now()
        if self.kind == "uart":
            for channel, chunk in data if isinstance(data, list) else [(0, data)]:
                if self.capture is not None:  # recorded before decoding: nothing lost
                    self.capture.write(Kind.UART_RX, channel, t, chunk)
                self.pipeline.feed_uart(chunk, t, channel)
        else:
            frames = [(m.arbitration_id, frame_flags(m), bytes(m.data)) for m in data]
            if self.capture is not None:
                for m in data:
                    self.capture.write(Kind.CAN_RX, 0, t, pack_frame(m))
            self.pipeline.feed_can(frames, t)
        if self.status_line and t - self._last_line > STATUS_LINE_PERIOD:
            self._last_line = t
            sys.stderr.write("\r" + self.line() + "\033[K")
            sys.stderr.flush()
        return len(data)

    def line(self) -> str:
        """The live status line: per disc frames/s, losses, clock offset and drift, disc rate."""
        t = self.now()
        parts = [f"t={t:6.1f}s"]
        for n, st in sorted(self.pipeline.tracker.nodes.items()):
            axis = st.info.axis_name if st.info else "?"
            t_prev, f_prev = self._rates.get(n, (t, st.frames))
            fps = (st.frames - f_prev) / (t - t_prev) if t > t_prev else 0.0
            self._rates[n] = (t, st.frames)
            rate = f"{st.status.disc_rate:5.1f}" if st.status else "  -  "
            c = st.clock
            clk = f"{c.offset * 1e3:+.2f}ms {c.drift * 1e6:+.0f}ppm" if math.isfinite(c.offset) else "-"
            parts.append(f"[{axis}:{n}] {fps:4.0f}f/s lost={st.samples_lost} clk={clk} ω={rate}")
        parts.append(f"rejected={self.pipeline.frames_rejected}")
        versions = {n: v for d in self.pipeline.uart_decoders.values() for n, v in d.unknown_versions.items()}
        for node, version in sorted(versions.items()):
            parts.append(f"NODE {node} SPEAKS PROTOCOL {version}, this host {PROTOCOL_VERSION}")
        if self.link is None:
            parts.append("LINK DOWN")
        return "  ".join(parts)

    def run(self, duration: float | None = None) -> None:
        end = None if duration is None else self.now() + duration
        try:
            while end is None or self.now() < end:
                self.poll()
        finally:
            if self.status_line:
                sys.stderr.write("\n")
