"""The ground robot's navigation by the shared map (thesis ch. 4, 4.2-4.3, appendix A).

The aerial robot finds and annotates victims on the shared map; the ATRV-Jr must *reach* them. Its
goals are the victims annotated on the server's map (anyone's sightings, its own camera's included)
that it has not reached yet. Toward a goal it navigates topologically:

1. **Plan** (:class:`~coopsim.topo.Navigator`, (4.19)-(4.25) with variable Δ ≤ L, 4.3) from its
   localized state to the victim's annotated state over the transitions *its kind has experienced*
   (expected counts ≥ ``min_count``): a transition the ATRV-Jr never made — across debris or water,
   or the (3.4) prior's "teleport" between far states — never carries a plan.
2. **Motion** (4.26)-(4.27) with the behaviours (4.28)-(4.34): θ_d = θ_ij^(r) of the plan's next link
   (``link_heading``) when that heading is learned from ``theta_min_count`` transitions, else the
   bearing to where the robot itself was while localized in the next state (``plan_state``, its own
   memory of its own trajectory). Obstacle avoidance is the behaviour law's
   (:class:`~coopsim.control.behaviors.BehaviorController`).
3. **Unreachable for this robot**: no experienced path → it explores from the frontier of its own
   links (:meth:`~coopsim.topo.Navigator.frontier_detail`): the plan to the frontier state
   (``frontier_plan``), there the heading of the opening another kind's links suggest
   (``frontier_heading``), and without either the nearest unvisited site cells toward the goal
   (``explore``, the learning-phase behaviour of 5.5: the robot learns the part of the map it lacks).
4. **The last metres**: inside the goal state, or within ``final_radius_m`` of the victim, the robot
   heads for the victim — where its own camera sees it (``victim_camera``, the honest metric tool
   of DESIGN.md §5), else the reported position (``final_approach``, covered victims the ground
   camera cannot see).
5. **In transit** (4.26)-(4.27): from s_i to s_j the robot keeps θ_d = θ_ij until it recognises the
   next state, so when the localizer names no state (lost: a flat posterior, or "outside the map")
   it keeps the last planned step — θ_ij of its link, or the heading toward where it was in s_j —
   for at most ``transit_hold_s`` after the last localized plan step (``link_transit``). Beyond
   that, or with no planned step to keep, it heads for the reported position (``bearing``) until it
   can localize. ``transit_hold_s = 0`` (the default) is the bearing at once.
6. **The goal's state** is re-read from every new map version (``goal_state_refresh``): the dynamic
   EM removes and adds states, so the state id annotated when the goal was taken may have left the
   map (the robot then had no goal state to plan to and explored); among the victim's sightings
   (within ``confirm_radius_m``) whose state is in the map it takes one its kind has observations in
   (a state it can recognise), then the latest. Off by default, like the transit hold: in the
   earthquake batch of docs/evaluation.md ("v8") neither raised the plan-steered share or the
   victims reached.

The navigation acts on the localized state once the localizer has named it on ``state_hold``
consecutive observations (hysteresis against the flicker at the boundary of two look-alike states).

Every tick's steering source is counted in :attr:`GroundNavigation.steer_counts` (and, while the goal is
a victim, in :attr:`goal_ticks`); plans are logged in :attr:`plan_log` and goals in :attr:`goal_log`
for the mission report. With ``navigation = "bearing"`` (the ablation) the robot has the same goals,
behaviours, stall handling and exploration but steers straight at the reported victim (``bearing``)
and never plans.

Progress is watched: when the distance to the goal has not shrunk by ``progress_m`` for ``stall_s``,
the plan's current link is marked failed for this robot (:meth:`~coopsim.topo.Navigator.mark_failed`)
and it re-plans; after ``max_stalls`` the goal is given up and may be retried after ``retry_s``.
When the robot has not moved ``unstick_m`` in ``unstick_s`` it backs out (``unstick``). When its
unacked observations pile up (``comms_backlog``, out of radio range: the map would freeze) it drives
back along its trail of places where the server acknowledged it (``comms_return``, :class:`LinkTrail`):
to the latest, and when the link is still down there, on to the one before, toward where it came from.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsim.agents.base import RobotView, laser_scan
from coopsim.agents.map_client import MapClient
from coopsim.agents.teamwork import SharedAllocation
from coopsim.control import (
    BehaviorConfig,
    ExplorationConfig,
    RandomExplorer,
    TiltGuard,
    bearing,
    ground_action,
    wrap_angle,
)
from coopsim.control.behaviors import BehaviorController
from coopsim.scenario import Scenario
from coopsim.topo import NavigationError, Navigator, NavigatorConfig, drivable_states

__all__ = ["GroundConfig", "GroundNavigation", "Goal", "PLAN_SOURCES"]

log = logging.getLogger(__name__)

#: steering sources that are a step of a topological plan
PLAN_SOURCES = ("link_heading", "plan_state", "link_transit", "frontier_plan", "frontier_heading")


@dataclass(frozen=True)
class GroundConfig:
    """Parameters of the ground navigation (see the module docstring for their roles)."""

    navigation: str = "topological"  # or "bearing" (the ablation: no map in the steering)
    navigator: NavigatorConfig = field(default_factory=lambda: NavigatorConfig(L=16, min_count=0.5))
    behavior: BehaviorConfig = field(default_factory=lambda: BehaviorConfig(V=0.8, omega_max=1.2))
    exploration_hold_s: tuple[float, float] = (8.0, 25.0)
    theta_min_count: float = 1.0
    final_radius_m: float = 6.0
    arrive_m: float = 2.5
    confirm_radius_m: float = 5.0
    goal_timeout_s: float = 240.0
    progress_m: float = 2.0
    stall_s: float = 25.0
    max_stalls: int = 3
    retry_s: float = 90.0
    unstick_m: float = 0.4
    unstick_scan_m: float = 0.08
    unstick_s: float = 6.0
    reverse_s: float = 2.5
    reverse_speed: float = 0.3
    explore_cell_m: float = 10.0
    explore_choices: int = 3
    comms_backlog: int = 160
    site_margin_m: float = 1.0
    choose_every: int = 8
    state_hold: int = 3
    follow_allocation: bool = True  # drive only to the victim the server's allocation gives (teamwork.py)
    # issue 11 (docs/navigation.md "The ground robot on the plan"): off by default — measured, neither
    # raised the plan-steered share nor the victims reached (docs/evaluation.md "v8")
    transit_hold_s: float = 0.0  # lost in transit: keep the planned link's heading this long (0: off)
    goal_state_refresh: bool = False  # re-read the goal victim's state from every new map version

    def __post_init__(self) -> None:
        if self.navigation not in ("topological", "bearing"):
            raise ValueError(f"navigation must be 'topological' or 'bearing', got {self.navigation!r}")
        h = self.transit_hold_s
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) or h < 0:
            raise ValueError(f"ground.transit_hold_s must be a finite number of seconds >= 0, got {h!r}")
        if not isinstance(self.goal_state_refresh, bool):
            raise ValueError(
                f"ground.goal_state_refresh must be true or false, got {self.goal_state_refresh!r}"
            )


@dataclass
class Goal:
    """What the ground robot is driving to: a victim (reported position, annotated state) or a site
    cell to explore."""

    xy: np.ndarray
    state_id: int | None
    t_start: float
    kind: str = "victim"  # or "explore"
    best_d: float = math.inf  # closest approach so far (m) and when
    t_best: float = 0.0
    stalls: int = 0
    victim_id: int | None = None  # the server allocation's victim id (None without an allocation)
    cell_target: np.ndarray | None = None  # the site cell explored toward when no plan reaches it
    map_version: int = -1  # the map version its state_id was last read from (goal_state_refresh)

    @property
    def explore(self) -> bool:
        return self.kind == "explore"


def _rpy(obs: Mapping[str, Any]) -> Any:
    """The IMU's roll, pitch, yaw for the tilt guard (None without an IMU reading)."""
    return obs["imu"]["rpy"] if obs.get("imu") else None


