"""Mapping each node's clock onto host time.

One-way estimate from the SAMPLES stream itself: a message cannot arrive
before it was sent, so `t_host_rx - t_device` is the clock offset plus a
non-negative delay, and its lower envelope is the offset. The minimum per
bin of device time, fitted with a line over the recent bins, gives offset
and drift (crystal error). Two-way TIMESYNC exchanges (SPEC 5.4) refine this
where the link is bidirectional.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


class ClockMap:
    def __init__(self, bin_s: float = 0.5, bins: int = 40):
        self.bin_s = bin_s
        self.bins: deque[tuple[float, float]] = deque(maxlen=bins)  # (t_dev, min offset)
        self._cur_bin: int | None = None
        self._cur: tuple[float, float] | None = None
        self.offset = float("nan")  # at t_ref
        self.drift = 0.0  # s/s
        self.t_ref = 0.0

    def reset(self) -> None:
        self.__init__(self.bin_s, self.bins.maxlen or 40)

    @property
    def ready(self) -> bool:
        return np.isfinite(self.offset)

    def observe(self, t_dev: float, t_host: float) -> None:
        """A message carrying device time t_dev (s) arrived at host time t_host (s).

        Without a host time (a raw byte dump) the first sample maps to 0.
        """
        if math.isnan(t_host):
            if not self.ready:
                self.offset, self.t_ref = -t_dev, t_dev
            return
        off = t_host - t_dev
        b = int(t_dev // self.bin_s)
        if self._cur_bin is None or b != self._cur_bin:
            if self._cur is not None:
                self.bins.append(self._cur)
                self._fit()
            self._cur_bin = b
            self._cur = (t_dev, off)
        elif off < self._cur[1]:
            self._cur = (t_dev, off)
        if not self.bins:  # until one bin is complete, the running minimum
            self.t_ref = self._cur[0]
            self.offset = self._cur[1]

    def _fit(self) -> None:
        if len(self.bins) < 4:
            self.t_ref, self.offset = min(self.bins, key=lambda p: p[1])
            self.drift = 0.0
            return
        t = np.array([p[0] for p in self.bins])
        o = np.array([p[1] for p in self.bins])
        self.t_ref = float(t[-1])
        drift, off = np.polyfit(t - self.t_ref, o, 1)
        # The envelope lies below every bin's minimum: shift the line down onto it.
        off += float(np.min(o - (off + drift * (t - self.t_ref))))
        self.drift, self.offset = float(drift), float(off)

    def to_host(self, t_dev: np.ndarray) -> np.ndarray:
        return t_dev + self.offset + self.drift * (t_dev - self.t_ref)
