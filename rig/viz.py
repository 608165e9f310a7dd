"""Live plots in rerun: raw samples per disc, fused estimates, DC terms, rates, link health.

Everything high-rate goes in columns (`send_columns`): one call per block
per entity, never one `log` per sample. The timeline `time` is host time in
seconds, onto which every node's clock is mapped.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .estimator.online import AXIS_NAMES, Estimates
from .nodes import NodeSamples

TIMELINE = "time"
DEFAULT_MEMORY_LIMIT = "1GiB"  # the viewer's default (75 % of RAM) has wedged machines


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/fused", name="Specific force (LS, fused), m/s²"),
                rrb.TimeSeriesView(origin="/fourpoint", name="Specific force (four-point), m/s²"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/disc", contents="$origin/*/accel", name="Raw accel per disc, m/s²"),
                rrb.TimeSeriesView(origin="/disc", contents="$origin/*/dc", name="DC term per disc, m/s²"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/rate", name="Gyro-free body rate, rad/s"),
                rrb.TimeSeriesView(origin="/link", name="Link health"),
            ),
        ),
        collapse_panels=True,
    )


class RerunSink:
    """One rerun recording: saved to .rrd, a spawned viewer, or a viewer at a URL."""

    def __init__(self, *, save: str | Path | None = None, spawn: bool = False,
                 connect: str | None = None, memory_limit: str = DEFAULT_MEMORY_LIMIT,
                 recording_id: str | None = None):
        self.rec = rr.RecordingStream("rig", recording_id=recording_id)
        bp = blueprint()
        if save is not None:
            self.rec.save(str(save), default_blueprint=bp)
        elif spawn:
            self.rec.spawn(memory_limit=memory_limit, default_blueprint=bp)
        elif connect is not None:
            self.rec.connect_grpc(connect, default_blueprint=bp)
        else:
            raise ValueError("RerunSink needs save, spawn or connect")
        self._static_done: set[str] = set()

    def _cols(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        if len(t) == 0:
            return
        rr.send_columns(
            path,
            indexes=[rr.TimeColumn(TIMELINE, duration=t)],
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
            recording=self.rec,
        )

    def _name(self, path: str, name: str) -> None:
        if path not in self._static_done:
            self.rec.log(path, rr.SeriesLines(names=name), static=True)
            self._static_done.add(path)

    def samples(self, axis_name: str, ns: NodeSamples) -> None:
        path = f"disc/{axis_name}/accel"
        self._name(path, f"disc {axis_name} (node {ns.node})")
        self._cols(path, ns.t, ns.accel)

    def estimates(self, e: Estimates) -> None:
        if len(e) == 0:
            return
        for i, ax in enumerate(AXIS_NAMES):
            for group, values in (("fused", e.f), ("fourpoint", e.f4)):
                path = f"{group}/f{ax}"
                self._name(path, f"f{ax}")
                self._cols(path, e.t, values[:, i])
            for sign, tag in ((1, "plus"), (-1, "minus")):
                path = f"fused/sigma/f{ax}_{tag}"
                self._name(path, f"f{ax} {'+' if sign > 0 else '-'}1σ")
                self._cols(path, e.t, e.f[:, i] + sign * e.f_sigma[:, i])
            self._name(f"rate/w{ax}", f"w{ax}")
            self._cols(f"rate/w{ax}", e.t, e.w[:, i])
            self._name(f"disc/{ax.upper()}/dc", f"dc disc {ax.upper()}")
            self._cols(f"disc/{ax.upper()}/dc", e.t, e.dc[:, i])
        self._cols("link/valid", e.t, e.valid.astype(np.float64))

    def link(self, t: float, stats: dict[str, float]) -> None:
        tt = np.array([t])
        for key, value in stats.items():
            self._cols(f"link/{key}", tt, np.array([value]))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
