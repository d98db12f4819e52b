"""`coopsim run` options found by QA: --team before the scenario, --seed defaults to the scenario's seed,
unwritable --out/--record refused before the mission starts, the exported map is printed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopsim import cli
from coopsim.agents.topological import TopologicalConfig
from coopsim.mission import MissionOptions, _check_outputs, run_mission

BASE = ["--time-limit", "0.5", "--no-progress", "--no-radio"]


def test_team_does_not_eat_the_scenario_and_seed_comes_from_the_scenario(tmp_path, capsys) -> None:
    out = tmp_path / "o"
    argv = ["run", "--team", "ground", "--team", "air", "earthquake", *BASE, "--out", str(out)]
    assert cli.main([*argv, "--set", "seed=7"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["seed"] == 7 and sorted(rep["robots"]) == ["atrvjr_0", "blimp_0"]
    assert cli.main(["run", "--team", "blimp,", "earthquake", *BASE, "--out", str(out), "--seed", "3"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["seed"] == 3 and list(rep["robots"]) == ["blimp_0"]
    assert cli.main(["run", "--team", "atrvjr_0,nosuch", "earthquake", *BASE]) == 2
    assert "nosuch" in capsys.readouterr().err


def test_unwritable_out_and_record_refused_before_the_run(tmp_path, capsys) -> None:
    (tmp_path / "file").write_text("x")
    bad_out = tmp_path / "file" / "rep"
    assert cli.main(["run", "indoor_lab", *BASE, "--out", str(bad_out)]) == 2
    err = capsys.readouterr().err
    assert f"--out {bad_out}: cannot write the report there" in err and "Traceback" not in err
    # nothing ran: no recording was started for a run whose report could not be written
    assert (
        cli.main(["run", "indoor_lab", *BASE, "--out", str(bad_out), "--record", str(tmp_path / "r.rrd")])
        == 2
    )
    assert not (tmp_path / "r.rrd").exists()
    err = capsys.readouterr().err
    assert "--out" in err
    assert (
        cli.main(["run", "indoor_lab", *BASE, "--out", str(tmp_path / "o"), "--record", str(tmp_path)]) == 2
    )
    assert "is a directory" in capsys.readouterr().err
    # a missing folder is created; the probe leaves nothing behind
    deep = tmp_path / "a" / "b"
    _check_outputs(MissionOptions(out_dir=deep, record=tmp_path / "c" / "r.rrd"))
    assert deep.is_dir() and not any(deep.iterdir()) and (tmp_path / "c").is_dir()


def test_mission_features_selecting_nothing_is_an_error(capsys) -> None:
    assert cli.main(["run", "earthquake", *BASE, "--set", 'mission.features=["imu","lidar"]']) == 2
    err = capsys.readouterr().err
    assert "mission.features: ['lidar'] select no feature group" in err and "imu.roll" in err


def test_garden_ramp_maps_on_inertial_features(tmp_path) -> None:
    """garden_ramp asks for mission.features = ["imu"] (6.2): the ATRV-Jr maps on roll/pitch/yaw."""
    opts = MissionOptions(
        seed=0,
        time_limit_s=16.0,
        radio=False,
        out_dir=tmp_path,
        policy_kwargs={"config": TopologicalConfig(learn_s=8.0)},
    )
    run_mission("garden_ramp", opts)
    events = json.loads((tmp_path / "report.json").read_text())["events"]
    done = [e["text"] for e in events if "learning done" in e["text"]]
    assert len(done) == 1 and "imu.pitch.sin" in done[0] and "gps.x" not in done[0], done


def _free_address() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def test_server_address_with_nothing_listening_is_an_error() -> None:
    from coopsim.mission import MissionError

    with pytest.raises(MissionError, match="--server bogus: bad network address"):
        run_mission("earthquake", MissionOptions(time_limit_s=1.0, server="bogus"))
    addr = _free_address()
    with pytest.raises(MissionError, match=f"no coopsim serve answering at {addr}"):
        run_mission("earthquake", MissionOptions(time_limit_s=1.0, server=addr))


@pytest.mark.slow
def test_server_with_another_feature_space_ends_the_run(tmp_path) -> None:
    """A `coopsim serve` started for other feature names refuses the robots' hello (unknown_feature):
    the first such error ends the run, telling the user how to start the server."""
    import subprocess
    import sys

    from coopsim.mission import MissionError

    addr = _free_address()
    cmd = [
        sys.executable,
        "-m",
        "coopsim",
        "-q",
        "serve",
        "--insecure",
        "--listen",
        addr,
        "--db",
        str(tmp_path / "s.db"),
    ]
    srv = subprocess.Popen([*cmd, "--feature-names", "a,b"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        opts = MissionOptions(
            time_limit_s=30.0, server=addr, policy_kwargs={"config": TopologicalConfig(learn_s=2.0)}
        )
        with pytest.raises(MissionError, match=r"refused .* dims .*coopsim serve --scenario earthquake"):
            run_mission("earthquake", opts)
    finally:
        srv.terminate()
        srv.communicate(timeout=30)


def test_success_per_goal() -> None:
    """success: find_victims = every victim found; map = at least 2 states; reach_place = a ground
    robot inside the goal place at the end (the blimp does not count)."""
    from types import SimpleNamespace

    from coopsim.eval.metrics import score_victims
    from coopsim.mission_report import mission_success
    from coopsim.scenario import load, override

    lab = load("indoor_lab")
    none_found = score_victims([], np.zeros((0, 2)), 5.0)

    def run(sc, ends):
        return SimpleNamespace(
            sc=sc,
            names=list(ends),
            kinds={a: ("blimp" if a.startswith("blimp") else "atrv_jr") for a in ends},
            truth_xy={a: [(0.0, 0.0), xy] for a, xy in ends.items()},
        )

    assert mission_success(run(lab, {"atrvjr_0": (5.0, 5.0)}), none_found, 2) == 1
    assert mission_success(run(lab, {"atrvjr_0": (5.0, 5.0)}), none_found, 1) == 0
    goal = override(lab, {"mission.goal": "reach_place", "mission.goal_place": "corridor"})
    assert mission_success(run(goal, {"atrvjr_0": (20.0, 10.0)}), none_found, 0) == 1
    assert mission_success(run(goal, {"atrvjr_0": (5.0, 5.0)}), none_found, 9) == 0
    assert mission_success(run(goal, {"atrvjr_0": (5.0, 5.0), "blimp_0": (20.0, 10.0)}), none_found, 9) == 0
    eq = load("earthquake")
    v = np.array([x.position for x in eq.victims], dtype=float)
    all_found = score_victims([(1.0, *p) for p in v], v, 5.0)
    assert mission_success(run(eq, {"atrvjr_0": (0.0, 0.0)}), all_found, 0) == 1
    some = score_victims([(1.0, *v[0])], v, 5.0)
    assert mission_success(run(eq, {"atrvjr_0": (0.0, 0.0)}), some, 30) == 0


class _Interrupting:
    """A policy that stands still and presses Ctrl-C at t = 2 s."""

    uses_ground_truth = False

    def __init__(self, kind: str) -> None:
        self.dim = 3 if kind == "blimp" else 2

    def reset(self, view, rng) -> None:
        pass

    def act(self, obs, view):
        if view.t >= 2.0:
            raise KeyboardInterrupt
        return np.zeros(self.dim, dtype=np.float32)


def test_ctrl_c_writes_a_partial_report_without_legend_warnings(tmp_path, recwarn) -> None:
    from coopsim.agents.base import POLICIES, register

    register("test_interrupting")(lambda kind, **_: _Interrupting(kind))
    try:
        with pytest.raises(KeyboardInterrupt):
            run_mission(
                "earthquake",
                MissionOptions(time_limit_s=10.0, policy="test_interrupting", out_dir=tmp_path, radio=False),
            )
    finally:
        del POLICIES["test_interrupting"]
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["interrupted"] is True
    assert 1.5 <= rep["metrics"]["sim_time_s"] < 2.5 and rep["metrics"]["wall_s"] > 0
    assert not [w for w in recwarn if "No artists with labels" in str(w.message)]


def test_unknown_policy_refused_before_anything_is_built(tmp_path, capsys) -> None:
    out = tmp_path / "never"
    assert cli.main(["run", "earthquake", *BASE, "--policy", "nosuch", "--out", str(out)]) == 2
    assert "unknown policy 'nosuch'" in capsys.readouterr().err
    assert not out.exists()  # refused before the outputs (and the world) were set up
