"""A serial adapter that vanishes and comes back: reported, survived, the gap shown."""

import numpy as np

from rig.capture import CaptureReader, CaptureWriter, Kind
from rig.emulator.config import default_rig
from rig.emulator.motion import Static
from rig.emulator.pty_link import PtyEmulator
from rig.emulator.rig import EmulatedRig
from rig.host import Session
from rig.pipeline import Pipeline
from rig.transport.serial_link import SerialLink


def test_port_vanishes_and_comes_back(tmp_path):
    path = str(tmp_path / "ttyRIG0")  # a stable name, like /dev/serial/by-id/...
    rig = EmulatedRig(default_rig(), Static(), seed=4, record_truth=False)
    emu = PtyEmulator(rig, link=path).start()
    pipeline = Pipeline()
    cap = CaptureWriter(tmp_path / "c.rigcap", {})
    session = Session(SerialLink(path), pipeline, cap, t0=emu.t0, status_line=False,
                      reopen=lambda: SerialLink(path))  # fmt: skip
    session.start_streaming()
    session.run(2.5)
    emu.unplug()
    t_gap = session.now()
    session.run(1.0)
    emu.replug()
    session.run(3.0)
    emu.close()
    cap.close()
    pipeline.finish()
    assert emu.error is None
    assert [e.what for e in session.events] == ["lost", "back"]
    assert session.events[1].t - session.events[0].t < 2.0
    s = pipeline.summary()
    # The nodes ran on while unheard: their sample index jumped by about that time.
    for n in s["nodes"].values():
        assert 3000 < n["samples_lost"] < 4000 * 2.0, n
    est = pipeline.estimates()
    gap = (est.t > t_gap + 0.1) & (est.t < session.events[1].t - 0.1)
    assert gap.any() and not est.valid[gap].any()  # no estimate claims the gap
    after = est.t > session.events[1].t + 0.5
    assert after.sum() > 100 and est.valid[after].mean() > 0.95
    events = [r for r in CaptureReader(tmp_path / "c.rigcap") if r.kind == Kind.EVENT]
    assert [e.payload.count(b"link_lost") + 2 * e.payload.count(b"link_back") for e in events] == [1, 2]
    assert np.isfinite(est.f[after]).all()
