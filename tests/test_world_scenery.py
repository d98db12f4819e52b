"""Scenery: merged static bodies, terrain geometry, covered victims, movers."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from coopsim.scenario import load
from coopsim.world import World
from coopsim.world.scenery import Mover, TerrainSurface, terrain_mesh, triangulate_polygon
from coopsim.world.sensors import render


@pytest.fixture(scope="module")
def quake() -> World:
    w = World(load("earthquake"), seed=0)
    yield w
    w.close()


def test_static_scene_is_merged(quake: World) -> None:
    sc = quake.scenario
    roles = {s.role for s in quake.static_geometry}
    assert {"ground", "terrain", "building", "rubble", "debris", "tree", "car", "cover"} <= roles
    # collision: ground plane + one body per terrain friction + one obstacle compound
    frictions = {t.friction for t in sc.terrain}
    assert len(quake.static_bodies) == 1 + len(frictions) + 1
    # visuals: one mesh body per colour, far fewer than the primitives
    colours = {s.color for s in quake.static_geometry}
    assert len(quake.scenery.visual_bodies) == len(colours) < len(quake.static_geometry)
    assert set(quake.victim_bodies) == {v.name for v in sc.victims}
    for v in sc.victims:  # victims keep their distinct colour
        data = p.getVisualShapeData(quake.victim_bodies[v.name], physicsClientId=quake.client)
        assert np.allclose(data[0][7][:3], v.color)
    # per-terrain friction reaches pybullet
    in_order = list(dict.fromkeys(float(t.friction) for t in sc.terrain))  # one body per friction, in order
    for body, mu in zip(quake.scenery.terrain_bodies, in_order, strict=True):
        assert p.getDynamicsInfo(body, -1, physicsClientId=quake.client)[1] == pytest.approx(mu)


def _first_hit(w: World, a: np.ndarray, b: np.ndarray) -> int:
    return p.rayTest(a.tolist(), b.tolist(), physicsClientId=w.client)[0][0]


def test_covered_victims_hidden_from_ground_seen_from_above(quake: World) -> None:
    covered = [v for v in quake.scenario.victims if v.covered]
    open_ = [v for v in quake.scenario.victims if not v.covered]
    assert covered and open_
    for v in quake.scenario.victims:
        body = quake.victim_bodies[v.name]
        c = np.array([v.position[0], v.position[1], 0.1])
        assert _first_hit(quake, c + [0, 0, 15.0], c) == body  # seen from the blimp's altitude
        ground_hits = 0
        for k in range(12):
            a = 2 * math.pi * k / 12
            eye = c + [5 * math.cos(a), 5 * math.sin(a), 0.5]  # ATRV-Jr camera height ≈ 0.6 m
            ground_hits += _first_hit(quake, eye, c) == body
        if v.covered:
            assert ground_hits == 0, v.name
        elif v.name == "v_west_street":  # in the open street: seen from most directions
            assert ground_hits >= 8


def test_terrain_heights_match_ray_tests() -> None:
    w = World(load("garden_ramp"), seed=0)
    try:
        for x in (2.0, 20.0, 40.0, 60.0, 95.0, 100.0, 120.0):  # the ATRV-Jr stands at x = 5
            h = w.scenery.ground_height(x, 20.0)
            hit = p.rayTest([x, 20.0, 20.0], [x, 20.0, -1.0], physicsClientId=w.client)[0]
            assert hit[3][2] == pytest.approx(h, abs=1e-3)
        assert w.scenery.ground_height(40.0, 20.0) == pytest.approx(
            0.01 + 30 * math.tan(math.radians(5)), abs=2e-3
        )
        assert w.scenery.ground_height(70.0, 20.0) == pytest.approx(4.01, abs=2e-3)
        assert w.scenery.ground_height(100.0, 20.0) == pytest.approx(
            0.01 + 4 * math.tan(math.radians(16)), abs=2e-3
        )
    finally:
        w.close()


def test_triangulation_and_ramp_mesh() -> None:
    ell = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 3], [0, 3]], float)  # concave L, area 6
    tris = triangulate_polygon(ell)
    area = 0.0
    for i, j, k in tris:
        a, b, c = ell[i], ell[j], ell[k]
        cr = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        assert cr > 0  # CCW
        area += 0.5 * cr
    assert area == pytest.approx(6.0)
    surf = TerrainSurface(ell, math.radians(20), np.array([1.0, 0.0]), 0.0, 0.8)
    v, idx = terrain_mesh(surf)
    top = v[v[:, 2] > 0]
    assert np.allclose(top[:, 2], surf.top(top[:, :2]))
    assert top[:, 2].max() == pytest.approx(0.81)  # flat at `height` past the crease
    assert idx.max() < len(v) and len(idx) % 3 == 0


def test_movers_follow_waypoints(quake: World) -> None:
    m = Mover("m", "person", -1, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]]), 1.0, False, 0.9)
    assert m.pose_at(3.0)[:2] == pytest.approx((3.0, 0.0))
    assert m.pose_at(12.0)[:2] == pytest.approx((10.0, 2.0))
    x, y, yaw = m.pose_at(17.0)  # 15 m out, then 2 m back
    assert (x, y) == pytest.approx((10.0, 3.0)) and yaw == pytest.approx(-math.pi / 2)
    loop = Mover("l", "car", -1, np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]), 2.0, True, 0.8)
    assert loop.length == pytest.approx(12.0)  # 4 + 3 + the closing 5
    assert loop.pose_at(3.5)[:2] == pytest.approx((4.0, 3.0))  # 7 m
    x, y, yaw = loop.pose_at(4.0)  # 8 m: 1 m along the closing edge, heading back to the start
    assert (x, y) == pytest.approx((3.2, 2.4)) and yaw == pytest.approx(math.atan2(-3.0, -4.0))
    assert loop.pose_at(6.5)[:2] == pytest.approx((1.0, 0.0))  # 13 m = one loop + 1 m
    # in the world: the rescuer walks east along y = 34 at 1 m/s
    rescuer = quake.scenery.movers[0]
    before = p.getBasePositionAndOrientation(rescuer.body_id, physicsClientId=quake.client)[0]
    for _ in range(16):
        quake.step({})
    pos = p.getBasePositionAndOrientation(rescuer.body_id, physicsClientId=quake.client)[0]
    assert pos[:2] == pytest.approx(rescuer.pose_at(quake.time)[:2])
    assert pos[0] - before[0] == pytest.approx(16 * quake.dt_control, abs=1e-6)


def test_rubble_is_deterministic_and_inside_footprint() -> None:
    a, b = World(load("earthquake"), seed=1), World(load("earthquake"), seed=2)
    try:
        ga = [(s.position, s.size) for s in a.static_geometry if s.role == "rubble"]
        gb = [(s.position, s.size) for s in b.static_geometry if s.role == "rubble"]
        assert ga == gb and ga
        for bld in a.scenario.buildings:
            if bld.state != "collapsed":
                continue
            r = math.hypot(*bld.size) / 2
            for s in a.static_geometry:
                if s.role == "rubble" and s.name == bld.name:
                    assert math.dist(s.position[:2], bld.center) < r
                    assert s.position[2] < bld.height
    finally:
        a.close()
        b.close()


def test_collision_bodies_are_invisible_to_cameras() -> None:
    """Cameras see the coloured visual meshes only: no auto-drawn collision shapes (the ground plane's
    checkerboard, the obstacle mesh in white) on top of them."""
    w = World(load("earthquake"), seed=0)
    try:
        cid = w.client
        proj = p.computeProjectionMatrixFOV(40, 4 / 3, 0.05, 80)
        views = [
            p.computeViewMatrix((20, 30, 1.0), (40, 30, 0.5), (0, 0, 1)),  # street level, facing east
            p.computeViewMatrix((45, 40, 15.0), (45, 40.1, 0.0), (0, 1, 0)),  # from above
        ]
        before = [render(cid, 64, 48, v, proj) for v in views]
        ground = before[0][36:].reshape(-1, 3).astype(float)  # bottom rows: the open street
        colour = np.asarray(w.scenario.site.ground_color) / max(w.scenario.site.ground_color)
        assert ground.std(axis=0).max() < 25  # one flat colour, no checkerboard
        assert np.allclose(ground.mean(axis=0) / ground.mean(axis=0).max(), colour, atol=0.08)
        for b in w.static_bodies:
            p.removeBody(b, physicsClientId=cid)
        after = [render(cid, 64, 48, v, proj) for v in views]
        for a, b in zip(before, after, strict=True):
            assert np.array_equal(a, b)
    finally:
        w.close()
