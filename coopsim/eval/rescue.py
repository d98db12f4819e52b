"""The rescue task of appendix A, scored: victims *reached* by the ground robot and SPL (docs/evaluation.md).

The aerial robot finds and annotates victims on the shared map; the ground robot must reach them (its
TRUE position within ``mission.reach_radius_m``, default 3 m) to deliver aid. Ground truth is read here
for scoring only — no robot algorithm may call this module.

* **Ground-reachable** victims: a free cell of the true obstacle grid (:func:`coopsim.baselines.
  occupancy_grid`, the oracle's) lies within the reach radius of the victim and is connected to a
  ground robot's start (:class:`RescueGrid`). A cell is free when its centre is at least the ATRV-Jr's
  radius plus half a cell from every blocked cell centre (so a slot narrower than ~1.5 m is closed).
* **SPL** (success weighted by path length, Anderson et al. 2018) per victim i:
  SPL_i = S_i · l_i / max(p_i, l_i) (:func:`coopsim.eval.metrics.spl`), S_i = 1 when the robot reached
  it, l_i = the shortest ground path on that grid from the robot's true position when it FIRST took
  the victim as its goal to within the reach radius, p_i = the path it really drove from then until it
  reached it. A policy says when it takes a goal through its ``goal_log`` (a list of
  ``{"t", "kind": "victim" | "explore", "xy"}``); a victim goal is the true victim nearest ``xy``
  within ``mission.found_radius_m``. For a policy without a goal log (the random walk) the start is
  the first report of the victim by anyone, or the mission start if the robot got there before any
  report. Victims never taken as a goal score 0 (counted in ``victims_no_goal``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsim.eval.metrics import path_length, spl

__all__ = [
    "DEFAULT_REACH_RADIUS_M",
    "RescueGrid",
    "RescueScore",
    "RescueTracker",
    "VictimRescue",
    "goal_starts",
    "reach_radius",
    "score_rescue",
]

#: a victim is reached when a ground robot's true position comes this close (m), unless the scenario's
#: ``mission.reach_radius_m`` says otherwise
DEFAULT_REACH_RADIUS_M = 3.0


def reach_radius(sc: Any) -> float:
    """The scenario's ``mission.reach_radius_m`` (3 m when the schema has no such field)."""
    return float(getattr(sc.mission, "reach_radius_m", DEFAULT_REACH_RADIUS_M))


class RescueGrid:
    """Shortest ground paths to within the reach radius of each victim, on the true obstacle grid.

    ``planner`` is a :class:`coopsim.baselines.GridPlanner` without the clearance preference (edge
    weights are pure metric length); ``targets[v]`` the free cells within ``radius`` of victim v."""

    def __init__(self, sc: Any, radius: float | None = None, resolution: float = 0.5) -> None:
        from coopsim.baselines import GridPlanner, occupancy_grid
        from coopsim.scenario import KIND_RADIUS

        self.radius = reach_radius(sc) if radius is None else float(radius)
        if not self.radius > 0:
            raise ValueError(f"reach radius must be > 0, got {self.radius}")
        grid = occupancy_grid(sc, resolution)
        inflate = KIND_RADIUS["atrv_jr"] + 0.5 * resolution
        self.planner = GridPlanner(grid, inflate=inflate, prefer=inflate)
        self.victims = np.array([v.position for v in sc.victims], dtype=float).reshape(-1, 2)
        ny, nx = grid.blocked.shape
        ii, jj = np.mgrid[0:ny, 0:nx]
        cx = grid.origin[0] + (jj + 0.5) * grid.resolution
        cy = grid.origin[1] + (ii + 0.5) * grid.resolution
        free = self.planner.free
        self.targets: list[np.ndarray] = []
        for vx, vy in self.victims:
            near = free & (np.hypot(cx - vx, cy - vy) <= self.radius)
            self.targets.append(np.flatnonzero(near.ravel()))

    def distances_from(self, xy: Sequence[float]) -> np.ndarray:
        """Per victim: the shortest ground path (m) from ``xy`` to within the reach radius (0 when
        already there, inf when no free cell near the victim is connected to ``xy``'s cell)."""
        p = np.asarray(xy, dtype=float)[:2]
        src = self.planner.nearest_free(p)
        d = self.planner.distances([src])[0][0]
        out = np.full(len(self.victims), np.inf)
        for k, cells in enumerate(self.targets):
            if np.hypot(*(self.victims[k] - p)) <= self.radius:
                out[k] = 0.0
            elif len(cells):
                out[k] = float(d[cells].min())
        return out

    def reachable(self, starts: Sequence[Sequence[float]]) -> np.ndarray:
        """Victims with a free cell within the reach radius connected to any of the ``starts``."""
        ok = np.zeros(len(self.victims), dtype=bool)
        for s in starts:
            ok |= np.isfinite(self.distances_from(s))
        return ok


