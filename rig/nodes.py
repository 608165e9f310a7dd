"""Host-side view of each node: device info, counters, unwrapping and sample decoding.

`NodeTracker.ingest` takes decoded messages in arrival order and returns, per
node, new samples as physical arrays in host time. Per-batch bookkeeping is a
Python loop over batches (32+ samples each); samples are decoded with numpy.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from .protocol.messages import (
    ANGLE_COUNTS,
    FLAG_ENC_ERR,
    FLAG_SAT,
    Ack,
    DeviceInfo,
    Header,
    Message,
    SampleBatch,
    Status,
    TimesyncResp,
    decode_batches,
)
from .timesync import ClockMap

TWO_PI = 2.0 * math.pi
FAST_MIN_BATCHES = 4  # unwrap this many batches and more at once, with numpy
MAX_PENDING_BATCHES = 4096  # batches held while a node's DEVICE_INFO is still missing
MAX_SLEW = 1e-4  # s/s: how fast a change of the clock map enters the sample times (100 ppm)
MAX_SLEW_ERROR = 0.005  # s: a larger change is stepped (a false gap once) rather than slewed for minutes


def _step_limit(st) -> float:
    """Ticks by which a batch's start may miss the time its index implies before it
    counts as a clock step: 5 sample periods (timestamp jitter is far below one)."""
    return 5.0 * st.period_ticks


def _signed32(x: int) -> int:
    x &= 0xFFFFFFFF
    return x - (1 << 32) if x & 0x80000000 else x


@dataclass
class NodeSamples:
    """New samples of one node, physical units, host time."""

    node: int
    t: np.ndarray  # host time, s (sample instant)
    t_dev: np.ndarray  # device time, s
    index: np.ndarray  # unwrapped sample index
    angle: np.ndarray  # encoder angle, rad in [0, 2pi), as read (no corrections)
    accel: np.ndarray  # m/s^2
    bad: np.ndarray  # bool: encoder error, saturation, or the first sample after a clock step
    segment: int  # increments when the node restarts


@dataclass
class NodeState:
    node: int
    info: DeviceInfo | None = None
    status: Status | None = None
    frames: int = 0
    samples: int = 0
    samples_lost: int = 0
    messages_lost: int = 0  # from seq gaps, any message type
    restarts: int = 0
    flagged: int = 0
    last_seq: int | None = None
    last_end_index: int | None = None  # unwrapped index one past the last sample
    last_t0: int | None = None  # unwrapped ticks
    last_first: int | None = None
    segment: int = 0
    clock: ClockMap = field(default_factory=ClockMap)
    pending: list[SampleBatch] = field(default_factory=list)
    pending_dropped: int = 0
    acks: list[Ack] = field(default_factory=list)
    timesync: list[tuple[TimesyncResp, float]] = field(default_factory=list)
    timesync_count: int = 0
    slew_from: tuple[float, float, int] | None = None
    period_ticks: float = 0.0  # sample period, from the last batch's span
    clock_steps: int = 0  # (t_dev, mapped host time, segment) of the last sample

    def summary(self) -> dict:
        return {
            "frames_ok": self.frames,
            "samples": self.samples,
            "samples_lost": self.samples_lost,
            "messages_lost": self.messages_lost,
            "restarts": self.restarts,
            "clock_steps": self.clock_steps,
            "samples_flagged": self.flagged,
            "mcu_samples_dropped": self.status.samples_dropped if self.status else None,
            "disc_axis": self.info.axis_name if self.info else None,
            "waiting_for_info_dropped": self.pending_dropped,
            "timesync_exchanges": self.timesync_count,
            "clock": self.clock.summary(),
        }


class NodeTracker:
    def __init__(self) -> None:
        self.nodes: dict[int, NodeState] = {}

    def state(self, node: int) -> NodeState:
        if node not in self.nodes:
            self.nodes[node] = NodeState(node)
        return self.nodes[node]

    def ingest(self, received: list[tuple[Header, Message]], t_host: float) -> list[NodeSamples]:
        by_node: dict[int, list[SampleBatch]] = defaultdict(list)
        for h, m in received:
            st = self.state(h.node)
            if isinstance(m, DeviceInfo) and h.seq == 0:
                st.last_seq = None  # a node's first message after boot: its counter restarts
            self._count_seq(st, h.seq)
            if isinstance(m, SampleBatch):
                if st.info is None:
                    if len(st.pending) >= MAX_PENDING_BATCHES:
                        st.pending.pop(0)
                        st.pending_dropped += 1
                    st.pending.append(m)
                else:
                    by_node[m.node].append(m)
            elif isinstance(m, DeviceInfo):
                first = st.info is None
                st.info = m
                if first and st.pending:
                    by_node[m.node][:0] = st.pending
                    st.pending = []
            elif isinstance(m, Status):
                st.status = m
            elif isinstance(m, Ack):
                st.acks.append(m)
            elif isinstance(m, TimesyncResp):
                self._timesync(st, m, t_host)
        return [ns for n, bs in by_node.items() for ns in self._decode(self.nodes[n], bs)]

    def _timesync(self, st: NodeState, m: TimesyncResp, t_host: float) -> None:
        """A two-way exchange (SPEC 5.4): the request bounds the offset from below, the
        response from above."""
        st.timesync.append((m, t_host))
        st.timesync_count += 1
        if len(st.timesync) > 64:  # the newest few, for inspection
            del st.timesync[0]
        if st.info is None or st.last_t0 is None:
            return  # no tick rate or tick epoch yet to read the timestamps against
        hz = float(st.info.timestamp_hz)
        t_rx = st.last_t0 + _signed32(m.t_rx - st.last_t0)
        t_tx = st.last_t0 + _signed32(m.t_tx - st.last_t0)
        st.clock.observe_lower(t_rx / hz, m.host_ns * 1e-9)
        st.clock.observe(t_tx / hz, t_host)

    def _count_seq(self, st: NodeState, seq: int) -> None:
        if st.last_seq is not None:
            st.messages_lost += (seq - st.last_seq - 1) & 0xFF
        st.last_seq = seq

    def _decode(self, st: NodeState, batches: list[SampleBatch]) -> list[NodeSamples]:
        """New samples of one node: one NodeSamples per run between restarts (a node
        that resets starts a new segment: its own clock map, its own estimator buffer)."""
        info = st.info
        assert info is not None
        hz = float(info.timestamp_hz)
        out = []
        while batches:
            fast = self._unwrap_fast(st, batches, hz)
            steps: list[int] = []
            if fast is not None:
                used, (t0u, idxu) = len(batches), fast
            else:
                used, t0u, idxu, steps = self._unwrap_each(st, batches, hz)
            if used:
                out.append(self._samples(st, decode_batches(batches[:used], t0u, idxu), hz, steps))
            batches = batches[used:]
            if batches:  # batches[0] starts after a restart
                st.restarts += 1
                st.segment += 1
                st.clock.reset()
                st.last_t0 = st.last_first = st.last_end_index = None
        return out

    @staticmethod
    def _unwrap_fast(st: NodeState, batches: list[SampleBatch], hz: float):
        """Unwrap times and indices of many batches at once; None if a restart is among
        them (then `_unwrap_each` takes them one by one)."""
        if st.last_t0 is None or len(batches) < FAST_MIN_BATCHES:
            return None  # (for a batch or two, the plain loop is quicker than numpy's set-up)
        n = len(batches)
        raw = np.array([(b.t0, b.first_index, b.span, b.n) for b in batches], dtype=np.int64).reshape(n, 4)
        t_host = np.fromiter((b.t_host for b in batches), dtype=np.float64, count=n)
        prev = np.concatenate(([st.last_t0 & 0xFFFFFFFF], raw[:-1, 0]))
        prev_i = np.concatenate(([st.last_first & 0xFFFFFFFF], raw[:-1, 1]))
        dt = ((raw[:, 0] - prev + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
        di = ((raw[:, 1] - prev_i + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
        if (dt < 0).any() or (di < 0).any():
            return None
        if st.period_ticks > 0 and (np.abs(dt - di * st.period_ticks) > _step_limit(st)).any():
            return None  # a clock step among them: batch by batch
        t0u = st.last_t0 + np.cumsum(dt)
        idxu = st.last_first + np.cumsum(di)
        ends = idxu + raw[:, 3]
        prev_end = np.concatenate(([st.last_end_index if st.last_end_index is not None else idxu[0]], ends[:-1]))
        st.samples_lost += int(np.maximum(idxu - prev_end, 0).sum())
        st.frames += n
        st.last_t0, st.last_first, st.last_end_index = int(t0u[-1]), int(idxu[-1]), int(ends[-1])
        multi = raw[:, 3] > 1
        if multi.any():
            j = int(np.flatnonzero(multi)[-1])
            st.period_ticks = raw[j, 2] / (raw[j, 3] - 1)
        st.clock.observe_many((t0u + raw[:, 2]) / hz, t_host)
        return t0u, idxu

    @staticmethod
    def _unwrap_each(st: NodeState, batches: list[SampleBatch], hz: float):
        """Batch by batch, up to (not including) the first that shows a restart: a time
        or a sample index that went backwards. Returns (batches used, t0s, indices, the
        batches whose clock stepped)."""
        t0u = np.empty(len(batches), dtype=np.int64)
        idxu = np.empty(len(batches), dtype=np.int64)
        steps: list[int] = []
        for i, b in enumerate(batches):
            if st.last_t0 is None:
                t0, first = b.t0, b.first_index
            else:
                dt = _signed32(b.t0 - st.last_t0)
                di = _signed32(b.first_index - st.last_first)
                if dt < 0 or di < 0:
                    return i, t0u[:i], idxu[:i], steps
                if st.period_ticks > 0 and abs(dt - di * st.period_ticks) > _step_limit(st):
                    # The samples are consecutive but the time jumped: the node's clock
                    # stepped. Its old map no longer holds: start the map again, and enter
                    # the new one at once (no slewing across a step).
                    st.clock_steps += 1
                    st.clock.reset()
                    st.slew_from = None
                    steps.append(i)
                t0, first = st.last_t0 + dt, st.last_first + di
            st.frames += 1
            if st.last_end_index is not None and first > st.last_end_index:
                st.samples_lost += first - st.last_end_index
            st.last_t0, st.last_first = t0, first
            st.last_end_index = first + b.n
            if b.n > 1:
                st.period_ticks = b.span / (b.n - 1)
            t0u[i], idxu[i] = t0, first
            st.clock.observe((t0 + b.span) / hz, b.t_host)
        return len(batches), t0u, idxu, steps

    def _samples(self, st: NodeState, d, hz: float, clock_steps: list[int] | None = None) -> NodeSamples:
        info = st.info
        assert info is not None
        st.samples += len(d.raw)
        t_dev = d.ticks / hz
        bad = (d.flags & (FLAG_ENC_ERR | FLAG_SAT)) != 0
        st.flagged += int(bad.sum())
        if clock_steps:  # the device time between these and the samples before them is unknown
            bad[d.batch_start[clock_steps]] = True
        return NodeSamples(
            node=st.node,
            t=self._slewed(st, t_dev),
            t_dev=t_dev,
            index=d.index,
            angle=d.angle.astype(np.float64) * (TWO_PI / ANGLE_COUNTS),
            accel=d.raw.astype(np.float64) * info.scale,
            bad=bad,
            segment=st.segment,
        )

    @staticmethod
    def _slewed(st: NodeState, t_dev: np.ndarray) -> np.ndarray:
        """Host times of new samples: the clock map, entered gradually.

        The map is refitted as bounds arrive, and its offset can move by a fraction
        of a millisecond. Applied at once, that would put a step into the sample
        times (a false gap, a false rate); like NTP, the difference is slewed out
        at MAX_SLEW instead, so host time stays continuous and monotonic.
        """
        target = st.clock.to_host(t_dev)
        if len(t_dev) == 0:
            return target
        if st.slew_from is not None and st.slew_from[2] == st.segment:
            t_prev, h_prev, _ = st.slew_from
            e0 = h_prev - float(st.clock.to_host(np.array([t_prev]))[0])
            if abs(e0) > MAX_SLEW_ERROR:  # far off (a first estimate, a backlog): step, as NTP does
                e0 = 0.0
            left = np.maximum(abs(e0) - MAX_SLEW * (t_dev - t_prev), 0.0)
            out = target + math.copysign(1.0, e0) * left
        else:
            out = target
        st.slew_from = (float(t_dev[-1]), float(out[-1]), st.segment)
        return out

    def summary(self) -> dict:
        return {str(n): s.summary() for n, s in sorted(self.nodes.items())}
