"""Live plots in rerun: raw samples per disc, fused estimates, DC terms, rates, link health.

Everything high-rate goes in columns (`send_columns`): one call per block
per entity, never one `log` per sample. The timeline `time` is host time in
seconds, onto which every node's clock is mapped.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .estimator.online import AXIS_NAMES, Estimates
from .nodes import NodeSamples

TIMELINE = "time"
FLUSH_S = 0.1  # s of data per column block sent to a viewer: the live view's extra latency
# ... and to an .rrd file: few, large chunks, since the SDK keeps ~0.7 KB per chunk in memory
# all run long for the file's footer (RerunSink); 5 s blocks and a 2 s batcher tick (rerun's
# default for files is 0.2 s: one chunk per angle-view refresh) take a full-rate run from
# ~29 to ~8 chunks/s (measured: README, Soak).
FLUSH_FILE_S = 5.0
FILE_BATCH_TICK_S = 2.0
ANGLE_VIEW_PERIOD = 0.2  # s between refreshes of the accel-against-angle view
ANGLE_VIEW_POINTS = 512
DEFAULT_MEMORY_LIMIT = "1GiB"  # the viewer's default (75 % of RAM) has wedged machines
AXIS_COLORS = {"x": (235, 90, 80), "y": (90, 200, 90), "z": (80, 150, 245)}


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
                rrb.TimeSeriesView(
                    origin="/disc", contents=[f"/disc/{a}/accel" for a in "XYZ"], name="Raw accel per disc, m/s²"
                ),
                rrb.Spatial2DView(
                    origin="/angle",
                    name="Raw accel − DC against disc angle, deg",
                    visual_bounds=rrb.VisualBounds2D(x_range=[0.0, 360.0], y_range=[-15.0, 15.0]),
                ),
                rrb.TimeSeriesView(
                    origin="/disc", contents=[f"/disc/{a}/dc" for a in "XYZ"], name="DC term per disc, m/s²"
                ),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/rate", name="Gyro-free body rate, rad/s"),
                rrb.TimeSeriesView(origin="/attitude", name="Attitude from the gyro-free rate, deg"),
                rrb.TimeSeriesView(
                    origin="/disc", contents=[f"/disc/{a}/rate" for a in "XYZ"], name="Disc rate (encoder), rad/s"
                ),
                rrb.TimeSeriesView(origin="/link", name="Link health"),
            ),
        ),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed", play_state="following"),
        collapse_panels=True,
    )


def _euler_deg(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-Y-X Euler angles (roll, pitch, yaw) in degrees of quaternions w, x, y, z (body -> level)."""
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(roll), np.degrees(pitch), np.degrees(yaw)


@dataclass
class Viewer:
    process: subprocess.Popen
    port: int

    @property
    def url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.port}/proxy"


CLOSE_FLUSH_S = 10.0  # longest the end of a run waits for the viewer to take what is queued


def _check_reachable(url: str, timeout_s: float = 2.0) -> None:
    """A viewer must be listening at `url` (rerun+http://HOST:PORT/proxy) before logging to it."""
    from urllib.parse import urlsplit

    parts = urlsplit(url.replace("rerun+", "", 1))
    if not parts.hostname or parts.port is None:
        raise ValueError(f"--connect {url}: expected rerun+http://HOST:PORT/proxy")
    try:
        socket.create_connection((parts.hostname, parts.port), timeout=timeout_s).close()
    except OSError as e:
        raise ValueError(f"--connect {url}: no rerun viewer there ({e.strerror or e}); start one with "
                         f"`rerun --bind 127.0.0.1 --port {parts.port}`, or use --viewer or --rrd") from e  # fmt: skip


def spawn_viewer(memory_limit: str = DEFAULT_MEMORY_LIMIT, headless: bool = False, timeout: float = 15.0) -> Viewer:
    """Start the rerun viewer listening on 127.0.0.1 only, with a memory limit; it lives on
    after the rig exits (the user closes it)."""
    from .screenshot import free_port, viewer_binary

    port = free_port()
    cmd = [viewer_binary(), "--bind", "127.0.0.1", "--port", str(port), "--memory-limit", memory_limit]
    if headless:
        cmd.append("--headless")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as sk:
            if sk.connect_ex(("127.0.0.1", port)) == 0:
                return Viewer(proc, port)
        if proc.poll() is not None:
            raise RuntimeError(f"the rerun viewer exited at once (code {proc.returncode})")
        time.sleep(0.1)
    proc.terminate()
    raise RuntimeError(f"the rerun viewer did not listen on 127.0.0.1:{port} within {timeout:.0f} s")


