"""Baselines: the oracle's occupancy grid and planner on known geometry, its tour order, both policies
driving the real env (the oracle reaches every ground-visible victim; the random walk keeps moving)."""

import math

import numpy as np
import pytest

from coopsim.agents.base import POLICIES, RobotView, make_policy
from coopsim.baselines import GridPlanner, OraclePolicy, RandomWalkPolicy, greedy_tour, occupancy_grid
from coopsim.eval.metrics import path_length
from coopsim.scenario import from_dict, load


def _site(**extra):
    d = {
        "name": "box",
        "site": {"size": [40.0, 20.0]},
        "robots": [{"kind": "atrv_jr", "start": {"x": 3.0, "y": 10.0}}],
        "mission": {"time_limit_s": 60.0},
    }
    d.update(extra)
    return from_dict(d)


def test_grid_marks_obstacles_and_clearance():
    sc = _site(
        buildings=[{"name": "b", "center": [20.0, 10.0], "size": [4.0, 4.0]}],
        debris=[
            {"name": "d", "center": [30.0, 4.0], "size": [2.0, 2.0], "blocks_ground": True},
            {"name": "flat", "center": [30.0, 16.0], "size": [2.0, 2.0], "blocks_ground": False},
        ],
    )
    g = occupancy_grid(sc, resolution=0.5)
    assert g.blocked.shape == (40, 80)
    assert g.blocked[g.cell((20.0, 10.0))] and g.blocked[g.cell((30.0, 4.0))]
    assert not g.blocked[g.cell((30.0, 16.0))] and not g.blocked[g.cell((5.0, 5.0))]
    # clearance of a cell 3 m left of the building's west face (x = 18)
    assert g.clearance[g.cell((15.25, 10.25))] == pytest.approx(2.5, abs=0.5)
    assert g.blocked.mean() == pytest.approx((16 + 4) / 800, rel=0.2)


def test_planner_goes_around_a_wall_with_the_metric_length():
    # a wall across the site with a gap at the top: the path must go through the gap
    sc = _site(walls=[{"start": [20.0, 0.0], "end": [20.0, 14.0], "thickness": 0.3}])
    grid = occupancy_grid(sc, resolution=0.5)
    planner = GridPlanner(grid, inflate=0.9, prefer=0.9)  # no clearance preference: pure length
    a, b = planner.nearest_free((10.0, 5.0)), planner.nearest_free((30.0, 5.0))
    dist, pred = planner.distances([a])
    path = planner.path(pred[0], b)
    assert np.all(path[path[:, 0].round(1) == 20.25][:, 1] > 14.0)  # crosses x = 20 in the gap only
    lower = 2 * math.hypot(10.0, 14.0 - 5.0)  # over the wall's end point
    upper = 2 * math.hypot(10.0, 14.0 + 0.9 + 0.5 - 5.0)  # around the inflated end, plus a cell
    assert lower <= path_length(path) <= 1.08 * upper
    assert dist[0, b] == pytest.approx(path_length(path), rel=0.02)
    # a closed wall: unreachable
    closed = GridPlanner(occupancy_grid(_site(walls=[{"start": [20.0, 0.0], "end": [20.0, 20.0]}])), 0.9)
    d2, _ = closed.distances([closed.nearest_free((10.0, 5.0))])
    assert np.isinf(d2[0, closed.nearest_free((30.0, 5.0))])


def test_greedy_tour_nearest_first_skips_unreachable():
    inf = np.inf
    d = np.array(
        [
            [0, 5, 1, inf],
            [5, 0, 2, inf],
            [1, 2, 0, inf],
            [inf, inf, inf, 0],
        ]
    )
    assert greedy_tour(d) == [2, 1]


