"""Blimp guidance (appendix A, DESIGN.md §2/§5): altitude hold, go-to-point with the behaviour law in the
horizontal plane, a lawn-mower coverage pattern for the mapping phase, and formation following of the
ground robot (acting as a communication relay).

Actions are the blimp's normalised action vector ``[forward, yaw, vertical] ∈ [-1, 1]³`` (see
coopsim.world.specs.ACTION_SPECS["blimp"]): forward = mean thrust of the two side thrusters, yaw =
their differential (+ turns counter-clockwise, REP 103), vertical = vertical thruster (+ up). The side
thrusters saturate at ±1 each (left = f − y, right = f + y), so we give yaw priority and limit
``|forward| ≤ 1 − |yaw|``; otherwise a turn at cruise would be clipped unevenly.

Horizontal law: the desired heading θ_d is the bearing to the target point; θ_e = θ_d − θ (4.27) and
the behaviour law (4.28)-(4.34) (with optional ranges for obstacles, e.g. a forward sonar) gives a
desired yaw rate ω_d = −f_w·Ω_max (REP 103). A yaw-rate loop turns ω_d into the yaw action
(feed-forward ω_d/Ω_max plus a proportional term on the measured gyro rate, when given). Forward
thrust is the cruise value, reduced by cos θ_e (no thrust while pointing away) and ramped down inside
``arrive_radius``, with braking on the forward speed there. Inside ``accept_radius`` the heading is
held (the bearing of a point under the blimp is meaningless).

Altitude hold: PID on the (barometric, filtered) altitude with derivative on the measured vertical
speed and a conditional-integration anti-windup; ``trim`` is a feed-forward for the blimp's
heaviness (the integral learns what the trim misses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsim.control.behaviors import BehaviorConfig, behavior_terms
from coopsim.control.geometry import bearing, wrap_angle

__all__ = [
    "AltitudeHoldConfig",
    "AltitudeHold",
    "BlimpGuidanceConfig",
    "BlimpGuidance",
    "FormationConfig",
    "formation_target",
    "camera_swath",
    "lawnmower",
    "CoveragePlanner",
]


# --------------------------------------------------------------------------------------------- altitude
@dataclass(frozen=True)
class AltitudeHoldConfig:
    """PID altitude hold → vertical action. kp (1/m), kd (s/m), ki (1/(m·s)), i_max: clamp of the
    integral term (action units), trim: feed-forward vertical action."""

    kp: float = 0.4
    kd: float = 1.5
    ki: float = 0.05
    i_max: float = 0.5
    trim: float = 0.0


class AltitudeHold:
    """PID on altitude with derivative on the measured vertical speed (no derivative kick)."""

    def __init__(self, config: AltitudeHoldConfig | None = None) -> None:
        self.config = config if config is not None else AltitudeHoldConfig()
        self.integral = 0.0  # in action units

    def reset(self) -> None:
        self.integral = 0.0

    def command(self, z: float, vz: float, z_ref: float, dt: float) -> float:
        """Vertical action in [-1, 1] for altitude z (m), vertical speed vz (m/s) and reference z_ref."""
        c = self.config
        e = float(z_ref) - float(z)
        u_pd = c.trim + c.kp * e - c.kd * float(vz)
        u = u_pd + self.integral
        # conditional integration: do not wind up while saturated in the direction of the error
        if not ((u >= 1.0 and e > 0) or (u <= -1.0 and e < 0)):
            self.integral = float(np.clip(self.integral + c.ki * e * dt, -c.i_max, c.i_max))
        return float(np.clip(u_pd + self.integral, -1.0, 1.0))


# ----------------------------------------------------------------------------------------- horizontal
def _blimp_behavior() -> BehaviorConfig:
    return BehaviorConfig(k0=1.0, omega_max=0.3, V=1.0, slow_down=False, k3=1.0, k4=6.0)


@dataclass(frozen=True)
class BlimpGuidanceConfig:
    """Go-to-point and station keeping.

    behavior: the planar behaviour law (Ω_max = achievable yaw rate, rad/s; V unused).
    yaw_ff: feed-forward yaw action at ω_d = Ω_max; yaw_kp: action per rad/s of yaw-rate error.
    cruise: forward action in transit; arrive_radius (m): ramp-down distance; accept_radius (m): the
    target is reached; brake_kd: forward action per m/s of forward speed inside arrive_radius.
    altitude: the altitude-hold PID.
    """

    behavior: BehaviorConfig = field(default_factory=_blimp_behavior)
    yaw_ff: float = 0.8
    yaw_kp: float = 2.0
    cruise: float = 0.6
    arrive_radius: float = 8.0
    accept_radius: float = 2.0
    brake_kd: float = 0.5
    altitude: AltitudeHoldConfig = field(default_factory=AltitudeHoldConfig)


class BlimpGuidance:
    """Stateful guidance for one blimp (the altitude integral is the only state)."""

    def __init__(self, config: BlimpGuidanceConfig | None = None) -> None:
        self.config = config if config is not None else BlimpGuidanceConfig()
        self.alt = AltitudeHold(self.config.altitude)

    def reset(self) -> None:
        self.alt.reset()

    def go_to(
        self,
        pose: ArrayLike,
        z: float,
        vz: float,
        target_xy: ArrayLike,
        target_z: float,
        dt: float,
        yaw_rate: float | None = None,
        v_forward: float | None = None,
        ranges: ArrayLike | None = None,
        angles: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Action [forward, yaw, vertical] driving the blimp at planar ``pose`` = (x, y, θ) and altitude
        ``z`` (vertical speed ``vz``) toward ``target_xy`` at altitude ``target_z``.

        yaw_rate: gyro yaw rate (rad/s, CCW) for the rate loop; v_forward: forward ground/air speed
        (m/s) for braking; ranges/angles: optional obstacle returns in the body frame.
        """
        c = self.config
        x, y, th = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
        tgt = np.asarray(target_xy, dtype=float).reshape(2)
        d = float(math.hypot(tgt[0] - x, tgt[1] - y))
        theta_e = 0.0 if d < c.accept_radius else float(wrap_angle(bearing((x, y), tgt) - th))
        terms = behavior_terms(theta_e, ranges, angles, c.behavior)
        w_d = terms.omega  # desired yaw rate, REP 103
        yaw = c.yaw_ff * w_d / c.behavior.omega_max
        if yaw_rate is not None:
            yaw += c.yaw_kp * (w_d - float(yaw_rate))
        yaw = float(np.clip(yaw, -1.0, 1.0))
        fwd = c.cruise * max(0.0, math.cos(theta_e)) * min(1.0, d / c.arrive_radius)
        if v_forward is not None and d < c.arrive_radius:
            fwd -= c.brake_kd * float(v_forward)
        lim = 1.0 - abs(yaw)
        fwd = float(np.clip(fwd, -lim, lim))
        vert = self.alt.command(z, vz, target_z, dt)
        return np.array([fwd, yaw, vert])

    def follow(
        self,
        pose: ArrayLike,
        z: float,
        vz: float,
        robot_pose: ArrayLike,
        dt: float,
        formation: FormationConfig | None = None,
        robot_z: float = 0.0,
        base_xy: ArrayLike | None = None,
        yaw_rate: float | None = None,
        v_forward: float | None = None,
    ) -> NDArray[np.float64]:
        """Formation following: :meth:`go_to` toward :func:`formation_target` of the ground robot."""
        f = formation if formation is not None else FormationConfig()
        txy, tz = formation_target(robot_pose, f, robot_z=robot_z, base_xy=base_xy)
        return self.go_to(pose, z, vz, txy, tz, dt, yaw_rate=yaw_rate, v_forward=v_forward)


