"""The PettingZoo env: API conformance on every shipped scenario, determinism, actions, rules, render."""

from __future__ import annotations

import functools
import math
import re
import warnings

import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test, seed_test

from coopsim.env import CoopsimEnv, EnvError, env, parallel_env
from coopsim.resources import shipped_scenarios
from coopsim.scenario import ScenarioError, from_dict, load, to_dict

SCENARIOS = [s.stem for s in shipped_scenarios()]
SMALL = {"camera_size": (16, 12)}

# The only PettingZoo warning a shipped scenario may raise: a team of an ATRV-Jr and a blimp carries
# different sensors, so their observation spaces differ. api_test skips this warning only for the envs on
# its hard-coded name list (env_diff_agent_obs_size, PettingZoo's own heterogeneous MPE envs); padding
# the observations to a union would hand agents fake readings of sensors they lack (docs/env.md). Action
# spaces are identical for every kind (common [forward, turn, vertical] layout), so no action warning.
HETEROGENEOUS_OBS_WARNING = "Agents have different observation space sizes"


def test_shipped_scenarios_present():
    assert {"earthquake", "indoor_lab", "campus_loop", "garden_ramp"} <= set(SCENARIOS)


@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_api_no_warnings(name):
    e = parallel_env(name, seed=0, **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(e, num_cycles=6)
    e.close()


@pytest.mark.parametrize("name", SCENARIOS)
def test_aec_api(name):
    e = env(name, seed=0, **SMALL)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        api_test(e, num_cycles=4)
    msgs = {str(w.message) for w in caught}
    kinds = {r.kind for r in e.unwrapped.scenario.robots}
    assert msgs == ({HETEROGENEOUS_OBS_WARNING} if len(kinds) > 1 else set()), msgs
    e.close()


def test_action_spaces_identical_for_every_agent():
    e = parallel_env("earthquake", seed=0, **SMALL)
    spaces_ = [e.action_space(a) for a in e.possible_agents]
    assert len(spaces_) == 2 and all(s == spaces_[0] for s in spaces_)
    assert spaces_[0].shape == (3,) and spaces_[0].dtype == np.float32
    e.reset()
    g0 = e.world.ground_truth("atrvjr_0")["position"]
    for _ in range(8):  # legacy two-component [V, Ω] still drives the ATRV-Jr
        e.step({"atrvjr_0": np.array([0.5, 0.0], dtype=np.float32)})
    assert np.linalg.norm(e.world.ground_truth("atrvjr_0")["position"] - g0) > 0.3
    e.close()


def test_pettingzoo_seed_tests():
    """PettingZoo's own seed tests (kept short: the 500-step determinism test is below)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_seed_test(functools.partial(parallel_env, "earthquake", **SMALL), num_cycles=40)
        seed_test(functools.partial(env, "earthquake", **SMALL), num_cycles=5)


def test_render_test_headless():
    render_test(functools.partial(env, "indoor_lab", seed=0, **SMALL))


def _equal_obs(o1, o2) -> bool:
    return data_equivalence(o1, o2)


def test_determinism_500_steps():
    e1 = parallel_env("earthquake", seed=11, **SMALL)
    e2 = parallel_env("earthquake", seed=11, **SMALL)
    o1, i1 = e1.reset()
    o2, i2 = e2.reset()
    assert _equal_obs(o1, o2) and data_equivalence(i1, i2)
    rng = np.random.default_rng(5)
    for k in range(500):
        acts = {a: rng.uniform(-1, 1, e1.action_space(a).shape).astype(np.float32) for a in e1.agents}
        r1 = e1.step(acts)
        r2 = e2.step(acts)
        assert data_equivalence(r1, r2), f"diverged at step {k}"
        if not e1.agents:
            break
    assert k >= 499
    # a different seed gives different sensor noise at once
    e3 = parallel_env("earthquake", seed=12, **SMALL)
    o3, _ = e3.reset()
    e1.reset(seed=11)
    o1b, _ = e1.reset(seed=11)
    assert _equal_obs(o1b, o1)
    assert not np.array_equal(o3["atrvjr_0"]["laser"]["ranges"], o1["atrvjr_0"]["laser"]["ranges"])
    for e in (e1, e2, e3):
        e.close()


def test_reset_sequence_reproducible():
    e1 = parallel_env("indoor_lab", seed=3, **SMALL)
    e2 = parallel_env("indoor_lab", seed=3, **SMALL)
    seqs = []
    for e in (e1, e2):
        firsts = [e.reset()[0]["atrvjr_0"]["laser"]["ranges"].copy() for _ in range(3)]
        seqs.append(firsts)
        e.close()
    for a, b in zip(seqs[0], seqs[1], strict=True):
        assert np.array_equal(a, b)
    assert not np.array_equal(seqs[0][0], seqs[0][1])  # episodes differ from each other


# ---------------------------------------------------------------------------------------- actions


@pytest.fixture
def quake():
    e = parallel_env("earthquake", seed=2, **SMALL)
    e.reset()
    yield e
    e.close()


@pytest.mark.parametrize(
    "bad, err",
    [
        ({"atrvjr_0": np.array([np.nan, 0.0])}, ValueError),
        ({"atrvjr_0": np.array([np.inf, 0.0])}, ValueError),
        ({"blimp_0": np.array([0.0, np.nan, 0.0])}, ValueError),
        ({"atrvjr_0": np.array([0.0, 0.0, np.nan])}, ValueError),
        ({"atrvjr_0": np.zeros(4)}, ValueError),
        ({"atrvjr_0": np.zeros(1)}, ValueError),
        ({"blimp_0": np.zeros((3, 1))}, ValueError),
        ({"blimp_0": np.zeros(2)}, ValueError),
        ({"blimp_0": "up"}, ValueError),
        ({"atrvjr_0": None}, ValueError),
        ({"robot_7": np.zeros(2)}, KeyError),
    ],
)
def test_bad_actions_rejected_before_physics(quake, bad, err):
    body = quake.world.robots["atrvjr_0"].body_id
    before = p.getBasePositionAndOrientation(body, physicsClientId=quake.world.client)
    t0 = quake.world.time
    with pytest.raises(err) as info:
        quake.step(bad)
    assert list(bad)[0] in str(info.value)
    assert quake.world.time == t0  # nothing was stepped
    assert p.getBasePositionAndOrientation(body, physicsClientId=quake.world.client) == before


def test_bad_actions_type():
    e = parallel_env("indoor_lab", seed=0, **SMALL)
    e.reset()
    with pytest.raises(TypeError):
        e.step([0.0, 0.0])
    e.close()


def test_out_of_bounds_actions_are_clipped():
    e1 = parallel_env("indoor_lab", seed=4, **SMALL)
    e2 = parallel_env("indoor_lab", seed=4, **SMALL)
    e1.reset()
    e2.reset()
    for _ in range(8):
        r1 = e1.step({"atrvjr_0": np.array([7.0, -3.0])})
        r2 = e2.step({"atrvjr_0": np.array([1.0, -1.0], dtype=np.float32)})
    assert data_equivalence(r1, r2)
    e1.close()
    e2.close()


def test_missing_agent_gets_zero_action():
    e1 = parallel_env("earthquake", seed=4, **SMALL)
    e2 = parallel_env("earthquake", seed=4, **SMALL)
    e1.reset()
    e2.reset()
    for _ in range(4):
        r1 = e1.step({"atrvjr_0": np.array([0.5, 0.0])})
        r2 = e2.step({"atrvjr_0": np.array([0.5, 0.0]), "blimp_0": np.zeros(3)})
    assert data_equivalence(r1, r2)
    e1.close()
    e2.close()


def test_atrv_drives_forward_and_turns_ccw():
    e = parallel_env("indoor_lab", seed=0, **SMALL)
    e.reset()
    g0 = e.world.ground_truth("atrvjr_0")
    for _ in range(8):
        obs, *_, infos = e.step({"atrvjr_0": np.array([0.5, 0.0])})
    g1 = infos["atrvjr_0"]["ground_truth"]
    yaw = g0["rpy"][2]
    d = g1["position"][:2] - g0["position"][:2]
    assert np.dot(d, [math.cos(yaw), math.sin(yaw)]) > 0.3  # moved forward ≈ 0.5 m in 1 s
    assert obs["atrvjr_0"]["odometry"]["pose"][0] > 0.3
    for _ in range(8):
        obs, *_, infos = e.step({"atrvjr_0": np.array([0.0, 0.5])})
    dyaw = float(
        (infos["atrvjr_0"]["ground_truth"]["rpy"][2] - g1["rpy"][2] + math.pi) % (2 * math.pi) - math.pi
    )
    assert dyaw > 0.3  # counter-clockwise
    assert obs["atrvjr_0"]["odometry"]["velocity"][1] > 0
    e.close()


# ------------------------------------------------------------------------------------------- spaces


def test_spaces_cached_and_ground_truth_only_in_infos(quake):
    for a in quake.possible_agents:
        assert quake.observation_space(a) is quake.observation_space(a)
        assert quake.action_space(a) is quake.action_space(a)
    obs, _, _, _, infos = quake.step({})
    assert set(obs["atrvjr_0"]) == {
        "laser",
        "sonar",
        "camera",
        "pano_camera",
        "gps",
        "compass",
        "imu",
        "odometry",
    }
    assert set(obs["blimp_0"]) == {"down_camera", "gps", "compass", "imu", "barometer"}
    assert obs["atrvjr_0"]["camera"]["image"].shape == (12, 16, 3)
    assert "ground_truth" in infos["atrvjr_0"] and infos["atrvjr_0"]["ground_truth"]["position"].shape == (3,)
    for a in quake.agents:
        assert quake.observation_space(a).contains(obs[a])
    s = quake.state()
    assert quake.state_space.contains(s)
    with pytest.raises(KeyError):
        quake.observation_space("nobody_0")


def test_unknown_override_rejected():
    with pytest.raises(TypeError, match="unknown override"):
        parallel_env("indoor_lab", cameras=3)
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env("indoor_lab", render_mode="window")


@pytest.mark.parametrize(
    "kw, err, msg",
    [
        ({"sensors": {"atrvjr_9": {"laser": {"beams": 361}}}}, EnvError, "got \\['atrvjr_9'\\]"),
        ({"sensors": ["laser"]}, EnvError, "sensors: keys must be"),
        ({"camera_size": "big"}, EnvError, "camera_size must be two integers"),
        ({"camera_size": (16, 12, 3)}, EnvError, "camera_size must be two integers"),
        ({"render_width": 0}, EnvError, "render_width must be >= 1"),
        ({"config": 3}, TypeError, "config must be an EnvConfig"),
        ({"physics_hz": "x"}, ScenarioError, "mission.physics_hz: Input should be a valid number"),
    ],
)
def test_bad_override_values_rejected(kw, err, msg):
    """A typo in a sensors key used to be ignored silently; bad values name the override."""
    with pytest.raises(err, match=msg):
        parallel_env("indoor_lab", **kw)


def test_sensor_override_for_a_kind_not_in_the_team_is_allowed():
    e = parallel_env("indoor_lab", sensors={"blimp": {"down_camera": {"enabled": False}}}, **SMALL)
    assert e.possible_agents == ["atrvjr_0"]
    e.close()


@pytest.mark.parametrize("bad", [-1, 2**63, 1.5, "3", True])
def test_bad_seed_rejected(bad):
    """A seed numpy cannot take (or would silently truncate) is a clear EnvError (CLI exit 2), at
    construction and at reset, and a failed reset keeps the previous seed."""
    with pytest.raises(EnvError, match="seed must be an integer"):
        parallel_env("indoor_lab", seed=bad, **SMALL)
    e = parallel_env("indoor_lab", seed=5, **SMALL)
    with pytest.raises(EnvError, match=re.escape(repr(bad))):
        e.reset(seed=bad)
    assert e._seed == 5
    e.reset(seed=np.int64(7))
    assert e._seed == 7
    e.close()


def test_sensor_overrides_per_kind_and_agent():
    e = parallel_env(
        "earthquake",
        seed=0,
        sensors={
            "atrv_jr": {"laser": {"beams": 361}},
            "blimp_0": {"down_camera": {"width": 20, "height": 10}},
        },
        camera_size=(16, 12),
    )
    assert e.observation_space("atrvjr_0")["laser"]["ranges"].shape == (361,)
    assert e.observation_space("blimp_0")["down_camera"]["image"].shape == (10, 20, 3)
    assert e.observation_space("atrvjr_0")["camera"]["image"].shape == (12, 16, 3)


def test_sensor_rates_in_env(quake):
    fresh = {"laser": [], "gps": [], "camera": []}
    for _ in range(16):
        obs, *_ = quake.step({})
        for k in fresh:
            fresh[k].append(int(obs["atrvjr_0"][k]["fresh"]))
    assert sum(fresh["laser"]) == 16  # 8 Hz
    assert sum(fresh["gps"]) == 2  # 1 Hz over 2 s
    assert sum(fresh["camera"]) == 4  # 2 Hz


# -------------------------------------------------------------------------------- rewards, endings


def _scenario_with(name: str, edit) -> object:
    d = to_dict(load(name))
    edit(d)
    return from_dict(d)


def test_victim_reward_when_first_seen():
    def edit(d):
        d["robots"][0]["start"] = {"x": 1.0, "y": 32.0, "yaw_deg": 0.0}  # 9 m west of v_west_street
        d["robots"][1]["start"] = {"x": 90.0, "y": 75.0, "yaw_deg": 0.0, "z": 12.0}  # blimp far away

    sc = _scenario_with("earthquake", edit)
    e = parallel_env(sc, seed=0, **SMALL)
    e.reset()
    idx = [v.name for v in sc.victims].index("v_west_street")
    assert not e.victims_seen[idx]
    got = []
    for _ in range(40):
        _, rew, *_, infos = e.step({"atrvjr_0": np.array([0.6, 0.0])})
        got.append(rew["atrvjr_0"])
        if e.victims_seen[idx]:
            break
    assert e.victims_seen[idx]
    assert got[-1] >= e.reward_terms["atrvjr_0"].victim_found - 1.0
    assert infos["atrvjr_0"]["victims_seen"][idx]
    # paid once only
    _, rew, *_ = e.step({"atrvjr_0": np.zeros(2)})
    assert rew["atrvjr_0"] < 1.0
    e.close()


def test_covered_victim_not_seen_from_the_ground():
    def edit(d):
        d["robots"][0]["start"] = {"x": 34.0, "y": 14.0, "yaw_deg": 180.0}  # 3.5 m from covered v_apartments
        d["robots"][1]["start"] = {"x": 6.0, "y": 75.0, "yaw_deg": 0.0, "z": 12.0}

    sc = _scenario_with("earthquake", edit)
    e = parallel_env(sc, seed=0, **SMALL)
    e.reset()
    idx = [v.name for v in sc.victims].index("v_apartments")
    assert sc.victims[idx].covered
    e.step({})
    assert not e.victims_seen[idx]
    e.close()


def test_time_penalty_and_collision_penalty():
    def edit(d):
        d["robots"][0]["start"] = {"x": 7.0, "y": 10.0, "yaw_deg": 90.0}  # facing the lab's north wall, 7 m

    e = parallel_env(_scenario_with("indoor_lab", edit), seed=0, **SMALL)
    e.reset()
    _, rew, *_ = e.step({})
    assert rew["atrvjr_0"] == pytest.approx(-e.reward_terms["atrvjr_0"].time)
    # drive into the wall
    pens = []
    for _ in range(100):
        obs, rew, *_ = e.step({"atrvjr_0": np.array([1.0, 0.0])})
        pens.append(rew["atrvjr_0"])
        if rew["atrvjr_0"] <= -e.reward_terms["atrvjr_0"].collision:
            break
    assert min(pens) <= -e.reward_terms["atrvjr_0"].collision, "never touched anything"
    e.close()


def test_atrv_flipped_terminates():
    e = parallel_env("indoor_lab", seed=0, **SMALL)
    e.reset()
    body = e.world.robots["atrvjr_0"].body_id
    pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=e.world.client)
    p.resetBasePositionAndOrientation(
        body,
        (pos[0], pos[1], pos[2] + 0.5),
        p.getQuaternionFromEuler((math.pi, 0, 0)),
        physicsClientId=e.world.client,
    )
    _, rew, term, trunc, _ = e.step({})
    assert term["atrvjr_0"] and not trunc["atrvjr_0"]
    assert rew["atrvjr_0"] <= -e.reward_terms["atrvjr_0"].crash
    assert "atrvjr_0" not in e.agents
    e.close()


def test_blimp_crash_terminates_and_other_agent_continues():
    e = parallel_env("earthquake", seed=0, **SMALL)
    e.reset()
    body = e.world.robots["blimp_0"].body_id
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=e.world.client)
    p.resetBasePositionAndOrientation(body, (pos[0], pos[1], 2.0), orn, physicsClientId=e.world.client)
    p.resetBaseVelocity(body, (0, 0, -4.0), (0, 0, 0), physicsClientId=e.world.client)
    ended = False
    for _ in range(8):
        _, _, term, _, _ = e.step({})
        if term.get("blimp_0"):
            ended = True
            break
    assert ended
    assert e.agents == ["atrvjr_0"]
    obs, rew, term, trunc, infos = e.step({"atrvjr_0": np.zeros(2), "blimp_0": np.zeros(3)})  # ignored
    assert set(obs) == {"atrvjr_0"}
    e.close()


def test_gentle_blimp_touchdown_is_not_a_crash():
    e = parallel_env("earthquake", seed=0, **SMALL)
    e.reset()
    body = e.world.robots["blimp_0"].body_id
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=e.world.client)
    p.resetBasePositionAndOrientation(body, (pos[0], pos[1], 1.3), orn, physicsClientId=e.world.client)
    p.resetBaseVelocity(body, (0, 0, -0.2), (0, 0, 0), physicsClientId=e.world.client)
    for _ in range(16):
        _, _, term, _, _ = e.step({"blimp_0": np.array([0.0, 0.0, -0.3])})
        assert not term["blimp_0"]
    e.close()


def test_truncation_at_time_limit():
    e = parallel_env("indoor_lab", seed=0, time_limit_s=1.0, **SMALL)
    e.reset()
    truncs = []
    for _ in range(8):
        _, _, term, trunc, _ = e.step({})
        truncs.append(trunc["atrvjr_0"])
    assert truncs == [False] * 7 + [True] and not any(term.values())
    assert e.agents == []
    e.close()


# ---------------------------------------------------------------------------------------- render


def test_render_rgb_array_overview():
    e = parallel_env("earthquake", seed=0, render_mode="rgb_array", render_width=64, **SMALL)
    e.reset()
    img = e.render()
    assert img.shape == (51, 64, 3) and img.dtype == np.uint8
    assert img.std() > 5  # not a blank frame
    e.close()
    h = parallel_env("earthquake", seed=0, render_mode="human", render_width=32, **SMALL)
    h.reset()
    assert h.render() is None and h.last_frame.shape == (26, 32, 3)
    h.step({})
    h.close()


def test_env_class_and_metadata():
    e = parallel_env("indoor_lab", **SMALL)
    assert isinstance(e, CoopsimEnv)
    assert e.metadata["name"] == "coopsim_v0" and e.metadata["is_parallelizable"]
    assert set(e.metadata["render_modes"]) == {"human", "rgb_array"}
    assert e.possible_agents == ["atrvjr_0"] or "atrvjr_0" in e.possible_agents
