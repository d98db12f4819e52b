"""The rescue task's scoring: victims reached, ground-reachable victims, SPL against the true-grid
shortest path, goal logs, the steering statistics and the Wilson intervals of the summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from coopsim.eval.metrics import (
    METRICS,
    PROPORTIONS,
    path_length,
    spl,
    steering_metrics,
    wilson_ci,
)
from coopsim.eval.report import pooled_proportion, write_summary
from coopsim.eval.rescue import RescueGrid, RescueTracker, goal_starts, score_rescue
from coopsim.scenario import from_dict


def _site(**extra):
    d = {
        "name": "box",
        "site": {"size": [40.0, 20.0]},
        "robots": [{"kind": "atrv_jr", "start": {"x": 10.0, "y": 5.0}}],
        "mission": {"time_limit_s": 60.0},
    }
    d.update(extra)
    return from_dict(d)


#: a wall across the site at x = 20 with a gap at the top (y > 14): the way from x = 10 to x = 30 at
#: y = 5 goes over the wall's end
WALL = [{"start": [20.0, 0.0], "end": [20.0, 14.0], "thickness": 0.3}]


def _polyline(points, step=0.1):
    """A densely sampled polyline through ``points`` (like a trajectory at 8 Hz)."""
    out = [np.asarray(points[0], dtype=float)]
    for a, b in zip(points[:-1], points[1:], strict=True):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / step)))
        out += [a + (b - a) * (k / n) for k in range(1, n + 1)]
    return np.array(out)


def test_spl_definition():
    assert spl(True, 10.0, 10.0) == 1.0
    assert spl(True, 10.0, 20.0) == 0.5
    assert spl(True, 10.0, 8.0) == 1.0  # a path shorter than the grid's shortest (discretisation): capped
    assert spl(False, 10.0, 10.0) == 0.0
    assert spl(True, 0.0, 0.0) == 1.0  # took the goal inside the reach radius
    with pytest.raises(ValueError):
        spl(True, -1.0, 2.0)


def test_victim_in_a_closed_box_is_not_reachable():
    box = [
        {"start": [28.0, 2.0], "end": [36.0, 2.0]},
        {"start": [36.0, 2.0], "end": [36.0, 10.0]},
        {"start": [36.0, 10.0], "end": [28.0, 10.0]},
        {"start": [28.0, 10.0], "end": [28.0, 2.0]},
    ]
    victims = [
        {"name": "inside", "position": [32.0, 6.0]},
        {"name": "outside", "position": [15.0, 15.0]},
        {"name": "beyond_wall", "position": [30.0, 16.0]},
    ]
    sc = _site(walls=box, victims=victims)
    grid = RescueGrid(sc)
    assert grid.radius == 3.0
    np.testing.assert_array_equal(grid.reachable([(10.0, 5.0)]), [False, True, True])
    # the same box with a door in its west wall: reachable
    door = [*box[:3], {"start": [28.0, 10.0], "end": [28.0, 7.5]}, {"start": [28.0, 4.5], "end": [28.0, 2.0]}]
    assert RescueGrid(_site(walls=door, victims=victims)).reachable([(10.0, 5.0)]).tolist() == [True] * 3
    # a victim the robot starts next to: reachable at distance 0
    assert RescueGrid(sc).distances_from((14.0, 14.0))[1] == 0.0


def test_spl_shortest_vs_detour_vs_unreached():
    sc = _site(walls=WALL, victims=[{"name": "v", "position": [30.0, 5.0]}])
    grid = RescueGrid(sc)
    l_grid = grid.distances_from((10.0, 5.0))[0]
    # more than the straight 17 m (over the wall's end at y = 14), at most the two legs round it
    assert 2 * math.hypot(10.0, 9.0) - 3.0 < l_grid < 2 * math.hypot(10.0, 10.5)
    # the grid's own shortest path, driven: SPL 1
    p = grid.planner
    _, pred = p.distances([p.nearest_free((10.0, 5.0))])
    goal = grid.targets[0][np.argmin(p.distances([p.nearest_free((10.0, 5.0))])[0][0][grid.targets[0]])]
    shortest = _polyline(list(p.path(pred[0], int(goal))))
    shortest[0] = (10.0, 5.0)
    detour = _polyline([(10.0, 5.0), (10.0, 19.0), (30.0, 19.0), (30.0, 5.0)])
    unreached = _polyline([(10.0, 5.0), (10.0, 18.0), (18.0, 18.0)])
    for traj, lo, hi in ((shortest, 0.97, 1.0), (detour, 0.0, 0.8)):
        t = np.arange(len(traj)) * 0.125
        s = score_rescue(
            grid, t, {"atrvjr_0": traj}, {"atrvjr_0": [{"t": 0.0, "kind": "victim", "xy": (30, 5)}]}, {}, 5.0
        )
        row = s.victims[0]
        assert row.reached and row.reachable and lo <= row.spl <= hi, row
        assert row.shortest_m == pytest.approx(l_grid)
        k = int(np.flatnonzero(np.hypot(*(traj - (30.0, 5.0)).T) <= 3.0)[0])
        assert row.driven_m == pytest.approx(path_length(traj[: k + 1]))
        assert row.reached_t == pytest.approx(t[k])
    assert (
        0.8 * l_grid / path_length(detour)
        < score_rescue(
            grid,
            np.arange(len(detour)) * 0.125,
            {"a": detour},
            {"a": [{"t": 0, "kind": "victim", "xy": (30, 5)}]},
            {},
            5,
        )
        .victims[0]
        .spl
    )
    s = score_rescue(grid, np.arange(len(unreached)) * 0.125, {"a": unreached}, {"a": []}, {}, 5.0)
    m = s.metrics()
    assert s.victims[0].spl == 0.0 and not s.victims[0].reached
    assert m["victims_reachable"] == 1 and m["victims_reached"] == 0 and m["spl_mean"] == 0.0
    assert m["victims_no_goal"] == 1 and math.isnan(m["time_to_first_reached_s"])


def test_spl_starts_when_the_goal_is_taken():
    """Wandering before the victim became the goal does not count; a goal xy is matched to the true
    victim within found_radius."""
    sc = _site(victims=[{"name": "v", "position": [30.0, 5.0]}, {"name": "w", "position": [7.5, 15.0]}])
    grid = RescueGrid(sc)
    traj = _polyline([(10.0, 5.0), (10.0, 15.0), (10.0, 5.0), (27.0, 5.0)])
    t = np.arange(len(traj)) * 0.125
    k_back = int(np.argmin(np.hypot(*(traj[100:] - (10.0, 5.0)).T))) + 100  # back at the start
    log = [
        {"t": 1.0, "kind": "explore", "xy": (30.0, 5.0)},  # not a victim goal
        {"t": float(t[k_back]), "kind": "victim", "xy": (31.5, 6.0)},  # the report, 1.8 m off
        {"t": float(t[-1]), "kind": "victim", "xy": (30.0, 5.0)},  # taken again: the first one counts
        {"t": 2.0, "kind": "victim", "xy": (20.0, 15.0)},  # no victim within 5 m
    ]
    assert goal_starts(log, grid.victims, 5.0) == {0: pytest.approx(t[k_back])}
    s = score_rescue(grid, t, {"atrvjr_0": traj}, {"atrvjr_0": log}, {}, 5.0)
    v = s.victims[0]
    assert v.goal_t == pytest.approx(t[k_back]) and v.spl > 0.97
    assert s.victims[1].reached and math.isnan(s.victims[1].goal_t) and s.victims[1].spl == 0.0
    m = s.metrics()
    assert (
        m["victims_reached"] == 2 and m["victims_no_goal"] == 1 and m["spl_mean"] == pytest.approx(v.spl / 2)
    )
    assert m["all_reached"] == 1 and m["time_to_all_reached_s"] == m["time_to_last_reached_s"]
    # a policy without a goal log: from the first report (here at the start of the straight leg)
    s2 = score_rescue(grid, t, {"atrvjr_0": traj}, {"atrvjr_0": None}, {0: float(t[k_back])}, 5.0)
    assert s2.victims[0].spl == pytest.approx(v.spl) and s2.victims[0].goal_t == pytest.approx(t[k_back])
    # ... and from the mission start when it got there before any report (w, never reported)
    assert s2.victims[1].goal_t == 0.0 and 0 < s2.victims[1].spl < 1


def test_tracker_events_and_all_reached():
    tr = RescueTracker(np.array([[10.0, 0.0], [20.0, 0.0], [50.0, 50.0]]), 3.0, np.array([True, True, False]))
    assert tr.update(1.0, {"atrvjr_0": (8.0, 0.0)}) == [0]
    assert tr.update(2.0, {"atrvjr_0": (9.0, 0.0)}) == [] and not tr.all_reached()
    assert tr.update(3.0, {"atrvjr_0": (17.5, 0.0)}) == [1] and tr.all_reached()
    assert tr.reached_t == {0: 1.0, 1: 3.0} and tr.reached_by[1] == "atrvjr_0"
    assert not RescueTracker(np.zeros((1, 2)), 3.0, np.array([False])).all_reached()  # nothing to reach


def test_steering_metrics():
    counts = [{"link_heading": 30, "plan_state": 10, "bearing": 60, "custom": 2}]
    goal = [{"link_heading": 25, "plan_state": 10, "bearing": 15}]
    plans = [
        [
            {"t": 1.0, "goal_dist_m": 50.0, "n_states": 4, "unexperienced": 0},
            {"t": 2.0, "goal_dist_m": 40.0, "n_states": 2, "unexperienced": 1},
            {"t": 3.0, "goal_dist_m": 10.0, "n_states": 1, "unexperienced": 0},
        ]
    ]
    m = steering_metrics(counts, goal, plans)
    assert m["steer_counts_link_heading"] == 30 and m["steer_counts_custom"] == 2
    assert m["steer_counts_unstick"] == 0  # known sources are always reported once any is
    assert m["goal_driving_ticks"] == 50 and m["plan_steer_share"] == pytest.approx(35 / 50)
    assert m["plans"] == 3 and m["plans_far"] == 2 and m["plan_len_far_mean"] == 3.0
    assert m["plan_unexperienced_share"] == pytest.approx(1 / 3)
    assert steering_metrics([], [], []) == {}  # a policy that keeps none: nothing reported
    assert all(k in METRICS for k in m if k != "steer_counts_custom")


def test_wilson_interval_matches_scipy_and_pools_over_runs():
    for k, n in ((0, 5), (3, 10), (10, 10), (41, 50)):
        p, lo, hi = wilson_ci(k, n)
        ci = stats.binomtest(k, n).proportion_ci(method="wilson")
        assert p == k / n and lo == pytest.approx(ci.low) and hi == pytest.approx(ci.high)
        assert lo <= p <= hi
    assert all(math.isnan(x) for x in wilson_ci(0, 0))
    rows = [
        {"status": "ok", "victims_reached": "3", "victims_reachable": "4", "success": "1"},
        {"status": "ok", "victims_reached": "1", "victims_reachable": "5", "success": "0"},
        {"status": "ok", "victims_reached": "", "victims_reachable": "", "success": "1"},  # undefined
    ]
    r = pooled_proportion(rows, "victims_reached_frac")
    assert (r.k, r.n) == (4, 9) and r.p == pytest.approx(4 / 9)
    ci = stats.binomtest(4, 9).proportion_ci(method="wilson")
    assert (r.low, r.high) == (pytest.approx(ci.low), pytest.approx(ci.high))
    s = pooled_proportion(rows, "success")
    assert (s.k, s.n) == (2, 3)
    assert set(PROPORTIONS) <= set(METRICS)


def test_summary_shows_wilson_for_proportions_and_t_for_the_rest(tmp_path):
    rows = [
        {
            "run_id": f"x|v|{i}",
            "scenario": "x",
            "variant": "v",
            "status": "ok",
            "victims_reached": str(r),
            "victims_reachable": "4",
            "victims_reached_frac": str(r / 4),
            "spl_mean": str(s),
        }
        for i, (r, s) in enumerate(((4, 0.9), (2, 0.5), (3, 0.7)))
    ]
    write_summary(rows, tmp_path, ["victims_reached_frac", "spl_mean"])
    text = (tmp_path / "summary.md").read_text()
    ci = stats.binomtest(9, 12).proportion_ci(method="wilson")
    assert f"0.75 [{ci.low:.2f}, {ci.high:.2f}] (9/12)" in text
    half = stats.t.ppf(0.975, 2) * np.std([0.9, 0.5, 0.7], ddof=1) / np.sqrt(3)
    assert f"0.7 ± {half:.2g} (n=3)" in text
    assert (tmp_path / "plot_victims_reached_frac.png").stat().st_size > 1000
