"""Random exploration for the ground robot's learning phase (DESIGN.md §6 "cold start").

The robot holds a random world-frame heading θ_d for a random duration, then draws a new one; the
behaviour law (4.28)-(4.34) follows θ_d and avoids obstacles on the way. Two escapes keep it moving:

* **stuck**: when the commanded V stays below ``stuck_speed_frac``·V (front blocked, or a corner where
  the attractive and repulsive terms cancel — a local minimum of the behaviour law) for
  ``stuck_time_s``, a new heading is drawn in the half-plane away from the nearest obstacle;
* **bounds**: when the robot leaves the site rectangle shrunk by ``bounds_margin``, and θ_d points
  outward, a new heading is drawn toward the site centre (± ``return_spread``);
* **tilt** (when :meth:`RandomExplorer.step` is given the IMU roll/pitch): the
  :class:`~coopsim.control.tilt.TiltGuard` keeps θ_d near the fall line on slopes and raised ground and
  backs the robot away from a side edge it starts to go over; after such an escape θ_d is the heading
  the robot turned to.

Every draw comes from the ``numpy.random.Generator`` given at construction, so a seed fixes the run.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from coopsim.control.behaviors import BehaviorConfig, behavior_terms
from coopsim.control.geometry import bearing, wrap_angle
from coopsim.control.tilt import TiltGuard, TiltGuardConfig

__all__ = ["ExplorationConfig", "RandomExplorer"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExplorationConfig:
    """hold_min_s / hold_max_s: uniform range of the time a heading is held (s).
    turn_sigma: new headings are θ_d + N(0, turn_sigma) (rad); ``None`` = uniform on the circle.
    stuck_time_s: blocked time before an escape heading; stuck_speed_frac: "blocked" = V below this
    fraction of the behaviour's V. bounds: (xmin, ymin, xmax, ymax) of the site
    or None; bounds_margin (m); return_spread: half-width (rad) of the return-to-centre draw.
    behavior: the behaviour law used to follow θ_d. tilt: the tilt guard (used when step gets rpy)."""

    hold_min_s: float = 5.0
    hold_max_s: float = 20.0
    turn_sigma: float | None = None
    stuck_time_s: float = 2.0
    stuck_speed_frac: float = 0.2
    bounds: tuple[float, float, float, float] | None = None
    bounds_margin: float = 3.0
    return_spread: float = math.radians(45.0)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    tilt: TiltGuardConfig = field(default_factory=TiltGuardConfig)

    def __post_init__(self) -> None:
        if not 0 < self.hold_min_s <= self.hold_max_s:
            raise ValueError("ExplorationConfig: need 0 < hold_min_s <= hold_max_s")
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            if not (x1 - x0 > 2 * self.bounds_margin and y1 - y0 > 2 * self.bounds_margin):
                raise ValueError("ExplorationConfig: bounds smaller than twice the margin")


class RandomExplorer:
    """Random-heading exploration policy; :meth:`step` returns (V, Ω) like the behaviour law."""

    def __init__(
        self,
        config: ExplorationConfig | None,
        rng: np.random.Generator,
        theta0: float = 0.0,
        tilt: TiltGuard | None = None,
    ) -> None:
        """``tilt``: a guard shared with the robot's other behaviours (it integrates the height gained),
        else one of ``config.tilt``."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError("RandomExplorer needs a numpy.random.Generator")
        self.config = config if config is not None else ExplorationConfig()
        self.tilt = tilt if tilt is not None else TiltGuard(self.config.tilt)
        self._escaping = False
        self.rng = rng
        self.theta_d = float(wrap_angle(theta0))
        self._t_left = 0.0  # draw a heading on the first step
        self._blocked = 0.0
        self.n_headings = 0
        self.n_escapes = 0

    def _hold(self) -> float:
        c = self.config
        return float(self.rng.uniform(c.hold_min_s, c.hold_max_s))

    def _new_heading(self) -> None:
        c = self.config
        if c.turn_sigma is None:
            self.theta_d = float(self.rng.uniform(-math.pi, math.pi))
        else:
            self.theta_d = float(wrap_angle(self.theta_d + self.rng.normal(0.0, c.turn_sigma)))
        self._t_left = self._hold()
        self.n_headings += 1

    def step(
        self,
        pose: ArrayLike,
        ranges: ArrayLike | None,
        angles: ArrayLike | None,
        dt: float,
        rpy: ArrayLike | None = None,
    ) -> tuple[float, float]:
        """One control tick: ``pose`` = (x, y, θ) estimate, range returns in the robot frame, dt (s);
        ``rpy``: the IMU (roll, pitch, yaw) in rad, for the tilt guard (None: no guard)."""
        c = self.config
        x, y, th = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
        if self._escaping and self.tilt.mode == "drive":  # the guard turned the robot away from a drop
            self.theta_d, self._t_left = th, self._hold()
            self.n_headings += 1
        self._t_left -= dt
        if self._t_left <= 0.0:
            self._new_heading()
        if c.bounds is not None:
            x0, y0, x1, y1 = c.bounds
            m = c.bounds_margin
            outside = not (x0 + m <= x <= x1 - m and y0 + m <= y <= y1 - m)
            to_centre = bearing((x, y), (0.5 * (x0 + x1), 0.5 * (y0 + y1)))
            if outside and math.cos(self.theta_d - to_centre) < math.cos(c.return_spread):
                spread = c.return_spread
                self.theta_d = float(wrap_angle(to_centre + self.rng.uniform(-spread, spread)))
                self._t_left = self._hold()
                self.n_headings += 1
        terms = None

        def law(theta_d: float) -> tuple[float, float]:
            nonlocal terms
            terms = behavior_terms(wrap_angle(theta_d - th), ranges, angles, c.behavior)
            return terms.v, terms.omega

        v, w = self.tilt.apply(rpy, th, self.theta_d, dt, law)
        self._escaping = self.tilt.mode != "drive"
        if terms is None:  # the guard's escape manoeuvre
            self._blocked = 0.0
            return v, w
        if terms.v < c.stuck_speed_frac * c.behavior.V and math.isfinite(terms.d_o):
            self._blocked += dt
            if self._blocked >= c.stuck_time_s:
                # escape: a heading in the half-plane away from the nearest obstacle
                away = th + terms.theta_o + math.pi
                self.theta_d = float(wrap_angle(away + self.rng.uniform(-0.5, 0.5) * (math.pi / 2)))
                self._t_left = self._hold()
                self._blocked = 0.0
                self.n_escapes += 1
                log.debug("RandomExplorer: blocked, escape heading %.2f rad", self.theta_d)
                v, w = self.tilt.apply_law(th, self.theta_d, law)
        else:
            self._blocked = 0.0
        return v, w
