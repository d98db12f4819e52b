"""Baseline policies that bracket the topological team's numbers (docs/evaluation.md).

* ``random_walk`` (:class:`RandomWalkPolicy`, lower bound): no map, no goals. The ATRV-Jr holds random
  headings and avoids obstacles with the behaviour law (4.28)-(4.34) on its laser
  (:class:`coopsim.control.RandomExplorer`) and backs out when wedged; the blimp holds random headings
  at a safe altitude (:class:`coopsim.control.BlimpGuidance`). Poses are the robots' own estimates.
* ``oracle`` (:class:`OraclePolicy`, upper bound, ``uses_ground_truth = True``): knows the true map —
  the obstacles of the scenario, the victims' positions — and its true pose. The ATRV-Jr does the
  rescue task (appendix A): it plans metric shortest paths on an occupancy grid of the obstacles
  (inflated by its radius; Dijkstra on the 8-connected grid), visits every victim it can reach (covered
  ones too: it can drive up to their rubble ring) in greedy nearest-first order of path length, comes
  within ``arrive_m`` (inside the mission's reach radius) and faces each one for a moment; it logs each
  victim it takes as its goal in ``goal_log`` (for SPL, :mod:`coopsim.eval.rescue`). The blimp flies
  over the covered victims first (only it can see them), then the others.

Both only choose actions: the mission detects and reports victims from every robot's own cameras, for
every policy alike, so victims found compares how well each policy brings the cameras there.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from coopsim.agents.base import RobotView, laser_scan, register
from coopsim.control import (
    BlimpGuidance,
    BlimpGuidanceConfig,
    ExplorationConfig,
    RandomExplorer,
    bearing,
    behavior_command,
    ground_action,
    wrap_angle,
)
from coopsim.errors import CoopsimError
from coopsim.scenario import KIND_RADIUS, KIND_START_Z, Scenario
from coopsim.scenario.checks import bank_walls, points_in_polygon

__all__ = [
    "GridPlanner",
    "OccupancyGrid",
    "OracleConfig",
    "OraclePolicy",
    "RandomWalkConfig",
    "RandomWalkPolicy",
    "cruise_altitude",
    "greedy_tour",
    "occupancy_grid",
    "site_waypoints",
    "tour_cell",
]

log = logging.getLogger(__name__)

#: laser field of view of the ATRV-Jr (SICK LMS-200, DESIGN.md §2)


def robot_config(view: RobotView) -> Any:
    """The scenario ``[[robots]]`` entry of the agent ``view.name`` (``<descriptor>_<n>``: the n-th
    robot of that kind in file order)."""
    n = int(view.name.rsplit("_", 1)[1])
    same = [r for r in view.scenario.robots if r.kind == view.kind]
    if not 0 <= n < len(same):
        raise CoopsimError(f"agent {view.name!r} has no robot of kind {view.kind} in the scenario")
    return same[n]


def cruise_altitude(view: RobotView, clearance: float = 4.0) -> float:
    """Blimp altitude (m): its start altitude, raised to ``clearance`` above the tallest intact building
    or tree of the site (the baselines fly straight lines and must not hit them)."""
    sc = view.scenario
    tall = [b.height for b in sc.buildings if b.state == "intact"] + [t.height for t in sc.trees]
    start = robot_config(view).start.z or KIND_START_Z["blimp"]
    return float(max([start] + [h + clearance for h in tall]))


def _dt(view: RobotView) -> float:
    return 1.0 / float(view.scenario.mission.control_hz)


# -------------------------------------------------------------------------------------- random walk


@dataclass(frozen=True)
class RandomWalkConfig:
    """exploration: heading hold times and escapes (its bounds are set to the site);
    blimp_lookahead: distance (m) of the point along θ_d the blimp flies toward;
    wedge_s / wedge_m: the ATRV-Jr counts as wedged (e.g. on rubble below the laser plane) when its pose
    moved less than wedge_m in the last wedge_s; it then backs up for backup_s at backup_v (m/s)
    turning at backup_omega (rad/s, random side) and draws a heading away from where it was stuck."""

    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    blimp: BlimpGuidanceConfig = field(default_factory=BlimpGuidanceConfig)
    blimp_lookahead: float = 15.0
    wedge_s: float = 6.0
    wedge_m: float = 0.5
    backup_s: float = 2.0
    backup_v: float = -0.5
    backup_omega: float = 1.0


class RandomWalkPolicy:
    """Seeded random walk with obstacle avoidance (lower bound); one instance per robot."""

    uses_ground_truth = False

    def __init__(self, config: RandomWalkConfig | None = None) -> None:
        self.config = config if config is not None else RandomWalkConfig()
        self.explorer: RandomExplorer | None = None
        self.guidance: BlimpGuidance | None = None
        self.n_wedged = 0
        self._z_ref = 0.0
        self._rng: np.random.Generator | None = None
        self._track: deque[tuple[float, float, float]] = deque()
        self._backup_left = 0.0
        self._backup_omega = 0.0

    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        c = self.config
        sx, sy = view.scenario.site.size
        margin = min(c.exploration.bounds_margin, 0.2 * min(sx, sy))
        ex = ExplorationConfig(
            **{**vars(c.exploration), "bounds": (0.0, 0.0, sx, sy), "bounds_margin": margin}
        )
        self.explorer = RandomExplorer(ex, rng, theta0=float(view.pose[2]))
        self._rng = rng
        self._track.clear()
        self._backup_left, self.n_wedged = 0.0, 0
        if view.kind == "blimp":
            self.guidance = BlimpGuidance(c.blimp)
            self._z_ref = cruise_altitude(view)

    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        if self.explorer is None:
            raise RuntimeError("RandomWalkPolicy.act before reset")
        dt = _dt(view)
        if view.kind == "atrv_jr":
            return self._ground(obs, view, dt)
        self.explorer.step(view.pose, None, None, dt)  # only for θ_d (hold times, site bounds)
        th = self.explorer.theta_d
        L = self.config.blimp_lookahead
        target = (float(view.pose[0]) + L * math.cos(th), float(view.pose[1]) + L * math.sin(th))
        imu = obs.get("imu")
        rate = float(np.asarray(imu["rates"]).reshape(-1)[2]) if imu else None
        assert self.guidance is not None
        act = self.guidance.go_to(view.pose, view.z, view.vz, target, self._z_ref, dt, yaw_rate=rate)
        return act.astype(np.float32)

    def _ground(self, obs: Mapping[str, Any], view: RobotView, dt: float) -> np.ndarray:
        c = self.config
        assert self.explorer is not None and self._rng is not None
        x, y, th = (float(v) for v in view.pose[:3])
        if self._backup_left > 0.0:
            self._backup_left -= dt
            if self._backup_left <= 0.0:  # done backing up: a heading away from where it was stuck
                self.explorer.theta_d = float(wrap_angle(th + math.pi * self._rng.uniform(0.5, 1.5)))
            return ground_action(c.backup_v, self._backup_omega)
        self._track.append((view.t, x, y))
        while self._track and self._track[0][0] < view.t - c.wedge_s:
            self._track.popleft()
        t0, x0, y0 = self._track[0]
        if view.t - t0 >= c.wedge_s - 1.5 * dt and math.hypot(x - x0, y - y0) < c.wedge_m:
            self.n_wedged += 1
            self._track.clear()
            self._backup_left = c.backup_s
            self._backup_omega = c.backup_omega * float(self._rng.choice([-1.0, 1.0]))
            log.debug("%s random walk: wedged at (%.1f, %.1f), backing up", view.name, x, y)
            return ground_action(c.backup_v, self._backup_omega)
        ranges, angles = laser_scan(obs)
        rpy = obs["imu"]["rpy"] if obs.get("imu") else None
        v, w = self.explorer.step(view.pose, ranges, angles, dt, rpy=rpy)
        return ground_action(v, w)


# ----------------------------------------------------------------------------------- occupancy grid


@dataclass(frozen=True)
class OccupancyGrid:
    """Cells of ``resolution`` m over the site; ``blocked[i, j]`` for the cell centred at
    (x0 + (j + ½)·res, y0 + (i + ½)·res); ``clearance`` = distance (m) from a cell to the nearest
    blocked cell."""

    origin: tuple[float, float]
    resolution: float
    blocked: np.ndarray
    clearance: np.ndarray

    def cell(self, xy: Any) -> tuple[int, int]:
        x, y = float(xy[0]), float(xy[1])
        i = int(np.clip((y - self.origin[1]) // self.resolution, 0, self.blocked.shape[0] - 1))
        j = int(np.clip((x - self.origin[0]) // self.resolution, 0, self.blocked.shape[1] - 1))
        return i, j

    def center(self, ij: tuple[int, int]) -> np.ndarray:
        i, j = ij
        r = self.resolution
        return np.array([self.origin[0] + (j + 0.5) * r, self.origin[1] + (i + 0.5) * r])


def _rect(xx: np.ndarray, yy: np.ndarray, center: Any, size: Any, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = xx - center[0], yy - center[1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    return (np.abs(lx) <= size[0] / 2) & (np.abs(ly) <= size[1] / 2)


def occupancy_grid(
    sc: Scenario, resolution: float = 0.5, cover_radius: float = 2.0, victim_radius: float = 1.0
) -> OccupancyGrid:
    """What blocks the ATRV-Jr, from the scenario: buildings (intact or collapsed), walls, debris with
    ``blocks_ground``, tree trunks, parked cars, victims (a disc of ``victim_radius``), the
    enclosures of covered victims (``cover_radius``) and water patches (``kind = "water"``, their quay
    walls included; a bridge, the dry gap between two water patches, stays free). Moving people and
    cars are not in it (the behaviour law avoids them)."""
    if resolution <= 0:
        raise ValueError("resolution must be positive")
    sx, sy = sc.site.size
    ny, nx = int(math.ceil(sy / resolution)), int(math.ceil(sx / resolution))
    xx, yy = np.meshgrid((np.arange(nx) + 0.5) * resolution, (np.arange(ny) + 0.5) * resolution)
    b = np.zeros((ny, nx), dtype=bool)
    for bd in sc.buildings:
        b |= _rect(xx, yy, bd.center, bd.size, math.radians(bd.yaw_deg))
    for w in sc.walls:
        (x0, y0), (x1, y1) = w.start, w.end
        mid = ((x0 + x1) / 2, (y0 + y1) / 2)
        size = (math.hypot(x1 - x0, y1 - y0) + w.thickness, max(w.thickness, resolution))
        b |= _rect(xx, yy, mid, size, math.atan2(y1 - y0, x1 - x0))
    for d in sc.debris:
        if d.blocks_ground:
            b |= _rect(xx, yy, d.center, d.size, math.radians(d.yaw_deg))
    for t in sc.trees:
        b |= np.hypot(xx - t.position[0], yy - t.position[1]) <= max(t.trunk_radius, resolution / 2)
    for car in sc.cars:
        b |= _rect(xx, yy, car.position, car.size, math.radians(car.yaw_deg))
    for v in sc.victims:
        r = cover_radius if v.covered else victim_radius
        b |= np.hypot(xx - v.position[0], yy - v.position[1]) <= r
    for t in sc.terrain:
        if t.is_water:
            b |= points_in_polygon(xx, yy, t.polygon)
            for center, size, yaw in bank_walls(t.polygon, t.bank_thickness):
                b |= _rect(xx, yy, center, size, math.radians(yaw))
    clearance = ndimage.distance_transform_edt(~b) * resolution
    return OccupancyGrid((0.0, 0.0), float(resolution), b, clearance)


class GridPlanner:
    """Metric shortest paths on an :class:`OccupancyGrid` (Dijkstra, 8-connected). Cells closer than
    ``inflate`` m to an obstacle are forbidden; cells closer than ``prefer`` m cost up to
    ``1 + penalty`` times more per metre, so paths keep off walls where there is room."""

    def __init__(self, grid: OccupancyGrid, inflate: float, prefer: float = 2.0, penalty: float = 2.0):
        self.grid = grid
        ny, nx = grid.blocked.shape
        self.free = grid.clearance >= inflate
        cost = 1.0 + penalty * np.clip((prefer - grid.clearance) / max(prefer - inflate, 1e-9), 0.0, 1.0)
        idx = np.arange(ny * nx).reshape(ny, nx)
        rows, cols, w = [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = (slice(0, ny - di), slice(max(0, -dj), nx - max(0, dj)))
            b = (slice(di, ny), slice(max(0, dj), nx + min(0, dj)))
            ok = self.free[a] & self.free[b]
            rows.append(idx[a][ok])
            cols.append(idx[b][ok])
            w.append(grid.resolution * math.hypot(di, dj) * 0.5 * (cost[a][ok] + cost[b][ok]))
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        n = ny * nx
        self.graph = coo_matrix((np.r_[ww, ww], (np.r_[r, c], np.r_[c, r])), shape=(n, n)).tocsr()

    def nearest_free(self, xy: Any) -> int:
        """Index of the free cell nearest to ``xy`` (its own cell if free)."""
        i, j = self.grid.cell(xy)
        nx = self.free.shape[1]
        if self.free[i, j]:
            return i * nx + j
        fi, fj = np.nonzero(self.free)
        if not len(fi):
            raise CoopsimError("the occupancy grid has no free cell")
        k = int(np.argmin((fi - i) ** 2 + (fj - j) ** 2))
        return int(fi[k] * nx + fj[k])

    def distances(self, sources: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Weighted path lengths (m) and predecessors from each source cell to every cell."""
        return dijkstra(self.graph, directed=False, indices=sources, return_predecessors=True)

    def path(self, pred: np.ndarray, goal: int) -> np.ndarray:
        """Cell centres (n, 2) from the source of ``pred`` to ``goal`` (just the goal if unreachable)."""
        cells = [goal]
        while pred[cells[-1]] >= 0:
            cells.append(int(pred[cells[-1]]))
        nx = self.free.shape[1]
        return np.array([self.grid.center((c // nx, c % nx)) for c in reversed(cells)])


def greedy_tour(dist: np.ndarray) -> list[int]:
    """Greedy nearest-first order over targets 1..n starting from node 0, given the (n+1)×(n+1)
    distances; unreachable targets (inf) are left out."""
    order: list[int] = []
    cur, left = 0, set(range(1, len(dist)))
    while left:
        nxt = min(left, key=lambda k: (dist[cur, k], k))
        if not np.isfinite(dist[cur, nxt]):
            break
        order.append(nxt)
        left.remove(nxt)
        cur = nxt
    return order


#: about this many cells in the default learning tour (:func:`tour_cell`; rounded up per axis)
TOUR_WAYPOINTS = 12


def tour_cell(scenario: Any) -> float:
    """Default cell size (m) of the site tour: √(site area / :data:`TOUR_WAYPOINTS`), at least 10 m."""
    sx, sy = (float(v) for v in scenario.site.size)
    return max(10.0, math.sqrt(sx * sy / TOUR_WAYPOINTS))


def site_waypoints(scenario: Any, cell_m: float) -> list[np.ndarray]:
    """Centres of the ``cell_m`` × ``cell_m`` cells covering the site (row by row from the south-west)."""
    sx, sy = (float(v) for v in scenario.site.size)
    nx, ny = max(1, int(math.ceil(sx / cell_m))), max(1, int(math.ceil(sy / cell_m)))
    return [np.array([(i + 0.5) * sx / nx, (j + 0.5) * sy / ny]) for j in range(ny) for i in range(nx)]


# ------------------------------------------------------------------------------------------- oracle


@dataclass(frozen=True)
class OracleConfig:
    """resolution: grid cell (m); margin: clearance added to the robot radius when planning (m);
    cover_radius: radius (m) of the disc the oracle's grid blocks around a covered victim (its rubble
    ring is 3 × 2.2 m; the scoring grid blocks 2 m); arrive_m: a victim is reached when the robot is this
    close (m; at most the mission's reach radius − 0.25 m); dwell_s: time spent facing it so
    the camera sees it; lookahead_m: pure-pursuit look-ahead along the path (m); replan_s: the ground
    path is re-planned from the current pose this often (s); blimp_z_m: blimp cruise altitude (None:
    :func:`cruise_altitude`); blimp_arrive_m: horizontal arrival radius of the blimp (m), where it
    hovers for blimp_dwell_s (a few down-camera frames) before the next victim; tour: what the ground
    robot visits — ``"victims"`` (the upper bound of the rescue task) or ``"site"`` (the teleoperated
    learning tour of :mod:`coopsim.agents.teleop`: the centres of the ``tour_cell_m`` cells of the
    site, each taken to its nearest ground-reachable point, in greedy nearest-first order; no victim
    is known to it); tour_cell_m: None = :data:`TOUR_WAYPOINTS` cells over the site's area."""

    resolution: float = 0.5
    margin: float = 0.45
    cover_radius: float = 1.6
    arrive_m: float = 2.5
    dwell_s: float = 2.0
    lookahead_m: float = 2.0
    replan_s: float = 5.0
    blimp_z_m: float | None = None
    blimp_arrive_m: float = 3.0
    blimp_dwell_s: float = 4.0
    blimp: BlimpGuidanceConfig = field(default_factory=BlimpGuidanceConfig)
    tour: str = "victims"
    tour_cell_m: float | None = None

    def __post_init__(self) -> None:
        if self.tour not in ("victims", "site"):
            raise CoopsimError(f"OracleConfig.tour must be 'victims' or 'site', got {self.tour!r}")
        if self.tour_cell_m is not None and not (math.isfinite(self.tour_cell_m) and self.tour_cell_m > 0):
            raise CoopsimError(f"OracleConfig.tour_cell_m must be > 0, got {self.tour_cell_m!r}")


class OraclePolicy:
    """Metric planner with the true map and the true pose (upper bound); one instance per robot."""

    uses_ground_truth = True

    def __init__(self, config: OracleConfig | None = None) -> None:
        self.config = config if config is not None else OracleConfig()
        self.targets: list[np.ndarray] = []  # victim positions in visiting order
        self.visited: list[int] = []  # indices into targets
        self.path: np.ndarray = np.zeros((0, 2))
        self._planner: GridPlanner | None = None
        self._goal_cells: list[int] = []
        self._since_plan = 0.0
        self._dwell = 0.0
        self._guidance: BlimpGuidance | None = None
        self._z_ref = 0.0
        self._arrive = self.config.arrive_m
        self.goal_log: list[dict[str, Any]] = []
        """victim goals as the ATRV-Jr takes them: ``{"t", "kind": "victim", "xy"}`` (the blimp logs none)"""

    @staticmethod
    def _truth(view: RobotView) -> Mapping[str, Any]:
        if view.truth is None or "ground_truth" not in view.truth:
            raise CoopsimError(f"{view.name}: the oracle policy needs ground truth (RobotView.truth)")
        return view.truth["ground_truth"]

    def _pose(self, view: RobotView) -> np.ndarray:
        pose = np.asarray(self._truth(view)["pose"], dtype=float)
        return np.array([pose[0], pose[1], pose[5]])

    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        c = self.config
        sc = view.scenario
        pose = self._pose(view)
        self.visited, self._dwell = [], 0.0
        self.goal_log = []
        if view.kind == "atrv_jr":
            from coopsim.eval.rescue import reach_radius

            self._arrive = min(c.arrive_m, reach_radius(sc) - 0.25)
            victims = (
                [np.asarray(v.position, dtype=float) for v in sc.victims]
                if c.tour == "victims"
                else site_waypoints(sc, c.tour_cell_m)
                if c.tour_cell_m is not None
                else site_waypoints(sc, tour_cell(sc))
            )
            self._planner = GridPlanner(
                occupancy_grid(sc, c.resolution, cover_radius=c.cover_radius),
                inflate=KIND_RADIUS["atrv_jr"] + c.margin,
            )
            nodes = [self._planner.nearest_free(pose[:2])] + [self._planner.nearest_free(v) for v in victims]
            dist, _ = self._planner.distances(nodes)
            tour = greedy_tour(dist[:, nodes])
            if len(tour) < len(victims):
                log.info(
                    "%s oracle: %d victim(s) unreachable on the ground", view.name, len(victims) - len(tour)
                )
            self._goal_cells = [nodes[k] for k in tour]
            self.targets = [victims[k - 1] for k in tour]
            if c.tour == "site":  # a waypoint in a building or the water: its nearest free cell instead
                nx = self._planner.free.shape[1]
                self.targets = [self._planner.grid.center((n // nx, n % nx)) for n in self._goal_cells]
            self._replan(pose, view.t)
            return
        self._guidance = BlimpGuidance(c.blimp)
        self._z_ref = float(c.blimp_z_m) if c.blimp_z_m is not None else cruise_altitude(view)
        self.targets = []
        cur = pose[:2]
        for covered in (True, False):
            pts = [np.asarray(v.position, dtype=float) for v in sc.victims if v.covered == covered]
            while pts:
                cur = pts.pop(int(np.argmin([np.hypot(*(q - cur)) for q in pts])))
                self.targets.append(cur)

    def _replan(self, pose: np.ndarray, t: float | None = None) -> None:
        """Shortest path from the current pose to the next victim of the tour; ``t``: a new leg starts
        (the victim is taken as the goal, logged in ``goal_log``)."""
        assert self._planner is not None
        self._since_plan = 0.0
        k = len(self.visited)
        if k >= len(self.targets):
            self.path = np.zeros((0, 2))
            return
        if t is not None:
            xy = (float(self.targets[k][0]), float(self.targets[k][1]))
            self.goal_log.append({"t": float(t), "kind": "victim", "xy": xy})
        _, pred = self._planner.distances([self._planner.nearest_free(pose[:2])])
        self.path = self._planner.path(pred[0], self._goal_cells[k])

    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        return self._ground(obs, view) if view.kind == "atrv_jr" else self._air(view)

    def _ground(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        c = self.config
        pose = self._pose(view)
        k = len(self.visited)
        if k >= len(self.targets):
            return ground_action(0.0, 0.0)
        goal = self.targets[k]
        if np.hypot(*(goal - pose[:2])) <= self._arrive:
            # face the victim for dwell_s so the camera sees it, then plan the next leg
            err = float(wrap_angle(bearing(pose[:2], goal) - pose[2]))
            self._dwell += _dt(view)
            if self._dwell >= c.dwell_s and abs(err) < 0.3:
                self.visited.append(k)
                self._dwell = 0.0
                self._replan(pose, view.t)
            return ground_action(0.0, float(np.clip(2.0 * err, -1.5, 1.5)))
        self._since_plan += _dt(view)
        if self._since_plan >= c.replan_s:
            self._replan(pose)
        target = self._lookahead(pose[:2], goal)
        ranges, angles = laser_scan(obs)
        v, w = behavior_command(float(wrap_angle(bearing(pose[:2], target) - pose[2])), ranges, angles)
        return ground_action(v, w)

    def _lookahead(self, xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The first path point at least lookahead_m away, after the path point nearest to ``xy``."""
        if len(self.path) == 0:
            return goal
        i = int(np.argmin(np.hypot(*(self.path - xy).T)))
        ahead = np.flatnonzero(np.hypot(*(self.path[i:] - xy).T) >= self.config.lookahead_m)
        return self.path[i + ahead[0]] if len(ahead) else goal

    def _air(self, view: RobotView) -> np.ndarray:
        c = self.config
        g = self._truth(view)
        pose = self._pose(view)
        k = len(self.visited)
        if k < len(self.targets) and np.hypot(*(self.targets[k] - pose[:2])) <= c.blimp_arrive_m:
            self._dwell += _dt(view)  # hover over it for a few camera frames, then the next one
            if self._dwell >= c.blimp_dwell_s:
                self.visited.append(k)
                self._dwell = 0.0
                k += 1
        target = self.targets[min(k, len(self.targets) - 1)] if self.targets else pose[:2]
        assert self._guidance is not None
        act = self._guidance.go_to(
            pose,
            float(np.asarray(g["position"])[2]),
            float(np.asarray(g["linear_velocity"])[2]),
            target,
            self._z_ref,
            _dt(view),
            yaw_rate=float(np.asarray(g["angular_velocity"])[2]),
            v_forward=float(np.asarray(g["body_velocity"])[0]),
        )
        return act.astype(np.float32)


@register("random_walk")
def _random_walk(config: RandomWalkConfig | None = None, **_: Any) -> RandomWalkPolicy:
    """The mission's keyword arguments (robot, kind, scenario, endpoint) are not needed: the policy is
    built per robot and reads the rest from its RobotView."""
    return RandomWalkPolicy(config)


@register("oracle")
def _oracle(config: OracleConfig | None = None, **_: Any) -> OraclePolicy:
    return OraclePolicy(config)
