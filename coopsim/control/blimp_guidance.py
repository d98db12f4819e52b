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
from collections import deque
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
    "CoverageConfig",
    "CoverageFlight",
    "coverage_lanes",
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


def _lane_axes(
    x0: float, y0: float, x1: float, y1: float, along: str, who: str
) -> tuple[str, tuple[float, float, float, float]]:
    """The lane direction (``"auto"``: along the longer side, fewer turns) and the rectangle as (across
    lo, across hi, along start, along end)."""
    if along == "auto":
        along = "x" if (x1 - x0) >= (y1 - y0) else "y"
    if along not in ("x", "y"):
        raise ValueError(f"{who}: along must be 'x', 'y' or 'auto', got {along!r}")
    return along, ((y0, y1, x0, x1) if along == "x" else (x0, x1, y0, y1))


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
    along, (lo, hi, a0, a1) = _lane_axes(x0, y0, x1, y1, along, "lawnmower")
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


# ------------------------------------------------------------------------- footprint-aware coverage
@dataclass(frozen=True)
class CoverageConfig:
    """Footprint-aware coverage flight (:class:`CoverageFlight`). SI units, radians.

    altitude: flown altitude above the ground (m). fov: the down camera's full horizontal field of view
    (its image width lies across the blimp, along body y, so this is the *across-track* footprint:
    width 2·altitude·tan(fov/2)). overlap: side overlap of adjacent lanes' footprints, 0..1 (lane
    spacing ≤ width·(1 − overlap)). along: lanes along "x", "y" or "auto" (the longer side: fewer turns).
    end_inset: the turns between lanes lie this far inside the site's end edges (m); the first and
    last lanes lie half a lane spacing inside the side edges. None: :meth:`inset` (7.3 m on
    earthquake at 20 m with a 60° camera: lanes 16 m apart).
    arc_points: the turn between two lanes is a half circle of diameter one lane spacing through
    this many waypoints (0: a straight leg from lane end to lane end, a stop-and-turn at both ends).
    sharp_turn: the blimp brakes to ``turn_speed`` only before a waypoint where the path turns by more
    than this.
    lookahead: Δ of the line-of-sight law (m). integral_gain: σ of the integral LOS term (m/s);
    integral_band: the integral runs only on the steady part of a leg — farther than ``lookahead``
    from both ends, heading within 45° of the leg, |cross-track error| below this (m) — so the
    transients of the turns do not wind it up; integral_max: clamp of its lateral offset (m).
    brake_accel: the ground speed along a leg is held under the braking curve
    v_ref = sqrt(turn_speed² + 2·brake_accel·d) at the distance d left to the leg end (m/s²), so the
    blimp arrives at the turn at ``turn_speed`` (m/s); brake_kd: forward action per m/s above v_ref
    (negative thrust brakes); speed_window_s: the ground velocity is the displacement of the pose
    estimate over this window (s). pass_distance: a leg's end is reached when the along-track
    distance left is below this (m): waypoints are accepted when passed along the leg,
    not when the blimp comes within a radius of them; pass_radius: a waypoint is also reached within
    this distance (m) of it (a short leg, such as the first, flown slowly in a cross wind);
    turn_drift_s: a leg flown downwind ends earlier by the wind along it times this (s), the drift of
    the slow turn that follows.
    """

    altitude: float = 20.0
    fov: float = math.radians(60.0)
    overlap: float = 0.15
    along: str = "auto"
    end_inset: float | None = None
    arc_points: int = 0
    sharp_turn: float = math.radians(50.0)
    lookahead: float = 15.0
    integral_gain: float = 1.0
    integral_band: float = 3.0
    integral_max: float = 8.0
    brake_accel: float = 0.2
    turn_speed: float = 0.5
    brake_kd: float = 2.0
    speed_window_s: float = 2.0
    pass_distance: float = 0.5
    pass_radius: float = 2.0
    turn_drift_s: float = 8.0

    def __post_init__(self) -> None:
        if self.altitude <= 0 or not 0 < self.fov < math.pi or not 0 <= self.overlap < 1:
            raise ValueError("CoverageConfig: need altitude > 0, 0 < fov < π, 0 <= overlap < 1")
        if self.along not in ("x", "y", "auto"):
            raise ValueError(f"CoverageConfig.along must be 'x', 'y' or 'auto', got {self.along!r}")
        if (
            (self.end_inset is not None and self.end_inset < 0)
            or self.lookahead <= 0
            or self.brake_accel <= 0
            or self.speed_window_s <= 0
        ):
            raise ValueError(
                "CoverageConfig: need end_inset >= 0, lookahead, brake_accel, speed_window_s > 0"
            )
        if self.integral_gain < 0 or self.integral_max < 0 or self.turn_speed < 0 or self.brake_kd < 0:
            raise ValueError("CoverageConfig: integral_gain, integral_max, turn_speed, brake_kd >= 0")

    @property
    def footprint_width(self) -> float:
        """Across-track width (m) of the camera footprint at ``altitude`` on flat ground."""
        return 2.0 * self.altitude * math.tan(0.5 * self.fov)

    def inset(self, lane_spacing: float | None = None) -> float:
        """The lane ends' distance from the site's end edges (m): ``end_inset``, or the largest inset
        that keeps the site's corners within the footprint's half-width h of the pattern's corners
        with 1 m to spare, sqrt(h² − (s/2)²) − 1 for the lane spacing s (default: ``spacing``),
        at least 2 m."""
        if self.end_inset is not None:
            return self.end_inset
        h = 0.5 * self.footprint_width
        s = 0.5 * (self.spacing if lane_spacing is None else lane_spacing)
        return float(max(2.0, math.sqrt(max(0.0, h * h - s * s)) - 1.0))

    @property
    def spacing(self) -> float:
        """Largest lane spacing (m): the footprint width less the overlap (:func:`camera_swath`)."""
        return camera_swath(self.altitude, self.fov, self.overlap)


