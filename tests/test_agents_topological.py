"""Topological agent pieces without the simulator: shared GPS standardisation, feature model from the
scenario's selectors, state positions, the blimp's position filter, and the mission's radio."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.agents.base import RobotView
from coopsim.agents.estimation import ConstantVelocityFilter, PoseTracker
from coopsim.agents.learning import learn_robot_model, place_signal, range_saturation
from coopsim.agents.topological import (
    GPS_DIMS,
    TopologicalAgent,
    global_feature_names,
    gps_standardization,
    state_positions,
)
from coopsim.errors import CoopsimError
from coopsim.mission import Radio
from coopsim.scenario import load, override
from coopsim.topo import TopologicalMap
from coopsim.world.comms import CommsConfig, CommsModel


def _samples(rng: np.random.Generator, n: int = 80) -> list[dict]:
    """Learning-phase raw data along a smooth drive: ranges and colours change slowly with the place
    (a place signal), the IMU is pure noise (a flat site)."""
    out = []
    ang = np.linspace(-math.pi / 2, math.pi / 2, 181)
    for k in range(n):
        img = np.clip(rng.normal(120 + 60 * math.sin(k / 9), 10, (30, 40, 3)), 0, 255).astype(np.uint8)
        img[..., 0] = np.clip(img[..., 0].astype(int) + int(60 * (1 + math.cos(k / 13))), 0, 255)
        r = 8.0 + 4 * math.sin(k / 10) + (2 + math.cos(k / 7)) * np.cos(2 * ang) + rng.normal(0, 0.05, 181)
        out.append(
            {
                "gps": np.array([10.0 + k, 40.0 + 0.1 * k]),
                "laser": (r, ang),
                "cam": img,
                "down_cam": img,
                "imu": rng.normal(0, 0.01, 3),
            }
        )
    return out


def _agent(sc, robot: str, kind: str, rng: np.random.Generator) -> TopologicalAgent:
    ag = TopologicalAgent(robot, kind, sc, endpoint=None)
    ag.samples = _samples(rng)
    ag._sample_meta = [(0.5 * k, 0.0, (10.0 + k, 40.0)) for k in range(len(ag.samples))]
    return ag


def test_default_map_features_are_appearance_without_gps() -> None:
    """Issue 10 (a): GPS must not enter the default state features; the learning phase keeps place
    descriptors and drops the IMU noise of a flat site."""
    sc = load("earthquake")
    rng = np.random.default_rng(0)
    g, a = _agent(sc, "atrvjr_0", "atrv_jr", rng), _agent(sc, "blimp_0", "blimp", rng)
    g._learn(20.0)
    a._learn(20.0)
    for ag in (g, a):
        assert ag.model.names and not any(n.startswith("gps.") for n in ag.model.names)
        assert not any(n.startswith("imu.") for n in ag.model.names)
        assert ag.phase == "mission" and ag.samples == []
    assert any(n.startswith("down_cam.") for n in a.model.names)
    assert {e.name for e in g.model.space.extractors} & {"laser.free_area", "ring.free_area", "cam.hspca"}
    info = g.learning_info["groups"]
    assert "place signal" in info["imu.roll"]["dropped"] and info["laser.free_area"]["place_signal"] > 0.6
    sel = g.learning_info["selected"]
    assert len(sel) == 3 and sel[-1] == "surface"  # LearningConfig.lc groups + the shared surface colour


def test_place_signal_separates_noise_from_places() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(200)
    assert place_signal(np.c_[np.sin(t / 15), np.cos(t / 20)] + rng.normal(0, 0.05, (200, 2))) > 0.9
    assert abs(place_signal(rng.normal(0, 1, (200, 3)))) < 0.2
    assert place_signal(np.ones((50, 2))) == 0.0  # no spread at all


def test_place_signal_is_the_main_component_not_diluted_by_noise_dims() -> None:
    """A slow place signal shared by three noisy dims, beside three pure-noise dims (a PCA projection's
    trailing components): the group's main component is slow; the per-dimension mean is diluted."""
    rng = np.random.default_rng(4)
    t = np.arange(300)
    slow = np.sin(t / 15)[:, None]
    x = np.c_[slow + rng.normal(0, 0.6, (300, 3)), rng.normal(0, 1, (300, 3))]
    assert place_signal(x) > 0.65
    assert np.mean([place_signal(x[:, [k]]) for k in range(6)]) < 0.35


