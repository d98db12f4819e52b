"""Tilt guard: keeps a ground robot from driving off a drop it cannot see (not in the thesis).

The ATRV-Jr's laser and sonars are horizontal: the unguarded side of a ramp or a platform (a vertical
drop of up to 4 m on ``garden_ramp``) is invisible to them. What the robot does feel is its attitude
(the DMU's roll and pitch). The guard works on the **ground normal in the world frame**, the robot's z
axis rotated by the IMU roll/pitch and the heading estimate θ. Its horizontal part ``m`` points
downhill with magnitude sin(tilt); it is the same whatever way the robot faces on one plane, so a
turn on a slope does not look like a tilt event. Three rules:

1. **Edge escape.** Going over an edge with one side of the robot drops that side: the normal swings
   *sideways* to the direction of travel. When the sideways part of the change of ``m`` over the last
   ``window_s`` exceeds sin(``roll_escape``), the robot stops and backs up straight for
   ``backup_m`` (its rear goes back along the path it came by, which gains distance from an edge met
   at a shallow angle), turns in place toward the uphill side until it points ``escape_angle`` away
   from the edge's line, and drives that way for ``recover_s``. The drop direction is remembered
   while the robot is on the raised structure, and headings toward it are refused from then on.
   Crossing a crease head-on (the top of a ramp) swings the normal along the direction of travel and
   does not trigger it.
2. **No driving along a side slope.** On a slope (tilt ≥ ``slope_min``) the fall line is measured and
   the heading is kept within ±β of it (either way up or down), with β the smaller of ``cone`` and
   asin(tan(``roll_drive``)/tan(slope)): the roll stays below ``roll_drive``.
3. **Raised ground.** The height gained is integrated from the commanded speed and the pitch,
   dh = −V·sin(pitch)·dt. While it exceeds ``elevated_h`` (a platform at the top of a ramp: flat, so
   rule 2 sees nothing) the heading stays within ±``cone`` of the last fall line measured, so any side
   edge is met at a shallow angle — where rule 1 catches the robot. Measured on garden_ramp's 4 m
   platform at 0.8 m/s: met at 25° the escape saves the robot, met at 45° or steeper it flips within
   0.4 s of the first tilt, faster than an 8 Hz loop can react. A drop straight ahead is beyond this
   guard (and beyond any horizontal sensor); the cone is what keeps the robot from meeting one.

Headings the rules refuse are replaced by the nearest allowed one; when the robot faces more than
``misalign_stop`` outside the allowed set it turns in place (V = 0) before driving on. The guard acts
only when it is given the IMU roll/pitch; without them it passes the behaviour's command through.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from coopsim.control.geometry import wrap_angle

__all__ = ["TiltGuard", "TiltGuardConfig", "plane_rpy"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TiltGuardConfig:
    """Parameters of :class:`TiltGuard` (SI units, radians); see the module docstring for the rules.

    enabled: False = pass every command through. slope_min: tilt from which the robot is "on a slope"
    and the fall line is measured. roll_drive: largest roll accepted while driving on a slope (rule 2).
    cone: largest deviation of the heading from the fall line (either way) on a slope or raised ground.
    elevated_h: integrated height (m) above the start level that counts as raised ground (rule 3).
    roll_escape: sideways swing of the ground normal over ``window_s`` that starts an escape (rule 1).
    window_s: window (s) of that swing. backup_m, backup_speed: straight reverse of the escape (m, m/s).
    turn_rate: in-place turn rate after it (rad/s); turn_max_s: the turn's time limit (s);
    escape_angle: the turn ends pointing this far from the edge's line, away from the drop;
    recover_s: then the robot drives that way (with obstacle avoidance) for this long (s).
    drop_margin: after an escape, headings within 90° + drop_margin of the drop direction are refused.
    misalign_stop: heading error outside the allowed set beyond which the robot turns in place.
    steady_tilt: largest change of the normal over the window for the fall line to be measured.
    """

    enabled: bool = True
    slope_min: float = math.radians(2.0)
    roll_drive: float = math.radians(3.0)
    cone: float = math.radians(5.0)
    elevated_h: float = 0.25
    roll_escape: float = math.radians(4.0)
    window_s: float = 1.5
    backup_m: float = 1.5
    backup_speed: float = 0.4
    turn_rate: float = 0.8
    turn_max_s: float = 5.0
    escape_angle: float = math.radians(35.0)
    recover_s: float = 2.5
    drop_margin: float = math.radians(5.0)
    misalign_stop: float = math.radians(10.0)
    steady_tilt: float = math.radians(1.0)

    def __post_init__(self) -> None:
        if not 0 < self.slope_min < math.pi / 2 or not 0 < self.roll_drive < math.pi / 2:
            raise ValueError("TiltGuardConfig: slope_min and roll_drive must be in (0, π/2)")
        if not 0 < self.cone <= math.pi / 2:
            raise ValueError("TiltGuardConfig: cone must be in (0, π/2]")
        if self.roll_escape <= 0 or self.window_s <= 0 or self.backup_m < 0 or self.backup_speed <= 0:
            raise ValueError("TiltGuardConfig: need roll_escape, window_s, backup_speed > 0, backup_m >= 0")
        if not 0 <= self.escape_angle <= math.pi / 2 or self.recover_s < 0:
            raise ValueError("TiltGuardConfig: need 0 <= escape_angle <= π/2 and recover_s >= 0")
        if self.turn_rate <= 0 or self.turn_max_s <= 0 or self.elevated_h <= 0:
            raise ValueError("TiltGuardConfig: turn_rate, turn_max_s and elevated_h must be > 0")


def plane_rpy(normal: ArrayLike, heading: float) -> tuple[float, float]:
    """(roll, pitch) of a robot standing on a plane with unit ``normal`` (world) facing ``heading``
    (REP 103: positive pitch = nose down, positive roll = left side up). For tests and plots."""
    n = np.asarray(normal, dtype=float).reshape(3)
    n = n / np.linalg.norm(n)
    h = np.array([math.cos(heading), math.sin(heading), 0.0])
    x = h - (h @ n) * n
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    # R = [x y n] = Rz(yaw)·Ry(pitch)·Rx(roll): R[2,0] = −sin p, R[2,1] = cos p sin r, R[2,2] = cos p cos r
    pitch = -math.asin(float(np.clip(x[2], -1.0, 1.0)))
    roll = math.atan2(float(y[2]), float(n[2]))
    return roll, pitch


def _normal_xy(roll: float, pitch: float, heading: float) -> np.ndarray:
    """Horizontal part of the robot's z axis in the world: points downhill, norm sin(tilt)."""
    bx, by = math.cos(roll) * math.sin(pitch), -math.sin(roll)
    c, s = math.cos(heading), math.sin(heading)
    return np.array([c * bx - s * by, s * bx + c * by])


