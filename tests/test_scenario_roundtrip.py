"""Property test: any valid scenario survives write TOML -> load unchanged."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coopsim.scenario import Scenario, from_dict, loads, to_toml

names = st.from_regex(r"[A-Za-z][A-Za-z0-9_.\- ]{0,20}", fullmatch=True)
features = st.from_regex(r"[a-z][a-z0-9_]{0,8}(\.[a-z0-9_]{1,8}){0,2}", fullmatch=True)
unit = st.floats(0.0, 1.0)
color = st.tuples(unit, unit, unit)
angle = st.floats(-360.0, 360.0)
texture = st.sampled_from(["none", "sand", "concrete", "grass", "gravel", "asphalt"])


@st.composite
def scenarios(draw: st.DrawFn) -> Scenario:
    w = draw(st.floats(30.0, 500.0))
    h = draw(st.floats(30.0, 500.0))

    def xy(lo: float = 10.0) -> tuple[float, float]:
        return (draw(st.floats(lo, w - 1.0)), draw(st.floats(lo, h - 1.0)))

    n_terrain = draw(st.integers(0, 3))
    terrain = []
    for i in range(n_terrain):
        x0, y0 = draw(st.floats(0, w / 2)), draw(st.floats(0, h / 2))
        dx, dy = draw(st.floats(1, w / 2)), draw(st.floats(1, h / 2))
        slope = draw(st.sampled_from([0.0, draw(st.floats(0.5, 30.0))]))
        terrain.append(
            {
                "name": f"t{i}",
                "polygon": [[x0, y0], [x0 + dx, y0], [x0 + dx, y0 + dy], [x0, y0 + dy]],
                "color": draw(color),
                "texture": draw(texture),
                "friction": draw(st.floats(0.05, 2.0)),
                "slope_deg": slope,
                "slope_heading_deg": draw(angle),
                "height": draw(st.floats(0.1, 5.0)) if slope > 0 else draw(st.sampled_from([0.0, 1.0])),
            }
        )
    buildings = [
        {
            "name": f"b{i}",
            "center": xy(20.0),
            "size": (draw(st.floats(0.5, 5.0)), draw(st.floats(0.5, 5.0))),
            "yaw_deg": draw(angle),
            "height": draw(st.floats(0.5, 30.0)),
            "color": draw(color),
            "state": draw(st.sampled_from(["intact", "collapsed"])),
        }
        for i in range(draw(st.integers(0, 3)))
    ]
    movers = [
        {
            "name": f"m{i}",
            "kind": draw(st.sampled_from(["person", "car"])),
            "waypoints": [xy(), (1.0, 1.0 + i)],
            "speed": draw(st.floats(0.1, 5.0)),
            "loop": draw(st.booleans()),
        }
        for i in range(draw(st.integers(0, 2)))
    ]
    robots = [{"kind": "atrv_jr", "start": {"x": 3.0, "y": 3.0, "yaw_deg": draw(angle)}}]
    if draw(st.booleans()):
        robots.append(
            {
                "kind": "blimp",
                "name": draw(names),
                "start": {"x": 3.0, "y": 8.0, "z": draw(st.floats(2.0, 50.0))},
                "sensors": {
                    "camera": {"enabled": draw(st.booleans())},
                    "gps": {"sigma": draw(st.floats(0, 9))},
                },
            }
        )
    else:
        robots[0]["sensors"] = {"laser": {"beams": draw(st.sampled_from([181, 361]))}}
    data = {
        "name": draw(names),
        "description": draw(st.text(max_size=40)),
        "seed": draw(st.integers(0, 2**63 - 1)),
        "site": {"size": (w, h), "ground_color": draw(color), "wind": {"mean": (draw(angle) / 100, 0.5)}},
        "terrain": terrain,
        "buildings": buildings,
        "movers": movers,
        "robots": robots,
        "mission": {
            "time_limit_s": draw(st.floats(1.0, 86400.0)),
            "features": draw(st.one_of(st.none(), st.lists(features, min_size=1, max_size=3, unique=True))),
        },
    }
    if data["mission"]["features"] is None:
        del data["mission"]["features"]
    if draw(st.booleans()):
        data["comms"] = {"base_station": (1.0, 1.0, draw(st.floats(0.0, 30.0))), "loss": draw(unit)}
    return from_dict(data)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_write_then_load_gives_an_equal_scenario(sc: Scenario):
    text = to_toml(sc)
    again = loads(text)
    assert again == sc
    assert to_toml(again) == text