class LinkTrail:
    """Where the radio link was good: the positions at which acks came in, at least ``spacing_m``
    apart, latest last (at most ``max_points``; the oldest, nearest the start, are kept and the
    middle thinned when it is full). :meth:`target` is where to go when the link is lost: the latest
    point, and once the robot is within ``reach_m`` of it with the link still down, the one before
    (that point did not bring the link back), and so on toward the start."""

    def __init__(
        self, start: np.ndarray, spacing_m: float = 5.0, reach_m: float = 2.0, max_points: int = 256
    ):
        self.points: list[np.ndarray] = [np.asarray(start, dtype=float).copy()]
        self.spacing_m, self.reach_m, self.max_points = spacing_m, reach_m, max_points

    def good(self, xy: np.ndarray) -> None:
        """The link is good at ``xy`` (kept when ``spacing_m`` from the latest point)."""
        if np.linalg.norm(self.points[-1] - xy) >= self.spacing_m:
            self.points.append(np.asarray(xy, dtype=float).copy())
            if len(self.points) > self.max_points:  # thin the middle; keep the first and the latest
                self.points = [self.points[0], *self.points[1:-1:2], self.points[-1]]

    def target(self, xy: np.ndarray) -> np.ndarray | None:
        """The point to drive to with the link down (None: the trail is used up, or only the start is
        left and the robot is on it)."""
        while self.points and np.linalg.norm(self.points[-1] - xy) < self.reach_m:
            if len(self.points) == 1:
                return None
            self.points.pop()
        return self.points[-1] if self.points else None