def test_registered_and_ground_truth_flags():
    assert {"random_walk", "oracle"} <= set(POLICIES)
    assert isinstance(make_policy("oracle", robot="atrvjr_0", kind="atrv_jr", scenario=None), OraclePolicy)
    assert isinstance(make_policy("random_walk"), RandomWalkPolicy)
    assert OraclePolicy.uses_ground_truth and not RandomWalkPolicy.uses_ground_truth


def _rollout(policy_name: str, seconds: float):
    """Drive the earthquake env with one policy per robot; pose = ground truth (a test harness, not the
    mission: the mission gives the random walk its EKF estimate)."""
    from coopsim.env import parallel_env

    sc = load("earthquake")
    no_cameras = {"atrv_jr": {"camera": {"enabled": False}}, "blimp": {"down_camera": {"enabled": False}}}
    env = parallel_env(sc, seed=1, time_limit_s=seconds, sensors=no_cameras)  # the policies use no images
    obs, infos = env.reset()
    pols, tracks = {}, {a: [] for a in env.agents}

    def view(a):
        gt = infos[a]["ground_truth"]
        g, vz = gt["pose"], float(gt["linear_velocity"][2])
        pose = np.array([g[0], g[1], g[5]])
        return RobotView(a, env._kinds[a], infos[a]["time"], pose, sc, truth=infos[a], z=float(g[2]), vz=vz)

    for k, a in enumerate(env.agents):
        pols[a] = make_policy(policy_name)
        pols[a].reset(view(a), np.random.default_rng(k))
    while env.agents:
        acts = {a: pols[a].act(obs[a], view(a)) for a in env.agents}
        obs, _, term, _, infos = env.step(acts)
        for a in env.agents:
            tracks[a].append(infos[a]["ground_truth"]["pose"][:3])
        assert not any(term.values()), "no crash / flip"
    env.close()
    return pols, {a: np.array(t) for a, t in tracks.items()}, env


def test_oracle_visits_ground_victims_in_order():
    pols, tracks, env = _rollout("oracle", 110.0)
    ground = pols["atrvjr_0"]
    # nearest first from (6, 40): the west-street victim, then the school yard
    np.testing.assert_allclose(ground.targets[0], [10.0, 32.0])
    np.testing.assert_allclose(ground.targets[1], [22.0, 48.0])
    assert ground.visited[:2] == [0, 1]
    blimp = pols["blimp_0"]
    assert len(blimp.visited) >= 2  # covered victims first
    assert env.victims_seen.sum() >= 4
    assert np.all(tracks["blimp_0"][200:, 2] > 12.0)  # above the 12 m town hall


def test_random_walk_moves_and_stays_on_site():
    _, tracks, _ = _rollout("random_walk", 60.0)
    g = tracks["atrvjr_0"]
    assert path_length(g[:, :2]) > 20.0
    assert np.all((g[:, 0] > -1) & (g[:, 0] < 101) & (g[:, 1] > -1) & (g[:, 1] < 81))


def test_random_walk_backs_out_of_a_wedge():
    sc = load("earthquake")
    pol = RandomWalkPolicy()
    pose = np.array([30.0, 40.0, 0.0])
    free = {"laser": {"ranges": np.full(181, 30.0, dtype=np.float32)}}
    pol.reset(RobotView("atrvjr_0", "atrv_jr", 0.0, pose, sc), np.random.default_rng(0))
    acts = [pol.act(free, RobotView("atrvjr_0", "atrv_jr", k / 8, pose, sc)) for k in range(8 * 7)]
    v = np.array([a[0] for a in acts])
    assert np.all(v[:40] > 0)  # open space ahead: drives forward (the pose does not move: wedged)
    assert pol.n_wedged == 1 and np.all(v[48:56] < 0)  # after 6 s: backs up
    theta_before = pol.explorer.theta_d
    for k in range(56, 8 * 9):
        pol.act(free, RobotView("atrvjr_0", "atrv_jr", k / 8, pose, sc))
    assert abs(math.remainder(pol.explorer.theta_d - theta_before, 2 * math.pi)) > 0.1  # a new heading
