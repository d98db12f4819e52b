"""Robot descriptions vs the spec table, the drive mapping (B.1)-(B.2), and action validation."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from coopsim.resources import robot_urdf
from coopsim.scenario import load
from coopsim.world import ACTION_LAYOUT, ACTION_SPECS, ATRV_JR, BLIMP, World
from coopsim.world.sensors import FrameCache, Mount
from coopsim.world.specs import RHO_AIR, atrv_sonar_ring


def _urdf(name: str) -> ET.Element:
    return ET.parse(robot_urdf(name)).getroot()


def test_atrv_urdf_matches_spec() -> None:
    root = _urdf("atrv_jr")
    joints = {j.get("name"): j for j in root.findall("joint")}
    ys, xs = [], []
    for jn in ATRV_JR.joint_names:
        j = joints[jn]
        assert j.get("type") == "continuous"
        x, y, z = (float(v) for v in j.find("origin").get("xyz").split())
        assert z == 0.0
        xs.append(x)
        ys.append(y)
        assert [float(v) for v in j.find("axis").get("xyz").split()] == [0, 1, 0]
        link = next(lk for lk in root.findall("link") if lk.get("name") == j.find("child").get("link"))
        assert float(link.find("collision/geometry/sphere").get("radius")) == pytest.approx(
            ATRV_JR.wheel_radius
        )
    assert max(ys) - min(ys) == pytest.approx(ATRV_JR.axle_track)
    assert max(xs) - min(xs) == pytest.approx(ATRV_JR.wheel_base)
    total = sum(float(lk.find("inertial/mass").get("value")) for lk in root.findall("link"))
    assert total == pytest.approx(55.0)
    names = {lk.get("name") for lk in root.findall("link")}
    assert set(ATRV_JR.mounts) <= names
    # no meshes: primitives only (DESIGN.md §10)
    assert not root.findall(".//mesh")


def test_blimp_urdf_matches_spec_and_is_near_neutral() -> None:
    root = _urdf("blimp")
    total = sum(float(lk.find("inertial/mass").get("value")) for lk in root.findall("link"))
    assert total == pytest.approx(BLIMP.mass, rel=1e-3)
    names = {lk.get("name") for lk in root.findall("link")}
    assert set(BLIMP.mounts) | set(BLIMP.thrusters) <= names
    # buoyancy = rho V g and within 1 % of the weight (slightly heavy)
    assert BLIMP.buoyancy == pytest.approx(RHO_AIR * BLIMP.volume * 9.81)
    ratio = BLIMP.buoyancy / (BLIMP.mass * 9.81)
    assert 0.99 < ratio < 1.0
    assert 1.0 <= BLIMP.terminal_speed() <= 3.0
    assert not root.findall(".//mesh")


def test_wheel_speed_mapping_rep103() -> None:
    # pure rotation counter-clockwise: right wheel forward, left backward
    wr, wl = ATRV_JR.wheel_speeds(0.0, 1.0)
    assert wr > 0 > wl
    assert wr == pytest.approx(ATRV_JR.axle_track / 2 / ATRV_JR.wheel_radius)
    for v, w in [(1.0, 0.0), (0.3, -1.2), (-0.5, 2.0)]:
        assert ATRV_JR.body_velocity(*ATRV_JR.wheel_speeds(v, w)) == pytest.approx((v, w))


def test_sonar_ring_layout() -> None:
    ring = atrv_sonar_ring()
    assert [s.name for s in ring] == [f"sonar_{i}" for i in range(17)]
    yaws = np.degrees([s.yaw for s in ring])
    assert np.sum(np.abs(yaws) <= 30) == 5  # forward
    assert np.sum(np.isclose(np.abs(yaws), 90)) == 10  # side
    assert np.sum(np.isclose(np.abs(yaws), 180)) == 2  # rear


@pytest.fixture(scope="module")
def quake() -> World:
    w = World(load("earthquake"), seed=3)
    yield w
    w.close()


def test_agents_links_and_mount_directions(quake: World) -> None:
    assert list(quake.robots) == ["atrvjr_0", "blimp_0"]
    atrv, blimp = quake.robots["atrvjr_0"], quake.robots["blimp_0"]
    assert atrv.kind == "atrv_jr" and blimp.kind == "blimp"
    assert atrv.mass == pytest.approx(55.0)
    for robot, mounts in ((atrv, ATRV_JR.mounts), (blimp, BLIMP.mounts)):
        for m in mounts:
            assert robot.mount(m).body == robot.body_id
    with pytest.raises(KeyError, match="no mount"):
        atrv.mount("down_camera")
    # fixed links are merged into the base (only the ATRV-Jr's wheels stay links); their frames still
    # come from the URDF: the mount offsets are the URDF joint origins
    assert p.getNumJoints(atrv.body_id, physicsClientId=quake.client) == 4
    assert p.getNumJoints(blimp.body_id, physicsClientId=quake.client) == 0
    laser = _urdf("atrv_jr").find("joint[@name='laser_joint']/origin").get("xyz").split()
    assert atrv.mount("laser").xyz == pytest.approx([float(v) for v in laser])
    dc = blimp.mount("down_camera")  # on the gondola, 0.72 m below the envelope centre
    assert dc.xyz == pytest.approx((0.1, 0.0, -0.72 - 0.085))
    assert atrv.mount("front_left_wheel").link == atrv.link("front_left_wheel")
    assert atrv.mount("base_link") == Mount(atrv.body_id, -1)
    # the down camera looks down (its x axis), the ATRV-Jr camera forward, sonar_5 to the left
    frames = FrameCache(quake.client)

    def axis(robot, mount: str) -> np.ndarray:
        return frames.mount_frame(robot.mount(mount))[1][:, 0]

    assert axis(blimp, "down_camera") @ np.array([0, 0, -1.0]) > 0.99
    yaw0 = quake.ground_truth("atrvjr_0")["rpy"][2]
    assert axis(atrv, "camera") @ np.array([math.cos(yaw0), math.sin(yaw0), 0]) > 0.99
    assert axis(atrv, "sonar_5") @ np.array([-math.sin(yaw0), math.cos(yaw0), 0]) > 0.99


def test_actions_validated_before_pybullet(quake: World) -> None:
    t0 = quake.time
    with pytest.raises(ValueError, match="NaN"):
        quake.step({"atrvjr_0": np.array([np.nan, 0.0])})
    with pytest.raises(ValueError, match="shape"):
        quake.step({"blimp_0": np.zeros(2)})
    with pytest.raises(ValueError, match="unknown agents"):
        quake.step({"atrv_jr_0": np.zeros(2)})
    with pytest.raises(ValueError, match="inf"):
        quake.robots["blimp_0"].apply_action(np.array([0.0, np.inf, 0.0]))
    assert quake.time == t0  # nothing stepped
    with pytest.raises(ValueError, match="shape"):
        quake.step({"atrvjr_0": np.zeros(4)})
    with pytest.raises(ValueError, match="NaN"):  # the ignored component must be finite too
        quake.step({"atrvjr_0": np.array([0.0, 0.0, np.nan])})
    with pytest.raises(ValueError, match="numeric"):
        quake.step({"atrvjr_0": ["fast", "left"]})
    assert quake.time == t0  # nothing stepped
    quake.step({"atrvjr_0": np.array([5.0, -7.0, 9.0]), "blimp_0": np.array([2.0, 0.0, -3.0])})
    assert quake.robots["atrvjr_0"].command.tolist() == [1.0, -1.0, 1.0]
    assert quake.robots["blimp_0"].command.tolist() == [1.0, 0.0, -1.0]
    assert quake.time == pytest.approx(t0 + quake.dt_control)
    quake.step({"atrvjr_0": np.array([0.5, -2.0])})  # the two-component [V, Ω] is padded
    assert quake.robots["atrvjr_0"].command.tolist() == [0.5, -1.0, 0.0]
    assert ACTION_SPECS["atrv_jr"].shape == ACTION_SPECS["blimp"].shape == (len(ACTION_LAYOUT),)
    assert ACTION_SPECS["atrv_jr"].used == (True, True, False)


def test_ignored_action_component_changes_nothing() -> None:
    """The ATRV-Jr's third (vertical) component has no actuator: any finite value gives the same run."""
    a, b = World(load("indoor_lab"), seed=3), World(load("indoor_lab"), seed=3)
    try:
        for k in range(16):
            a.step({"atrvjr_0": np.array([0.7, 0.3 * math.sin(k), 0.0])})
            b.step({"atrvjr_0": np.array([0.7, 0.3 * math.sin(k), (-1.0) ** k])})
        assert np.array_equal(a.ground_truth("atrvjr_0")["pose"], b.ground_truth("atrvjr_0")["pose"])
    finally:
        a.close()
        b.close()


def test_building_a_world_prints_nothing(capfd) -> None:
    """PyBullet reports every merged fixed link on the C stdout; none of it may reach the process's output."""
    print("before")
    World(load("earthquake"), seed=0).close()
    print("after")
    out = capfd.readouterr().out
    assert "merge" not in out and out.split() == ["before", "after"], out
