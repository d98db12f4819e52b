"""The env with coopsim.wrappers under the tools people train with: SuperSuit's wrappers and vector envs,
PettingZoo's test suite; the PettingZoo conventions (max_cycles, np_random, spaces dicts, bounds), the
SAR reward terms, real-valued actions only, and memory flat over resets (issue 15, issue 12 case 8)."""

from __future__ import annotations

import functools
import math
import types
import warnings

import numpy as np
import psutil
import pybullet as p
import pytest
import supersuit as ss
from gymnasium import spaces
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)
from pettingzoo.test.state_test import state_test
from pettingzoo.utils.conversions import parallel_to_aec

from coopsim.env import EnvError, parallel_env
from coopsim.resources import shipped_scenarios
from coopsim.scenario import ScenarioError, load
from coopsim.wrappers import FeaturesObservation, FlatInfos, FlattenObservation, PadObservations, rl_env

SCENARIOS = [s.stem for s in shipped_scenarios()]


def fast(name: str) -> dict:
    """Small images and 10 physics sub-steps per tick: the wrappers are under test, not the physics."""
    return {"camera_size": (8, 8), "physics_hz": 10 * load(name).mission.control_hz}


def _aec(name: str, **kw):
    return parallel_to_aec(rl_env(name, **kw))


# ------------------------------------------------------------------------------------ SuperSuit


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:No agents left in the environment")  # SuperSuit's, at episode ends
@pytest.mark.parametrize("name", SCENARIOS)
def test_supersuit_chain_500_steps(name):
    """pad_observations, black_death, frame_stack, frame_skip (drawing from env.np_random),
    normalize_obs and the vector env (pettingzoo_env_to_vec_env + concat_vec_envs) for 500 steps, with
    episode ends (max_cycles) and, on the mixed team, agents dying under black_death."""
    env = rl_env(name, seed=1, max_cycles=150, **fast(name))
    env = ss.frame_skip_v0(env, (1, 2))
    env = ss.black_death_v3(env)
    env = ss.pad_observations_v0(env)
    env = ss.frame_stack_v1(env, 2)
    env = ss.normalize_obs_v0(env)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 1, num_cpus=0, base_class="gymnasium")
    obs, _ = vec.reset(seed=3)
    n_agents = len(load(name).robots)
    assert obs.shape[0] == n_agents and obs.shape == (n_agents, *vec.observation_space.shape)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(500):
        acts = rng.uniform(-1, 1, (n_agents, 3)).astype(np.float32)
        obs, rew, term, trunc, _ = vec.step(acts)
        ends += int(np.any(term | trunc))
        assert obs.dtype == np.float32 and np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        # normalize_obs maps the wrapped space's bounds to [0, 1]: readings within the env's bounds
        assert obs.min() >= -1e-6 and obs.max() <= 1 + 1e-6
    assert ends >= 1  # max_cycles ended episodes and the vector env reset them
    vec.close()


