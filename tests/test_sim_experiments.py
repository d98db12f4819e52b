"""Thesis chapter 6 in simulation (issue 6, point 7): indoor map of 6.1, reverse-direction weakness
and its fix by the orientation-invariant ring (issue 10, point 7), inertial garden map of 6.2 -- on
the real env, features, dynamic EM, links and localizer."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.experiments.sim_thesis import (
    INDOOR_FEATURES,
    Drive,
    ExperimentError,
    GardenConfig,
    IndoorConfig,
    _seed_list,
    _segments,
    add_scan_memory,
    atrv_ring_geometry,
    drive_route,
    main,
    mapped_accuracy,
    plot_garden,
    plot_indoor,
    run_garden,
    run_indoor,
    state_to_place,
)
from coopsim.features import ScanMemoryConfig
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
    d = drive_route(sc, [(9.0, 10.0), (9.0, 12.0)], seed=0, sensors=("laser", "sonar", "odometry", "imu"))
    assert d.xy.shape == (len(d.raw), 2) and len(d.raw) > 10
    assert list(np.unique(d.leg)) == [0, 1]
    assert np.hypot(*(d.xy[-1] - [9.0, 12.0])) < 1.0  # stopped within reach of the last via point
    assert d.raw[0]["laser"][0].shape == (181,) and d.raw[0]["sonar"][0].shape == (17,)
    assert "camera" not in d.raw[0]  # only the sensors asked for
    # the scan memory on the drive: dead-reckoned travel matches the true one (odometry + IMU yaw)
    add_scan_memory(
        d, ScanMemoryConfig(max_range=5.0, laser_max_range=8.0, laser_origin=atrv_ring_geometry()[0])
    )
    ranges, bearings = d.raw[-1]["ring_memory"]
    assert ranges.shape == bearings.shape == (72,) and np.isfinite(ranges).mean() > 0.9
    with pytest.raises(ValueError, match="no via points"):
        drive_route(sc, [], seed=0, sensors=("laser",))


def test_ring_geometry_scan_memory_input_and_seed_lists() -> None:
    laser, sonars = atrv_ring_geometry()
    assert laser == pytest.approx((0.33, 0.0)) and len(sonars) == 17
    assert sonars[10][0] < 0 and sonars[11][0] < 0  # the two rear sonars sit behind the centre
    no_odom = Drive([{"laser": (np.ones(3), np.zeros(3)), "imu": np.zeros(3)}], *(np.zeros((1, 2)),) * 4)
    with pytest.raises(ExperimentError, match="tick 0: the scan memory needs the odometry"):
        add_scan_memory(no_odom, ScanMemoryConfig())
    assert _seed_list("0-4") == [0, 1, 2, 3, 4] and _seed_list("1,3") == [1, 3]
    with pytest.raises(SystemExit):
        main(["--seeds", "a-b"])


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
    assert list(n["features"]) == list(INDOOR_FEATURES)
    # the headline map (ring + scan memory) and the 6.1 free-area map: one state per place
    for f in (n, n["features"]["free_area"]):
        assert f["n_states"] == 3
        assert f["ari"] >= 0.7
        assert sorted(f["state_place"].values()) == ["corridor", "entrance", "lab"]
    assert n["feature_names"] == ["ring.free_area.area", "ring.free_area.mean", "ring.free_area.var"]
    # the maps saw only eastbound ticks
    assert 0 < n["n_map_ticks"] < len(indoor["plot"]["map_drive"].raw)


@pytest.mark.slow
def test_reverse_direction_6_1_free_area_fails_the_ring_localizes_the_way_back(indoor) -> None:
    n = indoor["numbers"]
    old, scan, ring = (n["features"][k] for k in ("free_area", "ring_scan", "ring"))
    # 6.1 free area (laser 180 deg in front + sonars): driving back (facing west) the laser sees the lab
    # from the entrance, and the accuracy drops ...
    assert old["acc_forward"] >= 0.9
    assert old["acc_reverse"] <= old["acc_forward"] - 0.05
    # ... because of the direction: its map built from both directions localizes the way back better
    assert n["both_acc_reverse"] >= old["acc_reverse"] + 0.03
    # where it fails: entrance ticks of the way back taken for the lab; the ring does not do that
    assert old["back_entrance_as_lab"] > 0.3
    assert ring["back_entrance_as_lab"] < 0.2
    # the orientation-invariant ring, map from one direction only: the way back as well as forward
    # (issue 10 acceptance: way back >= 0.95, forward not below the 6.1 map's 0.975)
    assert ring["acc_reverse"] >= 0.95
    assert ring["acc_forward"] >= 0.975
    # one tick's ring (interpolated behind the robot) is between the two: the memory's share
    assert old["acc_reverse"] + 0.03 <= scan["acc_reverse"] <= ring["acc_reverse"] - 0.02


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