class RescueTracker:
    """Live bookkeeping for the mission loop: which victims a ground robot has reached (true position
    within the reach radius), when and by whom — for the events and the stop-when-reached option."""

    def __init__(self, victims: np.ndarray, radius: float, reachable: np.ndarray) -> None:
        self.victims = np.asarray(victims, dtype=float).reshape(-1, 2)
        self.radius = float(radius)
        self.reachable = np.asarray(reachable, dtype=bool)
        self.reached_t: dict[int, float] = {}
        self.reached_by: dict[int, str] = {}

    def update(self, t: float, positions: Mapping[str, Sequence[float]]) -> list[int]:
        """Record the victims first reached at ``t`` by the ground robots at ``positions``; returns them."""
        new = []
        for robot, xy in positions.items():
            d = np.hypot(self.victims[:, 0] - xy[0], self.victims[:, 1] - xy[1])
            for k in np.flatnonzero(d <= self.radius):
                if int(k) not in self.reached_t:
                    self.reached_t[int(k)] = float(t)
                    self.reached_by[int(k)] = robot
                    new.append(int(k))
        return new

    @property
    def n_reachable(self) -> int:
        return int(self.reachable.sum())

    def all_reached(self) -> bool:
        """True when there are ground-reachable victims and a ground robot reached every one."""
        return self.n_reachable > 0 and all(int(k) in self.reached_t for k in np.flatnonzero(self.reachable))


def goal_starts(
    goal_log: Sequence[Mapping[str, Any]] | None, victims: np.ndarray, found_radius: float
) -> dict[int, float]:
    """Victim index → sim time the robot FIRST took it as its goal: ``kind = "victim"`` entries, each
    matched to the true victim nearest its ``xy`` within ``found_radius`` (others are ignored)."""
    v = np.asarray(victims, dtype=float).reshape(-1, 2)
    out: dict[int, float] = {}
    for g in goal_log or ():
        if g.get("kind") != "victim" or not len(v):
            continue
        x, y = (float(c) for c in g["xy"][:2])
        d = np.hypot(v[:, 0] - x, v[:, 1] - y)
        k = int(np.argmin(d))
        if d[k] <= found_radius and k not in out:
            out[k] = float(g["t"])
    return out


@dataclass
class VictimRescue:
    """One victim's row of the rescue score."""

    reachable: bool
    reached: bool = False
    """a ground robot's true position came within the reach radius (at any time)"""
    reached_t: float = math.nan
    reached_by: str | None = None
    goal_t: float = math.nan
    """start of the SPL leg: the first time the robot that reached it took it as a goal (or the
    report time / mission start for a policy without a goal log); NaN = never"""
    shortest_m: float = math.nan
    driven_m: float = math.nan
    spl: float = 0.0