def test_saturated_and_variable_length_groups_are_not_mapped() -> None:
    """Issue 10: the outdoor sonars read "nothing within 5 m" almost always — a group that says nothing
    about where the robot is, and that the correlation selection would pick because it correlates
    with nothing; the (5.19) Gaussians change length with the scene. Both are dropped by default, and
    the learning phase maps with the laser free area and the camera's H-S projection."""
    sc = load("earthquake")
    samples = _samples(np.random.default_rng(5))
    ang = np.linspace(-math.pi / 2, math.pi / 2, 17)
    for k, s in enumerate(samples):
        s["laser"] = (s["laser"][0] + 10.0, s["laser"][1])  # open ground: beyond the ring's 5 m
        r = np.full(17, 5.0)
        r[k % 17] = 2.0 + 0.01 * k  # one echo now and then: spread, and a slow drift
        s["sonar"] = (r, ang)
    model, info = learn_robot_model(samples, "atrv_jr", sc)
    groups = info["groups"]
    assert groups["sonar.free_area"]["saturation"] == pytest.approx(16 / 17, abs=1e-3)
    assert "out of range" in groups["sonar.free_area"]["dropped"]
    assert "length" in groups["cam.sat"]["dropped"] and "length" in groups["cam.hue"]["dropped"]
    assert "dropped" in groups["ring.free_area"] and groups["ring.free_area"]["saturation"] > 0.9
    assert set(info["selected"]) == {"laser.free_area", "cam.hspca", "surface"}
    assert range_saturation(model.space.extractors[0], samples) is not None  # the laser: a range group
    assert groups["laser.free_area"]["saturation"] < 0.9
    named = override(sc, {"mission.features": ["sonar.free_area"]})  # named groups are kept as asked
    _, info2 = learn_robot_model(samples, "atrv_jr", named)
    assert info2["selected"] == ["sonar.free_area"]


def test_the_panorama_replaces_the_forward_view_as_the_ground_place_group() -> None:
    """With the panoramic camera's images in the samples, the learning phase maps with ``pano.hspca``
    and leaves the forward camera's projection out of the default candidates (it is still selectable
    by name); without them, the forward camera's projection is the place group as before."""
    sc = load("earthquake")
    samples = _samples(np.random.default_rng(5))
    for k, s in enumerate(samples):
        s["laser"] = (s["laser"][0] + 10.0, s["laser"][1])
        pano = np.concatenate([np.roll(s["cam"], 7 * j, axis=1) for j in range(8)], axis=1)
        pano[..., 2] = np.clip(pano[..., 2].astype(int) + int(50 * (1 + math.sin(k / 11))), 0, 255)
        s["pano_cam"] = pano.astype(np.uint8)
    _, info = learn_robot_model(samples, "atrv_jr", sc)
    assert "pano.hspca" in info["selected"] and "cam.hspca" not in info["selected"]
    assert "cam.hspca" not in info["groups"]  # not a default candidate beside the panorama
    _, named = learn_robot_model(samples, "atrv_jr", override(sc, {"mission.features": ["cam.hspca"]}))
    assert named["selected"] == ["cam.hspca"]
    for s in samples:
        del s["pano_cam"]
    _, before = learn_robot_model(samples, "atrv_jr", sc)
    assert "cam.hspca" in before["selected"] and "pano.hspca" not in before["selected"]