# ------------------------------------------------------------------------------------------ formation
@dataclass(frozen=True)
class FormationConfig:
    """Where the blimp flies relative to the ground robot it follows.

    offset_xy: (m) in the robot's frame (x forward, y left): default 6 m behind. altitude_above (m):
    height over the robot. relay_weight ∈ [0, 1]: slide the planar target toward the base station
    (0 = pure offset, 1 = ``relay_distance`` m from the robot on the robot→base line), which keeps both
    relay links short when the robot drives away from the base.
    """

    offset_xy: tuple[float, float] = (-6.0, 0.0)
    altitude_above: float = 15.0
    relay_weight: float = 0.0
    relay_distance: float = 10.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.relay_weight <= 1.0:
            raise ValueError("FormationConfig.relay_weight must be in [0, 1]")


def formation_target(
    robot_pose: ArrayLike,
    config: FormationConfig | None = None,
    robot_z: float = 0.0,
    base_xy: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], float]:
    """Planar target (2,) and altitude for the blimp following a robot at ``robot_pose`` = (x, y, θ)."""
    c = config if config is not None else FormationConfig()
    x, y, th = (float(v) for v in np.asarray(robot_pose, dtype=float).reshape(3))
    ox, oy = c.offset_xy
    p = np.array([x + ox * math.cos(th) - oy * math.sin(th), y + ox * math.sin(th) + oy * math.cos(th)])
    if base_xy is not None and c.relay_weight > 0:
        b = np.asarray(base_xy, dtype=float).reshape(-1)[:2]
        u = b - np.array([x, y])
        n = float(np.linalg.norm(u))
        if n > 1e-9:
            q = np.array([x, y]) + u / n * min(c.relay_distance, n)
            p = (1.0 - c.relay_weight) * p + c.relay_weight * q
    return p, float(robot_z) + c.altitude_above