@pytest.mark.slow
def test_rllib_check_multiagent_environments():
    """RLlib's own pre-check through RLlib's ParallelPettingZooEnv (the `ray` extra; torch not needed):
    the mixed team in both modes and the learning task (every scenario: examples/check_trainers.py)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    cases = [("earthquake", "features"), ("earthquake", "flat"), ("victim_yard", "features")]
    for name, mode in cases:
        env = ParallelPettingZooEnv(rl_env(name, observation=mode, pad=False, seed=0, **fast(name)))
        check_multiagent_environments(env)
        env.close()


# ------------------------------------------------------------------------------------ PettingZoo


@pytest.mark.parametrize("name", SCENARIOS)
def test_pettingzoo_suite_with_wrappers(name):
    """parallel_api_test, api_test, max_cycles_test, parallel_seed_test, seed_test, render_test and
    state_test on the wrapped env (flat, padded, flat infos), without a single warning."""
    kw = {"seed": 0, **fast(name)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(rl_env(name, **kw), num_cycles=5)
        api_test(_aec(name, **kw), num_cycles=3)
        module = types.SimpleNamespace(
            parallel_env=functools.partial(rl_env, name, **kw), env=functools.partial(_aec, name, **kw)
        )
        max_cycles_test(module)
        parallel_seed_test(functools.partial(rl_env, name, **fast(name)), num_cycles=5)
        seed_test(functools.partial(_aec, name, **fast(name)), num_cycles=3)
        state_test(_aec(name, **kw), rl_env(name, **kw), num_cycles=5)
    render_test(functools.partial(_aec, name, render_width=32, **kw))


def test_features_mode_passes_pettingzoo_and_seed_tests():
    kw = {"observation": "features", **fast("earthquake")}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(rl_env("earthquake", seed=0, **kw), num_cycles=5)
        parallel_seed_test(functools.partial(rl_env, "earthquake", **kw), num_cycles=5)


def test_max_cycles_truncates_every_agent():
    e = parallel_env("earthquake", seed=0, max_cycles=3, camera_size=(8, 8))
    assert e.max_cycles == 3
    e.reset()
    for k in range(3):
        _, _, term, trunc, _ = e.step({})
        assert all(trunc.values()) == (k == 2) and not any(term.values())
    assert e.agents == []
    for bad in (0, -1, 2.5, True, "4"):
        with pytest.raises(EnvError, match="max_cycles must be a positive integer"):
            parallel_env("indoor_lab", max_cycles=bad)


def test_np_random_seeded_per_episode_and_separate_from_the_simulation():
    a = parallel_env("indoor_lab", seed=5, camera_size=(8, 8))
    b = parallel_env("indoor_lab", seed=5, camera_size=(8, 8))
    assert isinstance(a.np_random, np.random.Generator)
    ra, rb = a.reset(), b.reset()
    assert a.np_random_seed == b.np_random_seed == 5
    x = a.np_random.integers(0, 2**31, 8)
    assert np.array_equal(x, b.np_random.integers(0, 2**31, 8))
    a.np_random.random(1000)  # drawing more from one env's np_random leaves its simulation unchanged
    for _ in range(10):
        ra, rb = (
            a.step({"atrvjr_0": np.array([0.5, 0.2, 0.0])}),
            b.step({"atrvjr_0": np.array([0.5, 0.2, 0.0])}),
        )
    assert data_equivalence(ra, rb)
    a.reset()  # next episode: another seed, another stream
    assert a.np_random_seed != 5 and not np.array_equal(a.np_random.integers(0, 2**31, 8), x)


def test_spaces_dicts_are_the_spaces_of_the_methods():
    for e in (parallel_env("earthquake", camera_size=(8, 8)), rl_env("earthquake", camera_size=(8, 8))):
        assert set(e.observation_spaces) == set(e.action_spaces) == set(e.possible_agents)
        for a in e.possible_agents:
            assert e.observation_spaces[a] is e.observation_space(a)
            assert e.action_spaces[a] is e.action_space(a)


def test_observation_bounds_fit_the_scenario_and_readings_are_clipped():
    e = parallel_env("victim_yard", seed=0)
    sp = e.observation_space("atrvjr_0")
    sx, sy = e.scenario.site.size
    assert sp["gps"]["stamp"].high[0] == e.scenario.mission.time_limit_s
    gps = sp["gps"]["position"]
    assert gps.low[0] < 0 < sx < gps.high[0] < sx + 10 and gps.high[1] < sy + 10
    assert sp["odometry"]["velocity"].high[0] == pytest.approx(2.0)  # 2 x the ATRV-Jr's 1 m/s
    assert sp["imu"]["rates"].high[0] == pytest.approx(4 * math.pi)
    assert all(np.isfinite(s.low).all() and np.isfinite(s.high).all() for _, s in _boxes(sp))
    assert e.observation_bounds("atrvjr_0")["gps", "position"][1][0] == gps.high[0]
    e.reset()
    body = e.world.robots["atrvjr_0"].body_id
    p.resetBasePositionAndOrientation(body, (60.0, 6.0, 0.2), (0, 0, 0, 1), physicsClientId=e.world.client)
    for _ in range(4):  # the 4 Hz GPS measures on the next tick; the robot is 44 m east of the site
        obs, *_ = e.step({})
    assert obs["atrvjr_0"]["gps"]["valid"] == 1
    assert obs["atrvjr_0"]["gps"]["position"][0] == gps.high[0]  # clipped to the bound
    assert sp.contains(obs["atrvjr_0"])
    e.close()


def _boxes(space, prefix=""):
    for k, s in space.spaces.items():
        if isinstance(s, spaces.Dict):
            yield from _boxes(s, f"{prefix}{k}.")
        elif isinstance(s, spaces.Box):
            yield f"{prefix}{k}", s


def test_metadata_and_render_mode():
    e = parallel_env("indoor_lab", camera_size=(8, 8))
    assert e.metadata["is_parallelizable"] and e.metadata["render_fps"] == 8.0
    assert e.render_mode is None
    e.reset()
    with pytest.warns(UserWarning, match="render_mode"):
        assert e.render() is None
    e.close()


# ------------------------------------------------------------------------------------ wrappers


def test_flatten_layout_round_trips_every_entry():
    raw = parallel_env("earthquake", seed=2, camera_size=(8, 8))
    flat = FlattenObservation(parallel_env("earthquake", seed=2, camera_size=(8, 8)))
    o_raw, _ = raw.reset()
    o_flat, _ = flat.reset()
    for _ in range(3):
        o_raw, *_ = raw.step({})
        o_flat, *_ = flat.step({})
    for a in raw.possible_agents:
        names = [s.name for s in flat.layout[a]]
        assert sorted(names) == sorted(f"{k}.{e}" for k in o_raw[a] for e in o_raw[a][k])
        assert flat.layout[a][-1].stop == flat.observation_space(a).shape[0] == o_flat[a].shape[0]
        for s in flat.layout[a]:
            key, entry = s.name.split(".")
            want = np.asarray(o_raw[a][key][entry], dtype=np.float32).reshape(s.shape)
            assert np.array_equal(s.of(o_flat[a]), want), s.name
    no_cam = FlattenObservation(parallel_env("earthquake", camera_size=(8, 8)), sensors=["laser", "gps"])
    assert {s.name.split(".")[0] for s in no_cam.layout["atrvjr_0"]} == {"laser", "gps"}
    with pytest.raises(ValueError, match="no observation entry left"):
        FlattenObservation(parallel_env("earthquake", camera_size=(8, 8)), sensors=["sonar"])


def test_features_are_the_thesis_features_of_the_raw_readings():
    raw = parallel_env("victim_yard", seed=4)
    fe = FeaturesObservation(parallel_env("victim_yard", seed=4))
    o_raw, _ = raw.reset()
    o_fe, _ = fe.reset()
    act = {"atrvjr_0": np.array([0.6, 0.3, 0.0])}
    for _ in range(6):
        o_raw, *_ = raw.step(act)
        o_fe, *_ = fe.step(act)
    a = "atrvjr_0"
    names = fe.feature_names[a]
    n = len(names)
    v, present = o_fe[a][:n], o_fe[a][n:]
    val = dict(zip(names, v, strict=True))
    r = np.minimum(o_raw[a]["laser"]["ranges"].astype(float), 10.0)
    assert val["laser.free_area.mean"] == pytest.approx(r.mean(), rel=1e-5)
    assert val["laser.free_area.var"] == pytest.approx(r.var(), rel=1e-4)
    assert 0 < val["laser.free_area.area"] <= 0.5 * math.pi * 100
    yaw = float(o_raw[a]["compass"]["yaw"][0])
    assert (val["compass.heading.sin"], val["compass.heading.cos"]) == pytest.approx(
        (math.sin(yaw), math.cos(yaw)), abs=1e-6
    )
    assert (val["gps.x"], val["gps.y"]) == pytest.approx(tuple(o_raw[a]["gps"]["position"][:2]), abs=1e-4)
    assert val["odo.speed"] == pytest.approx(float(o_raw[a]["odometry"]["velocity"][0]), abs=1e-6)
    assert present.min() == 1.0 and fe.observation_space(a).contains(o_fe[a])
    assert not any(nm.startswith(("cam.", "sonar.")) for nm in names)  # camera and sonar are off there


def test_features_missing_gps_is_flagged_not_zero_data():
    """No fix (every wall of the lab within the 50 m drop-out distance): gps.x/y read 0 with presence 0."""
    no_fix = {"atrv_jr": {"gps": {"enabled": True, "dropout_near_m": 50.0}}}
    e = FeaturesObservation(parallel_env("indoor_lab", seed=0, sensors=no_fix, camera_size=(8, 8)))
    obs, _ = e.reset()
    names = e.feature_names["atrvjr_0"]
    n = len(names)
    assert e.unwrapped.suites["atrvjr_0"].observation()["gps"]["valid"] == 0
    for dim in ("gps.x", "gps.y"):
        i = names.index(dim)
        assert obs["atrvjr_0"][i] == 0.0 and obs["atrvjr_0"][n + i] == 0.0
    assert obs["atrvjr_0"][n + names.index("laser.free_area.mean")] == 1.0


def test_pad_observations_make_one_space_for_a_mixed_team():
    e = PadObservations(FeaturesObservation(parallel_env("earthquake", seed=0, camera_size=(8, 8))))
    s0, s1 = (e.observation_space(a) for a in e.possible_agents)
    assert s0.shape == s1.shape and s0.dtype == s1.dtype
    obs, _ = e.reset()
    for a, kind in (("atrvjr_0", "atrv_jr"), ("blimp_0", "blimp")):
        lay = {s.name: s for s in e.layout[a]}
        assert lay[f"kind.{kind}"].of(obs[a])[0] == 1.0
        assert sum(lay[f"kind.{k}"].of(obs[a])[0] for k in ("atrv_jr", "blimp")) == 1.0
        assert np.all(lay["pad"].of(obs[a]) == 0.0)
        assert e.observation_space(a).contains(obs[a])
    with pytest.raises(TypeError, match="FlattenObservation"):
        PadObservations(parallel_env("earthquake", camera_size=(8, 8)))


def test_flat_infos_scalars_and_arrays_ground_truth_behind_a_flag():
    e = FlatInfos(FlattenObservation(parallel_env("earthquake", seed=0, camera_size=(8, 8))))
    g = FlatInfos(
        FlattenObservation(parallel_env("earthquake", seed=0, camera_size=(8, 8))), ground_truth=True
    )
    _, infos = e.reset()
    _, ginfos = g.reset()
    _, _, _, _, infos = e.step({})
    _, _, _, _, ginfos = g.step({})
    for info in (*infos.values(), *ginfos.values()):
        for v in info.values():
            assert isinstance(v, float | int) or (isinstance(v, np.ndarray) and v.ndim == 1)
    assert not any(k.startswith("gt.") for k in infos["atrvjr_0"])
    truth = g.unwrapped.world.ground_truth("blimp_0")["position"]
    assert np.allclose(ginfos["blimp_0"]["gt.position"], truth, atol=1e-4)
    assert set(infos["atrvjr_0"]) == {"time", "victims_seen", "victims_reached", "cells_covered"}


# ------------------------------------------------------------------------------------ reward


def _place(e, agent, xy, yaw=0.0):
    body = e.world.robots[agent].body_id
    pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=e.world.client)
    q = p.getQuaternionFromEuler((0, 0, yaw))
    p.resetBasePositionAndOrientation(body, (xy[0], xy[1], pos[2]), q, physicsClientId=e.world.client)


def test_reached_bonus_once_and_approach_shaping_is_the_distance_gained():
    e = parallel_env("victim_yard", seed=0)
    t = e.reward_terms["atrvjr_0"]
    assert (t.victim_reached, t.approach, t.victim_found) == (10.0, 1.0, 0.0)  # the scenario's [reward]
    _, infos = e.reset()
    vxy = np.array(e.scenario.victims[0].position)
    d0 = np.linalg.norm(infos["atrvjr_0"]["ground_truth"]["position"][:2] - vxy)
    _, rew, *_, infos = e.step({"atrvjr_0": np.array([0.8, 0.0, 0.0])})
    d1 = np.linalg.norm(infos["atrvjr_0"]["ground_truth"]["position"][:2] - vxy)
    contact = -t.collision if e.world.contacts("atrvjr_0") else 0.0
    assert d1 < d0 and rew["atrvjr_0"] == pytest.approx((d0 - d1) * t.approach - t.time + contact, abs=0.02)
    _place(e, "atrvjr_0", vxy - np.array([2.0, 0.0]))  # 2 m short of the victim, facing it
    e.step({})
    got = []
    for _ in range(8):
        _, rew, *_, infos = e.step({"atrvjr_0": np.array([1.0, 0.0, 0.0])})
        got.append(rew["atrvjr_0"])
        if infos["atrvjr_0"]["victims_reached"][0]:
            break
    assert infos["atrvjr_0"]["victims_reached"][0] and got[-1] > t.victim_reached - 1.0
    _, rew, *_ = e.step({"atrvjr_0": np.array([-1.0, 0.0, 0.0])})  # backing off: no target left, no shaping
    assert abs(rew["atrvjr_0"]) < 0.5
    e.close()


def test_coverage_and_per_kind_terms_from_an_override():
    e = parallel_env(
        "indoor_lab", seed=0, camera_size=(8, 8), reward={"coverage": 2.0, "coverage_cell_m": 1.0}
    )
    assert e.reward_terms["atrvjr_0"].coverage == 2.0 and e.reward_terms["atrvjr_0"].time == 0.01
    _, infos = e.reset()
    cells0 = infos["atrvjr_0"]["cells_covered"]
    total = 0.0
    for _ in range(16):  # 2 s east across the open lab at 1 m/s
        _, rew, *_, infos = e.step({"atrvjr_0": np.array([1.0, 0.0, 0.0])})
        total += rew["atrvjr_0"]
    new_cells = infos["atrvjr_0"]["cells_covered"] - cells0
    assert new_cells >= 1
    assert total == pytest.approx(2.0 * new_cells - 16 * 0.01, abs=1e-6)
    e.close()
    # per-kind terms: the blimp's own table; the ATRV-Jr keeps the [reward] values
    q = parallel_env("earthquake", seed=0, camera_size=(8, 8), reward={"blimp": {"time": 0.5}})
    assert q.reward_terms["blimp_0"].time == 0.5 and q.reward_terms["atrvjr_0"].time == 0.01
    q.reset()
    _, rew, *_ = q.step({})
    assert rew["blimp_0"] == pytest.approx(-0.5) and rew["atrvjr_0"] == pytest.approx(-0.01)
    q.close()
    with pytest.raises(ScenarioError, match="reward.time"):
        parallel_env("indoor_lab", reward={"time": -1.0})
    with pytest.raises(ScenarioError, match="reward.speed"):
        parallel_env("indoor_lab", reward={"speed": 1.0})


# ------------------------------------------------------------------------------------ actions, memory


@pytest.mark.parametrize(
    "bad, what",
    [
        (np.array([0.5 + 1j, 0.0, 0.0]), "complex"),
        (np.array([0.5, 0.0, 0.0], dtype=np.complex64), "complex"),
        ([0.5j, 0.0], "complex"),
        (np.array([True, False, True]), "boolean"),
        ("0.5", "a string"),
        (np.array(["1", "0", "0"]), "a string"),
        (np.array([0.1, None, 0.0], dtype=object), "an object"),
    ],
)
def test_non_real_actions_are_refused_before_physics(bad, what):
    e = parallel_env("indoor_lab", seed=0, camera_size=(8, 8))
    e.reset()
    t0 = e.world.time
    with pytest.raises(ValueError, match=f"action of atrvjr_0: must be real numbers.*got {what}"):
        e.step({"atrvjr_0": bad})
    assert e.world.time == t0
    e.step({"atrvjr_0": np.array([1, 0, 0], dtype=np.int64)})  # integers are real numbers
    e.close()


@pytest.mark.slow
def test_reset_memory_is_bounded_over_200_resets():
    """Issue 12 case 8: each earthquake reset leaked ~1.45 MB (103 -> 536 MB over 300 resets), each
    indoor_lab reset 0.35 MB: PyBullet never releases the elements of the mesh arguments of a new world's
    scenery. Now 0.12 and 0.10 MB per reset (what is left is PyBullet's URDF loader, ~0.07 MB per world):
    200 resets of indoor_lab (the cheaper world to build) grow RSS by < 30 MB (measured 13; 63 before)."""
    e = parallel_env("indoor_lab", seed=0, camera_size=(8, 8))
    for _ in range(10):  # allocator warm-up
        e.reset()
    proc = psutil.Process()
    r0 = proc.memory_info().rss
    for _ in range(200):
        e.reset()
    grown = (proc.memory_info().rss - r0) / 1e6
    e.close()
    assert grown < 30.0, f"RSS grew {grown:.1f} MB over 200 resets"
