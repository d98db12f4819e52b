"""Per-run metrics (DESIGN.md §9; definitions in docs/evaluation.md).

Pure functions on arrays; they read ground truth (victim positions, places) because they score a run —
no algorithm of the robots may call them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.path import Path as _MplPath
from scipy import stats
from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

#: a victim counts as found when reported within this distance of its true position (appendix A)
FOUND_RADIUS_M = 5.0

#: plans toward goals farther than this (m) count in plan_len_far_mean (issue 11: ">= 3 states beyond 30 m")
FAR_GOAL_M = 30.0

#: the metric columns of a results table, in order, with their definitions (docs/evaluation.md lists
#: them from here). NaN (an empty cell) means "not defined for this run", e.g. time to all when not
#: every victim was found; summaries skip NaNs.
METRICS: dict[str, str] = {
    "victims_total": "victims in the scenario",
    "victims_found": "true victims with a report within found_radius_m (5 m) of them; each counts once",
    "victims_found_frac": "victims_found / victims_total",
    "false_reports": "reports farther than found_radius_m from every victim",
    "duplicate_reports": "reports near only victims already found",
    "time_to_first_s": "sim time of the first found victim (s; NaN if none)",
    "time_to_all_s": "sim time when the last victim was found (s; NaN unless all were found)",
    "time_to_half_s": "sim time when half the victims (rounded up) had been found (s; NaN if fewer were)",
    "time_to_last_s": "sim time of the last victim found, i.e. when the run reached its final count (s)",
    "success": "1 if the mission goal was met (find_victims: every victim found; map: >= 2 states; "
    "reach_place: a ground robot inside goal_place at the end), else 0",
    "collisions": "control ticks a robot spent in contact with anything but the ground, summed over robots",
    "path_length_ground_m": "length of the ground robots' true trajectories (m, summed)",
    "path_length_air_m": "length of the blimps' true horizontal trajectories (m, summed)",
    "localization_accuracy": "fraction of ticks whose most probable state maps to the true place "
    "(each state mapped to the place it co-occurs with most), ground robots",
    "map_ari": "adjusted Rand index of the observations' state assignments vs the true places",
    "map_nmi": "normalised mutual information of the same assignments vs the true places",
    "n_states": "number of states of the final map",
    "link_diff_mean": "mean |a_ij(ground) - a_ij(blimp)| over the off-diagonal links of the final map",
    "links_air_only": "links open for the blimp (a_ij >= 0.1) and blocked for the ground robot (< 0.02)",
    "debris_link_pairs": "state pairs of the final map on opposite sides of ground-blocking debris "
    "(at most 30 m apart)",
    "debris_links_ground_mean": "mean a_ij of the ATRV-Jr kind over those pairs (≈ 0: the debris blocks it)",
    "debris_links_air_mean": "mean a_ij of the blimp kind over the same pairs",
    "map_updates": "map versions the server published",
    "map_last_update_s": "sim time of the last map version the robots received (s); a map that froze "
    "(a robot out of radio range, a stalled server) ends well before sim_time_s",
    "comms_delivered": "messages from the robots that reached the server",
    "comms_lost": "message transmissions lost on the way (per try)",
    "comms_relayed": "transmissions that went through a blimp relay (any blimp in range of both ends)",
    # large teams (issue 14): the server's victim allocation and the per-tick trace of the goals
    "goal_conflict_ticks": "control ticks on which two ground robots drove to one victim (victim goals "
    "within found_radius_m of each other, or the same allocated victim); 0 with the allocation",
    "victim_goal_changes": "victim goals the ground robots adopted (rows of the report's goal_trace)",
    "allocation_solves": "Hungarian re-solves of the server's victim allocation (one per map update; "
    "0 with mission.allocation = none)",
    "comms_resent": "transmissions that were resends of an unacknowledged observation batch",
    "comms_dropped": "oldest unacknowledged observations a robot dropped from its bounded resend "
    "queue (RobotClient max_pending)",
    "observations_stored": "observations in the server's store at the end (with --server: the ones "
    "it acked to this run's robots, a lower bound: acks in flight at the end are not counted)",
    "server_latency_s": "mean wall time from an observation batch arriving to the map update with it (s)",
    "sim_time_s": "simulated duration of the run (s)",
    "real_time_factor": "sim time / wall time of the mission loop",
    # the rescue task (appendix A): the ground robot reaches the victims (coopsim.eval.rescue)
    "victims_reachable": "ground-reachable victims: a free cell of the true obstacle grid within "
    "reach_radius_m (3 m) of the victim is connected to a ground robot's start",
    "victims_reached": "ground-reachable victims whose true position a ground robot's true position "
    "came within reach_radius_m of",
    "victims_reached_frac": "victims_reached / victims_reachable (pooled over runs with a Wilson interval)",
    "victims_reached_unreachable": "victims reached that the grid calls unreachable (should be 0: a "
    "too-conservative grid)",
    "all_reached": "1 if every ground-reachable victim was reached, else 0 (empty without reachable victims)",
    "spl_mean": "mean SPL over the ground-reachable victims: SPL_i = S_i l_i / max(p_i, l_i), l_i the "
    "shortest ground path on the true grid from where the robot took victim i as its goal, p_i the path "
    "it drove until it reached it; 0 for victims not reached or never taken as a goal",
    "victims_no_goal": "ground-reachable victims no ground robot took as a goal (their SPL is 0); for a "
    "policy without a goal log, those never reported nor reached",
    "time_to_first_reached_s": "sim time a ground robot first reached a victim (s; empty if none)",
    "time_to_last_reached_s": "sim time of the last victim reached (s; empty if none)",
    "time_to_all_reached_s": "sim time when every ground-reachable victim had been reached (s; empty "
    "unless all were)",
    "ended": "why the run ended: all_reached (every ground-reachable victim reached and every victim "
    "found, with stop_when_reached), time_limit, flip (an ATRV-Jr flipped), crash (a blimp crashed) or "
    "interrupted",
    "failure_reason": "what made the run a failure, e.g. 'atrvjr_0 flipped at 50.1 s' (empty if none)",
    "flips": "robots the env terminated (ATRV-Jr flipped, blimp crashed); any ends the run as a failure",
    # steering and planning of the ground policy (read from the policy; empty when it does not report)
    **{
        f"steer_counts_{s}": f"control ticks the ground robots' heading was set by '{s}' ({what})"
        for s, what in (
            ("link_heading", "θ_ij of the next planned link, (4.26)"),
            ("plan_state", "toward the next planned state"),
            ("link_transit", "the last planned step kept in transit while lost, (4.26)-(4.27)"),
            ("victim_camera", "the last metres to a victim its own camera sees"),
            ("bearing", "straight bearing to the goal position"),
            ("explore", "exploration toward the frontier"),
            ("look", "turning on the spot at the goal"),
            ("unstick", "backing out of a wedge"),
            ("learn", "learning-phase random exploration"),
            ("comms_return", "returning toward the last good radio link"),
            ("keep_inside", "back onto the site from beyond its edge (EKF pose)"),
            ("final_approach", "toward the reported victim inside the goal's state or its last metres"),
            ("frontier_plan", "the next link of a plan to the frontier of its own links"),
            ("frontier_heading", "at the frontier, the heading of the other kind's link out of it"),
        )
    },
    "goal_driving_ticks": "control ticks the ground robots drove with a victim as their goal",
    "plan_steer_share": "share of those ticks steered by a plan step (link_heading + plan_state + "
    "link_transit)",
    "plans": "plans the ground robots made",
    "plans_far": "plans toward goals more than 30 m away",
    "plan_len_far_mean": "mean plan length (states) of the plans toward goals more than 30 m away",
    "plan_unexperienced_share": "share of the plans with a transition the robot's kind never made",
}

# the map and localization measures (coopsim.eval.map_measures) are metric columns too
from coopsim.eval.map_measures import MAP_MEASURES  # noqa: E402

METRICS.update({k: v for k, v in MAP_MEASURES.items() if k not in METRICS})

#: the mission's proportions: metric → (numerator column, denominator column; None = one per run).
#: Summaries pool them over runs (k = Σ numerator, n = Σ denominator) with a Wilson 95 % interval
#: (:func:`wilson_ci`) instead of the Student-t interval of the other metrics.
PROPORTIONS: dict[str, tuple[str, str | None]] = {
    "victims_reached_frac": ("victims_reached", "victims_reachable"),
    "victims_found_frac": ("victims_found", "victims_total"),
    "success": ("success", None),
    "all_reached": ("all_reached", None),
}


@dataclass(frozen=True)
class VictimScore:
    n_victims: int
    found: tuple[int, ...]  # indices of the true victims found, in the order they were found
    found_times: tuple[float, ...]  # sim time at which each was first found
    n_reports: int
    n_duplicates: int  # reports of a victim already found
    n_false: int  # reports farther than the radius from every victim

    @property
    def n_found(self) -> int:
        return len(self.found)

    @property
    def time_to_first(self) -> float:
        return self.found_times[0] if self.found_times else float("nan")

    @property
    def time_to_all(self) -> float:
        return self.found_times[-1] if self.n_found == self.n_victims and self.n_victims else float("nan")

    def time_to(self, k: int) -> float:
        """Sim time when the k-th victim was found (NaN if fewer than k were; k ≥ 1)."""
        if k < 1:
            raise ValueError("k must be >= 1")
        return self.found_times[k - 1] if self.n_found >= k else float("nan")


def score_victims(
    reports: Sequence[tuple[float, float, float]],
    victims: np.ndarray,
    radius: float = FOUND_RADIUS_M,
) -> VictimScore:
    """Match victim reports ``(time, x, y)`` against true positions ``victims`` (V, 2).

    Reports are taken in time order; each one finds the nearest not-yet-found victim within ``radius``
    (inclusive). A report near only already-found victims is a duplicate and counts nothing; a report
    farther than ``radius`` from every victim is a false report.
    """
    v = np.asarray(victims, dtype=float).reshape(-1, 2)
    if radius <= 0:
        raise ValueError("radius must be positive")
    found: list[int] = []
    times: list[float] = []
    dup = false = 0
    for t, x, y in sorted(reports, key=lambda r: r[0]):
        if not np.isfinite([t, x, y]).all():
            raise ValueError(f"victim report ({t}, {x}, {y}) is not finite")
        if len(v) == 0:
            false += 1
            continue
        d = np.hypot(v[:, 0] - x, v[:, 1] - y)
        near = np.flatnonzero(d <= radius)
        if len(near) == 0:
            false += 1
            continue
        fresh = [i for i in near[np.argsort(d[near])] if i not in found]
        if not fresh:
            dup += 1
            continue
        found.append(int(fresh[0]))
        times.append(float(t))
    return VictimScore(len(v), tuple(found), tuple(times), len(reports), dup, false)


def path_length(xy: np.ndarray) -> float:
    """Length of a polyline (n, 2) in metres."""
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) > 1 else 0.0


def place_labels(xy: np.ndarray, places: Sequence[Sequence[Sequence[float]]]) -> np.ndarray:
    """Index of the ground-truth place (polygon) holding each point; -1 outside every place.

    Where places overlap, the first one listed wins.
    """
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    out = np.full(len(p), -1, dtype=np.int64)
    for k, poly in enumerate(places):
        inside = _MplPath(np.asarray(poly, dtype=float)).contains_points(p) & (out < 0)
        out[inside] = k
    return out


def map_quality(states: np.ndarray, places: np.ndarray) -> tuple[float, float]:
    """Adjusted Rand index and normalised mutual information of state assignments vs place labels,
    over the samples that lie in some place (label ≥ 0)."""
    s = np.asarray(states)
    p = np.asarray(places)
    keep = p >= 0
    if keep.sum() < 2:
        return float("nan"), float("nan")
    return float(adjusted_rand_score(p[keep], s[keep])), float(normalized_mutual_info_score(p[keep], s[keep]))


def localization_accuracy(estimated: np.ndarray, places: np.ndarray) -> float:
    """Fraction of ticks whose estimated state maps to the true place.

    Each state is mapped to the place it co-occurs with most often (majority vote over the run), so
    the score measures consistency of the state estimate with the ground truth, independent of ids.
    """
    e = np.asarray(estimated)
    p = np.asarray(places)
    keep = (p >= 0) & (e >= 0)
    if not keep.any():
        return float("nan")
    e, p = e[keep], p[keep]
    correct = 0
    for s in np.unique(e):
        labels = p[e == s]
        correct += int(np.bincount(labels).max())
    return correct / len(e)


def link_difference(A_a: np.ndarray, A_b: np.ndarray, blocked: float = 0.02, open_: float = 0.1) -> dict:
    """How two robot kinds' transition matrices differ (same state order).

    Returns the mean absolute difference of the off-diagonal entries and the number of links open
    (≥ ``open_``) for one kind while blocked (< ``blocked``) for the other, in each direction.
    """
    a = np.asarray(A_a, dtype=float)
    b = np.asarray(A_b, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"transition matrices must be square and alike, got {a.shape} and {b.shape}")
    off = ~np.eye(len(a), dtype=bool)
    return {
        "mean_abs_diff": float(np.abs(a - b)[off].mean()) if off.any() else 0.0,
        "open_a_blocked_b": int(np.sum(off & (a >= open_) & (b < blocked))),
        "open_b_blocked_a": int(np.sum(off & (b >= open_) & (a < blocked))),
    }


def spl(reached: bool, shortest: float, driven: float) -> float:
    """Success weighted by path length for one episode: S · l / max(p, l) (Anderson et al. 2018).

    ``shortest`` l: the shortest path length from the start to the goal region; ``driven`` p: the path
    length actually driven. 0 when not reached; 1 when reached and the start was already in the goal
    region (l = 0)."""
    if not reached:
        return 0.0
    l, p = float(shortest), float(driven)
    if not (l >= 0 and p >= 0):
        raise ValueError(f"path lengths must be >= 0, got shortest {shortest}, driven {driven}")
    if l == 0.0:
        return 1.0
    return l / max(p, l)


def wilson_ci(k: int | float, n: int | float) -> tuple[float, float, float]:
    """Proportion k/n and its 95 % Wilson score interval (``scipy.stats.binomtest(k, n)
    .proportion_ci(method="wilson")``); NaNs for n = 0."""
    k, n = int(round(k)), int(round(n))
    if n <= 0:
        return float("nan"), float("nan"), float("nan")
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return k / n, float(ci.low), float(ci.high)


#: steering sources that count as "steered by a plan step" (θ_ij of the next link, or the next state)
PLAN_SOURCES = ("link_heading", "plan_state", "link_transit")


def steering_metrics(
    steer_counts: Sequence[Mapping[str, int]],
    goal_ticks: Sequence[Mapping[str, int]],
    plan_logs: Sequence[Sequence[Mapping[str, Any]]],
    far_m: float = FAR_GOAL_M,
) -> dict[str, float | int]:
    """Steering and planning statistics of the ground robots (their policies' ``steer_counts``,
    ``goal_ticks`` and ``plan_log``, one entry per robot that has them; empty = not reported).

    ``steer_counts_<source>`` (summed ticks per steering source; the known sources are always present
    once any robot reports), ``goal_driving_ticks`` and ``plan_steer_share`` (share of the victim-goal
    ticks steered by :data:`PLAN_SOURCES`), ``plans``, ``plans_far`` and ``plan_len_far_mean`` (mean
    ``n_states`` of the plans whose ``goal_dist_m`` > ``far_m``), ``plan_unexperienced_share`` (share of
    the plans with ``unexperienced`` > 0)."""
    out: dict[str, float | int] = {}
    if steer_counts:
        known = [s.removeprefix("steer_counts_") for s in METRICS if s.startswith("steer_counts_")]
        total: dict[str, int] = dict.fromkeys(known, 0)
        for c in steer_counts:
            for k, v in c.items():
                total[k] = total.get(k, 0) + int(v)
        out.update({f"steer_counts_{k}": v for k, v in total.items()})
    if goal_ticks:
        g: dict[str, int] = {}
        for c in goal_ticks:
            for k, v in c.items():
                g[k] = g.get(k, 0) + int(v)
        n = sum(g.values())
        out["goal_driving_ticks"] = n
        out["plan_steer_share"] = sum(g.get(s, 0) for s in PLAN_SOURCES) / n if n else float("nan")
    if plan_logs:
        plans = [p for log in plan_logs for p in log]
        far = [int(p["n_states"]) for p in plans if float(p["goal_dist_m"]) > far_m]
        out["plans"] = len(plans)
        out["plans_far"] = len(far)
        out["plan_len_far_mean"] = float(np.mean(far)) if far else float("nan")
        out["plan_unexperienced_share"] = (
            sum(int(p.get("unexperienced", 0)) > 0 for p in plans) / len(plans) if plans else float("nan")
        )
    return out


def mean_ci95(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean, half-width of the 95 % Student-t confidence interval, and n (NaNs dropped)."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return float("nan"), float("nan"), 0
    if n == 1:
        return float(x[0]), float("nan"), 1
    half = float(stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / np.sqrt(n))
    return float(x.mean()), half, n
