"""Specific force at an accelerometer riding a spinning disc on a moving rigid body.

Body frame B with origin O at the IMU centre. The disc spins about the body
axis n (unit), its centre at c in B. The sensor sits at radius r and disc
angle theta, so its position and motion relative to the body are

    rho   = c + r u,           u = cos(theta) e1 + sin(theta) e2   (radial)
    v_rel = r wd t,            t = -sin(theta) e1 + cos(theta) e2  (tangential)
    a_rel = -r wd^2 u + r wd' t

with wd the disc's rate relative to the body. For a body with specific
force f_O at O, angular rate W and angular acceleration A (all in B), the
specific force at the sensor is the rigid-body transport plus the relative
motion terms:

    f = f_O + A x rho + W x (W x rho) + 2 W x v_rel + a_rel

and the sensor reads f along its sensitive axis
s = cos(tilt) (cos(psi) u + sin(psi) t) + sin(tilt) n, psi its in-plane
mounting angle (0: radial, outward). For W = A = 0, c = 0, psi = tilt = 0
this is the paper's model: f_e1 cos(theta) + f_e2 sin(theta) - r wd^2.
"""

from __future__ import annotations

import numpy as np

# In-plane axes (e1, e2) of the disc spinning about each body axis, cyclic: the
# disc about Z sees X then Y, about X sees Y then Z, about Y sees Z then X.
IN_PLANE = {2: (0, 1), 0: (1, 2), 1: (2, 0)}


def unit(i: int) -> np.ndarray:
    e = np.zeros(3)
    e[i] = 1.0
    return e


def sensor_reading(
    f_o: np.ndarray,
    w: np.ndarray,
    alpha: np.ndarray,
    theta: np.ndarray,
    wd: np.ndarray,
    wd_dot: np.ndarray,
    axis: int,
    radius: float,
    centre: np.ndarray,
    mount_angle: float = 0.0,
    tilt: float = 0.0,
) -> np.ndarray:
    """Specific force along the sensitive axis; all arrays per sample (n,) or (n, 3)."""
    e1, e2, n = unit(IN_PLANE[axis][0]), unit(IN_PLANE[axis][1]), unit(axis)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    u = c * e1 + s * e2
    tg = -s * e1 + c * e2
    rho = centre[None, :] + radius * u
    v_rel = radius * wd[:, None] * tg
    a_rel = -radius * (wd**2)[:, None] * u + radius * wd_dot[:, None] * tg
    f = f_o + np.cross(alpha, rho) + np.cross(w, np.cross(w, rho)) + 2.0 * np.cross(w, v_rel) + a_rel
    sens = np.cos(tilt) * (np.cos(mount_angle) * u + np.sin(mount_angle) * tg) + np.sin(tilt) * n
    return np.einsum("ij,ij->i", f, sens)