@dataclass
class RescueScore:
    victims: list[VictimRescue] = field(default_factory=list)

    def metrics(self) -> dict[str, float | int]:
        """The flat metrics (names as in :data:`coopsim.eval.metrics.METRICS`)."""
        reach = [v for v in self.victims if v.reachable]
        got = [v for v in reach if v.reached]
        times = sorted(v.reached_t for v in got)
        n = len(reach)
        return {
            "victims_reachable": n,
            "victims_reached": len(got),
            "victims_reached_frac": len(got) / n if n else math.nan,
            "victims_reached_unreachable": sum(v.reached and not v.reachable for v in self.victims),
            "all_reached": int(len(got) == n) if n else math.nan,
            "spl_mean": float(np.mean([v.spl for v in reach])) if n else math.nan,
            "victims_no_goal": sum(not math.isfinite(v.goal_t) for v in reach),
            "time_to_first_reached_s": times[0] if times else math.nan,
            "time_to_last_reached_s": times[-1] if times else math.nan,
            "time_to_all_reached_s": times[-1] if n and len(got) == n else math.nan,
        }


def _first_within(traj: np.ndarray, xy: np.ndarray, radius: float, start: int = 0) -> int | None:
    if start >= len(traj):
        return None
    d = np.hypot(traj[start:, 0] - xy[0], traj[start:, 1] - xy[1])
    hit = np.flatnonzero(d <= radius)
    return int(start + hit[0]) if len(hit) else None


def score_rescue(
    grid: RescueGrid,
    times: np.ndarray,
    trajectories: Mapping[str, np.ndarray],
    goal_logs: Mapping[str, Sequence[Mapping[str, Any]] | None],
    report_times: Mapping[int, float],
    found_radius: float,
    reachable: np.ndarray | None = None,
) -> RescueScore:
    """Score the rescue task of a run.

    times: the sim times (n,) of the trajectory samples; trajectories: ground robot → true (x, y) (n, 2);
    goal_logs: ground robot → its policy's goal log, or None for a policy without one; report_times:
    victim index → sim time it was first found (reported by anyone); reachable: the ground-reachable
    victims (default: from each robot's first sample)."""
    t = np.asarray(times, dtype=float)
    trajs = {a: np.asarray(p, dtype=float).reshape(-1, 2) for a, p in trajectories.items()}
    V = grid.victims
    if reachable is None:
        reachable = grid.reachable([p[0] for p in trajs.values() if len(p)])
    out = RescueScore([VictimRescue(bool(r)) for r in reachable])
    R = grid.radius
    dist_cache: dict[tuple[str, int], np.ndarray] = {}
    for k, row in enumerate(out.victims):
        for a, traj in trajs.items():
            first = _first_within(traj, V[k], R)
            if first is not None and (not row.reached or t[first] < row.reached_t):
                row.reached, row.reached_t, row.reached_by = True, float(t[first]), a
        best = None  # (reach time, robot, start index, reach index)
        for a, traj in trajs.items():
            log = goal_logs.get(a)
            if log is not None:
                t0 = goal_starts(log, V, found_radius).get(k)
            else:  # no goal log: from the first report, or the mission start if reached before it
                t0 = report_times.get(k)
                first = _first_within(traj, V[k], R)
                if first is not None and (t0 is None or t[first] < t0):
                    t0 = 0.0
            if t0 is None:
                continue
            k0 = int(np.searchsorted(t, t0 - 1e-9))
            kr = _first_within(traj, V[k], R, k0)
            cand = (t[kr] if kr is not None else math.inf, a, k0, kr, t0)
            if best is None or cand[0] < best[0]:
                best = cand
        if best is None:
            continue
        _, a, k0, kr, t0 = best
        row.goal_t = float(t0)
        if kr is None:
            continue
        traj = trajs[a]
        if (a, k0) not in dist_cache:
            dist_cache[(a, k0)] = grid.distances_from(traj[k0])
        l_i = float(dist_cache[(a, k0)][k])
        if not math.isfinite(l_i):  # the grid has no path the robot found anyway: the straight-line bound
            l_i = max(0.0, float(np.hypot(*(traj[k0] - V[k]))) - R)
        p_i = path_length(traj[k0 : kr + 1])
        row.shortest_m, row.driven_m = l_i, p_i
        row.spl = spl(True, l_i, p_i)
    return out
