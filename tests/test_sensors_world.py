"""Sensors on the real robots in shipped scenarios (through the env)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.env import parallel_env
from coopsim.scenario import from_dict, load, to_dict

SMALL = {"camera_size": (32, 24)}


def scenario(name: str, **robot0) -> object:
    d = to_dict(load(name))
    d["robots"][0]["start"] = robot0
    return d


def settle(e, n: int = 4) -> dict:
    obs = None
    for _ in range(n):
        obs, *_ = e.step({})
    return obs


@pytest.mark.parametrize(
    "x, yaw, slope",
    [(97.0, 180.0, -16.0), (97.0, 0.0, 16.0), (30.0, 0.0, -5.0)],
)
def test_imu_pitch_reads_ramp_slope(x, yaw, slope):
    """garden_ramp: the steep ramp rises westward at 16°, the long one eastward at 5° (REP 103: nose up
    is negative pitch)."""
    sc = from_dict(scenario("garden_ramp", x=x, y=20.0, yaw_deg=yaw))
    e = parallel_env(sc, seed=0, sensors={"atrv_jr": {"imu": {"sigma_deg": 0.2}}}, **SMALL)
    e.reset()
    obs = settle(e)
    pitch = math.degrees(float(obs["atrvjr_0"]["imu"]["rpy"][1]))
    roll = math.degrees(float(obs["atrvjr_0"]["imu"]["rpy"][0]))
    assert pitch == pytest.approx(slope, abs=1.5)
    assert abs(roll) < 1.5
    e.close()


def test_rear_sonars_see_wall_laser_cannot():
    """indoor_lab: 2 m in front of the lab's west wall, facing east."""
    sc = from_dict(scenario("indoor_lab", x=4.0, y=10.0, yaw_deg=0.0))
    e = parallel_env(
        sc, seed=0, sensors={"atrv_jr": {"sonar": {"specular_prob": 0.0, "crosstalk_prob": 0.0}}}, **SMALL
    )
    e.reset()
    obs = settle(e, 2)["atrvjr_0"]
    sonar = obs["sonar"]["ranges"]
    rear = sonar[[10, 11]]  # sonar_10, sonar_11 face backwards (specs.atrv_sonar_ring)
    assert np.all(np.abs(rear - (2.0 - 0.31 - 0.075)) < 0.2), rear  # wall half-thickness 0.075
    # the laser covers only the half-plane in front: nothing it reads is as close as the wall behind
    laser = obs["laser"]["ranges"]
    assert laser.min() > 1.9
    e.close()


def test_camera_facing_red_wall_sees_red():
    d = scenario("indoor_lab", x=7.0, y=13.0, yaw_deg=90.0)  # 4 m south of the lab's north wall
    for w in d["walls"]:
        if w.get("name") == "lab_north":
            w["color"] = [1.0, 0.0, 0.0]
    e = parallel_env(from_dict(d), seed=0, **SMALL)
    e.reset()
    img = e.step({})[0]["atrvjr_0"]["camera"]["image"]
    top = img[: img.shape[0] // 2].reshape(-1, 3).mean(axis=0)
    # pure red, shaded by the light: no pale pixels from collision shapes drawn over the wall
    assert top[0] > 120 and top[1] < 10 and top[2] < 10, top
    # turned away (facing south, the open lab) the picture is not red
    e2 = parallel_env(
        from_dict({**d, "robots": [{**d["robots"][0], "start": {"x": 7.0, "y": 13.0, "yaw_deg": -90.0}}]}),
        seed=0,
        **SMALL,
    )
    e2.reset()
    m2 = e2.step({})[0]["atrvjr_0"]["camera"]["image"][:12].reshape(-1, 3).mean(axis=0)
    assert not (m2[0] - m2[1] > 50 and m2[0] - m2[2] > 50), m2
    e2.close()
    e.close()


def test_blimp_down_camera_and_barometer():
    e = parallel_env("earthquake", seed=0, **SMALL)
    obs, infos = e.reset()
    b = obs["blimp_0"]
    z = infos["blimp_0"]["ground_truth"]["position"][2]
    assert abs(float(b["barometer"]["altitude"][0]) - z) < 3.0
    img = b["down_camera"]["image"]
    assert img.shape == (24, 32, 3) and img.std() > 1
    assert b["gps"]["valid"] == 1 and np.linalg.norm(b["gps"]["position"][:2] - [6.0, 30.0]) < 10
    e.close()


def test_gps_no_fix_next_to_building():
    sc = from_dict(scenario("earthquake", x=20.0, y=52.5, yaw_deg=0.0))  # 1.5 m south of the school
    e = parallel_env(sc, seed=0, **SMALL)
    obs, _ = e.reset()
    assert obs["atrvjr_0"]["gps"]["valid"] == 0
    e.close()
