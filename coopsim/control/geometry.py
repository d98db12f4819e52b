"""Angle and differential-drive helpers shared by the control layer.

Conventions (DESIGN.md §11, ROS REP 103): world frame east-north-up, angles counter-clockwise positive,
robot frame x forward / y left. Angles are returned wrapped to (−π, π].
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "wrap_angle",
    "bearing",
    "body_velocity",
    "wheel_speeds",
    "ground_action",
    "rot_x",
    "rot_y",
    "rot_z",
]


_TWO_PI = 2.0 * math.pi


def wrap_angle(a: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap an angle (or array of angles) to the half-open interval (−π, π].

    ``wrap_angle(-π) == π`` and ``wrap_angle(π) == π``; scalars in give floats out.

    A Python or NumPy float takes a plain-float path that gives the same value bit for bit (Python's
    ``%`` on floats is NumPy's ``np.mod``: fmod, then the divisor's sign): the array path costs ~30 us
    a call and the control layer calls this ~200 times a control tick.
    """
    if isinstance(a, float):
        if -math.pi < a <= math.pi:
            return float(a)
        w = (a + math.pi) % _TWO_PI - math.pi
        return float(w + _TWO_PI if w <= -math.pi else w)
    arr = np.asarray(a, dtype=float)
    w = np.mod(arr + math.pi, 2.0 * math.pi) - math.pi  # in [−π, π)
    w = np.where(w <= -math.pi, w + 2.0 * math.pi, w)
    w = np.where((arr > -math.pi) & (arr <= math.pi), arr, w)  # exact for angles already in range
    if w.ndim == 0:
        return float(w)
    return w


def bearing(p: ArrayLike, q: ArrayLike) -> float:
    """World-frame direction (rad, CCW from +x/east) of the vector from point ``p`` to point ``q`` (2-D)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    return float(math.atan2(q[1] - p[1], q[0] - p[0]))


def body_velocity(omega_l: float, omega_r: float, r_w: float = 0.10, d: float = 0.40) -> tuple[float, float]:
    """Wheel angular velocities → (V, Ω) of the robot body, (B.1)-(B.2).

    V = r_w/2·(Ω_L + Ω_R) (B.1). For Ω we use the REP 103 sign (counter-clockwise positive, z up):
    Ω = r_w/d·(Ω_R − Ω_L). The thesis prints (B.2) as r_w/d·(Ω_L − Ω_R), i.e. a clockwise-positive
    turn rate; the two differ only by sign.
    """
    v = 0.5 * r_w * (omega_l + omega_r)
    omega = r_w / d * (omega_r - omega_l)
    return v, omega


def wheel_speeds(v: float, omega: float, r_w: float = 0.10, d: float = 0.40) -> tuple[float, float]:
    """Inverse of :func:`body_velocity`: (V, Ω) (REP 103, CCW positive) → (Ω_L, Ω_R) in rad/s."""
    omega_l = (v - 0.5 * d * omega) / r_w
    omega_r = (v + 0.5 * d * omega) / r_w
    return omega_l, omega_r


def ground_action(
    v: float, omega: float, v_max: float = 1.0, omega_max: float = math.radians(120.0)
) -> np.ndarray:
    """(V, Ω) → the ATRV-Jr's normalised action [V/v_max, Ω/Ω_max] clipped to [-1, 1] (float32), matching
    ``coopsim.world.specs.ACTION_SPECS["atrv_jr"]`` (names ("V", "Omega"), REP 103 Ω)."""
    a = np.array([v / v_max, omega / omega_max], dtype=np.float64)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def rot_z(a: float) -> np.ndarray:
    """Rotation matrix about z by ``a`` rad (counter-clockwise seen from above)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    """Rotation matrix about y by ``a`` rad."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    """Rotation matrix about x by ``a`` rad."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
