"""GPS-denied operation: [[gps_denied]] zones (no fix inside), robots without GPS, dead reckoning."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.agents.estimation import PoseTracker
from coopsim.env import parallel_env
from coopsim.scenario import ScenarioError, from_dict, load
from coopsim.world import sensors as S
from coopsim.world.world import World

SMALL = {"camera_size": (16, 12)}
ZONE = [[20.0, 0.0], [40.0, 0.0], [40.0, 30.0], [20.0, 30.0]]  # the east half of the site


def site(**extra) -> dict:
    return {
        "name": "denied",
        "site": {"size": [40.0, 30.0]},
        "gps_denied": [{"name": "east_half", "polygon": ZONE}],
        "robots": [
            {"kind": "atrv_jr", "start": {"x": 10.0, "y": 15.0, "yaw_deg": 0.0}},
            {"kind": "atrv_jr", "start": {"x": 30.0, "y": 15.0, "yaw_deg": 0.0}},
            {"kind": "blimp", "start": {"x": 30.0, "y": 25.0, "z": 8.0}},
        ],
        "mission": {"time_limit_s": 60.0},
        **extra,
    }


def test_sky_blockers_hold_the_scenery_and_the_zones():
    sc = load("river")
    blockers = S.sky_blockers(sc)
    zones = [b for b in blockers if b.is_zone]
    assert [z.name for z in zones] == [z.name for z in sc.gps_denied] and len(zones) == 2
    assert len(blockers) - len(zones) == len(sc.buildings) + len(sc.trees) + len(sc.walls)
    park = zones[0]
    assert park.contains(63.0, 78.0) and not park.contains(30.0, 68.0)


def test_no_fix_inside_a_zone_a_fix_outside():
    sc = from_dict(site())
    with World(sc, seed=0) as w:
        frames = S.FrameCache(w.client)
        cfg = S.GpsConfig(sigma=1.0, dropout_prob=0.0)
        gps = {
            name: S.Gps(cfg, np.random.default_rng(i), r.mount("gps"), S.sky_blockers(sc))
            for i, (name, r) in enumerate(w.robots.items())
        }
        outside, inside, air = gps["atrvjr_0"], gps["atrvjr_1"], gps["blimp_0"]
        for k in range(10):
            for g in gps.values():
                assert g.step(float(k), 1.0, frames)
            assert outside.observation()["valid"] == 1
            assert np.linalg.norm(outside.observation()["position"][:2] - (10.0, 15.0)) < 6.0
            assert inside.observation()["valid"] == 0 and inside.observation()["satellites"] == 0
            assert air.observation()["valid"] == 0  # a zone denies the fix at any height
        # the same receivers without the zone: both get fixes
        free = S.Gps(cfg, np.random.default_rng(5), w.robots["atrvjr_1"].mount("gps"), S.sky_blockers(sc)[:0])
        free.step(0.0, 1.0, frames)
        assert free.observation()["valid"] == 1


def test_gps_disabled_robot_never_gets_a_fix_and_dead_reckons():
    """sensors.gps.enabled = false removes the receiver: no `gps` entry in any observation; the pose
    tracker (EKF on odometry + compass) still runs and follows the robot."""
    d = site(gps_denied=[])
    d["robots"] = [
        {
            "kind": "atrv_jr",
            "start": {"x": 5.0, "y": 15.0, "yaw_deg": 0.0},
            "sensors": {"gps": {"enabled": False}},
        }
    ]
    sc = from_dict(d)
    assert not sc.robots[0].sensors.gps.enabled
    e = parallel_env(sc, seed=0, **SMALL)
    obs, _ = e.reset()
    r = sc.robots[0]
    tracker = PoseTracker("atrv_jr", r.sensors, (5.0, 15.0, 0.0, 0.0), e.world.dt_control)
    assert "gps" not in e.observation_space("atrvjr_0").spaces
    errors, path, prev = [], 0.0, np.array([5.0, 15.0])
    for k in range(160):  # 20 s: straight, then a left arc
        assert "gps" not in obs["atrvjr_0"]
        tracker.update(obs["atrvjr_0"])
        gt = e.world.ground_truth("atrvjr_0")["position"][:2]
        errors.append(float(np.linalg.norm(tracker.pose[:2] - gt)))
        path += float(np.linalg.norm(gt - prev))
        prev = gt
        turn = 0.0 if k < 80 else 0.3
        obs, *_ = e.step({"atrvjr_0": np.array([0.8, turn, 0.0], np.float32)})
    e.close()
    assert tracker.n_gps == 0
    assert path > 10.0  # the robot went somewhere ...
    assert errors[-1] < 0.1 * path + 0.5  # ... and the dead-reckoned estimate followed it


def test_tracker_dead_reckons_through_a_zone_and_takes_fixes_again_outside():
    """The env's receiver with the scenario's zones (as the env builds it from sky_blockers): inside the
    zone the pose tracker gets no GPS update and keeps predicting; once out, fixes resume."""
    d = site()
    d["robots"] = [{"kind": "atrv_jr", "start": {"x": 14.0, "y": 15.0, "yaw_deg": 0.0}}]
    d["gps_denied"] = [{"name": "band", "polygon": [[18.0, 0.0], [28.0, 0.0], [28.0, 30.0], [18.0, 30.0]]}]
    sc = from_dict(d)
    e = parallel_env(sc, seed=0, **SMALL)
    obs, _ = e.reset()
    gps = S.Gps(
        S.GpsConfig(dropout_prob=0.0),
        np.random.default_rng(1),
        e.world.robots["atrvjr_0"].mount("gps"),
        S.sky_blockers(sc),
    )
    tracker = PoseTracker("atrv_jr", sc.robots[0].sensors, (14.0, 15.0, 0.0, 0.0), e.world.dt_control)
    fixes_in, fixes_out, in_zone_ticks = 0, 0, 0
    for _ in range(200):  # 25 s at ~0.8 m/s: through the 10 m band and out the other side
        gps.step(e.world.time, e.world.dt_control, e.frames)
        obs["atrvjr_0"]["gps"] = gps.observation()
        before = tracker.n_gps
        tracker.update(obs["atrvjr_0"])
        x = e.world.ground_truth("atrvjr_0")["position"][0]
        antenna_x = x - 0.22  # the GPS sits 0.22 m behind the base frame
        if 18.0 < antenna_x < 28.0:
            in_zone_ticks += 1
            fixes_in += tracker.n_gps - before
        elif antenna_x >= 28.0:
            fixes_out += tracker.n_gps - before
        obs, *_ = e.step({"atrvjr_0": np.array([0.8, 0.0, 0.0], np.float32)})
    e.close()
    assert in_zone_ticks > 60 and fixes_in == 0
    assert fixes_out >= 2
    assert math.isfinite(tracker.pose[0]) and abs(tracker.pose[0] - x) < 3.0


@pytest.mark.parametrize(
    ("edit", "path"),
    [
        (
            lambda d: d["gps_denied"][0].update(polygon=[[20.0, 0.0], [45.0, 0.0], [45.0, 30.0]]),
            "gps_denied[0].polygon[1]",
        ),
        (
            lambda d: d["gps_denied"][0].update(polygon=[[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]]),
            "gps_denied[0].polygon",
        ),
        (lambda d: d["gps_denied"][0].update(polygon=[[0.0, 0.0], [10.0, 10.0]]), "gps_denied[0].polygon"),
        (lambda d: d["gps_denied"].append({"name": "east_half", "polygon": ZONE}), "gps_denied[1].name"),
        (lambda d: d["gps_denied"][0].update(radius=3.0), "gps_denied[0].radius"),
        (lambda d: d["gps_denied"][0].pop("name"), "gps_denied[0].name"),
        (
            lambda d: d["robots"][0].update(sensors={"gps": {"enabled": "no"}}),
            "robots[0].sensors.gps.enabled",
        ),
    ],
)
def test_bad_gps_denied_entries_name_the_field(edit, path):
    d = site()
    edit(d)
    with pytest.raises(ScenarioError) as exc:
        from_dict(d, "denied.toml")
    assert path in [p for p, _ in exc.value.problems], exc.value.problems
