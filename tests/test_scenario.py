"""Scenario model: shipped files, round trips, schema, defaults, immutability, documentation."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import jsonschema
import pydantic
import pytest

from coopsim import resources
from coopsim.errors import CoopsimError
from coopsim.scenario import (
    Scenario,
    ScenarioError,
    dump,
    from_dict,
    json_schema,
    load,
    loads,
    override,
    parse_assignment,
    to_dict,
    to_toml,
)
from coopsim.scenario import checks as geo
from coopsim.scenario import docs as scenario_docs

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = resources.shipped_scenarios()
REQUIRED = {"indoor_lab", "campus_loop", "garden_ramp", "earthquake", "river"}

MINIMAL = """
name = "tiny"
[site]
size = [40, 30]
[[robots]]
kind = "atrv_jr"
start = { x = 5, y = 5 }
[mission]
time_limit_s = 60
"""


def test_required_scenarios_are_shipped():
    assert REQUIRED <= {p.stem for p in SHIPPED}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scenario_loads_and_round_trips(path: Path, tmp_path: Path):
    sc = load(path)
    assert sc.name == path.stem
    assert sc.description
    # through text
    assert loads(to_toml(sc)) == sc
    # through a file, loaded by path
    out = tmp_path / path.name
    dump(sc, out)
    again = load(out)
    assert again == sc
    assert again.source == out.resolve()
    # a second round trip gives the same text (stable writer)
    assert to_toml(again) == to_toml(sc)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scenario_validates_against_json_schema(path: Path):
    validator = jsonschema.Draft202012Validator(json_schema())
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    errors = list(validator.iter_errors(data))
    assert errors == [], [e.message for e in errors]
    # and the fully resolved form too
    assert list(validator.iter_errors(to_dict(load(path)))) == []


def test_written_toml_is_compact_and_readable():
    text = to_toml(load("earthquake"))
    assert "size = [100.0, 80.0]\n" in text
    assert "polygon = [[0.0, 36.0], [100.0, 36.0], [100.0, 44.0], [0.0, 44.0]]\n" in text
    # a long polygon keeps one point per line, every line within the width
    pts = ", ".join(f"[{10 + 5 * math.cos(a / 3):.3f}, {10 + 5 * math.sin(a / 3):.3f}]" for a in range(18))
    sc = loads(MINIMAL + f'[[places]]\nname = "round"\npolygon = [{pts}]\n')
    text = to_toml(sc)
    assert max(len(line) for line in text.splitlines() if "description" not in line) <= 100
    assert loads(text) == sc


def test_json_schema_rejects_what_the_loader_rejects():
    validator = jsonschema.Draft202012Validator(json_schema())
    jsonschema.Draft202012Validator.check_schema(json_schema())
    good = tomllib.loads(MINIMAL)
    assert validator.is_valid(good)
    for bad in (
        {**good, "robotz": []},  # unknown key
        {**good, "site": {"size": ["40", 30]}},  # wrong type
        {**good, "robots": [{"kind": "drone", "start": {"x": 1, "y": 1}}]},  # bad enum
        {k: v for k, v in good.items() if k != "mission"},  # missing required
        {**good, "robots": []},  # too few robots
    ):
        assert not validator.is_valid(bad), bad


def test_schema_command_prints_the_schema(capsys):
    from coopsim import cli

    assert cli.main(["scenario", "schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(json_schema()))


def test_earthquake_content_matches_the_issue():
    sc = load("earthquake")
    w, h = sc.site.size
    assert 80 <= w <= 120 and 60 <= h <= 100
    assert {b.state for b in sc.buildings} == {"intact", "collapsed"}
    assert any(d.blocks_ground for d in sc.debris)
    assert len(sc.victims) >= 6 and sum(v.covered for v in sc.victims) >= 2
    assert sorted(r.kind for r in sc.robots) == ["atrv_jr", "blimp"]
    assert sc.comms is not None and sc.mission.goal == "find_victims"
    assert sc.mission.time_limit_s <= 900
    assert len(sc.places) >= 4
    # the road-blocking debris sits on a road terrain patch
    roads = [t for t in sc.terrain if t.texture == "asphalt"]
    assert any(geo.point_in_polygon(d.center, t.polygon) for d in sc.debris if d.blocks_ground for t in roads)
    # places tile the site: every victim is in exactly one place
    for v in sc.victims:
        assert sum(geo.point_in_polygon(v.position, p.polygon) for p in sc.places) == 1, v.name


def _segment_crosses(a, b, poly) -> bool:
    n = len(poly)
    return any(geo.segments_intersect(a, b, poly[i], poly[(i + 1) % n]) for i in range(n))


def test_river_content_matches_the_issue():
    """Issue 11 point 4: a river with one bridge off the straight lines, victims on both banks (some
    air-only), base and team on one bank, GPS-denied zones, places tiling the site. Reachability over
    the bridge is checked on the oracle's grid in tests/test_water.py."""
    sc = load("river")
    w, h = sc.site.size
    assert 100 <= w <= 140 and 75 <= h <= 105
    water = [t for t in sc.terrain if t.is_water]
    assert len(water) == 2
    bridge = next(p for p in sc.places if p.name == "bridge")
    xs = [q[0] for q in bridge.polygon]
    ys = [q[1] for q in bridge.polygon]
    assert 6.0 <= max(xs) - min(xs) <= 8.0 and 10.0 <= max(ys) - min(ys) <= 12.0  # span x river width

    def bank(p):  # +1 north bank (the water lies between it and the south edge), -1 south bank
        return 1 if any(_segment_crosses(p, (p[0], 0.0), t.polygon) for t in water) else -1

    ground = sc.robots_of_kind("atrv_jr")[0].start
    blimp = sc.robots_of_kind("blimp")[0].start
    base = sc.comms.base_station
    assert bank((ground.x, ground.y)) == bank((blimp.x, blimp.y)) == bank(base[:2]) == -1
    victims = list(sc.victims)
    assert 6 <= len(victims) <= 8 and sum(v.covered for v in victims) >= 2
    banks = [bank(v.position) for v in victims]
    assert banks.count(1) >= 3 and banks.count(-1) >= 2
    far = [v for v, b in zip(victims, banks, strict=True) if b == 1]
    assert any(v.covered for v in far)
    # the straight line from the start to most far-bank victims meets the water, not the bridge
    start = (ground.x, ground.y)
    blocked = [any(_segment_crosses(start, v.position, t.polygon) for t in water) for v in far]
    assert sum(blocked) > len(far) / 2
    # the base's ground link does not reach most of the far bank (the blimp relays)
    assert sum(math.dist(base[:2], v.position) > sc.comms.range_ground for v in far) > len(far) / 2
    assert len(sc.gps_denied) >= 1 and sc.mission.reach_radius_m == 3.0
    assert sc.buildings and sc.trees and sc.cars and any(m.kind == "person" for m in sc.movers)
    assert {"grass", "gravel", "asphalt", "concrete"} <= {t.texture for t in sc.terrain} | {
        sc.site.ground_texture
    }
    # places tile the site: areas add up and every victim / robot start is in exactly one place
    assert sum(abs(geo.polygon_area(p.polygon)) for p in sc.places) == pytest.approx(w * h)
    for p in [v.position for v in victims] + [start, (blimp.x, blimp.y)]:
        assert sum(geo.point_in_polygon(p, pl.polygon) for pl in sc.places) == 1, p
    for t in water:
        assert any(pl.polygon == t.polygon for pl in sc.places)  # the river is a place of its own


