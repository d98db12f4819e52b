"""The rescue task in the mission loop: stop when every reachable victim is reached, a forced flip is a
failure with its reason (report.json, report.md, `coopsim review`), per-kind policies, the ground
policy's statistics in the metrics."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from coopsim import cli
from coopsim.agents.base import POLICIES, register
from coopsim.mission import MissionOptions, _Mission, run_mission
from coopsim.scenario import from_dict


def _scenario(**extra):
    d = {
        "name": "yard",
        "site": {"size": [40.0, 20.0]},
        "robots": [{"kind": "atrv_jr", "start": {"x": 5.0, "y": 10.0, "yaw_deg": 0.0}}],
        "victims": [{"name": "v", "position": [16.0, 10.0]}],
        "mission": {"time_limit_s": 40.0, "goal": "find_victims"},
    }
    d.update(extra)
    return from_dict(d)


@pytest.fixture(scope="module")
def oracle_runs():
    """The oracle ATRV-Jr alone drives to the one victim 11 m ahead: with and without stopping."""
    sc = _scenario()
    stop = run_mission(sc, MissionOptions(seed=0, policy="oracle", radio=False))
    full = run_mission(sc, MissionOptions(seed=0, policy="oracle", radio=False, stop_when_reached=False))
    return stop.metrics, full.metrics


def test_run_stops_when_every_reachable_victim_is_reached(oracle_runs) -> None:
    stop, full = oracle_runs
    assert stop["victims_reachable"] == 1 and stop["victims_reached"] == 1 and stop["victims_found"] == 1
    assert stop["ended"] == "all_reached" and stop["sim_time_s"] < 30.0
    # it ended at the tick the last condition (reached, found) became true
    assert stop["sim_time_s"] == pytest.approx(max(stop["time_to_all_reached_s"], stop["time_to_all_s"]))
    assert full["ended"] == "time_limit" and full["sim_time_s"] == pytest.approx(40.0)
    assert full["time_to_all_reached_s"] == pytest.approx(
        stop["time_to_all_reached_s"]
    )  # same run until then
    # the oracle logs its goal at t = 0 and drives the 8 m, swerving round the victim's body a little
    assert stop["victims_no_goal"] == 0 and 0.7 < stop["spl_mean"] <= 1.0
    assert stop["all_reached"] == 1 and stop["success"] == 1 and stop["failure_reason"] == ""


class _Forward:
    """Drives straight ahead at full speed; keeps steering statistics like a ground policy would."""

    uses_ground_truth = False

    def __init__(self, kind: str) -> None:
        self.dim = 3 if kind == "blimp" else 2
        self.steer_counts = {"bearing": 0}
        self.goal_log = [{"t": 0.0, "kind": "victim", "xy": (16.0, 10.0)}]

    def reset(self, view, rng) -> None:
        pass

    def act(self, obs, view):
        self.steer_counts["bearing"] += 1
        a = np.zeros(self.dim, dtype=np.float32)
        a[0] = 1.0
        return a


def test_a_forced_flip_is_a_failure_with_its_reason(tmp_path, capsys) -> None:
    """The ATRV-Jr starts 2 m from the edge of a 3 m high platform and drives off it."""
    sc = _scenario(
        terrain=[
            {"name": "deck", "polygon": [[2.0, 2.0], [15.0, 2.0], [15.0, 18.0], [2.0, 18.0]], "height": 3.0}
        ],
        robots=[{"kind": "atrv_jr", "start": {"x": 13.0, "y": 10.0, "yaw_deg": 0.0}}],
    )
    register("test_forward")(lambda kind, **_: _Forward(kind))
    try:
        res = run_mission(
            sc,
            MissionOptions(
                seed=0,
                policy="test_forward",
                radio=False,
                out_dir=tmp_path / "rep",
                record=tmp_path / "r.rrd",
            ),
        )
    finally:
        del POLICIES["test_forward"]
    m = res.metrics
    assert m["ended"] == "flip" and m["flips"] == 1 and m["success"] == 0
    assert re.fullmatch(r"atrvjr_0 flipped at \d+\.\d s", m["failure_reason"])
    assert m["sim_time_s"] < 6.0  # the run ends at the flip, not at the 40 s limit
    assert m["steer_counts_bearing"] == int(round(m["sim_time_s"] * 8)) and m["steer_counts_look"] == 0
    rep = json.loads(res.report_path.read_text())
    assert rep["ended"] == "flip" and rep["failure_reason"] == m["failure_reason"]
    assert any(e["kind"] == "failure" and m["failure_reason"] in e["text"] for e in rep["events"])
    assert f"**FAILURE: {m['failure_reason']}**" in (tmp_path / "rep" / "report.md").read_text()
    assert cli.main(["review", str(tmp_path / "r.rrd"), "--out", str(tmp_path / "review")]) == 0
    out = capsys.readouterr().out
    assert f"mission FAILED: {m['failure_reason']}" in out and "ended: flip" in out
    assert re.search(r"terminated: atrvjr_0 at \d+\.\d s \(flipped or crashed\)", out)
    assert "comms outages: none" in out  # radio=False: perfect links


def test_blimp_and_ground_robot_run_different_policies() -> None:
    from coopsim.agents.topological import TopologicalAgent, TopologicalConfig
    from coopsim.baselines import OracleConfig, OraclePolicy

    sc = _scenario(
        robots=[
            {"kind": "atrv_jr", "start": {"x": 5.0, "y": 10.0}},
            {"kind": "blimp", "start": {"x": 5.0, "y": 10.0, "z": 10.0}},
        ]
    )
    cfg = TopologicalConfig(learn_s=5.0)
    opts = MissionOptions(seed=0, policy="topological", ground_policy="oracle", policy_kwargs={"config": cfg})
    assert opts.policy_for("blimp") == ("topological", {"config": cfg})
    assert opts.policy_for("atrv_jr") == ("oracle", {})  # the blimp's config is not the oracle's
    run = _Mission(sc, opts)
    try:
        ground, blimp = run.robots["atrvjr_0"].policy, run.robots["blimp_0"].policy
        assert isinstance(ground, OraclePolicy) and isinstance(ground.config, OracleConfig)
        assert isinstance(blimp, TopologicalAgent) and blimp.config is cfg
    finally:
        run.close()
    same = MissionOptions(policy="topological", policy_kwargs={"config": cfg}, ground_policy="topological")
    assert same.policy_for("atrv_jr") == ("topological", {"config": cfg})


def test_cli_ground_policy_and_no_stop(tmp_path, capsys) -> None:
    out = tmp_path / "o"
    args = ["run", "earthquake", "--time-limit", "0.5", "--no-progress", "--no-radio", "--out", str(out)]
    assert cli.main([*args, "--ground-policy", "oracle", "--no-stop-when-reached"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["policy"] == "topological" and rep["ground_policy"] == "oracle"
    assert rep["ended"] == "time_limit" and "reachable" in rep["victims"][0]
    assert "ended: time_limit" in capsys.readouterr().out
    assert cli.main([*args, "--ground-policy", "nosuch"]) == 2
    assert "unknown policy 'nosuch'" in capsys.readouterr().err
