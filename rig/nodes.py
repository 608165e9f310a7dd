"""Host-side view of each node: device info, counters, unwrapping and sample decoding.

`NodeTracker.ingest` takes decoded messages in arrival order and returns, per
node, new samples as physical arrays in host time. Sample batches are worked
on as columns (`SampleBatches`: what the UART decoder's columnar mode gives;
SampleBatch objects, as CAN gives them, are put into columns first), so the
bookkeeping of a run of batches is a few array operations, and their samples
are decoded in one compiled pass (`protocol.kernels.decode_samples`). Only a
run that shows a restart or a clock step is walked batch by batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .protocol.kernels import decode_samples, group_by_node, unwrap_run
from .protocol.messages import (
    Ack,
    DeviceInfo,
    Header,
    Message,
    SampleBatch,
    SampleBatches,
    Status,
    TimesyncResp,
)
from .timesync import ClockMap

TWO_PI = 2.0 * math.pi
FAST_MIN_BATCHES = 4  # fewer batches than this (or a segment's first) are checked as one by one
STEP_PERIODS = 5.0  # a batch start this many sample periods off what its index implies: a clock step
MAX_PENDING_BATCHES = 4096  # batches held while a node's DEVICE_INFO is still missing
MAX_SLEW = 1e-4  # s/s: how fast a change of the clock map enters the sample times (100 ppm)
MAX_SLEW_ERROR = 0.005  # s: a larger change is stepped (a false gap once) rather than slewed for minutes
# ... unless the step would go back in time: the host times of one node must only increase (the
# estimator finds its windows by time), so a map that moved later is caught up at half speed,
# up to this far (a backlog read in one go: 0.25-0.5 s); beyond, stepped back all the same.
BACK_SLEW = 0.5
MAX_BACK_SLEW_ERROR = 2.0


def _step_limit(st) -> float:
    """Ticks by which a batch's start may miss the time its index implies before it
    counts as a clock step: STEP_PERIODS sample periods (timestamp jitter is far below one)."""
    return STEP_PERIODS * st.period_ticks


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
    pending: list[SampleBatches] = field(default_factory=list)  # each holding its own records only
    pending_count: int = 0  # batches in `pending`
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

    def ingest(self, received: list[tuple[Header | None, Message | SampleBatches]], t_host: float) -> list[NodeSamples]:
        """Messages in arrival order: (Header, Message) pairs, and (None, SampleBatches)
        from a columnar UART decoder."""
        work: dict[int, list[SampleBatches]] = {}  # per node, the batches to decode, in arrival order
        run: list = []  # adjacent sample messages (SampleBatch or SampleBatches) not yet taken
        for h, m in received:
            if isinstance(m, SampleBatch | SampleBatches):
                run.append(m)
                continue
            if run:
                self._take_run(run, work)
                run = []
            assert h is not None
            st = self.state(h.node)
            if isinstance(m, DeviceInfo) and h.seq == 0:
                st.last_seq = None  # a node's first message after boot: its counter restarts
            self._count_seq(st, h.seq)
            if isinstance(m, DeviceInfo):
                first = st.info is None
                st.info = m
                if first and st.pending:
                    work.setdefault(m.node, [])[:0] = st.pending
                    st.pending, st.pending_count = [], 0
            elif isinstance(m, Status):
                st.status = m
            elif isinstance(m, Ack):
                st.acks.append(m)
            elif isinstance(m, TimesyncResp):
                self._timesync(st, m, t_host)
        if run:
            self._take_run(run, work)
        return [ns for n, parts in work.items() for ns in self._decode(self.nodes[n], SampleBatches.concat(parts))]

    def _take_run(self, run: list, work: dict[int, list[SampleBatches]]) -> None:
        """Adjacent sample messages: seq counting per node, then each node's batches
        queued for decoding, or held while its DEVICE_INFO is missing."""
        parts, objects = [], []
        for m in run:
            if isinstance(m, SampleBatch):
                objects.append(m)
                continue
            if objects:
                parts.append(SampleBatches.of(objects))
                objects = []
            parts.append(m)
        if objects:
            parts.append(SampleBatches.of(objects))
        batches = SampleBatches.concat(parts)
        nodes, bounds, order, seq_lost = group_by_node(batches.node, batches.seq)
        if len(nodes) > 1:
            batches = batches[order]
        for g, node in enumerate(nodes.tolist()):
            a, b = int(bounds[g]), int(bounds[g + 1])
            mine = batches[a:b] if len(nodes) > 1 else batches
            st = self.state(node)
            if st.last_seq is not None:
                st.messages_lost += (int(mine.seq[0]) - st.last_seq - 1) & 0xFF
            st.messages_lost += int(seq_lost[g])
            st.last_seq = int(mine.seq[-1])
            if st.info is not None:
                work.setdefault(node, []).append(mine)
                continue
            st.pending.append(mine.compact())  # (not a view of the read's records: held for long)
            st.pending_count += len(mine)
            excess = st.pending_count - MAX_PENDING_BATCHES
            while excess > 0:  # the oldest go
                drop = min(excess, len(st.pending[0]))
                st.pending[0] = st.pending[0][drop:]
                if not len(st.pending[0]):
                    del st.pending[0]
                st.pending_count -= drop
                st.pending_dropped += drop
                excess -= drop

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

    def _decode(self, st: NodeState, batches: SampleBatches) -> list[NodeSamples]:
        """New samples of one node: one NodeSamples per run between restarts (a node
        that resets starts a new segment: its own clock map, its own estimator buffer)."""
        info = st.info
        assert info is not None
        hz = float(info.timestamp_hz)
        out: list[NodeSamples] = []
        while len(batches):
            k = len(batches)
            fast = self._unwrap_fast(st, batches, hz)
            steps: list[int] = []
            if fast is not None:
                used, (t0u, idxu) = k, fast
            else:
                used, t0u, idxu, steps = self._unwrap_each(st, batches, hz)
            if used:
                out.append(self._samples(st, batches if used == k else batches[:used], t0u, idxu, hz, steps))
            if used == k:
                break
            batches = batches[used:]  # batches[0] starts after a restart
            st.restarts += 1
            st.segment += 1
            st.clock.reset()
            st.last_t0 = st.last_first = st.last_end_index = None
        return out

    @staticmethod
    def _unwrap_fast(st: NodeState, batches: SampleBatches, hz: float):
        """Unwrap times and indices of the batches in one compiled pass; None if a restart
        or a clock step is among them (then `_unwrap_each` takes them one by one).

        A segment's first batches and short runs are checked as `_unwrap_each` checks
        them (each against the period the one before set), longer runs against the
        period known before them, as this path always did: the same results as when
        these were two separate loops."""
        h, k = batches.head, len(batches)  # (rows: see HEAD_FIELDS)
        start = st.last_t0 is None  # (the first batch of a segment is taken as it is)
        few = start or k < FAST_MIN_BATCHES
        ok, t0u, idxu, lost, end, period, seen = unwrap_run(
            h[3], h[2], h[4], h[5], int(h[3, 0]) if start else st.last_t0, int(h[2, 0]) if start else st.last_first,
            -1 if st.last_end_index is None else st.last_end_index, st.period_ticks, STEP_PERIODS, few, hz,
        )  # fmt: skip
        if not ok:
            return None
        st.samples_lost += lost
        st.frames += k
        st.last_t0, st.last_first, st.last_end_index = int(t0u[-1]), int(idxu[-1]), end
        if period >= 0:  # (-1: no batch of two samples or more among them)
            st.period_ticks = period
        if k < FAST_MIN_BATCHES:  # (observe_many's set-up costs more than a few plain calls)
            for dev, host in zip(seen.tolist(), batches.t_host.tolist(), strict=True):
                st.clock.observe(dev, host)
        else:
            st.clock.observe_many(seen, batches.t_host)
        return t0u, idxu

    @staticmethod
    def _unwrap_each(st: NodeState, batches: SampleBatches, hz: float):
        """Batch by batch, up to (not including) the first that shows a restart: a time
        or a sample index that went backwards. Returns (batches used, t0s, indices, the
        batches whose clock stepped)."""
        t0u = np.empty(len(batches), dtype=np.int64)
        idxu = np.empty(len(batches), dtype=np.int64)
        steps: list[int] = []
        cols = (batches.t0.tolist(), batches.first_index.tolist(), batches.span.tolist(), batches.n.tolist(),
                batches.t_host.tolist())  # fmt: skip
        for i, (b_t0, b_first, b_span, b_n, b_host) in enumerate(zip(*cols, strict=True)):
            if st.last_t0 is None:
                t0, first = b_t0, b_first
            else:
                dt = _signed32(b_t0 - st.last_t0)
                di = _signed32(b_first - st.last_first)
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
            st.last_end_index = first + b_n
            if b_n > 1:
                st.period_ticks = b_span / (b_n - 1)
            t0u[i], idxu[i] = t0, first
            st.clock.observe((t0 + b_span) / hz, b_host)
        return len(batches), t0u, idxu, steps

    def _samples(self, st: NodeState, batches: SampleBatches, t0u: np.ndarray, idxu: np.ndarray, hz: float,
                 clock_steps: list[int] | None = None) -> NodeSamples:  # fmt: skip
        info = st.info
        assert info is not None
        c, h = st.clock, batches.head
        phys, index, bad, flagged = decode_samples(batches.records, h[6], h[5], h[4], t0u, idxu, hz, info.scale,
                                                   c.offset, c.drift, c.t_ref, *self._slew(st))  # fmt: skip
        t, t_dev, angle, accel = phys[0], phys[1], phys[2], phys[3]
        st.samples += len(t_dev)
        st.flagged += flagged
        if clock_steps:  # the device time between these and the samples before them is unknown
            bad[(np.cumsum(batches.n) - batches.n)[clock_steps]] = True
        if len(t_dev):
            st.slew_from = (float(t_dev[-1]), float(t[-1]), st.segment)
        return NodeSamples(node=st.node, t=t, t_dev=t_dev, index=index, angle=angle, accel=accel, bad=bad,
                           segment=st.segment)  # fmt: skip

    @staticmethod
    def _slew(st: NodeState) -> tuple[bool, float, float, float]:
        """Host times of new samples: the clock map, entered gradually.

        The map is refitted as bounds arrive, and its offset can move by a fraction
        of a millisecond. Applied at once, that would put a step into the sample
        times (a false gap, a false rate); like NTP, the difference is slewed out
        at MAX_SLEW instead, so host time stays continuous and monotonic. A change of
        more than MAX_SLEW_ERROR is stepped forward (a false gap once), but caught up at
        BACK_SLEW (host time running at half speed) where a step would go back.

        Returns what `decode_samples` applies: (on, the error e0 at the last sample's
        device time t_prev, t_prev, MAX_SLEW); a sample at t_dev gets the map's time
        plus sign(e0) * max(|e0| - MAX_SLEW * (t_dev - t_prev), 0).
        """
        if st.slew_from is None or st.slew_from[2] != st.segment:
            return False, 0.0, 0.0, MAX_SLEW
        t_prev, h_prev, _ = st.slew_from
        e0 = h_prev - st.clock.to_host(t_prev)
        if MAX_SLEW_ERROR < e0 <= MAX_BACK_SLEW_ERROR:  # the map moved later: never step back
            return True, e0, t_prev, BACK_SLEW
        if abs(e0) > MAX_SLEW_ERROR:  # far off (a first estimate, a backlog): step, as NTP does
            e0 = 0.0
        return True, e0, t_prev, MAX_SLEW

    def summary(self) -> dict:
        return {str(n): s.summary() for n, s in sorted(self.nodes.items())}
