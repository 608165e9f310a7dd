"""The emulated rig behind a real pseudo-terminal, in real time.

The emulator writes UART frames to the pty's master side; any program opens
the slave side (`path`) as it would open a USB-serial adapter. Like a real
UART, the emulator never blocks. A pty buffers only a few KiB, much less
than a USB-serial adapter and the kernel's tty layer do, so the emulator
keeps its own bounded queue of `TX_QUEUE_BYTES` in front of it (under 1 s at
full rate); bytes that overflow it are dropped and counted
(`tx_dropped_bytes`), and the host sees the CRC errors and the gaps.
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time
import tty

from ..protocol.uart import UartDecoder, frame
from .rig import EmulatedRig
from .runner import EmulatorThread

TICK_S = 0.0005  # while bytes wait for room in the pty
MAX_WAIT_S = 0.001  # longest sleep: the clock may run faster than real time (tests)
TX_QUEUE_BYTES = 64 * 1024  # about 0.9 s of three discs at 4 kHz
IDLE_DROP_S = 1.0  # s of real time without a byte taken: nobody is reading


class PtyEmulator(EmulatorThread):
    def __init__(self, rig: EmulatedRig, clock=time.monotonic, t0: float | None = None,
                 link: str | None = None):
        """`link`: also make this path a symlink to the pty, kept across unplug/replug,
        as a USB-serial adapter keeps its /dev/serial/by-id name."""
        super().__init__(rig, clock, t0)
        self.link = link
        self._lock = threading.Lock()
        self.plugged = False
        self._plug()
        self.rx = UartDecoder()
        self.tx_dropped_bytes = 0
        self.bytes_written = 0
        self._queue = bytearray()
        self._last_drain = time.monotonic()  # real time: a test's clock may run faster

    def _plug(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline before the client opens it
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        if self.link is not None:
            tmp = f"{self.link}.tmp"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)
        self.plugged = True

    def unplug(self) -> None:
        """The adapter goes away: the pty closes under the host; the nodes run on, unheard."""
        with self._lock:
            self.plugged = False
            for fd in (self.master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._queue.clear()

    def replug(self) -> None:
        with self._lock:
            self._plug()

    def start(self) -> PtyEmulator:
        os.write(self.master, b"\x00")  # flush whatever a receiver half-holds
        return super().start()

    def _write(self, data: bytes) -> None:
        # Nobody has read for a while: nobody is listening. A UART does not keep what
        # nobody heard, so neither does the emulator (a host that connects later starts
        # from live data, not from a backlog).
        if self._queue and time.monotonic() - self._last_drain > IDLE_DROP_S:
            self.tx_dropped_bytes += len(self._queue)
            self._queue.clear()
        room = TX_QUEUE_BYTES - len(self._queue)
        if len(data) > room:
            self.tx_dropped_bytes += len(data) - room
            data = data[:room]
        self._queue += data
        if not self._queue:
            self._last_drain = time.monotonic()
            return
        try:
            n = os.write(self.master, self._queue)
        except BlockingIOError:
            n = 0
        except OSError as e:
            if e.errno != errno.EIO:  # EIO: nobody has the slave open right now
                raise
            n = 0
        self.bytes_written += n
        if n:
            self._last_drain = time.monotonic()
        del self._queue[:n]

    def _read_commands(self, now: float) -> None:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return
        for header, msg in self.rx.feed(data, now):
            self.rig.receive(now, header, msg)

    def _step(self) -> None:
        with self._lock:
            if not self.plugged:
                self.rig.advance(self.now())  # what the nodes send now is lost
                fds, wait = [], TICK_S
            else:
                now = self.now()
                # Everything up to now first, then the commands that arrived: a
                # reply must not overtake (in seq order) what was already sent.
                self._write(b"".join(frame(em.message) for em in self.rig.advance(now)))
                self._read_commands(now)
                # Sleep until the next message is due or a command arrives, as an
                # interrupt-driven node would send and timestamp them.
                wait = min(max(self.rig.next_event_time() - self.now(), 0.0), MAX_WAIT_S)
                if self._queue:
                    wait = min(wait, TICK_S)
                fds = [self.master]
        if fds:
            try:
                select.select(fds, [], [], wait)
            except (OSError, ValueError):  # unplugged meanwhile
                pass
        else:
            time.sleep(wait)

    def close(self) -> None:
        self.stop()
        if self.plugged:
            self.unplug()
        if self.link is not None and os.path.islink(self.link):
            os.unlink(self.link)


class PtyPerDiscEmulator(EmulatorThread):
    """The rig with one UART per disc, each on its own pty (as three USB-serial
    adapters, one per disc MCU). `paths` lists them in node order."""

    def __init__(self, rig: EmulatedRig, clock=time.monotonic, t0: float | None = None):
        super().__init__(rig, clock, t0)
        self.ports = []
        for _ in rig.nodes:
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self.ports.append((master, slave, bytearray(), UartDecoder()))
        self.paths = [os.ttyname(slave) for _, slave, _, _ in self.ports]
        self.node_ids = [n.cfg.node for n in rig.nodes]
        self.tx_dropped_bytes = 0
        self._index = {n: i for i, n in enumerate(self.node_ids)}

    def start(self) -> PtyPerDiscEmulator:
        for master, *_ in self.ports:
            os.write(master, b"\x00")
        return super().start()

    def _step(self) -> None:
        now = self.now()
        for em in self.rig.advance(now):
            q = self.ports[self._index[em.node]][2]
            if len(q) + len(em.message) > TX_QUEUE_BYTES:
                self.tx_dropped_bytes += len(em.message)
            else:
                q += frame(em.message)
        for i, (master, _, q, dec) in enumerate(self.ports):
            if q:
                try:
                    n = os.write(master, q)
                except (BlockingIOError, OSError):
                    n = 0
                del q[:n]
            try:
                data = os.read(master, 4096)
            except (BlockingIOError, OSError):
                data = b""
            for header, msg in dec.feed(data, now) if data else []:
                self.rig.receive(now, header, msg, only=self.node_ids[i])
        wait = min(max(self.rig.next_event_time() - self.now(), 0.0), MAX_WAIT_S)
        select.select([m for m, *_ in self.ports], [], [], wait)

    def close(self) -> None:
        self.stop()
        for master, slave, _, _ in self.ports:
            for fd in (master, slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