def test_hybrid_map_shares_the_gps_scale() -> None:
    """``mission.features`` naming gps gives the documented hybrid map, with one site-wide GPS scale
    for both kinds (so their GPS dims mean the same)."""
    sc = override(load("earthquake"), {"mission.features": ["gps", "laser.free_area"]})
    g = _agent(sc, "atrvjr_0", "atrv_jr", np.random.default_rng(1))
    g._learn(20.0)
    assert g.model.names[:2] == GPS_DIMS
    assert all(n.startswith("laser.free_area.") for n in g.model.names[2:]) and len(g.model.names) > 2
    a = _agent(sc, "blimp_0", "blimp", np.random.default_rng(1))
    a._learn(20.0)
    assert a.model.names == GPS_DIMS  # the blimp has no laser
    raw = {"gps": np.array([30.0, 70.0])}
    centre, scale = gps_standardization(sc)
    np.testing.assert_allclose(scale, np.array([100.0, 80.0]) / math.sqrt(12.0))
    np.testing.assert_allclose(g.model(raw)[:2], a.model(raw))
    np.testing.assert_allclose(a.model(raw), (np.array([30.0, 70.0]) - centre) / scale)
    names = global_feature_names(sc)
    assert set(g.model.names) <= set(names) and names[:2] == GPS_DIMS
    assert any(n.startswith("down_cam.") for n in names) and any(n.startswith("cam.") for n in names)


def test_learning_refuses_a_robot_with_nothing_to_map() -> None:
    sc = load("earthquake")
    g = TopologicalAgent("atrvjr_0", "atrv_jr", sc, endpoint=None)
    rng = np.random.default_rng(2)
    g.samples = [{"gps": np.array([1.0, 2.0]), "imu": rng.normal(0, 0.01, 3)} for _ in range(40)]
    g._sample_meta = [(0.5 * k, 0.0, (1.0, 2.0)) for k in range(40)]
    with pytest.raises(CoopsimError, match="no feature group describes places"):
        g._learn(20.0)


def test_state_positions_for_plots() -> None:
    """Plots place states at their ``position`` annotation (server metadata), a hybrid map at its
    de-standardised GPS means; an appearance state without either has none."""
    sc = load("earthquake")
    centre, scale = gps_standardization(sc)
    m = TopologicalMap(list(GPS_DIMS) + ["laser.free_area.mean"])
    pts = np.array([[10.0, 20.0], [80.0, 60.0]])
    for p in pts:
        m.add_state(np.r_[(p - centre) / scale, 0.0], np.eye(3) * 0.01)
    np.testing.assert_allclose(state_positions(m, sc), pts)
    app = TopologicalMap(["cam.hue.c1"])
    a = app.add_state(np.zeros(1), np.eye(1))
    app.add_state(np.ones(1), np.eye(1))
    app.update_state(a, annotations={"position": [12.0, 34.0]})
    sp = state_positions(app, sc)
    np.testing.assert_allclose(sp[0], [12.0, 34.0])
    assert np.isnan(sp[1]).all()


def test_blimp_position_filter_beats_raw_gps_on_a_drifting_track() -> None:
    rng = np.random.default_rng(2)
    f = ConstantVelocityFilter(np.zeros(2), 1.0, 2.0, 0.3)
    err_f, err_gps = [], []
    x, v = np.zeros(2), np.array([1.5, 0.4])
    for k in range(600):  # 8 Hz, GPS at 1 Hz
        v = v + rng.normal(0, 0.02, 2)
        x = x + v / 8
        f.predict(1 / 8)
        if k % 8 == 0:
            z = x + rng.normal(0, 2.0, 2)
            f.update(z)
            if k > 160:
                err_gps.append(np.linalg.norm(z - x))
        if k > 160:
            err_f.append(np.linalg.norm(f.x[:2] - x))
    assert np.mean(err_f) < 0.7 * np.mean(err_gps)
    np.testing.assert_allclose(f.x[2:], v, atol=0.5)


def test_ground_tracker_follows_odometry_and_gps() -> None:
    sc = load("earthquake")
    r = sc.robots[0]
    tr = PoseTracker("atrv_jr", r.sensors, (6.0, 40.0, 0.0, 0.0), 0.125)
    for k in range(80):  # 10 s at 0.5 m/s straight east, fixes at 1 Hz
        obs = {
            "odometry": {"velocity": np.array([0.5, 0.0]), "fresh": 1},
            "compass": {"yaw": np.array([0.0]), "fresh": 1},
            "gps": {
                "position": np.array([6.0 + 0.5 * 0.125 * k, 40.0, 0.0]),
                "valid": 1,
                "fresh": int(k % 8 == 0),
            },
        }
        tr.update(obs)
    np.testing.assert_allclose(tr.pose, [6.0 + 0.5 * 0.125 * 79, 40.0, 0.0], atol=0.1)
    assert tr.n_gps == 10 and tr.z == 0.0


