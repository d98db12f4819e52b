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
from collections import deque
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
    formation_target,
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
    #: the formation target is kept this far inside the site's edge (m); measured on earthquake, the
    #: blimp overshoots a target near the edge by up to 2.3 m in the wind
    site_inset_m: float = 7.0
    #: edge guard (coverage and follow): when the blimp's own estimate, carried ``edge_lookahead_s``
    #: ahead at its ground velocity (the estimate's displacement over the last 2 s), falls outside the
    #: site shrunk by ``edge_margin_m``, the planar action is replaced by a turn toward the site's inside
    #: (full yaw when across, at most 0.3 when facing out) with thrust along the heading signed to push
    #: inward: forward when facing in, in reverse when facing out (at least braking the outward speed).
    #: Measured on earthquake: the coverage turns downwind at the east edge overshot the site by up to
    #: 8 m, 20 s outside, with no guard; 3.8 m, 15 s with a brake-only guard and a 1-m margin (the wind
    #: carried the stopped blimp out during its slow turn); none in 8 minutes with this one
    edge_lookahead_s: float = 10.0
    edge_margin_m: float = 3.0
    #: a teammate whose pose estimate is more than this outside the site (m) is not followed: the blimp
    #: holds its last target inside the site (a diverged estimate must not take the relay away)
    follow_margin_m: float = 5.0


class AirRole:
    """Coverage flight, then formation relay over the ground robot."""

    def __init__(self, scenario: Scenario, config: AirConfig, dt: float, name: str | None = None) -> None:
        self.scenario, self.config, self.dt = scenario, config, dt
        self.name = name
        self.covering = True
        self.held = 0
        self.edge_guarded = 0
        self._last_target: np.ndarray | None = None
        self._track: deque[tuple[float, float, float]] = deque()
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
        self.held = 0  # ticks the blimp held instead of following an estimate outside the site
        self.edge_guarded = 0  # ticks the edge guard replaced the planar action
        self._last_target = None
        self._track = deque()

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
        txy, _ = formation_target(mate_pose, self.formation, base_xy=base_xy)
        i = min(c.site_inset_m, 0.5 * sx, 0.5 * sy)
        self._last_target = np.clip(txy, [i, i], [sx - i, sy - i])
        return self._last_target

    def edge_guard(self, view: RobotView, act: np.ndarray, yaw_rate: float | None) -> np.ndarray:
        """``act`` unless the blimp is about to leave the site (see ``AirConfig.edge_lookahead_s``); then
        [brake or go inward, turn inward, ``act``'s vertical command]."""
        c = self.config
        sx, sy = (float(v) for v in self.scenario.site.size)
        x, y, th = (float(v) for v in np.asarray(view.pose, dtype=float).reshape(3))
        tr = self._track
        tr.append((float(view.t), x, y))
        while len(tr) > 2 and tr[1][0] <= view.t - 2.0:
            tr.popleft()
        dt = tr[-1][0] - tr[0][0]
        v = np.array([(x - tr[0][1]) / dt, (y - tr[0][2]) / dt]) if dt > 0.5 else np.zeros(2)
        ahead = np.array([x, y]) + v * c.edge_lookahead_s
        m = c.edge_margin_m
        if m <= ahead[0] <= sx - m and m <= ahead[1] <= sy - m:
            return act
        self.edge_guarded += 1
        inward = np.clip(ahead, [m, m], [sx - m, sy - m]) - ahead  # points back into the site
        err = math.atan2(inward[1], inward[0]) - th
        err = math.atan2(math.sin(err), math.cos(err))
        yaw = float(np.clip(2.0 * err / math.pi - 0.5 * (yaw_rate or 0.0), -1.0, 1.0))
        v_fwd = float(v @ np.array([math.cos(th), math.sin(th)]))
        # thrust along the heading, signed so that its inward component cruise cos²(err) is never negative:
        # forward when facing inward, in reverse when facing outward (the blimp backs into the site while
        # it turns). Braking only the forward motion and then coasting let the wind carry a stopped blimp
        # out during its slow turn (earthquake: 15 s, 3.8 m outside at the first east-edge coverage turn)
        fwd = c.blimp.cruise * math.cos(err)
        if math.cos(err) < -0.5:  # facing outward: keep the reverse thrust's authority, turn at most 0.3
            yaw = float(np.clip(yaw, -0.3, 0.3))
            if v_fwd > 0:  # moving outward: brake at least by the forward speed
                fwd = min(fwd, -min(1.0, 2.0 * v_fwd))
        # across (|cos err| <= 0.5) thrust cannot help: the full yaw command turns the blimp to face
        # inward fast (with a turn limited to 0.3 the wind carried it 3.7 m out during the turn)
        lim = 1.0 - abs(yaw)
        out = np.asarray(act, dtype=np.float32).copy()
        out[0], out[1] = float(np.clip(fwd, -lim, lim)), yaw
        return out

    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        rate = float(np.asarray(obs["imu"]["rates"]).reshape(-1)[2]) if obs.get("imu") else None
        return self.edge_guard(view, self._act(obs, view), rate)

    def _act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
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
        txy = self.guarded_target(view.teammates[leader], base)
        act = self.guidance.go_to(
            view.pose, z, view.vz, txy, self.formation.altitude_above, self.dt, yaw_rate=rate
        )
        return act.astype(np.float32)