def test_other_scenarios_match_the_thesis_setups():
    lab = load("indoor_lab")
    assert {p.name for p in lab.places} == {"lab", "corridor", "entrance"}
    assert lab.walls and lab.robots[0].sensors.laser.enabled
    loop = load("campus_loop")
    assert loop.buildings and loop.trees and loop.cars and any(m.kind == "person" for m in loop.movers)
    garden = load("garden_ramp")
    assert garden.mission.features == ("imu",)
    assert any(t.slope_deg > 0 for t in garden.terrain)
    assert {"sand", "concrete"} <= {t.texture for t in garden.terrain}
    # every ground robot start is on a ground-truth place in the thesis scenarios
    for sc in (lab, loop):
        r = sc.robots[0]
        assert any(geo.point_in_polygon((r.start.x, r.start.y), p.polygon) for p in sc.places)


def test_models_are_immutable_and_hashable():
    sc = loads(MINIMAL)
    with pytest.raises(pydantic.ValidationError):
        sc.name = "other"
    with pytest.raises(pydantic.ValidationError):
        sc.site.size = (1.0, 1.0)
    assert isinstance(sc.robots, tuple)
    assert hash(sc) == hash(loads(MINIMAL))
    assert sc != loads(MINIMAL.replace('"tiny"', '"tiny2"'))


def test_ints_accepted_where_floats_expected_and_defaults_filled():
    sc = loads(MINIMAL)
    assert sc.site.size == (40.0, 30.0) and isinstance(sc.site.size[0], float)
    assert sc.seed == 0 and sc.mission.control_hz == 8.0 and sc.mission.physics_hz == 240.0
    assert sc.mission.start == "cold" and sc.comms is None


