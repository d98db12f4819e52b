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

**Teams of blimps** (issue 14, docs/mission.md "Large teams"): with n > 1 blimps the site is split into
n strips of equal area across its longer side (:func:`~coopsim.control.assignment.strip_partition`),
and each blimp flies the same footprint-aware coverage pattern over its own strip only. Strips go to
blimps by the Hungarian method on the distance from each blimp's start to each strip's centre. Every
blimp computes that partition itself from the scenario -- the mission plan every robot carries (the
team and its start poses), not another robot's state -- so all blimps agree without a message.
After coverage blimp k (in the blimps' order) follows ground robot k mod (number of ground robots),
so a big team spreads its relays over the ground robots instead of stacking them over one, each at its
own altitude layer, above the coverage altitude (``coverage_altitude + (k + 1)·layer_m``: 23 to 44 m
for eight blimps, against the single blimp's 15 m over its ground robot): ground robots that drive
close together would otherwise bring their blimps into contact (a blimp touching anything faster than
1 m/s is a crash), and a blimp done with its strip crosses the strips still being flown.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from coopsim.agents.base import RobotView
from coopsim.control import (
    BlimpGuidance,
    BlimpGuidanceConfig,
    CoverageConfig,
    CoverageFlight,
    FormationConfig,
)
from coopsim.control.assignment import strip_partition
from coopsim.scenario import Scenario

__all__ = ["AirConfig", "AirRole"]


@dataclass(frozen=True)
class AirConfig:
    """Parameters of the blimp's role."""

    coverage_altitude: float = 20.0
    coverage_overlap: float = 0.15
    partition: bool = True  # with several blimps, each covers its own strip of the site
    layer_m: float = 3.0  # in a team, blimp k follows and holds at coverage_altitude + (k + 1) * layer_m
    blimp: BlimpGuidanceConfig = field(default_factory=lambda: BlimpGuidanceConfig(cruise=0.7))
    formation: FormationConfig = field(
        default_factory=lambda: FormationConfig(offset_xy=(-4.0, 0.0), altitude_above=15.0, relay_weight=0.5)
    )


class AirRole:
    """Coverage flight, then formation relay over the ground robot."""

    def __init__(self, scenario: Scenario, config: AirConfig, dt: float, name: str | None = None) -> None:
        self.scenario, self.config, self.dt = scenario, config, dt
        self.name = name
        self.covering = True
        self._team_info = self._team()
        self.area = self._coverage_area()
        blimps = self._team_info[0]
        self.layer: int | None = blimps.index(name) if name in blimps and len(blimps) > 1 else None
        self.formation, self.hold_altitude = config.formation, config.coverage_altitude
        if self.layer is not None:
            alt = config.coverage_altitude + (self.layer + 1) * config.layer_m
            self.formation = replace(config.formation, altitude_above=alt)
            self.hold_altitude = alt

    def _team(self) -> tuple[list[str], list[str], list[tuple[float, float]]]:
        """(blimp agent names, ground agent names, blimp start xy) from the scenario's team."""
        from coopsim.env import _agent_names

        names = _agent_names(self.scenario)
        blimps = [a for a, r in zip(names, self.scenario.robots, strict=True) if r.kind == "blimp"]
        ground = [a for a, r in zip(names, self.scenario.robots, strict=True) if r.kind != "blimp"]
        starts = [(r.start.x, r.start.y) for r in self.scenario.robots if r.kind == "blimp"]
        return blimps, ground, starts

    def _coverage_area(self) -> tuple[float, float, float, float]:
        """This blimp's coverage rectangle: its strip of the site (several blimps), else the site."""
        sx, sy = (float(v) for v in self.scenario.site.size)
        site = (0.0, 0.0, sx, sy)
        if not self.config.partition or self.name is None:
            return site
        blimps, _, starts = self._team_info
        if len(blimps) < 2 or self.name not in blimps:
            return site
        return strip_partition(site, len(blimps), starts)[blimps.index(self.name)]

    def _leader(self, view: RobotView) -> str | None:
        """The ground robot this blimp follows: the k-th blimp follows ground robot k mod n."""
        ground = sorted(n for n in view.teammates if not n.startswith("blimp"))
        if not ground:
            return None
        blimps, team_ground, _ = self._team_info
        if self.name in blimps and team_ground:
            want = team_ground[blimps.index(self.name) % len(team_ground)]
            if want in view.teammates:
                return want
        return ground[0]

    def _down_fov(self) -> float:
        for r in self.scenario.robots:
            if r.kind == "blimp" and r.sensors.down_camera is not None:
                return float(r.sensors.down_camera.fov_deg)
        return 60.0

    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        c = self.config
        self.guidance = BlimpGuidance(c.blimp)
        cov = CoverageConfig(
            altitude=c.coverage_altitude, fov=math.radians(self._down_fov()), overlap=c.coverage_overlap
        )
        self.coverage = CoverageFlight(self.area, cov, start_xy=view.pose[:2], guidance=self.guidance)
        self.covering = True

    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        z = view.z
        rate = float(np.asarray(obs["imu"]["rates"]).reshape(-1)[2]) if obs.get("imu") else None
        if self.covering:
            act = self.coverage.step(view.pose, z, view.vz, self.dt, yaw_rate=rate)
            if act is not None:
                return np.asarray(act, dtype=np.float32)
            self.covering = False
        leader = self._leader(view)
        if leader is None:  # nobody to follow: hold over the site centre
            sx, sy = self.scenario.site.size
            act = self.guidance.go_to(
                view.pose, z, view.vz, (sx / 2, sy / 2), self.hold_altitude, self.dt, yaw_rate=rate
            )
            return act.astype(np.float32)
        base = self.scenario.comms.base_station[:2] if self.scenario.comms is not None else None
        act = self.guidance.follow(
            view.pose,
            z,
            view.vz,
            view.teammates[leader],
            self.dt,
            self.formation,
            base_xy=base,
            yaw_rate=rate,
        )
        return act.astype(np.float32)