def coverage_lanes(
    bounds: tuple[float, float, float, float],
    spacing: float,
    end_inset: float = 0.0,
    along: str = "auto",
    start_xy: ArrayLike | None = None,
    arc_points: int = 0,
) -> NDArray[np.float64]:
    """Boustrophedon waypoints (N, 2) over the rectangle ``bounds`` = (xmin, ymin, xmax, ymax).

    n = ceil(width / spacing) lanes at the equal spacing s = width/n ≤ ``spacing``, the first and last
    half a spacing inside the side edges (every point is within s/2 across-track of a lane); each lane
    runs between ``end_inset`` from the two end edges, so the whole pattern, turns included, lies
    inside the rectangle. Of the four ways to fly it (first lane at either side, either direction) the
    one starting nearest ``start_xy`` is returned. With ``arc_points`` > 0 two consecutive lanes are
    joined by a half circle of diameter s (``arc_points`` points between the lane ends) bulging
    outward: the lanes then end ``end_inset`` + s/2 from the end edges, the arcs ``end_inset`` from them.
    """
    x0, y0, x1, y1 = (float(v) for v in bounds)
    if spacing <= 0:
        raise ValueError("coverage_lanes: spacing must be > 0")
    along, (lo, hi, a0, a1) = _lane_axes(x0, y0, x1, y1, along, "coverage_lanes")
    if hi <= lo or a1 - a0 <= 2.0 * end_inset:
        raise ValueError(
            f"coverage_lanes: site {x1 - x0:g} x {y1 - y0:g} m too small for end_inset {end_inset:g} m"
        )
    n = max(1, math.ceil((hi - lo) / spacing - 1e-9))
    s = (hi - lo) / n
    inset = end_inset + (0.5 * s if arc_points > 0 and n > 1 else 0.0)
    if a1 - a0 <= 2.0 * inset:
        raise ValueError(f"coverage_lanes: site too short for lane ends {inset:g} m inside its edges")
    e0, e1 = a0 + inset, a1 - inset
    best: NDArray[np.float64] | None = None
    for reverse_lanes in (False, True):
        for flip in (False, True):
            pts = []
            order = list(reversed(range(n)) if reverse_lanes else range(n))
            for k, i in enumerate(order):
                c = lo + (i + 0.5) * s
                ends = (e0, e1) if (k % 2 == 0) != flip else (e1, e0)
                for a in ends:
                    pts.append((a, c) if along == "x" else (c, a))
                if arc_points > 0 and k + 1 < len(order):
                    # half circle from this lane's end to the next lane's start, outward
                    c_next = lo + (order[k + 1] + 0.5) * s
                    mid, out = 0.5 * (c + c_next), 1.0 if ends[1] > ends[0] else -1.0
                    for j in range(1, arc_points + 1):
                        phi = math.pi * j / (arc_points + 1)
                        a = ends[1] + out * 0.5 * s * math.sin(phi)
                        cc = mid + (c - mid) * math.cos(phi)
                        pts.append((a, cc) if along == "x" else (cc, a))
            arr = np.array(pts, dtype=float)
            if best is None or (
                start_xy is not None
                and np.linalg.norm(arr[0] - np.asarray(start_xy, float)[:2])
                < np.linalg.norm(best[0] - np.asarray(start_xy, float)[:2]) - 1e-9
            ):
                best = arr
    assert best is not None
    return best