def _axis_dev(theta: float, axis: float) -> float:
    """Angle between heading ``theta`` and the undirected line at ``axis``, in [0, π/2]."""
    d = abs(float(wrap_angle(theta - axis)))
    return min(d, math.pi - d)


class TiltGuard:
    """Stateful tilt guard shared by the behaviours that drive one ground robot (module docstring).

    Use :meth:`apply` each tick with the IMU roll/pitch, the heading estimate, the desired world
    heading θ_d and the behaviour law as a function θ_d ↦ (V, Ω). Counters: ``n_escapes``; state for
    logs: ``mode`` ("drive", "backup", "turn", "recover"), ``height`` (m), ``axis`` (rad or None),
    ``drops``.
    """

    def __init__(self, config: TiltGuardConfig | None = None) -> None:
        self.config = config if config is not None else TiltGuardConfig()
        self.reset()

    def reset(self) -> None:
        self.mode = "drive"
        self.height = 0.0
        self.axis: float | None = None  # downhill direction of the last fall line measured (rad)
        self.drops: list[float] = []  # world directions toward drops met on this raised structure
        self.n_escapes = 0
        self.m = np.zeros(2)
        self._hist: deque[tuple[float, np.ndarray]] = deque()
        self._t = 0.0
        self._v_last = 0.0
        self._t_mode = 0.0
        self._active = False
        self._target = 0.0
        self._escape_drop = 0.0

    # -------------------------------------------------------------------------------- state
    @property
    def tilt(self) -> float:
        """Current tilt of the ground under the robot (rad)."""
        return math.asin(min(1.0, float(np.linalg.norm(self.m))))

    @property
    def constrained(self) -> bool:
        """On a slope or on raised ground: the heading is kept near the fall line."""
        return self.axis is not None and (
            self.tilt >= self.config.slope_min or self.height > self.config.elevated_h
        )

    def observe(self, rpy: ArrayLike, heading: float, dt: float) -> None:
        """Update the normal, the height, the fall line, and start an escape on a sideways swing."""
        c = self.config
        r, p = (float(v) for v in np.asarray(rpy, dtype=float).reshape(-1)[:2])
        self._t += dt
        self.height += self._v_last * dt * -math.sin(p)
        self.m = _normal_xy(r, p, heading)
        self._hist.append((self._t, self.m.copy()))
        while self._hist and self._t - self._hist[0][0] > c.window_s:
            self._hist.popleft()
        dm = self.m - self._hist[0][1]
        if self.tilt >= c.slope_min and float(np.linalg.norm(dm)) < math.sin(c.steady_tilt):
            mean = np.mean([h[1] for h in self._hist], axis=0)  # the window's mean: less noise
            self.axis = math.atan2(mean[1], mean[0])
        if self.height < 0.5 * c.elevated_h and self.tilt < c.slope_min:
            self.drops.clear()  # back on the ground level
        if self.mode not in ("drive", "recover"):
            return
        left = np.array([-math.sin(heading), math.cos(heading)])
        side = float(dm @ left)  # > 0: the normal swung to the left, the drop is on the left
        if abs(side) > math.sin(c.roll_escape):
            drop = float(wrap_angle(heading + math.copysign(0.5 * math.pi, side)))
            self.drops.append(drop)
            self._escape_drop = drop
            self.mode, self._t_mode = "backup", 0.0
            self.n_escapes += 1
            log.info(
                "TiltGuard: ground swung %.1f° sideways (drop at %.0f°), backing up",
                math.degrees(math.asin(min(1.0, abs(side)))),
                math.degrees(drop),
            )

    def _allowed_mask(self, theta: np.ndarray) -> np.ndarray:
        c = self.config
        ok = np.ones(theta.shape, dtype=bool)
        if self.constrained:
            assert self.axis is not None
            beta = c.cone
            if self.tilt >= c.slope_min:
                beta = min(beta, math.asin(min(1.0, math.tan(c.roll_drive) / math.tan(self.tilt))))
            d = np.abs(np.asarray(wrap_angle(theta - self.axis), dtype=float))
            ok &= np.minimum(d, math.pi - d) <= beta + 1e-9
        lim = 0.5 * math.pi + c.drop_margin
        for drop in self.drops:
            ok &= np.abs(np.asarray(wrap_angle(theta - drop), dtype=float)) >= lim - 1e-9
        return ok

    def allowed(self, theta: float) -> bool:
        """Whether the guard lets the robot drive with world heading ``theta``."""
        return bool(self._allowed_mask(np.array([float(theta)]))[0])

    def nearest_allowed(self, theta: float, heading: float | None = None) -> float | None:
        """The allowed heading nearest to ``theta`` (1° grid), or None when none is. With ``heading``,
        a refused θ_d is replaced by the allowed direction that minimises |θ − θ_d| + |θ − heading|/2:
        a goal square across the fall line (the two edges of the cone equally near) does not make the
        robot swing between them."""
        if self.allowed(theta):
            return float(wrap_angle(theta))
        k = np.arange(-180, 180)
        cand = np.asarray(wrap_angle(theta + np.radians(k)), dtype=float)
        ok = self._allowed_mask(cand)
        if not ok.any():
            return None
        cost = np.abs(k) * math.pi / 180.0
        if heading is not None:
            cost = cost + 0.5 * np.abs(np.asarray(wrap_angle(cand - heading), dtype=float))
        cost[~ok] = np.inf
        return float(cand[int(np.argmin(cost))])

    def _fallback(self, theta: float) -> float:
        """No heading allowed (drops met on both sides): the fall line direction nearest ``theta``."""
        if self.axis is None:
            return float(wrap_angle(theta))
        a = self.axis if math.cos(theta - self.axis) >= 0 else self.axis + math.pi
        return float(wrap_angle(a))

    def _away(self, heading: float) -> float:
        """Heading after an escape: the direction nearest ``heading`` that points at least
        ``escape_angle`` away from the line of the last drop's edge (away from the drop)."""
        u = self._escape_drop + math.pi  # straight away from the drop
        lim = 0.5 * math.pi - self.config.escape_angle
        e = float(wrap_angle(heading - u))
        return float(wrap_angle(u + float(np.clip(e, -lim, lim))))

    # ------------------------------------------------------------------------------ command
    def apply(
        self,
        rpy: ArrayLike | None,
        heading: float,
        theta_d: float,
        dt: float,
        law: Callable[[float], tuple[float, float]],
    ) -> tuple[float, float]:
        """(V, Ω) for this tick: the law's command toward the guarded heading, or the escape manoeuvre.

        rpy: IMU (roll, pitch[, yaw]) in rad, or None (no IMU: the law's command for θ_d unchanged);
        heading: the robot's world heading estimate θ; theta_d: desired world heading; law: θ_d ↦ (V, Ω).
        """
        c = self.config
        self._active = rpy is not None and c.enabled
        if not self._active:
            return law(theta_d)
        assert rpy is not None
        self.observe(rpy, heading, dt)
        v, w = 0.0, 0.0
        if self.mode == "backup":
            self._t_mode += dt
            v = -c.backup_speed
            if self._t_mode >= c.backup_m / c.backup_speed:
                self.mode, self._t_mode = "turn", 0.0
                self._target = self._away(heading)
        if self.mode == "turn":
            self._t_mode += dt
            err = float(wrap_angle(self._target - heading))
            if abs(err) < math.radians(3.0) or self._t_mode >= c.turn_max_s:
                self.mode, self._t_mode = "recover", 0.0
                self._hist.clear()
                self._hist.append((self._t, self.m.copy()))
            else:
                v, w = 0.0, math.copysign(min(c.turn_rate, 2.0 * abs(err)), err)
        if self.mode == "recover":
            self._t_mode += dt
            if self._t_mode > c.recover_s:
                self.mode = "drive"
                self._hist.clear()
                self._hist.append((self._t, self.m.copy()))
            else:
                v, w = law(self._target)
        if self.mode == "drive":
            return self.apply_law(heading, theta_d, law)
        self._v_last = v
        return v, w

    def apply_law(
        self, heading: float, theta_d: float, law: Callable[[float], tuple[float, float]]
    ) -> tuple[float, float]:
        """The drive rules alone (no new IMU reading): the law toward the allowed heading nearest θ_d,
        V = 0 while the robot faces a refused direction. For a behaviour that changes θ_d within the
        tick after :meth:`apply`."""
        if not self._active:
            return law(theta_d)
        theta_c = self.nearest_allowed(theta_d, heading)
        if theta_c is None:
            theta_c = self._fallback(theta_d)
        v, w = law(theta_c)
        here = self.nearest_allowed(heading)
        if here is None:
            here = self._fallback(heading)
        if abs(float(wrap_angle(here - heading))) > self.config.misalign_stop:
            v = 0.0  # facing a refused direction: turn toward the allowed set first
        self._v_last = v
        return v, w