def test_sensor_defaults_depend_on_robot_kind():
    text = (
        MINIMAL
        + """
[[robots]]
kind = "blimp"
start = { x = 20, y = 20 }
[robots.sensors.camera]
enabled = true
"""
    )
    sc = loads(text)
    ground, blimp = sc.robots
    s = ground.sensors
    assert s.laser.beams == 181 and s.sonar is not None and s.odometry is not None
    assert s.down_camera is None and s.barometer is None
    assert ground.start.z == 0.0
    b = blimp.sensors
    assert b.laser is None and b.sonar is None and b.odometry is None
    assert b.down_camera.enabled and b.barometer is not None
    # the blimp's forward camera is off by default; a partial table keeps the kind's other defaults
    assert b.camera.enabled and b.camera.tilt_deg == -20.0
    assert blimp.start.z == 10.0
    assert ground.sensors.camera.tilt_deg == 0.0 and ground.sensors.camera.enabled
    no_cam = loads(text.replace("enabled = true", "width = 320"))
    assert not no_cam.robots[1].sensors.camera.enabled and no_cam.robots[1].sensors.camera.width == 320
    # round trip keeps kind-specific values even where they equal the generic defaults
    assert loads(to_toml(sc)) == sc


def test_map_path_resolves_relative_to_the_scenario_file(tmp_path: Path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "site.json").write_text("{}")
    f = tmp_path / "warm.toml"
    f.write_text(
        MINIMAL.replace("time_limit_s = 60", 'time_limit_s = 60\nstart = "warm"\nmap_file = "maps/site.json"')
    )
    sc = load(f)
    assert sc.map_path == (tmp_path / "maps" / "site.json").resolve()
    assert loads(MINIMAL).map_path is None


def test_load_accepts_shipped_names():
    assert load("earthquake") == load("earthquake.toml") == load(resources.scenario_path("earthquake"))


def test_scenario_error_is_a_coopsim_error_with_problems():
    with pytest.raises(CoopsimError) as info:
        from_dict({"name": "x"}, source="mem.toml")
    err = info.value
    assert isinstance(err, ScenarioError) and err.file == "mem.toml"
    paths = {p for p, _ in err.problems}
    assert {"site", "robots", "mission"} <= paths
    assert str(err).startswith("mem.toml: 3 problems:")


def test_missing_file_is_a_scenario_error(tmp_path: Path):
    with pytest.raises(ScenarioError, match="no such file"):
        load(tmp_path / "nope.toml")


def test_several_problems_are_all_reported():
    text = MINIMAL.replace("[40, 30]", '[40, "30"]').replace("time_limit_s = 60", "time_limit_s = -1")
    with pytest.raises(ScenarioError) as info:
        loads(text, "two.toml")
    assert {p for p, _ in info.value.problems} == {"site.size[1]", "mission.time_limit_s"}


def test_scenario_can_be_built_in_code():
    sc = Scenario.model_validate(tomllib.loads(MINIMAL))
    assert sc == loads(MINIMAL) and sc.source is None
    with pytest.raises(pydantic.ValidationError, match="outside the site"):
        Scenario.model_validate(
            {**tomllib.loads(MINIMAL), "robots": [{"kind": "atrv_jr", "start": {"x": -3, "y": 1}}]}
        )


# ------------------------------------------------------------------------------------------- geometry


def test_polygon_checks():
    square = [(0, 0), (1, 0), (1, 1), (0, 1)]
    assert geo.polygon_problem(square) is None
    assert geo.polygon_problem(square[::-1]) is None  # clockwise is fine
    assert math.isclose(geo.polygon_area(square), 1.0) and math.isclose(geo.polygon_area(square[::-1]), -1.0)
    assert "self-intersecting" in geo.polygon_problem([(0, 0), (1, 1), (1, 0), (0, 1)])
    assert "degenerate" in geo.polygon_problem([(0, 0), (1, 1), (2, 2)])
    assert "coincide" in geo.polygon_problem([(0, 0), (1, 0), (1, 0), (0, 1)])
    # a non-convex but simple polygon (an L) is fine; a figure eight is not
    ell = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]
    assert geo.polygon_problem(ell) is None
    assert geo.point_in_polygon((0.5, 1.5), ell) and not geo.point_in_polygon((1.5, 1.5), ell)
    assert geo.polygon_problem([(0, 0), (2, 0), (2, 2), (1, -1), (0, 2)]) is not None


