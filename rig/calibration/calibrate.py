"""Captures of the bench procedures -> a calibration file (the procedures' results per node)."""

from __future__ import annotations

import datetime
from pathlib import Path

from .. import __version__
from .calfile import CalibrationFile, NodeCalibration
from .extract import CalibrationError, read_capture
from .procedures import G_STANDARD, combine, speed_sweep, static_positions


def split_delay(delay: float, filter_delay: float) -> tuple[float, float]:
    """(filter_delay_s, encoder_latency_s) with encoder_latency - filter_delay = delay: the
    reported filter delay kept, the rest on the encoder, neither negative."""
    latency = delay + filter_delay
    if latency >= 0:
        return filter_delay, latency
    return -delay, 0.0


def calibrate(
    static: str | Path, sweep: str | Path, g_local: float = G_STANDARD, min_hold_s: float = 1.0
) -> CalibrationFile:
    """Fit a static-positions capture and a speed-sweep capture of the same rig."""
    if not 9.7 < g_local < 9.9:
        raise CalibrationError(f"--g {g_local}: local gravity is 9.78..9.84 m/s^2 on Earth")
    cap_sweep = read_capture(sweep)
    cap_static = read_capture(static)
    for axis, d in cap_static.discs.items():
        other = cap_sweep.discs.get(axis)
        if other is not None and other.info.serial != d.info.serial:
            raise CalibrationError(f"{static} and {sweep}: the disc about {d.info.axis_name} is node {d.node} serial "
                                   f"{d.info.serial:#x} in one and serial {other.info.serial:#x} in the other: "
                                   "not the same rig")  # fmt: skip
    sw = speed_sweep(cap_sweep, min_hold_s)
    st = static_positions(cap_static, sw, g_local, min_hold_s)
    infos = {axis: d.info for axis, d in cap_static.discs.items()}
    nodes = {}
    for axis, r in combine(st, sw, infos).items():
        info = infos[axis]
        value, sigma = dict(r.value), dict(r.sigma)
        value["filter_delay_s"], value["encoder_latency_s"] = split_delay(value["delay_s"], info.filter_delay_s)
        value["scale"] = info.scale / value["scale_factor"]
        sigma["scale"] = value["scale"] * sigma["scale_factor"] / value["scale_factor"]
        value["range"] = info.range
        nodes[r.node] = NodeCalibration(r.node, r.serial, r.axis, value, sigma,
                                        {**r.diagnostics, **{f"reported_{k}": getattr(info, k) for k in (
                                            "radius_m", "mount_angle_rad", "tilt_rad", "filter_delay_s",
                                            "encoder_latency_s", "scale")}})  # fmt: skip
    provenance = {
        "created": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "rig_version": __version__,
        "rig_serials": sorted(n.serial for n in nodes.values()),
        "g_local": float(g_local),
        "capture": [{"procedure": "static", "path": str(static), "sha256": cap_static.sha256},
                    {"procedure": "sweep", "path": str(sweep), "sha256": cap_sweep.sha256}],
    }  # fmt: skip
    return CalibrationFile(nodes, provenance)