# ------------------------------------------------------------------------------------------- coverage
def camera_swath(altitude_agl: float, fov: float, overlap: float = 0.2) -> float:
    """Ground swath (m) between adjacent lanes for a downward camera of full field of view ``fov`` (rad)
    at ``altitude_agl`` (m): footprint width 2·h·tan(fov/2), reduced by the side ``overlap`` (0..1)."""
    if altitude_agl <= 0 or not 0 < fov < math.pi or not 0 <= overlap < 1:
        raise ValueError("camera_swath: need altitude > 0, 0 < fov < π, 0 <= overlap < 1")
    return 2.0 * altitude_agl * math.tan(0.5 * fov) * (1.0 - overlap)


def lawnmower(
    xmin: float,
    ymin: float,
    xmax: float,
    ymax: float,
    swath: float,
    margin: float = 0.0,
    along: str = "auto",
) -> NDArray[np.float64]:
    """Boustrophedon waypoints (N, 2) covering the rectangle shrunk by ``margin``.

    Lanes run along x (``along="x"``), along y, or along the longer side (``"auto"``, fewer turns). With
    n = ceil(width / swath) lanes at equal spacing width/n ≤ swath, lane centres sit half a spacing from
    the edges, so every point of the rectangle is within swath/2 of a lane. Each lane is two waypoints
    (its ends); consecutive lanes alternate direction.
    """
    if swath <= 0:
        raise ValueError("lawnmower: swath must be > 0")
    x0, y0, x1, y1 = xmin + margin, ymin + margin, xmax - margin, ymax - margin
    if x1 <= x0 or y1 <= y0:
        raise ValueError("lawnmower: empty rectangle after the margin")
    if along == "auto":
        along = "x" if (x1 - x0) >= (y1 - y0) else "y"
    if along not in ("x", "y"):
        raise ValueError(f"lawnmower: along must be 'x', 'y' or 'auto', got {along!r}")
    lo, hi, a0, a1 = (y0, y1, x0, x1) if along == "x" else (x0, x1, y0, y1)
    width = hi - lo
    n = max(1, math.ceil(width / swath - 1e-9))
    spacing = width / n
    pts: list[tuple[float, float]] = []
    for i in range(n):
        c = lo + (i + 0.5) * spacing
        ends = (a0, a1) if i % 2 == 0 else (a1, a0)
        for a in ends:
            pts.append((a, c) if along == "x" else (c, a))
    return np.array(pts, dtype=float)


class CoveragePlanner:
    """Walks through coverage waypoints: :meth:`target` returns the current one and advances when the
    blimp is within ``accept_radius`` of it; None once the pattern is finished."""

    def __init__(self, waypoints: ArrayLike, accept_radius: float = 3.0) -> None:
        self.waypoints = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if len(self.waypoints) == 0:
            raise ValueError("CoveragePlanner: no waypoints")
        self.accept_radius = float(accept_radius)
        self.index = 0

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    @property
    def progress(self) -> float:
        """Fraction of waypoints reached, in [0, 1]."""
        return self.index / len(self.waypoints)

    def target(self, xy: ArrayLike) -> NDArray[np.float64] | None:
        p = np.asarray(xy, dtype=float).reshape(-1)[:2]
        while not self.done and np.linalg.norm(self.waypoints[self.index] - p) <= self.accept_radius:
            self.index += 1
        return None if self.done else self.waypoints[self.index].copy()