def _lane_starts(w: NDArray[np.float64]) -> list[int]:
    """Indices of the waypoints that start a lane (a segment parallel to the first one)."""
    u = (w[1] - w[0]) / np.linalg.norm(w[1] - w[0])
    out = []
    for i in range(len(w) - 1):
        d = w[i + 1] - w[i]
        n = float(np.linalg.norm(d))
        if n > 1e-9 and abs(float(np.cross(u, d / n))) < 1e-6:
            out.append(i)
    return out


class CoverageFlight:
    """Flies :func:`coverage_lanes` over a site with the down camera's footprint, tracking each leg's
    LINE rather than chasing its end point.

    Legs: from the blimp's position at the first :meth:`step` to the first waypoint, then waypoint to
    waypoint. On a leg from P0 to P1 (unit direction t, left normal n) the blimp at p has along-track
    s = (p − P0)·t and cross-track error y_e = (p − P0)·n. Heading law: integral line-of-sight (ILOS,
    Børhaug, Pavlov & Pettersen 2008), θ_d = γ − atan((y_e + y_i)/Δ) with γ the leg's direction,
    Δ = ``lookahead`` and ẏ_i = σ·Δ·y_e / ((y_e + y_i)² + Δ²): the integral y_i learns the side-slip
    that a cross wind causes, so the blimp crabs into the wind and the track stays on the lane. It is
    given to :meth:`BlimpGuidance.go_to` as the point at s + Δ along the leg, −y_i across it (the
    bearing to that point is θ_d), so the same behaviour law (4.28)-(4.34) and altitude hold fly it.
    The integral is kept as a world-frame vector (its component across each leg is y_i), so what one
    lane learned about the wind serves the next lane flown the other way. The wind ALONG the lanes
    (which the lanes cannot feel as side-slip, but the short legs between them do) is half the
    difference of the mean ground speeds of the lanes flown each way, their mean the airspeed u; the
    short legs lead by the crab angle β = asin(w·n/u) from the start instead of waiting for the
    integral.
    A leg is done when the blimp has passed its end along the leg (s ≥ L − ``pass_distance``). Before
    each leg end the blimp brakes along a constant-deceleration curve to ``turn_speed`` (reverse
    thrust when needed: it coasts far on its low drag, and a tail wind adds to that), so the turn to
    the next leg is tight and stays inside the site.
    """

    def __init__(
        self,
        bounds: tuple[float, float, float, float],
        config: CoverageConfig | None = None,
        start_xy: ArrayLike | None = None,
        guidance: BlimpGuidance | BlimpGuidanceConfig | None = None,
    ) -> None:
        """``bounds``: the site rectangle (xmin, ymin, xmax, ymax); ``start_xy``: where the blimp starts
        (the pattern starts at the lane end nearest to it); ``guidance``: the blimp's guidance (its
        altitude integral is shared) or its config."""
        self.config = c = config if config is not None else CoverageConfig()
        self.bounds = tuple(float(v) for v in bounds)
        x0, y0, x1, y1 = self.bounds
        along = c.along if c.along != "auto" else ("x" if x1 - x0 >= y1 - y0 else "y")
        width = (y1 - y0) if along == "x" else (x1 - x0)
        s_lane = width / max(1, math.ceil(width / c.spacing - 1e-9))
        self.waypoints = coverage_lanes(
            self.bounds, c.spacing, c.inset(s_lane), along, start_xy, arc_points=c.arc_points
        )
        if isinstance(guidance, BlimpGuidance):
            self.guidance = guidance
        else:
            self.guidance = BlimpGuidance(guidance)
        self.leg = -1  # -1: not started; k: flying to waypoints[k]
        self._p0: NDArray[np.float64] | None = None
        self.integral = np.zeros(2)  # world-frame ILOS integral (m)
        self.cross_track = 0.0
        self.along_track = 0.0
        self.velocity = np.zeros(2)  # ground velocity estimate (m/s)
        self._track: deque[tuple[float, NDArray[np.float64]]] = deque()
        self._t = 0.0
        self._turning = False
        d0 = self.waypoints[1] - self.waypoints[0] if len(self.waypoints) > 1 else np.array([1.0, 0.0])
        self._lane_dir = d0 / max(1e-9, float(np.linalg.norm(d0)))
        self._speed_sum, self._speed_n = [0.0, 0.0], [0, 0]

    @property
    def done(self) -> bool:
        return self.leg >= len(self.waypoints)

    @property
    def progress(self) -> float:
        """Fraction of legs flown, in [0, 1]."""
        return max(0, self.leg) / len(self.waypoints)

    @property
    def lane_spacing(self) -> float:
        """The pattern's actual lane spacing (m)."""
        w = self.waypoints
        if len(w) < 4:
            return self.config.spacing
        u = (w[1] - w[0]) / np.linalg.norm(w[1] - w[0])
        return float(abs(np.cross(u, w[-1] - w[0]))) / max(1, len(_lane_starts(w)) - 1)

    def _wind_along(self) -> NDArray[np.float64]:
        """The wind along the lanes (world vector, m/s): half the difference of the mean ground speeds
        of the lanes flown each way; zero until both ways were flown."""
        if min(self._speed_n) == 0:
            return np.zeros(2)
        fwd, back = (self._speed_sum[k] / self._speed_n[k] for k in (0, 1))
        return 0.5 * (fwd - back) * self._lane_dir

    def leg_points(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(P0, P1) of the current leg, None before the start or when done."""
        if self.leg < 0 or self.done or self._p0 is None:
            return None
        p0 = self._p0 if self.leg == 0 else self.waypoints[self.leg - 1]
        return p0, self.waypoints[self.leg]

    def step(
        self,
        pose: ArrayLike,
        z: float,
        vz: float,
        dt: float,
        yaw_rate: float | None = None,
        velocity: ArrayLike | None = None,
    ) -> NDArray[np.float64] | None:
        """Action [forward, yaw, vertical] for this tick, or None once the pattern is finished.

        pose: estimated (x, y, θ); z, vz: estimated altitude (m) and vertical speed (m/s); dt: tick (s);
        yaw_rate: gyro yaw rate (rad/s) for the guidance's rate loop; velocity: the estimated ground
        velocity (vx, vy) in m/s (e.g. the pose tracker's GPS filter), else the displacement of the
        pose over ``speed_window_s``.
        """
        c = self.config
        x, y, th = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
        p = np.array([x, y])
        self._t += dt
        self._track.append((self._t, p))
        while self._t - self._track[0][0] > c.speed_window_s:
            self._track.popleft()
        t0, q0 = self._track[0]
        if velocity is not None:
            self.velocity = np.asarray(velocity, dtype=float).reshape(2)
        elif self._t - t0 > 0.25 * c.speed_window_s:
            self.velocity = (p - q0) / (self._t - t0)
        if self.leg < 0:
            self.leg, self._p0 = 0, p.copy()
        while not self.done:
            p0, p1 = self.leg_points()  # type: ignore[misc]
            L = float(np.linalg.norm(p1 - p0))
            # downwind, end the leg early by the drift of a turn (the wind carries the slow blimp on)
            early = max(0.0, float(self._wind_along() @ ((p1 - p0) / max(L, 1e-9)))) * c.turn_drift_s
            last = self.leg == len(self.waypoints) - 1  # no turn follows: fly it to its end
            if last:
                early = 0.0
            passed = L < 1e-6 or float((p - p0) @ ((p1 - p0) / L)) >= L - c.pass_distance - early
            if passed or (not last and float(np.linalg.norm(p1 - p)) <= c.pass_radius):
                self.leg += 1
                self._turning = True
                continue
            break
        if self.done:
            return None
        p0, p1 = self.leg_points()  # type: ignore[misc]
        L = float(np.linalg.norm(p1 - p0))
        t = (p1 - p0) / L
        n = np.array([-t[1], t[0]])
        s = float((p - p0) @ t)
        ye = float((p - p0) @ n)
        self.along_track, self.cross_track = s, ye
        gamma = math.atan2(t[1], t[0])
        yi = float(self.integral @ n)
        edge = min(c.lookahead, 0.25 * L)
        steady = edge < s < L - edge and abs(float(wrap_angle(th - gamma))) < math.radians(45.0)
        if steady and abs(ye) < c.integral_band:
            yi_new = yi + dt * c.integral_gain * c.lookahead * ye / ((ye + yi) ** 2 + c.lookahead**2)
            self.integral += (yi_new - yi) * n
            norm = float(np.linalg.norm(self.integral))
            if norm > c.integral_max:
                self.integral *= c.integral_max / norm
            yi = float(self.integral @ n)
        if steady and L > 2.0 * c.lookahead:  # ground speed along the lanes, per direction
            k = 0 if float(t @ self._lane_dir) > 0 else 1
            self._speed_sum[k] += float(self.velocity @ t)
            self._speed_n[k] += 1
        beta = 0.0
        if min(self._speed_n) > 0:
            fwd, back = (self._speed_sum[k] / self._speed_n[k] for k in (0, 1))
            u = max(0.5, 0.5 * (fwd + back))  # airspeed at cruise
            beta = math.asin(float(np.clip((self._wind_along() @ n) / u, -0.6, 0.6)))
        phi = gamma - beta - math.atan2(ye + yi, c.lookahead)
        carrot = p + c.lookahead * np.array([math.cos(phi), math.sin(phi)])
        act = self.guidance.go_to(pose, z, vz, carrot, c.altitude, dt, yaw_rate=yaw_rate)
        # brake along the body axis (the only axis with thrust): to the braking curve before the leg
        # end; after a switch to a new leg, while the old momentum is still along the body, brake to
        # turn_speed before turning (a full-yaw turn leaves no thrust to brake with)
        v_body = float(self.velocity @ np.array([math.cos(th), math.sin(th)]))
        heading_err = abs(float(wrap_angle(gamma - th)))
        if heading_err <= math.radians(45.0):
            self._turning = False  # the turn onto this leg is done
        if self._turning and v_body > c.turn_speed:
            brake = min(1.0, c.brake_kd * (v_body - c.turn_speed))
            yaw_lim = max(0.0, 1.0 - brake)
            act[1] = float(np.clip(act[1], -yaw_lim, yaw_lim))
            act[0] = -brake
        else:
            v_ref = math.sqrt(c.turn_speed**2 + 2.0 * c.brake_accel * max(0.0, L - s))
            if self.leg + 1 < len(self.waypoints):
                t2 = self.waypoints[self.leg + 1] - p1
                turn = abs(math.atan2(float(t[0] * t2[1] - t[1] * t2[0]), float(t @ t2)))
                if turn <= c.sharp_turn:
                    v_ref = math.inf  # a gentle bend (on an arc): no stop
            if v_body > v_ref:
                lim = 1.0 - abs(float(act[1]))
                act[0] = float(np.clip(act[0] - c.brake_kd * (v_body - v_ref), -lim, lim))
        return act
