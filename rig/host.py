"""A live session: read a link, record every chunk, run the pipeline, talk to the nodes."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from .capture import CaptureWriter, Kind
from .pipeline import Pipeline
from .protocol.messages import BROADCAST_NODE, Command, Opcode, encode
from .transport.can_link import CanLink, frame_flags, pack_frame
from .transport.serial_link import SerialLink

STATUS_LINE_PERIOD = 0.5


class Session:
    def __init__(self, link: SerialLink | CanLink, pipeline: Pipeline, capture: CaptureWriter | None = None,
                 clock: Callable[[], float] = time.monotonic, t0: float | None = None,
                 status_line: bool = True):
        self.link = link
        self.pipeline = pipeline
        self.capture = capture
        self.clock = clock
        self.t0 = clock() if t0 is None else t0
        self.seq = 0
        self.status_line = status_line and sys.stderr.isatty()
        self._last_line = 0.0

    def now(self) -> float:
        return self.clock() - self.t0

    def send(self, cmd: Command) -> None:
        raw = encode(cmd, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        if self.capture is not None:
            self.capture.write(Kind.UART_TX if self.link.kind == "uart" else Kind.CAN_TX, 0, self.now(), raw)
        self.link.send_message(raw)

    def start_streaming(self) -> None:
        for op in (Opcode.GET_INFO, Opcode.START):
            self.send(Command(BROADCAST_NODE, op))

    def poll(self) -> int:
        data = self.link.read()
        if not data:
            return 0
        t = self.now()
        if self.link.kind == "uart":
            if self.capture is not None:
                self.capture.write(Kind.UART_RX, 0, t, data)  # recorded before decoding: nothing lost
            self.pipeline.feed_uart(data, t)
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
        parts = [f"t={self.now():6.1f}s"]
        for n, st in sorted(self.pipeline.tracker.nodes.items()):
            axis = st.info.axis_name if st.info else "?"
            rate = f"{st.status.disc_rate:5.1f}" if st.status else "  -  "
            parts.append(f"node{n}[{axis}] frames={st.frames} lost={st.samples_lost} ω={rate}")
        parts.append(f"rejected={self.pipeline.frames_rejected}")
        return "  ".join(parts)

    def run(self, duration: float | None = None) -> None:
        end = None if duration is None else self.now() + duration
        try:
            while end is None or self.now() < end:
                self.poll()
        finally:
            if self.status_line:
                sys.stderr.write("\n")
