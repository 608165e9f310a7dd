"""Built-in motion scenarios, by name (`rig simulate --scenario NAME`)."""

from __future__ import annotations

import numpy as np

from .motion import G, Motion, Static


class Sway(Motion):
    """A slow roll/pitch sway at rest position: gravity turning in the body frame.

    Attitude roll(t) = A sin(2 pi f1 t), pitch(t) = B sin(2 pi f2 t); the body
    rate is the Euler-angle rate (small angles make this exact enough for a
    skeleton; full kinematics come with the emulator's physics).
    """

    def __init__(self, roll_amp_deg: float = 20.0, pitch_amp_deg: float = 15.0,
                 f_roll: float = 0.11, f_pitch: float = 0.07, t_still: float = 2.0):
        self.a = np.radians(roll_amp_deg)
        self.b = np.radians(pitch_amp_deg)
        self.f1, self.f2, self.t_still = f_roll, f_pitch, t_still

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tm = np.maximum(t - self.t_still, 0.0)  # at rest first: the gyro-free rest calibration
        w1, w2 = 2 * np.pi * self.f1, 2 * np.pi * self.f2
        r, p = self.a * np.sin(w1 * tm), self.b * np.sin(w2 * tm)
        rd = np.where(t > self.t_still, self.a * w1 * np.cos(w1 * tm), 0.0)
        pd = np.where(t > self.t_still, self.b * w2 * np.cos(w2 * tm), 0.0)
        f = G * np.column_stack([-np.sin(p), np.sin(r) * np.cos(p), np.cos(r) * np.cos(p)])
        # Body rate for Z-Y-X Euler angles with zero yaw: wx = rd - yd sin p, wy = pd cos r, wz = -pd sin r
        w = np.column_stack([rd, pd * np.cos(r), -pd * np.sin(r)])
        return f, w


def _static(arg: str) -> Motion:
    if not arg:
        return Static()
    try:
        vals = [float(x) for x in arg.split(",")]
    except ValueError as e:
        raise ValueError(f"static:ROLL,PITCH[,YAW] takes degrees, got {arg!r}") from e
    if not 2 <= len(vals) <= 3:
        raise ValueError(f"static:ROLL,PITCH[,YAW] takes 2 or 3 angles, got {arg!r}")
    return Static(*vals)


SCENARIOS = {
    "static": (_static, "at rest, level; static:ROLL,PITCH[,YAW] (degrees) at any orientation"),
    "tilted": (lambda _: Static(30.0, -20.0, 0.0), "at rest, rolled 30 deg and pitched -20 deg"),
    "sway": (lambda _: Sway(), "2 s at rest, then a slow roll/pitch sway (demo)"),
}


def scenario(name: str) -> Motion:
    base, _, arg = name.partition(":")
    if base not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}")
    return SCENARIOS[base][0](arg)
