"""Water patches (kind = "water"), bridges and the site fence: schema, world, sensors, oracle grid."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from coopsim.baselines import GridPlanner, occupancy_grid
from coopsim.env import parallel_env
from coopsim.resources import robot_urdf
from coopsim.scenario import KIND_RADIUS, ScenarioError, from_dict, load
from coopsim.scenario import checks as geo
from coopsim.world.specs import ATRV_JR
from coopsim.world.world import World, urdf_fixed_frames

SMALL = {"camera_size": (16, 12)}

# a 40 x 30 m site cut west-east by a river (y 12..20); the dry gap x 18..25 is a 7 m bridge
RIVER_W = [[0.0, 12.0], [18.0, 12.0], [18.0, 20.0], [0.0, 20.0]]
RIVER_E = [[25.0, 12.0], [40.0, 12.0], [40.0, 20.0], [25.0, 20.0]]


def river_dict(atrv=(10.0, 6.0, 90.0), blimp=(31.0, 4.0, 90.0), **extra) -> dict:
    return {
        "name": "creek",
        "site": {"size": [40.0, 30.0], "fence_height": 1.0},
        "terrain": [
            {"name": "deck", "polygon": [[18.0, 12.0], [25.0, 12.0], [25.0, 20.0], [18.0, 20.0]]},
            {"name": "west", "kind": "water", "polygon": RIVER_W},
            {"name": "east", "kind": "water", "polygon": RIVER_E},
        ],
        "robots": [
            {"kind": "atrv_jr", "start": {"x": atrv[0], "y": atrv[1], "yaw_deg": atrv[2]}},
            {"kind": "blimp", "start": {"x": blimp[0], "y": blimp[1], "yaw_deg": blimp[2], "z": 6.0}},
        ],
        "mission": {"time_limit_s": 120.0},
        **extra,
    }


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def drive(e, ticks: int, heading: float | None, speed: float = 1.0, altitude: float = 6.0):
    """Drive the ATRV-Jr at ``speed`` holding ``heading`` (true yaw; None: no steering) and the blimp
    north at ``altitude``; yields (obs, ground truth of both) every tick."""
    obs, _ = e.reset()
    for _ in range(ticks):
        gt = {a: e.world.ground_truth(a) for a in e.agents}
        turn = (
            0.0 if heading is None else float(np.clip(2.0 * wrap(heading - gt["atrvjr_0"]["rpy"][2]), -1, 1))
        )
        alt = float(obs["blimp_0"]["barometer"]["altitude"][0])
        yaw_b = gt["blimp_0"]["rpy"][2]
        acts = {
            "atrvjr_0": np.array([speed, turn, 0.0], np.float32),
            "blimp_0": np.array(
                [
                    0.6,
                    np.clip(1.5 * wrap(math.pi / 2 - yaw_b), -1, 1),
                    np.clip(0.18 + 0.8 * (altitude - alt), -1, 1),
                ],
                np.float32,
            ),
        }
        obs, _, term, _, _ = e.step(acts)
        assert not any(term.values()), term
        yield obs, {a: e.world.ground_truth(a) for a in e.agents}


def test_water_defaults_and_round_trip():
    sc = from_dict(river_dict())
    w = sc.terrain[1]
    assert w.is_water and not sc.terrain[0].is_water
    assert w.color == (0.16, 0.36, 0.62) and w.bank_height == 0.45 and w.bank_thickness == 0.3
    assert sc.terrain[0].bank_height is None  # ground patches carry no bank
    from coopsim.scenario import loads, to_toml

    assert loads(to_toml(sc)) == sc


def test_bank_walls_lie_inside_the_polygon_along_every_edge():
    for poly in (RIVER_W, RIVER_W[::-1], [[0, 0], [10, 0], [14, 6], [3, 9]]):
        walls = geo.bank_walls(poly, 0.3)
        assert len(walls) == len(poly)
        for (c, (length, thick), yaw), a, b in zip(walls, poly, poly[1:] + poly[:1], strict=True):
            assert length == pytest.approx(math.dist(a, b)) and thick == 0.3
            assert geo.point_in_polygon(c, poly)  # inside, ...
            mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
            assert math.dist(c, mid) == pytest.approx(0.15)  # ... with its outer face on the edge
            assert abs(math.sin(math.radians(yaw) - math.atan2(b[1] - a[1], b[0] - a[0]))) < 1e-9


def test_scenery_merges_water_into_the_static_bodies():
    """Water and its quay walls add no collision body (walls join the one obstacle mesh, the water is
    visual only) and visuals stay one body per colour (DESIGN.md §10)."""
    sc = from_dict(river_dict())
    with World(sc, seed=0) as w:
        s = w.scenery
        assert len(s.obstacle_bodies) == 1 and len(s.terrain_bodies) == 1  # the deck only
        roles = [g.role for g in s.static_geometry]
        assert roles.count("water") == 2 and roles.count("bank") == 8 and roles.count("fence") == 4
        assert len(s.visual_bodies) == len({g.color for g in s.static_geometry})
        assert s.in_water(5.0, 15.0) and s.in_water(30.0, 19.9) and not s.in_water(21.5, 15.0)
        assert not s.in_water(5.0, 11.9)


def test_atrv_driven_at_the_water_stops_at_the_bank_and_its_laser_sees_it():
    sc = from_dict(river_dict())
    e = parallel_env(sc, seed=0, **SMALL)
    laser_x = urdf_fixed_frames(robot_urdf("atrv_jr"))["laser"][0][0]
    ys, tilts, seen = [], [], []
    for obs, gt in drive(e, 160, heading=math.pi / 2):
        p, rpy = gt["atrvjr_0"]["position"], gt["atrvjr_0"]["rpy"]
        ys.append(p[1])
        tilts.append(max(abs(rpy[0]), abs(rpy[1])))
        assert not e.world.scenery.in_water(p[0], p[1])
        laser, sonar = obs["atrvjr_0"]["laser"], obs["atrvjr_0"]["sonar"]
        dist = 12.0 - (p[1] + laser_x)  # from the laser to the quay wall's outer face (y = 12)
        if laser["fresh"] and 0.3 < dist < 5.0:
            seen.append((dist, float(np.median(laser["ranges"][85:96])), float(sonar["ranges"][2])))
    e.close()
    assert ys[40] > 8.0  # it was driving at the bank (not stuck at the start)...
    assert max(ys) < 12.0 - 0.25 and np.ptp(ys[-24:]) < 0.05  # ... and stands at the wall
    assert max(tilts) < math.radians(15)  # no flip, no climbing the wall
    d, las, son = np.array(seen).T
    assert len(d) > 20 and d.min() < 1.0
    np.testing.assert_allclose(las, d, atol=0.1)  # the laser sees the bank all the way in
    assert (son[d < 3.0] < d[d < 3.0] + 0.5).mean() > 0.8  # so does the forward sonar (specular losses aside)


def test_atrv_crosses_the_bridge():
    sc = from_dict(river_dict(atrv=(21.5, 6.0, 90.0)))
    e = parallel_env(sc, seed=0, **SMALL)
    for _, gt in drive(e, 240, heading=math.pi / 2, speed=0.8):
        p = gt["atrvjr_0"]["position"]
        assert not e.world.scenery.in_water(p[0], p[1])
        if p[1] > 22.0:
            break
    e.close()
    assert p[1] > 22.0 and 18.0 < p[0] < 25.0  # over the bridge to the north bank


def test_blimp_flies_over_the_river():
    sc = from_dict(river_dict())
    e = parallel_env(sc, seed=0, **SMALL)
    crossed = False
    for _, gt in drive(e, 480, heading=None, speed=0.0):
        p = gt["blimp_0"]["position"]
        assert e.world.contacts("blimp_0") == 0
        if 14.0 < p[1] < 18.0:
            assert e.world.scenery.in_water(p[0], p[1])  # over the water
        if p[1] > 22.0:
            crossed = True
            break
    e.close()
    assert crossed


def test_oracle_grid_blocks_water_keeps_the_bridge_free_and_plans_over_it():
    sc = from_dict(river_dict())
    g = occupancy_grid(sc, 0.25)
    ny, nx = g.blocked.shape
    xx, yy = np.meshgrid((np.arange(nx) + 0.5) * 0.25, (np.arange(ny) + 0.5) * 0.25)
    water = geo.points_in_polygon(xx, yy, RIVER_W) | geo.points_in_polygon(xx, yy, RIVER_E)
    assert water.sum() > 0 and g.blocked[water].all()
    assert not g.blocked[(xx > 18.1) & (xx < 24.9) & (yy > 12) & (yy < 20)].any()  # the bridge
    assert not g.blocked[(yy < 11.9) & (yy > 1)].any()  # the dry bank
    planner = GridPlanner(g, inflate=KIND_RADIUS["atrv_jr"] + 0.1)
    src, dst = planner.nearest_free((10.0, 6.0)), planner.nearest_free((10.0, 26.0))
    dist, pred = planner.distances([src])
    path = planner.path(pred[0], dst)
    assert np.isfinite(dist[0, dst])
    on_river = path[(path[:, 1] > 12) & (path[:, 1] < 20)]
    assert len(on_river) and ((on_river[:, 0] > 18) & (on_river[:, 0] < 25)).all()
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    assert length > 2 * math.hypot(8.0, 6.0) + 8.0  # round by the bridge's corner; straight: 20 m


@pytest.mark.parametrize(
    ("edit", "path"),
    [
        (lambda d: d["terrain"][1].update(slope_deg=10.0, height=1.0), "terrain[1].slope_deg"),
        (lambda d: d["terrain"][2].update(height=0.5), "terrain[2].height"),
        (lambda d: d["terrain"][0].update(bank_height=1.0), "terrain[0].bank_height"),
        (lambda d: d["terrain"][1].update(bank_height=0.3), "terrain[1].bank_height"),
        (lambda d: d["terrain"][1].update(bank_thickness=0.0), "terrain[1].bank_thickness"),
        (lambda d: d["terrain"][1].update(kind="lava"), "terrain[1].kind"),
        (
            lambda d: d["terrain"][2].update(
                polygon=[[17.0, 12.0], [40.0, 12.0], [40.0, 20.0], [17.0, 20.0]]
            ),
            "terrain[2].polygon",
        ),  # overlaps the west patch: no bridge left
        (
            lambda d: d["terrain"][2].update(
                polygon=[[18.0, 12.0], [40.0, 12.0], [40.0, 20.0], [18.0, 20.0]]
            ),
            "terrain[2].polygon",
        ),  # touches it
        (lambda d: d["robots"][0]["start"].update(y=15.0), "robots[0].start"),  # in the water
        (lambda d: d["robots"][0]["start"].update(y=11.6), "robots[0].start"),  # on the wall
        (lambda d: d.update(victims=[{"name": "v", "position": [5.0, 16.0]}]), "victims[0].position"),
        (
            lambda d: d.update(
                movers=[{"name": "m", "kind": "person", "waypoints": [[5.0, 5.0], [5.0, 25.0]]}]
            ),
            "movers[0].waypoints[1]",
        ),  # walks across the river
        (
            lambda d: d.update(
                movers=[{"name": "m", "kind": "person", "waypoints": [[5.0, 5.0], [5.0, 14.0]]}]
            ),
            "movers[0].waypoints[1]",
        ),  # into it
        (lambda d: d["site"].update(fence_height=-1.0), "site.fence_height"),
        (lambda d: d["mission"].update(reach_radius_m=0.0), "mission.reach_radius_m"),
    ],
)
def test_bad_water_entries_name_the_field(edit, path):
    d = river_dict()
    edit(d)
    with pytest.raises(ScenarioError) as exc:
        from_dict(d, "creek.toml")
    assert path in [p for p, _ in exc.value.problems], exc.value.problems
    assert str(exc.value).startswith("creek.toml: ")


def test_good_neighbours_of_the_water_are_accepted():
    d = river_dict(
        victims=[{"name": "v", "position": [5.0, 11.0]}],
        movers=[{"name": "m", "kind": "person", "waypoints": [[21.5, 5.0], [21.5, 25.0]]}],  # over the bridge
    )
    d["robots"][1]["start"].update(x=5.0, y=16.0, z=6.0)  # the blimp may start over the water
    sc = from_dict(d)
    assert sc.mission.reach_radius_m == 3.0 and len(sc.movers) == 1


def test_site_fence_keeps_the_atrv_on_the_site():
    sc = from_dict(river_dict(atrv=(10.0, 25.0, 90.0)))
    e = parallel_env(sc, seed=0, **SMALL)
    y = max(gt["atrvjr_0"]["position"][1] for _, gt in drive(e, 100, heading=math.pi / 2))
    e.close()
    assert 27.0 < y < 30.0 - ATRV_JR.wheel_radius  # stopped by the fence at y = 30, inside the site


def test_river_scenario_water_and_bridge():
    """The shipped river site: its one bridge is the only ground connection between the banks."""
    sc = load("river")
    water = [t for t in sc.terrain if t.is_water]
    assert len(water) == 2 and sc.site.fence_height >= 0.45
    g = occupancy_grid(sc, 0.5)
    planner = GridPlanner(g, inflate=KIND_RADIUS["atrv_jr"] + 0.15)
    start = sc.robots_of_kind("atrv_jr")[0].start
    dist, _ = planner.distances([planner.nearest_free((start.x, start.y))])
    bridge = next(p for p in sc.places if p.name == "bridge")
    ny, nx = g.blocked.shape
    xx, yy = np.meshgrid((np.arange(nx) + 0.5) * 0.5, (np.arange(ny) + 0.5) * 0.5)
    on_bridge = geo.points_in_polygon(xx, yy, bridge.polygon)
    assert planner.free[on_bridge].any() and not g.blocked[on_bridge & planner.free].any()
    # closing the bridge cuts every far-bank victim off
    shut = g.blocked | on_bridge
    g2 = type(g)(g.origin, g.resolution, shut, ndimage.distance_transform_edt(~shut) * g.resolution)
    closed = GridPlanner(g2, inflate=KIND_RADIUS["atrv_jr"] + 0.15)
    d2, _ = closed.distances([closed.nearest_free((start.x, start.y))])
    far = [v for v in sc.victims if v.position[1] > 51.0]
    assert len(far) >= 3
    for v in far:
        near = (np.hypot(xx - v.position[0], yy - v.position[1]) <= sc.mission.reach_radius_m).reshape(-1)
        assert np.isfinite(dist[0][near & planner.free.reshape(-1)]).any(), v.name  # reachable...
        assert not np.isfinite(d2[0][near & closed.free.reshape(-1)]).any(), v.name  # ... only by the bridge
