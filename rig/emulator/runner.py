"""The emulated rig in a thread of its own, on a clock: what every link emulator shares."""

from __future__ import annotations

import threading
import time

from .rig import EmulatedRig


class EmulatorThread:
    """Runs `_step()` until stopped; an exception ends the thread and waits in `.error`
    for the owner (a test, `rig run`) to raise it. `now()` is the rig's true time."""

    def __init__(self, rig: EmulatedRig, clock=time.monotonic, t0: float | None = None):
        self.rig = rig
        self.clock = clock
        self.t0 = clock() if t0 is None else t0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)

    def now(self) -> float:
        return self.clock() - self.t0

    def start(self):
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._step()
        except BaseException as e:  # surfaced to the owner through .error
            self.error = e

    def _step(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def close(self) -> None:
        self.stop()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
