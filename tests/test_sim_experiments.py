"""Thesis chapter 6 in simulation (issue 6, point 7): indoor map of 6.1, reverse-direction weakness,
inertial garden map of 6.2 -- on the real env, features, dynamic EM, links and localizer."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.experiments.sim_thesis import (
    ExperimentError,
    GardenConfig,
    IndoorConfig,
    _segments,
    drive_route,
    main,
    mapped_accuracy,
    plot_garden,
    plot_indoor,
    run_garden,
    run_indoor,
    state_to_place,
)
from coopsim.scenario import load, override

# ---------------------------------------------------------------------------------------- helpers


def test_state_to_place_and_mapped_accuracy() -> None:
    states = np.array([5, 5, 5, 7, 7, 9, 9, 9])
    places = np.array([0, 0, 1, 1, 1, 2, -1, 2])
    mapping = state_to_place(states, places)
    assert mapping == {5: 0, 7: 1, 9: 2}
    # tick 2 (state 5 in place 1) is wrong; tick 6 is outside every place and not counted
    assert mapped_accuracy(states, places, mapping) == pytest.approx(6 / 7)
    # a state the mapping does not know counts as wrong
    assert mapped_accuracy(np.array([3, 5]), np.array([0, 0]), mapping) == 0.5
    assert np.isnan(mapped_accuracy(states, np.full(8, -1), mapping))


def test_segments() -> None:
    m = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1], dtype=bool)
    assert _segments(m) == [slice(0, 2), slice(4, 5), slice(6, 9)]
    assert _segments(np.zeros(3, dtype=bool)) == []


def test_drive_route_reaches_via_points_and_rejects_empty_route() -> None:
    sc = load("indoor_lab")  # starts at (7, 10) facing east
    d = drive_route(sc, [(9.0, 10.0), (9.0, 12.0)], seed=0, sensors=("laser", "sonar"))
    assert d.xy.shape == (len(d.raw), 2) and len(d.raw) > 10
    assert list(np.unique(d.leg)) == [0, 1]
    assert np.hypot(*(d.xy[-1] - [9.0, 12.0])) < 1.0  # stopped within reach of the last via point
    assert d.raw[0]["laser"][0].shape == (181,) and d.raw[0]["sonar"][0].shape == (17,)
    assert "imu" not in d.raw[0]  # only the sensors asked for
    with pytest.raises(ValueError, match="no via points"):
        drive_route(sc, [], seed=0, sensors=("laser",))


def test_unfit_scenarios_and_bad_output_are_refused(tmp_path, capsys) -> None:
    indoor = load("indoor_lab")
    no_laser = override(indoor, {"robots[0].sensors.laser.enabled": False})
    with pytest.raises(ExperimentError, match=r"robots\[0\]\.sensors\.laser must be enabled"):
        run_indoor(scenario=no_laser)
    with pytest.raises(ExperimentError, match="no slope class"):
        run_garden(scenario=override(load("garden_ramp"), {"places[0].name": "pond"}))
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["--out", str(blocker / "sub")]) == 2
    assert "sim_thesis:" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------- experiments


@pytest.fixture(scope="module")
def indoor() -> dict:
    return run_indoor(IndoorConfig(seed=0))


@pytest.fixture(scope="module")
def garden() -> dict:
    return run_garden(GardenConfig(seed=0))


@pytest.mark.slow
def test_indoor_three_states_match_lab_corridor_entrance(indoor) -> None:
    n = indoor["numbers"]
    assert n["n_states"] == 3
    assert n["ari"] >= 0.7
    # one state per place
    assert sorted(n["state_place"].values()) == ["corridor", "entrance", "lab"]
    # the map saw only eastbound ticks
    assert 0 < n["n_map_ticks"] < len(indoor["plot"]["map_drive"].raw)


@pytest.mark.slow
def test_reverse_direction_localization_weakness(indoor) -> None:
    n = indoor["numbers"]
    assert n["acc_forward"] >= 0.9
    # driving back (facing west) the laser sees the lab from the entrance: accuracy drops
    assert n["acc_reverse"] <= n["acc_forward"] - 0.05
    # ... because of the direction: a map built from both directions localizes the way back better
    assert n["both_acc_reverse"] >= n["acc_reverse"] + 0.03
    # where it fails: entrance ticks of the way back taken for the lab
    P = indoor["plot"]
    names = [p.name for p in P["scenario"].places]
    back = ~P["fwd"]
    est = np.array([P["fit"].mapping[int(s)] for s in P["test_ids"][back]])
    true = P["test_places"][back]
    ent, lab = names.index("entrance"), names.index("lab")
    assert np.mean(est[true == ent] == lab) > 0.3


@pytest.mark.slow
def test_garden_inertial_map_separates_ramps_from_flat(garden) -> None:
    n = garden["numbers"]
    assert n["n_states"] >= 2
    assert n["ari_slope"] >= 0.7
    assert {"flat", "ramp up", "ramp down"} <= set(n["state_class"].values())
    assert n["acc_slope_map"] >= 0.95 and n["acc_slope_localization"] >= 0.95
    # feature selection dropped the roll (its spread is the IMU noise): pitch as (sin, cos) only
    assert n["feature_names"] == ["imu.pitch.sin", "imu.pitch.cos"]
    # forcing the roll in fragments the map (cos of a near-zero noisy angle is one-sided)
    assert n["forced_roll_n_states"] > n["n_states"]


@pytest.mark.slow
def test_figures_written(indoor, garden, tmp_path) -> None:
    files = plot_indoor(indoor, tmp_path) + plot_garden(garden, tmp_path)
    assert [f.name for f in files] == [
        "sim_indoor_map.png",
        "sim_indoor_posteriors.png",
        "sim_indoor_features.png",
        "sim_indoor_images.png",
        "sim_garden_map.png",
        "sim_garden_posteriors.png",
    ]
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000