def test_circle_box_overlap_respects_yaw():
    # a 4 x 1 box rotated by 90 degrees extends along y
    assert geo.circle_hits_box((0.0, 1.8), 0.1, (0.0, 0.0), (4.0, 1.0), 90.0)
    assert not geo.circle_hits_box((1.8, 0.0), 0.1, (0.0, 0.0), (4.0, 1.0), 90.0)
    assert geo.circle_hits_box((1.8, 0.0), 0.1, (0.0, 0.0), (4.0, 1.0), 0.0)
    # corner: distance from (1.5, 1.5) to the corner (1, 1) is 0.707
    assert not geo.circle_hits_box((1.5, 1.5), 0.7, (0, 0), (2, 2), 0.0)
    assert geo.circle_hits_box((1.5, 1.5), 0.72, (0, 0), (2, 2), 0.0)


def test_blimp_may_start_above_an_obstacle_but_not_inside_it():
    base = MINIMAL + '[[buildings]]\nname = "b"\ncenter = [20, 20]\nsize = [6, 6]\nheight = 8\n'
    high = base + '[[robots]]\nkind = "blimp"\nstart = { x = 20, y = 20, z = 12 }\n'
    assert loads(high).robots[1].start.z == 12.0
    low = base + '[[robots]]\nkind = "blimp"\nstart = { x = 20, y = 20, z = 4 }\n'
    with pytest.raises(ScenarioError, match=r"robots\[1\].start.*inside buildings\[0\]"):
        loads(low)


def test_low_rubble_does_not_block_a_ground_start():
    text = (
        MINIMAL
        + '[[debris]]\nname = "r"\ncenter = [5, 5]\nsize = [3, 3]\nheight = 0.2\nblocks_ground = false\n'
    )
    assert loads(text).debris[0].blocks_ground is False
    with pytest.raises(ScenarioError, match="inside debris"):
        loads(text.replace("blocks_ground = false", "blocks_ground = true"))


def test_robot_may_not_start_inside_a_covered_victims_cover():
    victim = '[[victims]]\nname = "v"\nposition = [6.2, 5.5]\ncovered = COVERED\n'
    assert not loads(MINIMAL + victim.replace("COVERED", "false")).victims[0].covered
    with pytest.raises(ScenarioError, match=r"robots\[0\].start.*inside the cover of victims\[0\] 'v'"):
        loads(MINIMAL + victim.replace("COVERED", "true"))


# ------------------------------------------------------------------------------------------- overrides


def test_override_changes_fields_and_revalidates():
    sc = load("earthquake")
    s2 = override(sc, {"mission.time_limit_s": 60, "robots[0].sensors.laser.beams": 361, "comms.loss": 0.2})
    assert s2.mission.time_limit_s == 60.0 and s2.robots[0].sensors.laser.beams == 361
    assert s2.comms.loss == 0.2 and s2.source == sc.source
    assert sc.mission.time_limit_s == 600.0  # the original is untouched
    assert override(sc, {}) == sc
    # a table that was absent is created
    s3 = override(loads(MINIMAL), {"comms.base_station": [1, 1, 2]})
    assert s3.comms.base_station == (1.0, 1.0, 2.0)
    for bad, field in (
        ({"robots[0].sensors.laser.beams": 180}, "robots[0].sensors.laser.beams"),
        ({"mission.time_limit": 5}, "mission.time_limit"),
        ({"robots[7].start.x": 1.0}, "robots[7]"),
        ({"robots[0].start.x": 500.0}, "robots[0].start"),
        ({"name.first": "x"}, "name.first"),
        ({"a b": 3}, "a b"),
    ):
        with pytest.raises(ScenarioError) as info:
            override(sc, bad)
        assert field in {p for p, _ in info.value.problems}, info.value.problems
        assert "(with overrides)" in str(info.value)


def test_parse_assignment_reads_toml_literals():
    assert parse_assignment("mission.time_limit_s=60") == ("mission.time_limit_s", 60)
    assert parse_assignment("comms.line_of_sight = false") == ("comms.line_of_sight", False)
    assert parse_assignment("site.size=[10, 20.5]") == ("site.size", [10, 20.5])
    assert parse_assignment("name=plain words") == ("name", "plain words")
    with pytest.raises(ScenarioError) as info:
        parse_assignment("no equals sign")
    assert str(info.value) == "expected FIELD=VALUE, got 'no equals sign'"  # the caller names the source


# ------------------------------------------------------------------------------------------------ docs


def test_docs_field_reference_is_up_to_date():
    text = (ROOT / "docs" / "scenario-format.md").read_text(encoding="utf-8")
    start = text.index(scenario_docs.BEGIN)
    end = text.index(scenario_docs.END) + len(scenario_docs.END)
    assert text[start:end] == scenario_docs.field_tables(), (
        "run: python -m coopsim.scenario.docs docs/scenario-format.md"
    )


def test_every_field_is_documented_with_a_description():
    for heading, cls in scenario_docs.SECTIONS:
        for name, info in cls.model_fields.items():
            assert info.description, f"{heading}.{name} has no description"
