"""Per-run metrics (DESIGN.md §9; definitions in docs/evaluation.md).

Pure functions on arrays; they read ground truth (victim positions, places) because they score a run —
no algorithm of the robots may call them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as _MplPath
from scipy import stats
from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

#: a victim counts as found when reported within this distance of its true position (appendix A)
FOUND_RADIUS_M = 5.0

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
    "comms_delivered": "messages from the robots that reached the server",
    "comms_lost": "message transmissions lost on the way (per try)",
    "comms_relayed": "transmissions that went through the blimp relay",
    "comms_resent": "transmissions that were resends of an unacknowledged observation batch",
    "observations_stored": "observations in the server's store at the end",
    "server_latency_s": "mean wall time from an observation batch arriving to the map update with it (s)",
    "sim_time_s": "simulated duration of the run (s)",
    "real_time_factor": "sim time / wall time of the mission loop",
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
