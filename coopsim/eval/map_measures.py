"""Map and localization measures beside their null baselines (issue 10 point 6; DESIGN.md §9;
definitions in docs/evaluation.md, "Map and localization measures").

Pure functions on arrays, plus one adapter, :func:`map_measures`, that takes them from a finished
mission. They read ground truth (the true places, the true trajectories) because they score a run — no
algorithm of the robots may call them.

Map partition (the server's stored observations, each assigned to its most probable state of the final
map, against the true place of the robot at that time):

- purity = Σ_states max_place n(state, place) / n — do the states split places apart? (1 state per
  place or finer gives 1; one state for everything gives the largest place's share);
- completeness = Σ_places max_state n(state, place) / n — does each place keep to one state?
- ARI and NMI (scikit-learn), as :func:`coopsim.eval.metrics.map_quality`.

Localization: each ground robot's most probable state at each localization tick against its true
place, with every state mapped to the place it co-occurs with most (:func:`mapped_accuracy`). The same
majority rule scores the null baselines on the **same ticks**: a fixed grid of 10 m and of 20 m cells
laid on the robot's EKF pose, and one state for everything. Mapping and scoring on the same ticks
favours fine partitions (a partition with one label per tick scores 1), so a held-out variant fits the
mapping on the first half of each robot's ticks and scores the second half (at the places the first
half saw).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "CROSS_KIND_MIN_ROWS",
    "GPS_GAP_S",
    "GRID_CELLS_M",
    "KINDS",
    "EARLY_MAP_S",
    "LATE_AFTER_S",
    "MAP_MEASURES",
    "contingency",
    "cross_kind_share",
    "fix_times",
    "gps_denied_mask",
    "grid_cells",
    "heldout_split",
    "localization_measures",
    "map_measures",
    "mapped_accuracy",
    "partition_scores",
    "represented_places",
]

log = logging.getLogger(__name__)

#: robot kinds with per-kind map measures (the scenario schema's kinds)
KINDS = ("atrv_jr", "blimp")
#: a state holds a kind's rows when at least this many of that kind's rows are assigned to it, and a
#: place counts as visited by a kind when at least this many of that kind's rows lie in it
CROSS_KIND_MIN_ROWS = 3
#: cell sizes (m) of the metric-grid null baselines laid on the EKF pose
GRID_CELLS_M = (10.0, 20.0)
#: a tick is GPS-denied when the pose EKF has fused no GPS fix for more than this long (s); the GPS
#: gives a fix about once a second, so this is at least two missed fixes in a row
GPS_GAP_S = 3.0
#: the "after 5 minutes" measures keep the ticks after this sim time (s)
LATE_AFTER_S = 300.0
#: "places kept": the map of this sim time (s; the mission keeps a copy) against the final map
EARLY_MAP_S = 600.0

#: every key :func:`map_measures` returns, with its definition (docs/evaluation.md lists them)
MAP_MEASURES: dict[str, str] = {
    "map_purity": "Σ over states of the largest place count / n, stored observations vs true places, pooled",
    "map_completeness": "Σ over places of the largest state count / n, same observations, pooled",
    "map_ari": "adjusted Rand index of the observations' state assignments vs the true places, pooled",
    "map_nmi": "normalised mutual information of the same assignments vs the true places, pooled",
    **{
        f"map_{m}_{k}": f"{m} of the {k} rows alone, each assigned on the {k}'s dims only (marginal)"
        for k in KINDS
        for m in ("purity", "completeness", "ari", "nmi")
    },
    "map_cross_kind_states": "states whose majority place was visited by both kinds (≥ 3 rows of each there) "
    "and that hold ≥ 3 rows",
    "map_cross_kind_share": "share of those states that hold ≥ 3 rows of each kind",
    "map_places_early": "places the map of t = 600 s represents (the majority place of a state with ≥ 3 "
    "of the rows stored by then)",
    "map_places_kept": "of those, the places the final map still represents on the same rows",
    "map_places_kept_share": "map_places_kept / map_places_early (no forgetting: 1)",
    "loc_ticks": "ground-robot localization ticks scored (true position in some place)",
    "localization_accuracy": "fraction of ground-robot localization ticks whose most probable state maps to "
    "the true place (majority mapping over the run)",
    "loc_null_grid10": "the same score for a fixed 10 m grid on the EKF pose (cells mapped by majority), "
    "same ticks",
    "loc_null_grid20": "the same for a 20 m grid on the EKF pose",
    "loc_null_one_state": "the same for one state for everything (the largest place's share of the ticks)",
    "loc_ticks_heldout": "second-half ticks the held-out measures score (at places seen in the first half)",
    "localization_accuracy_heldout": "localization_accuracy with the mapping fitted on the first half of "
    "each robot's ticks, scored on the second half at places seen in the first (unmapped labels: wrong)",
    "loc_null_grid10_heldout": "loc_null_grid10, held out the same way",
    "loc_null_grid20_heldout": "loc_null_grid20, held out the same way",
    "loc_null_one_state_heldout": "loc_null_one_state, held out the same way",
    "loc_gps_denied_ticks": "localization ticks with no GPS fix fused for over 3 s (empty: not recorded)",
    "loc_accuracy_gps_denied": "localization_accuracy scored on the GPS-denied ticks only",
    "loc_null_grid20_gps_denied": "loc_null_grid20 (dead-reckoned EKF pose) on the same GPS-denied ticks",
    "loc_accuracy_gps_denied_after_5min": "loc_accuracy_gps_denied over the ticks after 300 s",
    "loc_null_grid20_gps_denied_after_5min": "loc_null_grid20_gps_denied over the ticks after 300 s",
}


# ----------------------------------------------------------------------------------------- helpers


def _labels(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        f = a.astype(float)
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise ValueError(f"{name} must hold integer labels")
    return a.astype(np.int64)


def _pair(states: Any, places: Any) -> tuple[np.ndarray, np.ndarray]:
    s, p = _labels(states, "states"), _labels(places, "places")
    if len(s) != len(p):
        raise ValueError(f"states ({len(s)}) and places ({len(p)}) differ in length")
    return s, p


def _mask(m: Any, n: int, name: str) -> np.ndarray:
    if m is None:
        return np.ones(n, dtype=bool)
    a = np.asarray(m, dtype=bool)
    if a.shape != (n,):
        raise ValueError(f"{name} must be a boolean mask of length {n}, got shape {a.shape}")
    return a


def contingency(states: Any, places: Any) -> np.ndarray:
    """Counts n(state, place) over the samples in some place (label ≥ 0): rows are the distinct states,
    columns the distinct places, both in increasing label order."""
    s, p = _pair(states, places)
    keep = p >= 0
    if not keep.any():
        return np.zeros((0, 0), dtype=np.int64)
    _, si = np.unique(s[keep], return_inverse=True)
    _, pi = np.unique(p[keep], return_inverse=True)
    C = np.zeros((si.max() + 1, pi.max() + 1), dtype=np.int64)
    np.add.at(C, (si, pi), 1)
    return C


# ----------------------------------------------------------------------------------------- the map


def partition_scores(states: Any, places: Any) -> dict[str, float]:
    """Purity, completeness, ARI and NMI of a state partition against the true places, over the samples
    in some place (label ≥ 0); ``n`` = their number. NaN where undefined (no sample; ARI/NMI need 2)."""
    s, p = _pair(states, places)
    C = contingency(s, p)
    n = int(C.sum())
    out = {"purity": math.nan, "completeness": math.nan, "ari": math.nan, "nmi": math.nan, "n": n}
    if n == 0:
        return out
    out["purity"] = float(C.max(axis=1).sum() / n)
    out["completeness"] = float(C.max(axis=0).sum() / n)
    from coopsim.eval.metrics import map_quality  # metrics imports this module: import here

    out["ari"], out["nmi"] = map_quality(s, p)
    return out


def cross_kind_share(
    states: Any, places: Any, holds: Mapping[str, Any], k: int = CROSS_KIND_MIN_ROWS
) -> tuple[float, int]:
    """Of the states at places every kind visited, the share that hold rows of every kind.

    ``holds[kind]`` is a boolean mask over the samples: the sample carries that kind's rows (a
    co-observation row carries both). A place is visited by a kind when ≥ ``k`` of its samples lie in
    it; a state is *at* its majority place (over its samples in some place) and counts when it holds
    ≥ ``k`` samples; it holds a kind's rows when ≥ ``k`` of that kind's samples are assigned to it.
    Returns (share, number of states counted); (NaN, 0) when there is no such state."""
    s, p = _pair(states, places)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if len(holds) < 2:
        raise ValueError(f"cross_kind_share needs at least two kinds, got {list(holds)}")
    masks = {kind: _mask(m, len(s), f"holds[{kind!r}]") for kind, m in holds.items()}
    keep = p >= 0
    if not keep.any():
        return math.nan, 0
    su, si = np.unique(s[keep], return_inverse=True)
    pu, pi = np.unique(p[keep], return_inverse=True)
    C = np.zeros((len(su), len(pu)), dtype=np.int64)
    np.add.at(C, (si, pi), 1)
    at = C.argmax(axis=1)  # majority place of each state
    visited = np.ones(len(pu), dtype=bool)
    holds_all = np.ones(len(su), dtype=bool)
    for m in masks.values():
        mk = m[keep]
        visited &= np.bincount(pi[mk], minlength=len(pu)) >= k
        holds_all &= np.bincount(si[mk], minlength=len(su)) >= k
    counted = visited[at] & (C.sum(axis=1) >= k)
    n = int(counted.sum())
    if n == 0:
        return math.nan, 0
    return float((holds_all & counted).sum() / n), n


# -------------------------------------------------------------------------------- localization


def mapped_accuracy(labels: Any, places: Any, fit: Any = None, score: Any = None) -> float:
    """Fraction of the ``score`` samples whose label maps to their true place, each label mapped to the
    place it co-occurs with most among the ``fit`` samples (ties: the lowest place label). Samples
    outside every place (place < 0) are left out of both; a label never seen in ``fit`` counts as
    wrong. With ``fit`` = ``score`` = all samples this is
    :func:`coopsim.eval.metrics.localization_accuracy`. NaN when nothing is scored."""
    e, p = _pair(labels, places)
    fit_m = _mask(fit, len(e), "fit") & (p >= 0)
    score_m = _mask(score, len(e), "score") & (p >= 0)
    if not score_m.any():
        return math.nan
    eu, ei = np.unique(e, return_inverse=True)
    best = np.full(len(eu), -1, dtype=np.int64)
    if fit_m.any():
        pu, pi = np.unique(p[fit_m], return_inverse=True)
        C = np.zeros((len(eu), len(pu)), dtype=np.int64)
        np.add.at(C, (ei[fit_m], pi), 1)
        seen = C.sum(axis=1) > 0
        best[seen] = pu[C[seen].argmax(axis=1)]
    return float(np.mean(best[ei[score_m]] == p[score_m]))


def grid_cells(xy: Any, cell_m: float, origin: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Label of the square cell (side ``cell_m``, corners on ``origin`` + multiples of it) holding each
    point (n, 2): the null baseline's "states" laid on a metric pose."""
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0, got {cell_m}")
    if not np.all(np.isfinite(p)):
        raise ValueError("grid_cells: positions must be finite")
    ij = np.floor((p - np.asarray(origin, dtype=float)[None, :]) / cell_m).astype(np.int64)
    if len(ij) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(ij, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)


