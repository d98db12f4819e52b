"""The blimp's role (appendix A): map the site from above first, then follow the ground robot in
formation as a radio relay.

The coverage flight (:class:`~coopsim.control.CoverageFlight`, docs/coverage.md) is a lawn-mower over
the site at ``coverage_altitude`` with lanes spaced by the down camera's footprint with
``coverage_overlap``, tracking each lane line against the wind and staying inside the site; its down
camera marks the victims for the team and its observations are the learning phase of its map
features (5.5). Then it follows the ground robot (:meth:`~coopsim.control.BlimpGuidance.follow`,
:class:`~coopsim.control.FormationConfig`: behind it and above it, pulled toward the base station by
``relay_weight``), so that it keeps relaying the ground robot's radio and its down camera sees the
ground robot's surroundings: the server joins those observations of one instant into co-observation
rows (docs/mapping.md), the bridge between ground and air views of one place.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsim.agents.base import RobotView
from coopsim.control import (
    BlimpGuidance,
    BlimpGuidanceConfig,
    CoverageConfig,
    CoverageFlight,
    FormationConfig,
    formation_target,
)
from coopsim.scenario import Scenario

__all__ = ["AirConfig", "AirRole"]


@dataclass(frozen=True)
class AirConfig:
    """Parameters of the blimp's role."""

    coverage_altitude: float = 20.0
    coverage_overlap: float = 0.15
    blimp: BlimpGuidanceConfig = field(default_factory=lambda: BlimpGuidanceConfig(cruise=0.7))
    formation: FormationConfig = field(
        default_factory=lambda: FormationConfig(offset_xy=(-4.0, 0.0), altitude_above=15.0, relay_weight=0.5)
    )
    #: the formation target is kept this far inside the site's edge (m); measured on earthquake, the
    #: blimp overshoots a target near the edge by up to 2.3 m in the wind
    site_inset_m: float = 7.0
    #: the coverage pattern (lanes and turns) flies over the site shrunk by this much on every side (m):
    #: its downwind turns overshoot by up to 4.5 m (earthquake, 0.5 m/s mean wind); the down camera's
    #: footprint (±11 m across, ±8 m along the track at 20 m) still reaches the edges
    coverage_inset_m: float = 5.0
    #: a teammate whose pose estimate is more than this outside the site (m) is not followed: the blimp
    #: holds its last target inside the site (a diverged estimate must not take the relay away)
    follow_margin_m: float = 5.0


class AirRole:
    """Coverage flight, then formation relay over the ground robot."""

    def __init__(self, scenario: Scenario, config: AirConfig, dt: float) -> None:
        self.scenario, self.config, self.dt = scenario, config, dt
        self.covering = True
        self.held = 0
        self._last_target: np.ndarray | None = None

    def _down_fov(self) -> float:
        for r in self.scenario.robots:
            if r.kind == "blimp" and r.sensors.down_camera is not None:
                return float(r.sensors.down_camera.fov_deg)
        return 60.0

    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        c = self.config
        sx, sy = (float(v) for v in self.scenario.site.size)
        self.guidance = BlimpGuidance(c.blimp)
        cov = CoverageConfig(
            altitude=c.coverage_altitude, fov=math.radians(self._down_fov()), overlap=c.coverage_overlap
        )
        i = min(c.coverage_inset_m, 0.25 * sx, 0.25 * sy)
        self.coverage = CoverageFlight(
            (i, i, sx - i, sy - i), cov, start_xy=view.pose[:2], guidance=self.guidance
        )
        self.covering = True
        self.held = 0  # ticks the blimp held instead of following an estimate outside the site
        self._last_target = None

    def guarded_target(self, mate_pose: Any, base_xy: Any) -> np.ndarray:
        """The formation target over ``mate_pose`` (its estimate), clamped ``site_inset_m`` inside the
        site; the last such target (at first the site centre) when the estimate is more than
        ``follow_margin_m`` outside the site."""
        c = self.config
        sx, sy = (float(v) for v in self.scenario.site.size)
        mx, my = float(mate_pose[0]), float(mate_pose[1])
        m = c.follow_margin_m
        if not (-m <= mx <= sx + m and -m <= my <= sy + m) or not (math.isfinite(mx) and math.isfinite(my)):
            self.held += 1
            return self._last_target if self._last_target is not None else np.array([sx / 2, sy / 2])
        txy, _ = formation_target(mate_pose, c.formation, base_xy=base_xy)
        i = min(c.site_inset_m, 0.5 * sx, 0.5 * sy)
        self._last_target = np.clip(txy, [i, i], [sx - i, sy - i])
        return self._last_target

    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        c = self.config
        z = view.z
        rate = float(np.asarray(obs["imu"]["rates"]).reshape(-1)[2]) if obs.get("imu") else None
        if self.covering:
            act = self.coverage.step(view.pose, z, view.vz, self.dt, yaw_rate=rate)
            if act is not None:
                return np.asarray(act, dtype=np.float32)
            self.covering = False
        ground = sorted(n for n in view.teammates if not n.startswith("blimp"))
        if not ground:  # nobody to follow: hold over the site centre
            sx, sy = self.scenario.site.size
            act = self.guidance.go_to(
                view.pose, z, view.vz, (sx / 2, sy / 2), c.coverage_altitude, self.dt, yaw_rate=rate
            )
            return act.astype(np.float32)
        base = self.scenario.comms.base_station[:2] if self.scenario.comms is not None else None
        txy = self.guarded_target(view.teammates[ground[0]], base)
        act = self.guidance.go_to(
            view.pose, z, view.vz, txy, c.formation.altitude_above, self.dt, yaw_rate=rate
        )
        return act.astype(np.float32)
