"""The emulated prototype: three disc nodes on one moving body, and their link timing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..protocol.messages import Command, Header, Message, TimesyncReq
from .config import RigConfig
from .motion import Motion
from .node import DiscNode, Truth
from .truth import TruthTable


@dataclass
class Emission:
    t_emit: float  # true time the node queued the message
    node: int
    message: bytes


class EmulatedRig:
    """Steps all nodes in true time and merges their output in emission order."""

    def __init__(self, cfg: RigConfig, motion: Motion, seed: int = 0, record_truth: bool = False):
        self.cfg = cfg
        self.motion = motion
        seqs = np.random.SeedSequence(seed).spawn(len(cfg.discs))
        self.nodes = [DiscNode(d, cfg, motion, s, record_truth) for d, s in zip(cfg.discs, seqs, strict=True)]
        self.t = 0.0

    def advance(self, t_until: float) -> list[Emission]:
        """All messages emitted in (self.t, t_until], in order of emission time."""
        out: list[tuple[float, int, bytes]] = []
        for node in self.nodes:
            out.extend((t, node.cfg.node, m) for t, m in node.advance(t_until))
        self.t = t_until
        return [Emission(t, n, m) for t, n, m in sorted(out, key=lambda e: e[0])]  # stable: per-node order kept

    def next_event_time(self) -> float:
        """True time of the next message any node will emit (for event-driven links)."""
        return min(n.next_emission_time() for n in self.nodes)

    def receive(self, t: float, header: Header, msg: Message, only: int | None = None) -> None:
        """A decoded message from the host arrives at true time t at every node (a shared
        bus or port), or, with `only`, at that node alone (its own port)."""
        if not isinstance(msg, Command | TimesyncReq):
            return
        for node in self.nodes:
            if only is None or node.cfg.node == only:
                node.handle(t, msg, header.seq)

    def truth_table(self) -> TruthTable:
        """Truth of every node, merged in time order (the truth CSV's rows)."""
        return TruthTable.from_nodes([(n.cfg.node, n.fixed_axis, self.truth(i)) for i, n in enumerate(self.nodes)])

    def truth(self, node_index: int) -> Truth:
        parts = self.nodes[node_index].truth
        if not parts:
            e = np.zeros(0)
            return Truth(e, np.zeros((0, 3)), np.zeros((0, 3)), e, e)
        return Truth(*(np.concatenate([getattr(p, k) for p in parts]) for k in Truth.__dataclass_fields__))


class UartTiming:
    """One shared UART: each message waits for the line, then takes 10 bits a byte."""

    def __init__(self, baud: int):
        self.byte_time = 10.0 / baud
        self.free_at = 0.0

    def arrival(self, t_emit: float, nbytes: int) -> float:
        start = max(t_emit, self.free_at)
        self.free_at = start + nbytes * self.byte_time
        return self.free_at
