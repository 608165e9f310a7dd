"""Soak (marker `soak`): three discs at full rate through the whole pipeline into rerun.
A short run in CI; a long one by hand: SOAK_SECONDS=600 pytest -m soak tests/test_soak.py.
Memory stays flat (the estimator and the rerun sink hold bounded state), nothing is lost."""

import os

import pytest

from rig.emulator.config import default_rig
from rig.emulator.motion import Static
from rig.emulator.rig import EmulatedRig, UartTiming
from rig.pipeline import Pipeline
from rig.protocol.uart import frame
from rig.viz import RerunSink

pytestmark = pytest.mark.soak


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def test_full_rate_session_memory_is_flat(tmp_path):
    seconds = float(os.environ.get("SOAK_SECONDS", "40"))
    rig = EmulatedRig(default_rig(), Static(), seed=9)
    timing = UartTiming(rig.cfg.baud)
    p = Pipeline(rerun=RerunSink(save=tmp_path / "soak.rrd"), keep_estimates=False)
    rss, t = [], 0.0
    while t < seconds:
        t = round(t + 0.5, 6)
        for em in rig.advance(t):
            w = frame(em.message)
            p.feed_uart(w, timing.arrival(em.t_emit, len(w)))
        rss.append(_rss_mb())
    p.finish()
    s = p.summary()
    assert s["frames_rejected"] == 0 and s["samples_lost"] == 0
    assert s["samples"] > 3 * 4000 * (seconds - 1)
    quarter = len(rss) // 4
    growth = max(rss[quarter:]) - rss[quarter]
    assert growth < 25.0, f"RSS grew {growth:.1f} MB over {seconds * 0.75:.0f} s: {rss[quarter]:.0f} -> {max(rss):.0f}"