def heldout_split(groups: Any) -> tuple[np.ndarray, np.ndarray]:
    """(fit, score) masks: the first half (rounded down) of each group's samples, in the given order,
    and the rest. A group is one robot's ticks."""
    g = np.asarray(groups)
    if g.ndim != 1:
        raise ValueError(f"groups must be 1-D, got shape {g.shape}")
    fit = np.zeros(len(g), dtype=bool)
    for v in np.unique(g):
        idx = np.flatnonzero(g == v)
        fit[idx[: len(idx) // 2]] = True
    return fit, ~fit


def fix_times(t: Any, counts: Any) -> np.ndarray:
    """Times of the ticks at which a cumulative fix count (one entry per tick ``t``) went up."""
    tt = np.asarray(t, dtype=float).reshape(-1)
    c = np.asarray(counts, dtype=float).reshape(-1)
    if len(tt) != len(c):
        raise ValueError(f"t ({len(tt)}) and counts ({len(c)}) differ in length")
    return tt[np.diff(np.r_[0.0, c]) > 0]


def gps_denied_mask(t: Any, fixes: Any, gap_s: float = GPS_GAP_S) -> np.ndarray:
    """True at the times ``t`` when the last GPS fix at or before t is more than ``gap_s`` old (or there
    was none); ``fixes`` = the times of the fixes."""
    tt = np.asarray(t, dtype=float).reshape(-1)
    f = np.sort(np.asarray(fixes, dtype=float).reshape(-1))
    if not gap_s > 0:
        raise ValueError(f"gap_s must be > 0, got {gap_s}")
    i = np.searchsorted(f, tt, side="right") - 1
    last = np.where(i >= 0, f[np.clip(i, 0, None)] if len(f) else -np.inf, -np.inf)
    return (tt - last) > gap_s


def localization_measures(
    states: Any,
    places: Any,
    ekf_xy: Any,
    t: Any,
    groups: Any | None = None,
    denied: Any | None = None,
    after_s: float = LATE_AFTER_S,
    cells_m: Sequence[float] = GRID_CELLS_M,
) -> dict[str, float | int]:
    """The method's localization accuracy and its null baselines on the same ticks.

    ``states`` (n,) most probable state per tick, ``places`` (n,) true place (-1 outside), ``ekf_xy``
    (n, 2) the robot's EKF pose, ``t`` (n,) sim time, ``groups`` (n,) the robot of each tick (held-out
    split per robot; default one robot), ``denied`` (n,) bool GPS-denied ticks or None (unknown).
    Keys as in :data:`MAP_MEASURES` (``localization_accuracy``, ``loc_null_grid<cell>``, ...)."""
    s, p = _pair(states, places)
    n = len(s)
    xy = np.asarray(ekf_xy, dtype=float).reshape(-1, 2)
    tt = np.asarray(t, dtype=float).reshape(-1)
    if len(xy) != n or len(tt) != n:
        raise ValueError(f"states ({n}), ekf_xy ({len(xy)}) and t ({len(tt)}) differ in length")
    g = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups)
    if len(g) != n:
        raise ValueError(f"groups ({len(g)}) and states ({n}) differ in length")
    labels: dict[str, np.ndarray] = {"localization_accuracy": s}
    for c in cells_m:
        labels[f"loc_null_grid{c:g}"] = grid_cells(xy, c) if n else np.zeros(0, dtype=np.int64)
    labels["loc_null_one_state"] = np.zeros(n, dtype=np.int64)
    # the held-out split runs over the scored ticks (those in some place) of each robot
    inside = p >= 0
    fit = np.zeros(n, dtype=bool)
    if inside.any():
        f_in, _ = heldout_split(g[inside])
        fit[np.flatnonzero(inside)[f_in]] = True
    # held-out scoring leaves out the places first reached in the second half: no partition fitted on
    # the first half can name them, so they would only pull the method and the nulls down alike
    held = inside & ~fit & np.isin(p, p[fit])
    out: dict[str, float | int] = {"loc_ticks": int(inside.sum()), "loc_ticks_heldout": int(held.sum())}
    for key, lab in labels.items():
        out[key] = mapped_accuracy(lab, p)
        out[f"{key}_heldout"] = mapped_accuracy(lab, p, fit=fit, score=held)
    grid20 = labels.get("loc_null_grid20")
    if denied is None:
        out["loc_gps_denied_ticks"] = math.nan
        for key in (
            "loc_accuracy_gps_denied",
            "loc_null_grid20_gps_denied",
            "loc_accuracy_gps_denied_after_5min",
            "loc_null_grid20_gps_denied_after_5min",
        ):
            out[key] = math.nan
        return out
    d = _mask(denied, n, "denied")
    late = d & (tt > after_s)
    out["loc_gps_denied_ticks"] = int((d & inside).sum())
    out["loc_accuracy_gps_denied"] = mapped_accuracy(s, p, score=d)
    out["loc_accuracy_gps_denied_after_5min"] = mapped_accuracy(s, p, score=late)
    if grid20 is not None:
        out["loc_null_grid20_gps_denied"] = mapped_accuracy(grid20, p, score=d)
        out["loc_null_grid20_gps_denied_after_5min"] = mapped_accuracy(grid20, p, score=late)
    return out


# ------------------------------------------------------------------------- adapter on a finished run


def _nan_measures() -> dict[str, float | int]:
    out: dict[str, float | int] = {k: math.nan for k in MAP_MEASURES}
    out["map_cross_kind_states"] = out["loc_ticks"] = out["loc_ticks_heldout"] = 0
    return out


def _kind_dims(kind: str, feature_names: Sequence[str]) -> np.ndarray:
    from coopsim.agents.topological import candidate_extractors

    own = {n for ext in candidate_extractors(kind) for n in ext.dim_names}
    return np.array([n in own for n in feature_names], dtype=bool)


def _stored_rows(run: Any) -> dict[str, Any] | None:
    """The server's stored observations in the final map's dims: X, robot ids, times (None: no map)."""
    srv = run.server
    m = srv.map if srv is not None else None
    if m is None or m.n_states == 0:
        return None
    cols = np.array([srv.feature_names.index(n) for n in m.feature_names])
    X, rids, times = [], [], []
    for robots, t, Xs in srv.store.iter_observation_features():
        X.append(Xs[:, cols])
        rids += robots
        times.append(t)
    if not X:
        return None
    return {"map": m, "X": np.concatenate(X), "robot": np.array(rids, dtype=str), "t": np.concatenate(times)}


def _true_places(run: Any, robot: np.ndarray, times: np.ndarray, places: list) -> np.ndarray:
    """True place of each row: the robot's true position at the first tick at or after the row's time
    (as :func:`coopsim.mission_report._map_assignments`); -1 for a robot with no trajectory."""
    from coopsim.eval.metrics import place_labels

    t_arr = np.asarray(run.truth_t, dtype=float)
    xy = np.full((len(robot), 2), np.nan)
    for rid in np.unique(robot):
        traj = np.asarray(run.truth_xy.get(str(rid), []), dtype=float).reshape(-1, 2)
        if len(traj) == 0:
            continue
        sel = robot == rid
        i = np.clip(np.searchsorted(t_arr, times[sel]), 0, len(traj) - 1)
        xy[sel] = traj[i]
    lab = place_labels(np.nan_to_num(xy, nan=-1e9), places)
    lab[~np.isfinite(xy).all(axis=1)] = -1
    return lab


def _map_part(run: Any, places: list) -> dict[str, float | int]:
    from coopsim.server.builder import assign_states

    out: dict[str, float | int] = {}
    rows = _stored_rows(run)
    if rows is None:
        return out
    m, X = rows["map"], rows["X"]
    ok = ~np.isnan(X).all(axis=1)
    X, robot, times = X[ok], rows["robot"][ok], rows["t"][ok]
    if len(X) == 0:
        return out
    lab = _true_places(run, robot, times, places)
    names = list(m.feature_names)
    dims = {k: _kind_dims(k, names) for k in KINDS}
    present = ~np.isnan(X)
    holds: dict[str, np.ndarray] = {}
    senders, sender = np.unique(robot, return_inverse=True)  # one kind look-up per robot, not per row
    sender = sender.reshape(-1)
    for k in KINDS:
        # a row carries a kind's rows when that kind's robot sent it, or it holds a dim only that kind has
        only = dims[k] & ~np.any([dims[o] for o in KINDS if o != k], axis=0)
        sent = np.array([run.kinds.get(str(r)) == k for r in senders], dtype=bool)[sender]
        holds[k] = sent | (present[:, only].any(axis=1) if only.any() else False)
    states = assign_states(m, X)[1]
    pooled = partition_scores(states, lab)
    for key in ("purity", "completeness", "ari", "nmi"):
        out[f"map_{key}"] = pooled[key]
    for k in KINDS:
        sel = holds[k]
        Xk = X[sel].copy()
        Xk[:, ~dims[k]] = np.nan  # the marginal over the kind's own dims
        okk = ~np.isnan(Xk).all(axis=1)
        if not okk.any():
            continue
        # a row with no dim outside the kind's is the same row as in the pooled assignment: its state
        # is the pooled one; only the rows that lost dims (co-observation rows) are assigned again
        sk_states = states[sel]
        redo = okk & (present[sel] & ~dims[k][None, :]).any(axis=1)
        if redo.any():
            sk_states = sk_states.copy()
            sk_states[redo] = assign_states(m, Xk[redo])[1]
        sk = partition_scores(sk_states[okk], lab[sel][okk])
        for key in ("purity", "completeness", "ari", "nmi"):
            out[f"map_{key}_{k}"] = sk[key]
    team = [k for k in KINDS if any(v == k for v in run.kinds.values())]
    if len(team) >= 2:
        share, n = cross_kind_share(states, lab, {k: holds[k] for k in team})
        out["map_cross_kind_share"], out["map_cross_kind_states"] = share, n
    out.update(_kept_part(run, places, {"map": m, "X": X, "robot": robot, "t": times, "states": states}))
    return out


def represented_places(
    states: np.ndarray, places: np.ndarray, min_rows: int = CROSS_KIND_MIN_ROWS
) -> set[int]:
    """Places that are the majority place of some state holding at least ``min_rows`` of the rows
    (``states``, ``places`` per row; place -1 = outside every place, not counted)."""
    out: set[int] = set()
    for s in np.unique(states):
        p = places[(states == s) & (places >= 0)]
        if len(p) >= min_rows:
            out.add(int(np.bincount(p).argmax()))
    return out


def _kept_part(run: Any, places: list, rows: dict[str, Any]) -> dict[str, float | int]:
    """The "places kept" measures: the rows stored by the time of the early map, assigned by the early
    map (on the early map's dims, NaN-marginalised as every assignment) and by the final map
    (``rows["states"]``, the pooled assignment of every row when given: a row's assignment depends on
    that row alone, so it is not computed twice)."""
    from coopsim.server.builder import assign_states

    early, t_early = getattr(run, "early_map", None), getattr(run, "early_map_t", None)
    if early is None or t_early is None or early.n_states == 0:
        return {}
    sel = rows["t"] <= t_early
    if not sel.any():
        return {}
    X, lab = rows["X"][sel], _true_places(run, rows["robot"][sel], rows["t"][sel], places)
    names = list(rows["map"].feature_names)
    cols = [names.index(n) if n in names else None for n in early.feature_names]
    Xe = np.full((len(X), len(cols)), np.nan)
    for j, c in enumerate(cols):
        if c is not None:
            Xe[:, j] = X[:, c]
    ok = ~np.isnan(Xe).all(axis=1) & ~np.isnan(X).all(axis=1)
    if not ok.any():
        return {}
    before = represented_places(assign_states(early, Xe[ok])[1], lab[ok])
    final = rows["states"][sel][ok] if "states" in rows else assign_states(rows["map"], X[ok])[1]
    after = represented_places(final, lab[ok])
    kept = len(before & after)
    return {
        "map_places_early": len(before),
        "map_places_kept": kept,
        "map_places_kept_share": kept / len(before) if before else math.nan,
    }


def _gps_denied(run: Any, robot: str, t: np.ndarray) -> np.ndarray | None:
    """GPS-denied ticks of one robot at the times ``t``: from the per-tick count of fused GPS fixes
    (``run.gps_fixes[robot]``, aligned with ``run.truth_t``) when the mission records it; all ticks when
    the robot carries no GPS (absent or ``enabled = false``); None (unknown) otherwise."""
    counts = getattr(run, "gps_fixes", {}).get(robot)
    if counts:
        tt = np.asarray(run.truth_t, dtype=float)[: len(counts)]
        return gps_denied_mask(t, fix_times(tt, np.asarray(counts)[: len(tt)]))
    cfg = dict(zip(run.names, run.sc.robots, strict=False)).get(robot)
    gps = getattr(getattr(cfg, "sensors", None), "gps", None) if cfg is not None else None
    if cfg is not None and (gps is None or not getattr(gps, "enabled", True)):
        return np.ones(len(t), dtype=bool)
    return None


def _localization_part(run: Any, places: list) -> dict[str, float | int]:
    from coopsim.eval.metrics import place_labels

    t_arr = np.asarray(run.truth_t, dtype=float)
    S, P, XY, T, G, D = [], [], [], [], [], []
    unknown_gps = False
    for gi, a in enumerate(run.names):
        if run.kinds[a] != "atrv_jr" or not run.localization[a]:
            continue
        loc = np.asarray(run.localization[a], dtype=float)
        est = np.asarray(run.est_xy[a], dtype=float).reshape(-1, 2)
        if len(est) == 0:
            continue
        i = np.clip(np.searchsorted(t_arr, loc[:, 0] - 1e-9), 0, len(est) - 1)
        S.append(loc[:, 1].astype(np.int64))
        P.append(place_labels(loc[:, 2:4], places))
        XY.append(est[i])
        T.append(loc[:, 0])
        G.append(np.full(len(loc), gi))
        d = _gps_denied(run, a, loc[:, 0])
        unknown_gps |= d is None
        D.append(d if d is not None else np.zeros(len(loc), dtype=bool))
    if not S:
        return {}
    return localization_measures(
        np.concatenate(S),
        np.concatenate(P),
        np.concatenate(XY),
        np.concatenate(T),
        groups=np.concatenate(G),
        denied=None if unknown_gps else np.concatenate(D),
    )


def map_measures(run: Any) -> dict[str, float | int]:
    """Every key of :data:`MAP_MEASURES` for a finished mission (``coopsim.mission._Mission``): the map
    measures over the in-process server's stored observations and final map, the localization measures
    over the ATRV-Jr robots' localization ticks (pooled). NaN where undefined (no places in the
    scenario, no map, no localization, GPS-denied ticks not recorded)."""
    out = _nan_measures()
    places = [p.polygon for p in run.sc.places]
    if not places:
        return out
    out.update(_map_part(run, places))
    out.update(_localization_part(run, places))
    return out
