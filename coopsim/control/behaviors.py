"""Attractive/repulsive behaviours that turn a desired heading into (V, Ω), (4.27)-(4.34).

The thesis (after Bicho [21]) drives the robot with a constant translation speed V and an angular
velocity from two blended behaviours:

* attractive, toward the desired heading θ_d:      f_a(θ_e) = −sin(k0·θ_e),  θ_e = θ_d − θ     (4.27)-(4.28)
* repulsive, away from the nearest obstacle:        f_r(θ_o) = k1·θ_o·exp(−k2·θ_o²)                  (4.30)
  with k1 = sqrt(2·k2·e), so that max |f_r| = 1, reached at |θ_o| = 1/sqrt(2·k2)
* blend on the obstacle distance d_o:               g(d_o) = 1/2 + arctan(k3·(d_o − k4))/π           (4.32)
                                                     f_w = f_a(θ_e)·g(d_o) + f_r(θ_o)·(1 − g(d_o))     (4.33)
* angular velocity                                   Ω = f_w·Ω_max                                      (4.34)

Sign convention. With these signs, f_w·Ω_max is a *clockwise-positive* turn rate: a positive θ_e (goal
to the left of the robot) gives a negative f_a, which must turn the robot left; an obstacle to the left
(θ_o > 0) gives f_r > 0, which must turn it right. This is the convention of (B.2) as printed
(Ω = r_w/d·(Ω_L − Ω_R)). Everything else in coopsim is REP 103 (counter-clockwise positive), so the
returned angular velocity is::

    ω = −f_w(d_o, θ_o, θ_e)·Ω_max            (REP 103, CCW positive)

with θ_e = wrap(θ_d − θ) and θ_o the bearing of the nearest obstacle point in the robot frame
(CCW positive, 0 straight ahead), both in (−π, π]. The tests check this against unicycle kinematics.

Additions to the thesis (all documented, all switchable):

* ``saturate_attractive``: the text asks for Ω = Ω_max when the heading error exceeds 90°, but
  −sin(k0·θ_e) falls back to 0 as |k0·θ_e| → π; we hold f_a = −sign(θ_e) once |k0·θ_e| > π/2.
* ``slow_down``: V is constant in the thesis; we ramp it from V (front clearance ≥ d_slow) to 0
  (front clearance ≤ d_stop, turn in place) using the closest return inside ±front_half_angle.
* tie-break: f_r has a repulsive *equilibrium* at θ_o = 0; an obstacle dead ahead (|θ_o| < tie_angle)
  is treated as lying slightly toward the side with *less* free space (mean clipped range of the left
  vs the right returns), so the robot turns toward the open side instead of stalling. (Choosing the
  goal side instead is unstable: the goal side flips as soon as the robot starts turning.)
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from coopsim.control.geometry import wrap_angle
from coopsim.control.tilt import TiltGuard

log = logging.getLogger(__name__)

__all__ = [
    "BehaviorConfig",
    "BehaviorTerms",
    "attractive",
    "repulsive",
    "blend",
    "nearest_obstacle",
    "behavior_terms",
    "behavior_command",
    "DetourConfig",
    "BehaviorController",
]


@dataclass(frozen=True)
class BehaviorConfig:
    """Behaviour parameters with the thesis's names (4.28)-(4.34). SI units, radians.

    k0: slope of the attractive sine (4.28). k2: repulsive width (4.30), peak at 1/sqrt(2·k2);
    k1 is derived, see :attr:`k1`. k3 (1/m), k4 (m): blend slope and half-weight distance (4.32).
    omega_max: Ω_max (rad/s) (4.34). V: translation speed (m/s).
    min_range / max_range: range readings outside [min_range, max_range) are "no return".
    obstacle_fov: only returns with |angle| ≤ obstacle_fov take part (default: all).
    slow_down, d_stop, d_slow, front_half_angle: the speed ramp (not in the thesis, see module doc).
    tie_angle: the dead-ahead tie-break (rad).
    """

    k0: float = 1.0
    k2: float = 2.0
    k3: float = 2.0
    k4: float = 1.5
    omega_max: float = 1.0
    V: float = 0.5
    saturate_attractive: bool = True
    min_range: float = 0.02
    max_range: float = math.inf
    obstacle_fov: float = math.pi
    slow_down: bool = True
    d_stop: float = 0.35
    d_slow: float = 1.2
    front_half_angle: float = math.radians(40.0)
    tie_angle: float = math.radians(1.0)

    def __post_init__(self) -> None:
        if self.k0 <= 0 or self.k2 <= 0 or self.k3 <= 0:
            raise ValueError("BehaviorConfig: k0, k2, k3 must be > 0")
        if self.omega_max <= 0 or self.V < 0:
            raise ValueError("BehaviorConfig: omega_max must be > 0 and V >= 0")
        if self.slow_down and not self.d_slow > self.d_stop >= 0:
            raise ValueError("BehaviorConfig: need d_slow > d_stop >= 0")

    @property
    def k1(self) -> float:
        """Normalisation of f_r (4.30): k1 = sqrt(2·k2·e), so that max |f_r| = 1."""
        return math.sqrt(2.0 * self.k2 * math.e)


def attractive(theta_e: float, k0: float = 1.0, saturate: bool = True) -> float:
    """f_a(θ_e) = −sin(k0·θ_e) (4.28); held at −sign(θ_e) for |k0·θ_e| > π/2 when ``saturate``."""
    th = float(wrap_angle(theta_e))
    if saturate and abs(k0 * th) > 0.5 * math.pi:
        return -math.copysign(1.0, th)
    return -math.sin(k0 * th)


def repulsive(theta_o: float, k2: float = 2.0) -> float:
    """f_r(θ_o) = k1·θ_o·exp(−k2·θ_o²), k1 = sqrt(2·k2·e) (4.30). Odd, max 1 at θ_o = 1/sqrt(2·k2)."""
    th = float(wrap_angle(theta_o))
    return math.sqrt(2.0 * k2 * math.e) * th * math.exp(-k2 * th * th)


def blend(d_o: float, k3: float = 2.0, k4: float = 1.5) -> float:
    """g(d_o) = 1/2 + arctan(k3·(d_o − k4))/π (4.32), the weight of the attractive behaviour in (0, 1)."""
    if math.isinf(d_o):
        return 1.0
    return 0.5 + math.atan(k3 * (d_o - k4)) / math.pi


def _valid(r: np.ndarray, a: np.ndarray, config: BehaviorConfig, half_angle: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r >= config.min_range) & (r < config.max_range) & (np.abs(a) <= half_angle)


def nearest_obstacle(
    ranges: ArrayLike | None, angles: ArrayLike | None, config: BehaviorConfig
) -> tuple[float, float]:
    """(d_o, θ_o) of the closest valid return; (inf, 0) when there is none.

    ``angles`` are beam bearings in the robot frame (rad, CCW positive, 0 ahead); laser and sonar can be
    concatenated. NaN / inf / out-of-[min_range, max_range) readings are ignored.
    """
    if ranges is None or angles is None:
        return math.inf, 0.0
    r = np.asarray(ranges, dtype=float).reshape(-1)
    a = np.asarray(angles, dtype=float).reshape(-1)
    if r.shape != a.shape:
        raise ValueError(f"ranges and angles differ in length: {r.shape} vs {a.shape}")
    a = np.asarray(wrap_angle(a), dtype=float).reshape(-1)
    ok = _valid(r, a, config, config.obstacle_fov)
    if not np.any(ok):
        return math.inf, 0.0
    idx = np.flatnonzero(ok)
    j = idx[np.argmin(r[idx])]
    return float(r[j]), float(a[j])


def _front_clearance(ranges: ArrayLike | None, angles: ArrayLike | None, config: BehaviorConfig) -> float:
    if ranges is None or angles is None:
        return math.inf
    r = np.asarray(ranges, dtype=float).reshape(-1)
    a = np.asarray(wrap_angle(np.asarray(angles, dtype=float)), dtype=float).reshape(-1)
    if r.shape != a.shape:
        raise ValueError(f"ranges and angles differ in length: {r.shape} vs {a.shape}")
    ok = _valid(r, a, config, config.front_half_angle)
    return float(np.min(r[ok])) if np.any(ok) else math.inf


def _left_is_freer(ranges: ArrayLike, angles: ArrayLike, config: BehaviorConfig) -> bool:
    r = np.asarray(ranges, dtype=float).reshape(-1)
    a = np.asarray(wrap_angle(np.asarray(angles, dtype=float)), dtype=float).reshape(-1)
    cap = 4.0 * max(config.k4, config.d_slow)
    with np.errstate(invalid="ignore"):
        rr = np.where(np.isfinite(r) & (r < config.max_range), np.minimum(r, cap), cap)
    left, right = rr[a > config.tie_angle], rr[a < -config.tie_angle]
    lf = float(left.mean()) if left.size else 0.0
    rf = float(right.mean()) if right.size else 0.0
    return lf > rf


@dataclass(frozen=True)
class BehaviorTerms:
    """Everything :func:`behavior_command` computed, for logging and plots."""

    theta_e: float
    d_o: float
    theta_o: float
    f_a: float
    f_r: float
    g: float
    f_w: float
    v: float
    omega: float


def behavior_terms(
    theta_e: float, ranges: ArrayLike | None, angles: ArrayLike | None, config: BehaviorConfig
) -> BehaviorTerms:
    """Compute (4.28)-(4.34) and the speed; see :func:`behavior_command` for the meaning of the inputs."""
    c = config
    th_e = float(wrap_angle(theta_e))
    d_o, th_o = nearest_obstacle(ranges, angles, c)
    if math.isfinite(d_o) and abs(th_o) < c.tie_angle:
        # repulsive equilibrium dead ahead: put the obstacle on the more cluttered side (turn to the open one)
        th_o = -c.tie_angle if _left_is_freer(ranges, angles, c) else c.tie_angle
    f_a = attractive(th_e, c.k0, c.saturate_attractive)
    f_r = repulsive(th_o, c.k2) if math.isfinite(d_o) else 0.0
    g = blend(d_o, c.k3, c.k4)
    f_w = f_a * g + f_r * (1.0 - g)  # (4.33)
    omega = -f_w * c.omega_max  # (4.34), converted to REP 103 (CCW positive)
    v = c.V
    if c.slow_down:
        d_front = _front_clearance(ranges, angles, c)
        v = c.V * min(1.0, max(0.0, (d_front - c.d_stop) / (c.d_slow - c.d_stop)))
    return BehaviorTerms(th_e, d_o, th_o, f_a, f_r, g, f_w, v, omega)


def behavior_command(
    theta_e: float,
    ranges: ArrayLike | None = None,
    angles: ArrayLike | None = None,
    config: BehaviorConfig | None = None,
) -> tuple[float, float]:
    """(V, Ω) from the heading error and the range returns, (4.27)-(4.34).

    theta_e: θ_e = θ_d − θ (4.27), rad (wrapped internally): θ_d is θ_ij of the link being followed, or
    the bearing to a target point (e.g. a state's GPS mean) when θ_ij is not learned yet.
    ranges, angles: range returns (m) and their robot-frame bearings (rad, CCW positive); None = no sensor.
    Returns V (m/s) and Ω (rad/s, REP 103: counter-clockwise positive).
    """
    t = behavior_terms(theta_e, ranges, angles, config if config is not None else BehaviorConfig())
    return t.v, t.omega


# ------------------------------------------------------------------------------------ stall escape
@dataclass(frozen=True)
class DetourConfig:
    """Stall escape for :class:`BehaviorController` (not in the thesis).

    stall_frac, stall_time_s: "stalled" = V below stall_frac·V for stall_time_s seconds near an
    obstacle. detour_min_s / detour_max_s: a detour lasts at least / at most this long.
    clear_half_angle (rad), clear_distance (m): the detour ends when the returns within
    ±clear_half_angle of the goal direction are all farther than clear_distance.
    """

    stall_frac: float = 0.2
    stall_time_s: float = 3.0
    detour_min_s: float = 4.0
    detour_max_s: float = 40.0
    clear_half_angle: float = math.radians(20.0)
    clear_distance: float = 3.0


class BehaviorController:
    """The behaviour law plus a stall escape: a wide obstacle squarely across θ_d is a local minimum of
    (4.33) — f_a and f_r cancel and V drops to 0 in front of it, as with any potential-field method.
    When that lasts ``stall_time_s``, the controller follows the obstacle's boundary (heading error
    θ_o ± 90°, on the freer side, kept for the whole detour and flipped on the next stall after a
    timeout) until the goal direction is clear, then hands back to the plain law.

    With the IMU roll/pitch and the heading (``step(..., rpy=, heading=)``) a
    :class:`~coopsim.control.tilt.TiltGuard` (``tilt``, shared with the robot's explorer, or a default
    one) keeps θ_d near the fall line on slopes and raised ground and backs away from side edges.
    """

    def __init__(
        self,
        config: BehaviorConfig | None = None,
        detour: DetourConfig | None = None,
        tilt: TiltGuard | None = None,
    ) -> None:
        self.config = config if config is not None else BehaviorConfig()
        self.detour = detour if detour is not None else DetourConfig()
        self.tilt = tilt if tilt is not None else TiltGuard()
        self.mode = "law"
        self._stalled = 0.0
        self._t_detour = 0.0
        self._side = 0.0  # +1: boundary on the right (turn left), -1: on the left
        self.n_detours = 0

    def reset(self) -> None:
        self.mode, self._stalled, self._t_detour, self._side = "law", 0.0, 0.0, 0.0

    def _goal_clear(self, theta_e: float, ranges: ArrayLike, angles: ArrayLike) -> bool:
        r = np.asarray(ranges, dtype=float).reshape(-1)
        a = np.asarray(wrap_angle(np.asarray(angles, dtype=float)), dtype=float).reshape(-1)
        near = np.abs(np.asarray(wrap_angle(a - theta_e))) <= self.detour.clear_half_angle
        if not np.any(near):
            return False  # the goal direction is outside the sensor's field: not known to be clear
        with np.errstate(invalid="ignore"):
            hit = np.isfinite(r) & (r >= self.config.min_range) & (r < self.config.max_range)
        return bool(np.all(~hit[near] | (r[near] > self.detour.clear_distance)))

    def step(
        self,
        theta_e: float,
        ranges: ArrayLike | None,
        angles: ArrayLike | None,
        dt: float,
        rpy: ArrayLike | None = None,
        heading: float | None = None,
    ) -> tuple[float, float]:
        """(V, Ω) like :func:`behavior_command`, with the stall escape; ``dt`` is the tick (s).

        rpy: IMU (roll, pitch[, yaw]) in rad and heading: the world heading estimate θ (rad), both for
        the tilt guard (θ_d = θ + θ_e is what it constrains); without rpy there is no guard.
        """
        if rpy is None:
            return self._law(theta_e, ranges, angles, dt)
        if heading is None:
            raise ValueError("BehaviorController.step: the tilt guard needs heading= with rpy=")
        th = float(heading)
        return self.tilt.apply(
            rpy,
            th,
            th + float(theta_e),
            dt,
            lambda theta_d: self._law(float(wrap_angle(theta_d - th)), ranges, angles, dt),
        )

    def _law(
        self, theta_e: float, ranges: ArrayLike | None, angles: ArrayLike | None, dt: float
    ) -> tuple[float, float]:
        c, dc = self.config, self.detour
        th_e = float(wrap_angle(theta_e))
        if self.mode == "detour" and ranges is not None and angles is not None:
            self._t_detour += dt
            d_o, th_o = nearest_obstacle(ranges, angles, c)
            done = self._t_detour >= dc.detour_max_s or not math.isfinite(d_o)
            if self._t_detour >= dc.detour_min_s and self._goal_clear(th_e, ranges, angles):
                done = True
            if not done:
                # follow the boundary: keep the nearest point at ∓90° (on the chosen side)
                t = behavior_terms(wrap_angle(th_o + self._side * 0.5 * math.pi), ranges, angles, c)
                return t.v, t.omega
            if self._t_detour >= dc.detour_max_s:
                self._side = -self._side  # next time try the other way round
            self.mode, self._stalled = "law", 0.0
        t = behavior_terms(th_e, ranges, angles, c)
        if ranges is not None and angles is not None and math.isfinite(t.d_o) and t.v < dc.stall_frac * c.V:
            self._stalled += dt
            if self._stalled >= dc.stall_time_s:
                if self._side == 0.0:
                    self._side = 1.0 if _left_is_freer(ranges, angles, c) else -1.0
                self.mode, self._t_detour, self._stalled = "detour", 0.0, 0.0
                self.n_detours += 1
                log.debug("BehaviorController: stalled at d_o=%.2f m, detour side %+.0f", t.d_o, self._side)
        else:
            self._stalled = 0.0
        return t.v, t.omega