class _Inner:
    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.to_robot: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def receive(self, timeout: float = 0.0) -> list[bytes]:
        out, self.to_robot = self.to_robot, []
        return out

    def query(self, data: bytes, timeout: float = 1.0) -> bytes | None:
        return b"map"

    def close(self) -> None:
        pass


def test_radio_carries_messages_over_the_links() -> None:
    cfg = CommsConfig(
        base_station=(0.0, 0.0, 2.0), range_ground=50.0, range_air=200.0, loss=0.0, latency_s=0.1
    )
    radio = Radio(CommsModel(cfg, np.random.default_rng(0)))
    inner = _Inner()
    ep = radio.endpoint("atrvjr_0", inner)
    radio.set_state(0.0, {"atrvjr_0": np.array([10.0, 0.0, 0.5])})
    ep.send(b"obs1")
    radio.pump()
    assert inner.sent == []  # in flight: 0.1 s latency
    inner.to_robot.append(b"ack")
    radio.pump()  # the server's reply goes on the air
    radio.set_state(0.125, {"atrvjr_0": np.array([10.0, 0.0, 0.5])})
    radio.pump()
    assert inner.sent == [b"obs1"] and ep.receive() == [b"ack"]
    assert ep.query(b"q") == b"map" and radio.uplink_delivered == 1
    # out of range: lost, and no query either
    radio.set_state(0.25, {"atrvjr_0": np.array([80.0, 0.0, 0.5])})
    ep.send(b"obs2")
    radio.set_state(1.0, {"atrvjr_0": np.array([80.0, 0.0, 0.5])})
    radio.pump()
    assert inner.sent == [b"obs1"] and ep.query(b"q") is None
    assert radio.comms.stats.lost_no_route == 1


def test_perfect_radio_without_comms() -> None:
    radio = Radio(None)
    inner = _Inner()
    ep = radio.endpoint("blimp_0", inner)
    ep.send(b"x")
    inner.to_robot.append(b"y")
    radio.pump()
    assert inner.sent == [b"x"] and ep.receive() == [b"y"]


def test_view_defaults() -> None:
    v = RobotView("atrvjr_0", "atrv_jr", 0.0, np.zeros(3), load("earthquake"))
    assert v.truth is None and v.detections == [] and v.teammates == {} and v.z == 0.0
    with pytest.raises(TypeError):
        RobotView("atrvjr_0", "atrv_jr")  # type: ignore[call-arg]


def test_blimp_role_flies_its_coverage_then_follows() -> None:
    """The air role's coverage flight gives finite actions in [-1, 1] from the first tick, and once the
    pattern is over it follows the ground robot (a regression test: the role once called a method the
    coverage flight does not have)."""
    from coopsim.agents.air import AirConfig, AirRole

    sc = load("earthquake")
    role = AirRole(sc, AirConfig(), 0.125)
    view = RobotView("blimp_0", "blimp", 0.0, np.array([6.0, 30.0, 0.0]), sc, z=12.0)
    role.reset(view, np.random.default_rng(0))
    obs = {"imu": {"rates": np.zeros(3), "rpy": np.zeros(3)}}
    for k in range(20):
        act = role.act(
            obs, RobotView("blimp_0", "blimp", k / 8, np.array([6.0 + k * 0.1, 30.0, 0.0]), sc, z=12.0)
        )
        assert act.shape == (3,) and np.all(np.isfinite(act)) and np.all(np.abs(act) <= 1.0)
    assert role.covering
    role.covering = False
    mate = {"atrvjr_0": np.array([20.0, 40.0, 0.0])}
    act = role.act(
        obs, RobotView("blimp_0", "blimp", 3.0, np.array([8.0, 30.0, 0.0]), sc, z=12.0, teammates=mate)
    )
    assert act.shape == (3,) and np.all(np.isfinite(act))