class GroundNavigation:
    """The ATRV-Jr's role: reach the victims on the shared map (see the module docstring)."""

    def __init__(self, name: str, scenario: Scenario, config: GroundConfig, dt: float) -> None:
        self.name, self.scenario, self.config, self.dt = name, scenario, config, dt
        self.goal: Goal | None = None
        self.navigator: Navigator | None = None
        self.done: list[np.ndarray] = []
        self.failed: list[tuple[np.ndarray, float]] = []  # (victim xy, time given up)
        self.events: list[tuple[float, str, str]] = []
        self.steer_counts: Counter[str] = Counter()
        self.goal_ticks: Counter[str] = Counter()
        self.goal_log: list[dict[str, Any]] = []
        self.plan_log: list[dict[str, Any]] = []
        self._visited: set[tuple[int, int]] = set()
        self._motion_ref: tuple[float, np.ndarray, np.ndarray | None] | None = None
        self._reverse_until = -1.0
        self._reverse_turn = 0.0
        self._trail: LinkTrail | None = None
        self._last_unacked = 0
        self._tick = -1
        self._nav_map_version = -1
        self._frontier_opening: tuple[int, int | None] | None = None
        self._held: int | None = None  # the navigation's state (see _nav_state)
        self._candidate: tuple[int | None, int] = (None, 0)
        self._seen_obs = -1
        # the last planned step steered (t, its state s_i, the next state s_j, θ_d or NaN, the goal):
        # what the robot keeps in transit when the localizer names no state (transit_hold_s)
        self._transit: tuple[float, int, int, float, Goal] | None = None
        self.allocation = SharedAllocation(name) if config.follow_allocation else None

    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        c = self.config
        sx, sy = (float(v) for v in self.scenario.site.size)
        self.rng = rng
        ex = ExplorationConfig(
            hold_min_s=c.exploration_hold_s[0],
            hold_max_s=c.exploration_hold_s[1],
            bounds=(0.0, 0.0, sx, sy),
            bounds_margin=min(3.0, 0.2 * min(sx, sy)),
            behavior=c.behavior,
        )
        self.tilt = TiltGuard()  # one guard for both controllers: the ramp edges of 6.2 (docs/tilt_guard.md)
        self.explorer = RandomExplorer(ex, rng, theta0=float(view.pose[2]), tilt=self.tilt)
        self.controller = BehaviorController(c.behavior, tilt=self.tilt)
        self._trail = LinkTrail(np.asarray(view.pose[:2], dtype=float))

    # ---------------------------------------------------------------------------------- helpers
    def _count(self, source: str) -> None:
        self.steer_counts[source] += 1
        if self.goal is not None and not self.goal.explore:
            self.goal_ticks[source] += 1

    def _steer(self, source: str, theta_d: float, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        self._count(source)
        ranges, angles = laser_scan(obs)
        v, w = self.controller.step(
            float(wrap_angle(theta_d - view.pose[2])),
            ranges,
            angles,
            self.dt,
            rpy=_rpy(obs),
            heading=float(view.pose[2]),
        )
        return ground_action(v, w)

    def _cell(self, xy: Any) -> tuple[int, int]:
        k = self.config.explore_cell_m
        return int(float(xy[0]) // k), int(float(xy[1]) // k)

    def _nav_state(self, mapc: MapClient) -> int | None:
        """The state the navigation acts on: the localized state, adopted only once the localizer has
        named it on ``state_hold`` consecutive observations (at the boundary of two look-alike states
        the filtered estimate flickers, and every flicker would re-plan and swing θ_d)."""
        cur = mapc.current_state()
        n = mapc.n_observations
        if n != self._seen_obs:
            self._seen_obs = n
            self._candidate = (cur, self._candidate[1] + 1) if cur == self._candidate[0] else (cur, 1)
            if self._candidate[1] >= self.config.state_hold or self._held is None:
                self._held = self._candidate[0]
        if self._held is not None and mapc.map is not None and self._held not in mapc.map:
            self._held = cur
        return self._held

    def _sync_navigator(self, mapc: MapClient) -> None:
        if mapc.map is None:
            return
        if self.navigator is None:
            self.navigator = Navigator(mapc.map, self.name, "atrv_jr", self.config.navigator)
        elif mapc.map_version != self._nav_map_version:
            self.navigator.map = mapc.map
            if self.navigator.goal is not None and self.navigator.goal not in mapc.map.state_ids:
                self.navigator.goal = None
        if self.config.navigator.aerial_links and mapc.map_version != self._nav_map_version:
            self.navigator.set_drivable(drivable_states(mapc.map, "atrv_jr"))
        self._nav_map_version = mapc.map_version

    # -------------------------------------------------------------------------------- the tick
    def act(self, obs: Mapping[str, Any], view: RobotView, mapc: MapClient, learning: bool) -> np.ndarray:
        self._tick += 1
        self._check_allocation(view, mapc)
        self._visited.add(self._cell(view.pose[:2]))
        ranges, angles = laser_scan(obs)
        back = self._unstick(view, obs) if self.tilt.mode == "drive" else None  # the guard backs out itself
        if back is not None:
            self._count("unstick")
            return back
        if learning:
            self._count("learn")
            v, w = self.explorer.step(view.pose, ranges, angles, self.dt, rpy=_rpy(obs))
            return ground_action(v, w)
        self._sync_navigator(mapc)
        inside = self._keep_inside(view)
        if inside is not None:
            return self._steer("keep_inside", inside, obs, view)
        home = self._comms(view, mapc)
        if home is not None:
            return self._steer("comms_return", bearing(view.pose[:2], home), obs, view)
        self._update_goal(view, mapc)
        g = self.goal
        if g is None:
            self._count("explore")
            v, w = self.explorer.step(view.pose, ranges, angles, self.dt, rpy=_rpy(obs))
            return ground_action(v, w)
        if g.explore:
            return self._steer("explore", bearing(view.pose[:2], g.xy), obs, view)
        return self._drive_to_victim(obs, view, mapc)

    # ----------------------------------------------------------------------------------- goals
    def _victims(self, view: RobotView, mapc: MapClient) -> list[tuple[np.ndarray, int | None]]:
        """Victims on the map not reached yet (and not given up recently), with their states."""
        upd = mapc.map_update
        if upd is None:
            return []
        c, out = self.config, []
        recent_fail = [p for p, t in self.failed if view.t - t < c.retry_s]
        for v in upd.annotations.get("victims", []):
            xy = np.array([float(v["x"]), float(v["y"])])
            if any(np.linalg.norm(xy - p) <= c.confirm_radius_m for p in self.done + recent_fail):
                continue
            if any(np.linalg.norm(xy - p) <= c.confirm_radius_m for p, _ in out):
                continue
            sid = v.get("state_id")
            ok = sid is not None and mapc.map is not None and sid in mapc.map
            out.append((xy, int(sid) if ok else None))
        return out

    def _plan_hops(self, cur: int | None, sid: int | None) -> float:
        """Distinct states of the experienced-link plan from cur to sid (inf when none)."""
        if self.config.navigation != "topological" or self.navigator is None or cur is None or sid is None:
            return math.inf
        try:
            seq, p = self.navigator.plan(cur, sid)
        except NavigationError:
            return math.inf
        return float(len(seq)) if seq and p > 0 else math.inf

    def _update_goal(self, view: RobotView, mapc: MapClient) -> None:
        c, g = self.config, self.goal
        if g is not None and g.explore and self._cell(g.xy) in self._visited:
            self.goal = g = None
        if g is not None and not g.explore and view.t - g.t_start > c.goal_timeout_s:
            self._give_up(view, "timeout")
            g = None
        if (g is None or g.explore) and self._tick % c.choose_every == 0:
            if self.allocation is not None and self.allocation.active(mapc.map_update):
                self._allocated_goal(view, mapc)  # the server's allocation names the only victim
                if self.goal is None:
                    self._choose_exploration(view, None)
                return
            cands = self._victims(view, mapc)
            if cands:
                cur = self._nav_state(mapc)
                key = [
                    (self._plan_hops(cur, sid), float(np.linalg.norm(xy - view.pose[:2])), k)
                    for k, (xy, sid) in enumerate(cands)
                ]
                _, _, k = min(key)
                xy, sid = cands[k]
                self.goal = Goal(xy, sid, view.t, t_best=view.t)
                if sid is not None and self.navigator is not None:
                    self.navigator.set_goal(sid)
                self.goal_log.append({"t": view.t, "kind": "victim", "xy": (float(xy[0]), float(xy[1]))})
                self.events.append(
                    (view.t, "replan", f"{self.name}: goal victim at ({xy[0]:.1f}, {xy[1]:.1f}) state {sid}")
                )
                return
        if self.goal is None:
            self._choose_exploration(view, None)

    def _check_allocation(self, view: RobotView, mapc: MapClient) -> None:
        """Drop a victim goal the server's allocation no longer gives this robot, or whose lease has
        ended on the robot's clock (every tick, before any other behaviour: teamwork.py)."""
        g = self.goal
        if self.allocation is None or g is None or g.explore:
            return
        if self.allocation.keep(mapc.map_update, view.t, g.victim_id):
            return
        self.events.append((view.t, "replan", f"{self.name}: victim {g.victim_id} no longer allocated to it"))
        self.goal = None
        if self.navigator is not None:
            self.navigator.goal = None

    def _allocated_goal(self, view: RobotView, mapc: MapClient) -> None:
        """Adopt the victim the newest allocation gives this robot (unless reached or recently given
        up by it); no goal when it gives none."""
        assert self.allocation is not None
        a = self.allocation.goal(mapc.map_update, view.t)
        if a is None:
            return
        c = self.config
        recent_fail = [p for p, t in self.failed if view.t - t < c.retry_s]
        if any(np.linalg.norm(a.xy - p) <= c.confirm_radius_m for p in self.done + recent_fail):
            return
        sid = (
            a.state_id if a.state_id is not None and mapc.map is not None and a.state_id in mapc.map else None
        )
        self.goal = Goal(a.xy, sid, view.t, t_best=view.t, victim_id=a.victim_id)
        if sid is not None and self.navigator is not None:
            self.navigator.set_goal(sid)
        self.goal_log.append(
            {"t": view.t, "kind": "victim", "xy": (float(a.xy[0]), float(a.xy[1])), "victim": a.victim_id}
        )
        self.events.append(
            (
                view.t,
                "replan",
                f"{self.name}: allocated victim {a.victim_id} at ({a.xy[0]:.1f}, {a.xy[1]:.1f})",
            )
        )

    def _give_up(self, view: RobotView, why: str) -> None:
        g = self.goal
        if g is None:
            return
        if not g.explore:
            self.failed.append((g.xy, view.t))
            self.events.append((view.t, "mission", f"{self.name}: gave up goal ({why})"))
        else:
            self._visited.add(self._cell(g.xy))  # unreachable (a building?): do not try again
        self.goal = None
        if self.navigator is not None:
            self.navigator.goal = None

    def _unvisited_centres(self, or_all: bool = False) -> np.ndarray | None:
        """Centres (n, 2) of the ``explore_cell_m`` site cells the robot has not been in (all cells
        when ``or_all`` and it has been everywhere; else None then)."""
        k = self.config.explore_cell_m
        sx, sy = (float(v) for v in self.scenario.site.size)
        cells = [(i, j) for i in range(int(math.ceil(sx / k))) for j in range(int(math.ceil(sy / k)))]
        free = [ij for ij in cells if ij not in self._visited] or (cells if or_all else [])
        if not free:
            return None
        return np.array([[(i + 0.5) * k, (j + 0.5) * k] for i, j in free])

    def _choose_exploration(self, view: RobotView, toward: np.ndarray | None) -> None:
        """Head for one of the ``explore_choices`` best unvisited site cells: the nearest, or with a
        goal the ones that also bring the robot nearer to it."""
        c = self.config
        centres = self._unvisited_centres()
        if centres is None:
            self._visited.clear()
            return
        cost = np.linalg.norm(centres - view.pose[:2], axis=1)
        if toward is not None:
            cost = cost + np.linalg.norm(centres - toward, axis=1)
        pick = self.rng.choice(np.argsort(cost)[: c.explore_choices])
        self.goal = Goal(centres[pick], None, view.t, kind="explore", t_best=view.t)
        self.goal_log.append(
            {"t": view.t, "kind": "explore", "xy": (float(centres[pick][0]), float(centres[pick][1]))}
        )

    # ------------------------------------------------------------------------------ to a victim
    def _own_sighting(self, view: RobotView, g: Goal) -> np.ndarray | None:
        """The robot's own latest camera detection of this goal's victim (within confirm radius)."""
        for d in reversed(view.detections):
            p = np.asarray(d.position, dtype=float)
            if np.linalg.norm(p - g.xy) <= self.config.confirm_radius_m:
                return p
        return None

    def _drive_to_victim(self, obs: Mapping[str, Any], view: RobotView, mapc: MapClient) -> np.ndarray:
        c, g = self.config, self.goal
        assert g is not None
        xy = np.asarray(view.pose[:2], dtype=float)
        seen = self._own_sighting(view, g)
        target = seen if seen is not None else g.xy
        d = float(np.linalg.norm(target - xy))
        if d <= c.arrive_m:
            self.done.append(g.xy)
            self.events.append((view.t, "mission", f"{self.name}: at victim ({g.xy[0]:.1f}, {g.xy[1]:.1f})"))
            self.goal = None
            if self.navigator is not None:
                self.navigator.goal = None
            self._count("look")
            return ground_action(0.0, 0.0)
        if d < g.best_d - c.progress_m:
            g.best_d, g.t_best = d, view.t
        elif view.t - g.t_best > c.stall_s:
            g.stalls += 1
            g.t_best = view.t
            self._on_stall(view, mapc)
            if g.stalls >= c.max_stalls:
                self._give_up(view, "no progress")
                self._count("explore")
                v, w = self.explorer.step(view.pose, *laser_scan(obs), self.dt, rpy=_rpy(obs))
                return ground_action(v, w)
        if seen is not None and d <= 2.0 * c.final_radius_m:
            return self._steer("victim_camera", bearing(xy, seen), obs, view)
        if c.navigation == "bearing":
            return self._steer("bearing", bearing(xy, target), obs, view)
        if d <= c.final_radius_m:
            return self._steer("final_approach", bearing(xy, target), obs, view)
        return self._topological_step(obs, view, mapc, target)

    def _on_stall(self, view: RobotView, mapc: MapClient) -> None:
        nav, cur = self.navigator, self._nav_state(mapc)
        msg = f"{self.name}: no progress toward the goal"
        g = self.goal
        if g is not None and g.cell_target is not None:
            # the site cell it was exploring toward did not bring it nearer: choose another one
            cell, g.cell_target = g.cell_target, None
            self._visited.add(self._cell(cell))
            msg += f"; explore cell ({cell[0]:.0f}, {cell[1]:.0f}) dropped"
        opening, self._frontier_opening = self._frontier_opening, None
        failed: list[tuple[int, int]] = []
        if opening is not None and opening[1] is not None:
            failed.append((opening[0], opening[1]))  # the other kind's link did not take us there
        transit, self._transit = self._transit, None
        if cur is None and transit is not None and transit[4] is g:
            failed.append((transit[1], transit[2]))  # the link kept in transit did not take us there
        if nav is not None and cur is not None and nav.sequence and cur in nav.sequence:
            k = nav.sequence.index(cur)
            if k + 1 < len(nav.sequence):
                failed.append((cur, nav.sequence[k + 1]))
        for i, j in failed:
            # the plan or the opening may predate the latest map update: only states still in the map
            if nav is not None and mapc.map is not None and i in mapc.map and j in mapc.map:
                try:
                    nav.mark_failed(i, j)
                    msg += f"; link {i}->{j} marked failed"
                except NavigationError as exc:
                    log.debug("%s: %s", self.name, exc)
        self.events.append((view.t, "replan", msg))

    def _topological_step(
        self, obs: Mapping[str, Any], view: RobotView, mapc: MapClient, target: np.ndarray
    ) -> np.ndarray:
        g, nav, xy = self.goal, self.navigator, np.asarray(view.pose[:2], dtype=float)
        assert g is not None
        cur = self._nav_state(mapc)
        if nav is None or mapc.map is None:
            return self._steer("bearing", bearing(xy, target), obs, view)  # no map yet
        self._refresh_goal_state(view, mapc)
        if cur is None:  # lost / outside the map: in transit keep the planned link (4.26)-(4.27)
            held = self._transit_step(obs, view, mapc)
            if held is not None:
                return held
            return self._steer("bearing", bearing(xy, target), obs, view)  # cannot localize
        if g.state_id is None or g.state_id not in mapc.map:
            return self._explore_toward(obs, view, mapc, cur, None, target)
        if nav.goal != g.state_id:
            nav.set_goal(g.state_id)
        try:
            cmd = nav.step(cur)
        except NavigationError as exc:
            log.debug("%s: %s", self.name, exc)
            return self._steer("bearing", bearing(xy, target), obs, view)
        if cmd.replanned:
            self.plan_log.append(
                {
                    "t": view.t,
                    "goal_dist_m": float(np.linalg.norm(target - xy)),
                    "n_states": int(cmd.n_states),
                    "unexperienced": int(cmd.unexperienced),
                    "unreachable": bool(cmd.unreachable),
                    "sequence": list(cmd.sequence),
                }
            )
            if cmd.sequence:
                self.events.append((view.t, "replan", f"{self.name}: plan {cmd.sequence}"))
        if cmd.reached:
            return self._steer("final_approach", bearing(xy, target), obs, view)
        if cmd.unreachable or cmd.next_state is None:
            return self._explore_toward(obs, view, mapc, cur, g.state_id, target)
        act = self._follow_link(obs, view, mapc, cmd.next_state, cmd.theta_d, cmd.theta_count, "link_heading")
        self._last_plan_step(view, cur, cmd.next_state, cmd.theta_d, cmd.theta_count, mapc)
        return act

    def _last_plan_step(
        self, view: RobotView, cur: int, nxt: int, theta: float, count: float, mapc: MapClient
    ) -> None:
        """Remember the planned step just steered (for :meth:`_transit_step`); forgotten when it was
        no plan step (the bearing fall-back of :meth:`_follow_link`)."""
        if math.isfinite(theta) and count >= self.config.theta_min_count:
            self._transit = (view.t, cur, nxt, float(theta), self.goal)
        elif mapc.remembered_position(nxt) is not None:
            self._transit = (view.t, cur, nxt, math.nan, self.goal)
        else:
            self._transit = None

    def _transit_step(self, obs: Mapping[str, Any], view: RobotView, mapc: MapClient) -> np.ndarray | None:
        """In transit from s_i to s_j the robot keeps θ_d = θ_ij until it recognises the next state
        (4.26)-(4.27): when the localizer names no state (a flat posterior, "outside the map"), keep
        the last planned step — θ_ij of its link, or the heading toward where the robot was in s_j —
        for at most ``transit_hold_s`` after the last localized plan step (``link_transit``). None:
        no planned step to keep (the goal changed, the hold ran out, s_j left the map, or off)."""
        tr, c = self._transit, self.config
        if tr is None or c.transit_hold_s <= 0:
            return None
        t0, _i, nxt, theta, goal = tr
        if goal is not self.goal or view.t - t0 > c.transit_hold_s or mapc.map is None or nxt not in mapc.map:
            self._transit = None
            return None
        if math.isfinite(theta):
            return self._steer("link_transit", theta, obs, view)
        pos = mapc.remembered_position(nxt)
        if pos is None or np.linalg.norm(pos - view.pose[:2]) <= 1.0:
            self._transit = None
            return None
        return self._steer("link_transit", bearing(view.pose[:2], pos), obs, view)

    def _refresh_goal_state(self, view: RobotView, mapc: MapClient) -> None:
        """With ``goal_state_refresh``, on every new map version re-read the goal victim's state from
        the map's victim annotations (the dynamic EM removes and adds states; a state id read when the
        goal was taken may have left the map, and a later sighting may sit in a state the robot can
        recognise): among the sightings within ``confirm_radius_m`` of the goal whose state is in the
        map, the one whose state the robot's kind has observations in (its own view, see
        :meth:`MapClient.own_view`), then the latest."""
        g = self.goal
        if not self.config.goal_state_refresh or g is None or g.explore or mapc.map is None:
            return
        if g.map_version == mapc.map_version:
            return
        g.map_version = mapc.map_version
        upd = mapc.map_update
        if upd is None:
            return
        m, best = mapc.map, None
        for v in upd.annotations.get("victims", []):
            sid = v.get("state_id")
            if sid is None or sid not in m:
                continue
            if math.hypot(float(v["x"]) - g.xy[0], float(v["y"]) - g.xy[1]) > self.config.confirm_radius_m:
                continue
            visits = m.state(int(sid)).annotations.get("visits") or {}
            own = float(visits.get(mapc.kind, 0)) >= mapc.min_kind_rows
            key = (own, float(v.get("time", 0.0)))
            if best is None or key > best[0]:
                best = (key, int(sid))
        if best is not None and best[1] != g.state_id:
            self.events.append(
                (
                    view.t,
                    "replan",
                    f"{self.name}: goal state {g.state_id} -> {best[1]} (map v{mapc.map_version})",
                )
            )
            g.state_id = best[1]

    def _follow_link(
        self,
        obs: Mapping[str, Any],
        view: RobotView,
        mapc: MapClient,
        nxt: int,
        theta: float,
        theta_count: float,
        source: str,
    ) -> np.ndarray:
        """θ_d = θ_ij of the link to ``nxt`` when learned, else toward where the robot was in ``nxt``."""
        if math.isfinite(theta) and theta_count >= self.config.theta_min_count:
            return self._steer(source, float(theta), obs, view)
        pos = mapc.remembered_position(nxt)
        if pos is not None and np.linalg.norm(pos - view.pose[:2]) > 1.0:
            return self._steer(
                "plan_state" if source == "link_heading" else source, bearing(view.pose[:2], pos), obs, view
            )
        assert self.goal is not None
        return self._steer("bearing", bearing(view.pose[:2], self.goal.xy), obs, view)

    def _explore_toward(
        self,
        obs: Mapping[str, Any],
        view: RobotView,
        mapc: MapClient,
        cur: int,
        goal_state: int | None,
        target: np.ndarray,
    ) -> np.ndarray:
        """No experienced path: head for the frontier of the robot's own links (see the docstring)."""
        nav = self.navigator
        if nav is not None:
            try:
                f = nav.frontier_detail(cur, goal_state)
            except NavigationError:
                f = None
            if f is not None and f.state is not None:
                seq = f.sequence
                if f.state != cur and len(seq) > 1:
                    k = seq.index(cur) if cur in seq else 0
                    nxt = seq[min(k + 1, len(seq) - 1)]
                    theta, count = nav.link_heading(cur, nxt)
                    return self._follow_link(obs, view, mapc, nxt, theta, count, "frontier_plan")
                if math.isfinite(f.theta):
                    self._frontier_opening = (f.state, f.toward)
                    return self._steer("frontier_heading", f.theta, obs, view)
        # nothing on the map to go by: explore the site cells toward the goal (learning more map)
        cell = self._cell(target)
        if self._cell(view.pose[:2]) == cell:
            return self._steer("bearing", bearing(view.pose[:2], target), obs, view)
        return self._steer("explore", bearing(view.pose[:2], self._explore_cell(view, target)), obs, view)

    def _explore_cell(self, view: RobotView, toward: np.ndarray) -> np.ndarray:
        """Centre of the best unvisited cell between the robot and ``toward`` (cached per goal)."""
        g = self.goal
        assert g is not None
        cached = g.cell_target
        if cached is not None and self._cell(cached) not in self._visited:
            return cached
        c = self.config
        centres = self._unvisited_centres(or_all=True)
        assert centres is not None
        cost = np.linalg.norm(centres - view.pose[:2], axis=1) + np.linalg.norm(centres - toward, axis=1)
        pick = self.rng.choice(np.argsort(cost)[: c.explore_choices])
        g.cell_target = centres[pick]
        return centres[pick]

    # ------------------------------------------------------------------------- safety behaviours
    def _unstick(self, view: RobotView, obs: Mapping[str, Any]) -> np.ndarray | None:
        """Back out of a wedge: when the laser scan has not changed by ``unstick_scan_m`` (median
        absolute range change: a passer-by moves few beams) in ``unstick_s`` — a slot too narrow to
        turn in, or wheels spinning on something the horizontal laser cannot see (the odometry
        then drifts on, so the pose estimate cannot tell; it is the witness only without a laser,
        ``unstick_m``) — reverse with a turn for ``reverse_s``. Returns the action while reversing."""
        c, t, xy = self.config, view.t, np.asarray(view.pose[:2], dtype=float)
        if t < self._reverse_until:
            return ground_action(-c.reverse_speed, self._reverse_turn)
        ranges, _ = laser_scan(obs)
        scan = None if ranges is None else np.minimum(np.asarray(ranges, dtype=float), 30.0)
        ref = self._motion_ref
        moved = ref is None or np.linalg.norm(xy - ref[1]) > c.unstick_m
        if scan is not None and ref is not None and ref[2] is not None and len(ref[2]) == len(scan):
            changed = float(np.median(np.abs(scan - ref[2]))) > c.unstick_scan_m
            moved = changed  # the scan is the honest witness: odometry spins on with the wheels
        if moved:
            self._motion_ref = (t, xy, scan)
            return None
        assert ref is not None
        if t - ref[0] > c.unstick_s:
            self._reverse_until = t + c.reverse_s
            self._reverse_turn = float(self.rng.choice([-0.6, 0.6]))
            self._motion_ref = (t + c.reverse_s, xy, scan)
            self.controller.reset()
            self.events.append((t, "replan", f"{self.name}: wedged, backing out"))
            return ground_action(-c.reverse_speed, self._reverse_turn)
        return None

    def _keep_inside(self, view: RobotView) -> float | None:
        """Heading back onto the site (toward its centre) when the pose estimate is more than
        ``site_margin_m`` outside it — an honest use of the EKF pose (DESIGN.md §5, "keeping inside
        the site"): an open site has no fence, and a goal or frontier beyond the edge must not draw the
        robot away from the map and the radio. None while inside."""
        sx, sy = (float(v) for v in self.scenario.site.size)
        x, y, m = float(view.pose[0]), float(view.pose[1]), self.config.site_margin_m
        if -m <= x <= sx + m and -m <= y <= sy + m:
            return None
        return bearing(view.pose[:2], np.array([sx / 2.0, sy / 2.0]))

    def _comms(self, view: RobotView, mapc: MapClient) -> np.ndarray | None:
        """Where to drive to get the radio back, when the unacked observations pile up (else None)."""
        n = mapc.unacked()
        xy = np.asarray(view.pose[:2], dtype=float)
        if self._trail is None:
            self._trail = LinkTrail(xy)
        if n < self._last_unacked or n <= 2:  # acks are coming in: here the link is good
            self._trail.good(xy)
        self._last_unacked = n
        if n < self.config.comms_backlog:
            return None
        return self._trail.target(xy)