class RerunSink:
    """One rerun recording: saved to .rrd, a spawned viewer, or a viewer at a URL.

    `footer`: with `save`, write rerun's RRD footer at the end (a manifest of every chunk: random
    access to big files; `rerun rrd verify` wants it). To write it the SDK keeps each chunk's
    entry in memory all run long, ~0.7 KB a chunk: what grew in a long session
    (README, Soak), so files take few, large chunks. `footer=False` takes that part away for
    sessions of many hours (rerun warns once; `rerun rrd optimize IN.rrd -o OUT.rrd` adds a
    footer afterwards)."""

    def __init__(
        self,
        *,
        save: str | Path | None = None,
        spawn: bool = False,
        connect: str | None = None,
        memory_limit: str = DEFAULT_MEMORY_LIMIT,
        recording_id: str | None = None,
        headless: bool = False,
        footer: bool = True,
    ):
        batcher = rr.ChunkBatcherConfig(flush_tick=FILE_BATCH_TICK_S) if save is not None else None
        self.rec = rr.RecordingStream("rig", recording_id=recording_id, batcher_config=batcher)
        # One timeline, device time mapped to host time; no log_time/log_tick beside it.
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        bp = blueprint()
        if save is not None:
            self.rec.save(str(save), default_blueprint=bp, write_footer=footer)
        elif spawn:
            # Not rr.spawn: the viewer's own default is to listen on every interface.
            self.viewer = spawn_viewer(memory_limit, headless=headless)
            self.rec.connect_grpc(self.viewer.url, default_blueprint=bp)
        elif connect is not None:
            _check_reachable(connect)  # rerun would queue for a viewer that is not there, silently
            self.rec.connect_grpc(connect, default_blueprint=bp)
        else:
            raise ValueError("RerunSink needs save, spawn or connect")
        # Saved files take big blocks (fewer chunks, quicker to open); a live viewer small ones.
        self.flush_s = FLUSH_FILE_S if save is not None else FLUSH_S
        self._static_done: set[str] = set()
        self._angle_t: dict[str, float] = {}
        self._angle_buf: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._queue: dict[str, tuple[list, list]] = {}
        self._queue_t0: dict[str, float] = {}

    def _cols(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        """Queue a column block; blocks go out together every FLUSH_S of data time, so
        the recording holds a few large chunks, not one per received message."""
        if len(t) == 0:
            return
        q = self._queue.setdefault(path, ([], []))
        q[0].append(np.asarray(t, dtype=np.float64))
        q[1].append(np.asarray(values, dtype=np.float64))
        if t[-1] - self._queue_t0.setdefault(path, float(t[0])) >= self.flush_s:
            self._flush(path)

    def _flush(self, path: str) -> None:
        ts, vs = self._queue.pop(path, ([], []))
        self._queue_t0.pop(path, None)
        if not ts:
            return
        rr.send_columns(
            path,
            indexes=[rr.TimeColumn(TIMELINE, duration=np.concatenate(ts))],
            columns=rr.Scalars.columns(scalars=np.concatenate(vs)),
            recording=self.rec,
        )

    def _name(self, path: str, name: str, axis: str | None = None, width: float = 1.5) -> None:
        if path not in self._static_done:
            color = AXIS_COLORS.get((axis or "").lower())
            self.rec.log(path, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
            self._static_done.add(path)

    def samples(self, axis_name: str, ns: NodeSamples) -> None:
        path = f"disc/{axis_name}/accel"
        self._name(path, f"disc {axis_name} (node {ns.node})", axis_name, 1.0)
        self._cols(path, ns.t, ns.accel)
        if len(ns.t) == 0:
            return
        # Against angle: the newest samples as points (x: angle in degrees), a few times a second.
        ang, acc = self._angle_buf.get(axis_name, (np.zeros(0), np.zeros(0)))
        ang = np.concatenate((ang, np.degrees(ns.angle)))[-ANGLE_VIEW_POINTS:]
        acc = np.concatenate((acc, ns.accel))[-ANGLE_VIEW_POINTS:]
        self._angle_buf[axis_name] = (ang, acc)
        if ns.t[-1] - self._angle_t.get(axis_name, -1e9) < ANGLE_VIEW_PERIOD:
            return
        self._angle_t[axis_name] = float(ns.t[-1])
        pts = np.column_stack([ang, -(acc - np.mean(acc))])  # 2D views grow downwards: flip y
        self.rec.set_time(TIMELINE, duration=float(ns.t[-1]))
        color = AXIS_COLORS[axis_name.lower()]
        self.rec.log(f"angle/{axis_name}", rr.Points2D(pts, colors=color, radii=0.8))

    def estimates(self, e: Estimates) -> None:
        if len(e) == 0:
            return
        for i, ax in enumerate(AXIS_NAMES):
            for group, values in (("fused", e.f), ("fourpoint", e.f4)):
                path = f"{group}/f{ax}"
                self._name(path, f"f{ax}", ax)
                self._cols(path, e.t, values[:, i])
            for sign, tag in ((1, "plus"), (-1, "minus")):
                path = f"fused/sigma/f{ax}_{tag}"
                self._name(path, f"f{ax} {'+' if sign > 0 else '-'}1σ", ax, 0.5)
                self._cols(path, e.t, e.f[:, i] + sign * e.f_sigma[:, i])
            self._name(f"rate/w{ax}", f"w{ax}", ax)
            self._cols(f"rate/w{ax}", e.t, e.w[:, i])
            self._name(f"disc/{ax.upper()}/dc", f"dc disc {ax.upper()}", ax)
            self._cols(f"disc/{ax.upper()}/dc", e.t, e.dc[:, i])
            self._name(f"disc/{ax.upper()}/rate", f"disc {ax.upper()} rate", ax)
            self._cols(f"disc/{ax.upper()}/rate", e.t, e.disc_rate[:, i])
        self._cols("link/valid", e.t, e.valid.astype(np.float64))
        if e.q is not None and np.isfinite(e.q).any():
            for name, angle in zip(("roll", "pitch", "yaw"), _euler_deg(e.q), strict=True):
                self._name(f"attitude/{name}", name, {"roll": "x", "pitch": "y", "yaw": "z"}[name])
                self._cols(f"attitude/{name}", e.t, angle)

    def link(self, t: float, stats: dict[str, float]) -> None:
        tt = np.array([t])
        for key, value in stats.items():
            self._cols(f"link/{key}", tt, np.array([value]))

    def close(self) -> None:
        for path in list(self._queue):
            self._flush(path)
        try:  # bounded: a viewer that went away must not hold the run (flush would wait forever)
            self.rec.flush(timeout_sec=CLOSE_FLUSH_S)
        except RuntimeError as e:
            print(f"warning: rerun: not everything reached the viewer ({e})", file=sys.stderr)
        self.rec.disconnect()
