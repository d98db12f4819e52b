"""The teleoperated learning tour (coopsim.agents.teleop): the ATRV-Jr driven over the site, its own
observations and transitions building the map that later missions warm-start from."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopsim.agents.base import RobotView
from coopsim.agents.topological import TopologicalConfig
from coopsim.baselines import OracleConfig, OraclePolicy, site_waypoints, tour_cell
from coopsim.errors import CoopsimError
from coopsim.mission import MissionOptions, run_mission
from coopsim.scenario import load
from coopsim.topo import TopologicalMap
from coopsim.topo.navigation import kind_counts


def test_site_tour_waypoints_cover_the_site_and_know_no_victim() -> None:
    sc = load("earthquake")
    pts = np.array(site_waypoints(sc, 20.0))
    assert pts.shape == (20, 2)  # 100 x 80 m in 20-m cells
    assert pts[:, 0].min() == pytest.approx(10.0) and pts[:, 1].max() == pytest.approx(70.0)
    victims = np.array([v.position for v in sc.victims])
    assert np.min(np.linalg.norm(pts[:, None] - victims[None], axis=2)) > 1.0
    assert tour_cell(sc) == pytest.approx((100 * 80 / 12) ** 0.5)  # the default: 12 cells
    assert len(site_waypoints(sc, tour_cell(sc))) == 16  # 4 x 4 cells of 25.8 m (cells are whole)
    with pytest.raises(CoopsimError, match="tour"):
        OracleConfig(tour="everywhere")
    with pytest.raises(CoopsimError, match="tour_cell_m"):
        OracleConfig(tour_cell_m=0.0)


def test_site_tour_targets_are_reachable_free_cells_not_the_water() -> None:
    """A waypoint in the river or a building is replaced by its nearest free cell: the driver can arrive
    there (a target in the water once held the tour at the quay for the whole run)."""
    sc = load("river")
    r = next(r for r in sc.robots if r.kind == "atrv_jr")
    pose = [r.start.x, r.start.y, 0.0, 0.0, 0.0, 0.0]
    view = RobotView(
        "atrvjr_0", "atrv_jr", 0.0, np.array(pose[:3]), sc, truth={"ground_truth": {"pose": pose}}
    )
    oracle = OraclePolicy(OracleConfig(tour="site"))
    oracle.reset(view, np.random.default_rng(0))
    assert 8 <= len(oracle.targets) <= 12  # the cells on the far side of the river too, over the bridge
    grid, free = oracle._planner.grid, oracle._planner.free
    for t in oracle.targets:
        assert free[grid.cell(t)]
    north = [t for t in oracle.targets if t[1] > 57.0]
    assert len(north) >= 3


@pytest.mark.slow
def test_teleop_run_learns_ground_links_that_a_warm_mission_plans_with(tmp_path) -> None:
    out = tmp_path / "tour"
    res = run_mission(
        "earthquake",
        MissionOptions(
            seed=0,
            ground_policy="teleop",
            time_limit_s=45.0,
            stop_when_reached=False,
            out_dir=out,
            radio=False,
            policy_kwargs={"config": TopologicalConfig(learn_s=6.0)},
        ),
    )
    assert res.metrics["path_length_ground_m"] > 10.0  # driven on the tour
    m = TopologicalMap.load(out / "map.topomap")
    assert "atrvjr_0" in m.metadata["feature_models"]  # its own appearance model, for the warm start
    assert not any(n.startswith("gps.") for n in m.feature_names)
    c = kind_counts(m, "atrvjr_0", "atrv_jr")
    assert np.trace(c) > 0 and c.sum() > 10.0  # the ground robot's own transitions on the tour
    # a warm-started topological ground robot starts with those links (no learning phase)
    warm = run_mission(
        "earthquake",
        MissionOptions(
            seed=1,
            time_limit_s=6.0,
            out_dir=tmp_path / "warm",
            radio=False,
            overrides={"mission.start": "warm", "mission.map_file": str(out / "map.topomap")},
        ),
    )
    report = json.loads((tmp_path / "warm" / "report.json").read_text())
    texts = [e["text"] for e in report["events"]]
    assert any("atrvjr_0: warm start" in t for t in texts) and not any("learning done" in t for t in texts)
    assert warm.metrics["observations_stored"] > 0
