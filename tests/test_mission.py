"""`coopsim run` / run_mission: a short earthquake mission end to end (report, metrics, recording read
back), bad options, and the slow acceptance run of issue 6."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coopsim.agents.base import UnknownPolicyError
from coopsim.agents.topological import TopologicalConfig
from coopsim.eval.metrics import METRICS
from coopsim.mission import MissionError, MissionOptions, run_mission

ROOT = Path(__file__).resolve().parents[1]
EARTHQUAKE = ROOT / "scenarios" / "earthquake.toml"


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mission")
    opts = MissionOptions(
        seed=0,
        time_limit_s=30.0,
        record=out / "run.rrd",
        out_dir=out / "report",
        policy_kwargs={"config": TopologicalConfig(learn_s=8.0)},
    )
    return run_mission(EARTHQUAKE, opts), out


def test_short_mission_metrics(short_run) -> None:
    res, _ = short_run
    m = res.metrics
    missing = [k for k in METRICS if k not in m]
    assert not missing, f"metrics missing: {missing}"
    for k, v in m.items():
        assert isinstance(v, (int, float, str)), (k, type(v))
    assert m["victims_total"] == 7
    assert m["sim_time_s"] == pytest.approx(30.0)
    assert 0 <= m["victims_found"] <= 7 and m["victims_found_frac"] == m["victims_found"] / 7
    # the blimp starts over v_west_street: it is found from the air within seconds
    assert m["victims_found"] >= 1 and m["time_to_first_s"] < 20.0
    assert math.isnan(m["time_to_all_s"]) or m["victims_found"] == 7
    assert m["n_states"] >= 2 and m["map_updates"] >= 1
    assert m["observations_stored"] > 60 and m["comms_delivered"] > 0
    assert m["path_length_ground_m"] > 5.0 and m["path_length_air_m"] > 20.0
    assert m["pose_error_atrvjr_0_m"] < 2.0 and m["pose_error_blimp_0_m"] < 4.0
    assert 0.0 <= m["localization_accuracy"] <= 1.0
    assert m["real_time_factor"] > 0.5
    # every report is a robot's own sighting, in the site
    for t, x, y, robot in res.reports:
        assert 0 <= t <= 30.0 and robot in ("atrvjr_0", "blimp_0")
        assert -5 <= x <= 105 and -5 <= y <= 85


def test_short_mission_report_files(short_run) -> None:
    res, out = short_run
    rep = json.loads(res.report_path.read_text())
    assert rep["scenario"] == "earthquake" and rep["robots"] == {"atrvjr_0": "atrv_jr", "blimp_0": "blimp"}
    assert len(rep["victims"]) == 7
    assert sum(v["found"] for v in rep["victims"]) == res.metrics["victims_found"]
    assert {e["kind"] for e in rep["events"]} >= {"mission", "phase", "map_updated", "victim_reported"}
    for png in rep["plots"]:
        assert (res.report_path.parent / png).stat().st_size > 1000
    md = (res.report_path.parent / "report.md").read_text()
    assert "Victims found" in md and "trajectories.png" in md


def test_short_mission_recording_reads_back(short_run) -> None:
    from coopsim.review import read_recording

    res, _ = short_run
    rec = read_recording(res.record_path)
    assert set(rec.poses) == {"atrvjr_0", "blimp_0"}
    for robot in rec.poses:
        assert {"x", "y", "yaw", "x_est", "y_est", "yaw_est"} <= set(rec.poses[robot])
        assert len(rec.poses[robot]["x"].t) == 240  # 30 s at 8 Hz: every control tick
    # the map graph per robot kind, with its transition matrix
    assert set(rec.links) == {"atrv_jr", "blimp"}
    assert rec.graph_versions.get("atrv_jr", 0) >= 1 and rec.graph_versions.get("blimp", 0) >= 1
    ids, A, theta = rec.links["atrv_jr"]
    assert A.shape == (len(ids), len(ids)) and np.allclose(A.sum(axis=1), 1.0)
    assert rec.n_states is not None and rec.n_states.v.max() >= 2
    # localization posteriors of both robots, summing to one
    assert set(rec.posteriors) == {"atrvjr_0", "blimp_0"}
    post = rec.posteriors["atrvjr_0"]
    t_last = min(s.t[-1] for s in post.values())
    total = sum(float(s.v[np.searchsorted(s.t, t_last)]) for s in post.values() if t_last in s.t)
    assert total == pytest.approx(1.0, abs=1e-6)
    assert rec.events_of("victim_reported") and rec.n_images > 0


def test_short_mission_recording_acceptance(short_run) -> None:
    """Issue 13's list, read with rerun.chunk.RrdReader: robot transforms on sim_time at every control
    tick, a URDF per robot attached to its pose, per-kind link entities, every event row timed, one
    full-resolution keyframe per detection, named victims with their status."""
    import cv2
    import rerun.chunk as rc

    from coopsim.scenario import load

    res, _ = short_run
    sc = load(EARTHQUAKE)
    report = json.loads(res.report_path.read_text())
    reader = rc.RrdReader(res.record_path)
    chunks = list(reader.stream(store=reader.recordings()[0]).to_chunks())
    by_entity: dict[str, list] = {}
    for ch in chunks:
        by_entity.setdefault(ch.entity_path, []).append(ch)

    def rows(entity: str, column: str) -> list:
        out = []
        for ch in by_entity.get(entity, []):
            rb = ch.to_record_batch()
            if column in rb.schema.names:
                t = rb.column("sim_time").cast("int64").to_pylist() if "sim_time" in rb.schema.names else None
                s = rb.column("step").to_pylist() if "step" in rb.schema.names else None
                n = rb.num_rows
                out += list(zip(s or [None] * n, t or [None] * n, rb.column(column).to_pylist(), strict=True))
        return sorted(out, key=lambda r: (r[0] is None, r[0] or 0))

    n_ticks = int(round(30.0 * 8))
    for robot in report["robots"]:
        poses = rows(f"/world/robots/{robot}", "Transform3D:translation")
        assert [r[0] for r in poses] == list(range(n_ticks))  # one transform per control tick
        assert [r[1] for r in poses] == [125_000_000 * k for k in range(n_ticks)]  # on sim_time (ns)
        model = [e for e in by_entity if e.startswith(f"/world/robots/{robot}/model/")]
        shapes = [
            e
            for e in model
            for ch in by_entity[e]
            if ch.is_static
            and any(
                n.split(":")[0] in ("Boxes3D", "Cylinders3D", "Mesh3D", "Ellipsoids3D")
                for n in ch.to_record_batch().schema.names
            )
        ]
        assert len(shapes) >= 5, f"{robot}: URDF geometry missing"
        root = rows(f"/world/robots/{robot}/model/root", "Transform3D:child_frame")
        parent = rows(f"/world/robots/{robot}/model/root", "Transform3D:parent_frame")
        assert root[0][2] == [f"{robot}/base_link"] and parent[0][2] == [f"tf#/world/robots/{robot}"]
        assert rows(f"/world/estimates/{robot}", "Transform3D:translation")  # the EKF ghost moves too
    colors = {}
    for kind in ("atrv_jr", "blimp"):
        strips = rows(f"/world/map/links/{kind}", "LineStrips3D:strips")
        assert strips and all(r[0] is not None for r in strips), kind  # timed, one row per map version
        colors[kind] = rows(f"/world/map/links/{kind}", "LineStrips3D:colors")[-1][2][0]
        assert rows(f"/map/{kind}/graph", "GraphNodes:node_ids")
    assert colors["atrv_jr"] != colors["blimp"]
    # every event row timed: no static TextLog anywhere, and the report's events are all there, in order
    texts = [ch for ch in chunks if "TextLog:text" in ch.to_record_batch().schema.names]
    assert texts and not any(ch.is_static for ch in texts)
    events = rows("/events", "TextLog:text")
    assert all(r[0] is not None and r[1] is not None for r in events)
    logged = [r[2][0] for r in events if not r[2][0].startswith(("[link_lost]", "[link_restored]"))]
    assert len(logged) == len(report["events"])
    assert [x.split("] ", 1)[0][1:] for x in logged] == [e["kind"] for e in report["events"]]
    # one full-resolution keyframe per detection (victim report), at the camera's own size
    frames = []
    for robot in report["robots"]:
        cfg = next(r for r, a in zip(sc.robots, report["robots"], strict=True) if a == robot).sensors
        for cam in ("camera", "down_camera"):
            for row in rows(f"/robots/{robot}/keyframes/{cam}", "EncodedImage:blob"):
                img = cv2.imdecode(np.frombuffer(bytes(row[2][0]), np.uint8), cv2.IMREAD_COLOR)
                settings = getattr(cfg, cam)
                assert img.shape == (settings.height, settings.width, 3)
                frames.append((row[0], robot))
    assert len(frames) == len(report["reports"]) >= 1
    # victims by name with their status at the end of the run, as the report scores them
    last = rows("/world/victims", "Points3D:labels")[-1][2]
    assert [lab.split(": ")[0] for lab in last] == [v.name for v in sc.victims]
    for lab, v in zip(last, report["victims"], strict=True):
        assert lab.split(": ", 1)[1].startswith(("found", "reached")) == v["found"], lab


def test_bad_options_are_refused() -> None:
    with pytest.raises(MissionError, match="unknown robot"):
        run_mission(EARTHQUAKE, MissionOptions(team=("no_such_robot",), time_limit_s=1.0))
    with pytest.raises(UnknownPolicyError, match="unknown policy"):
        run_mission(EARTHQUAKE, MissionOptions(policy="nope", time_limit_s=1.0))
    with pytest.raises(MissionError, match="time limit"):
        run_mission(EARTHQUAKE, MissionOptions(time_limit_s=-3.0))


def test_cli_prints_the_feature_space(capsys) -> None:
    from coopsim.agents.topological import global_feature_names
    from coopsim.cli import main
    from coopsim.scenario import load

    assert main(["run", str(EARTHQUAKE), "--print-features"]) == 0
    assert capsys.readouterr().out.strip().split(",") == list(global_feature_names(load(EARTHQUAKE)))


def test_cli_errors_exit_2(tmp_path: Path, capsys) -> None:
    from coopsim.cli import main

    for args in (
        ["run", str(tmp_path / "missing.toml")],
        ["run", str(EARTHQUAKE), "--set", "mission.nope=1"],
    ):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and "error" in err


@pytest.mark.slow
def test_earthquake_acceptance_run(tmp_path: Path) -> None:
    """Issue 6: `coopsim run scenarios/earthquake.toml --seed 0 --record run.rrd` finds >= 4 victims and
    the recording passes `rerun rrd verify`."""
    cmd = [
        sys.executable,
        "-m",
        "coopsim",
        "-q",
        "run",
        str(EARTHQUAKE),
        "--seed",
        "0",
        "--record",
        "run.rrd",
        "--no-progress",
    ]
    p = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, check=False, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    rep = json.loads((tmp_path / "run_report" / "report.json").read_text())
    assert rep["metrics"]["victims_found"] >= 4
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    v = subprocess.run(
        [rerun, "rrd", "verify", str(tmp_path / "run.rrd")], capture_output=True, text=True, check=False
    )
    assert v.returncode == 0, v.stderr[-2000:]


@pytest.mark.slow
def test_mission_against_a_server_process(tmp_path: Path) -> None:
    """`--server ADDRESS`: the robots are clients of `coopsim serve` in its own process (Zenoh)."""
    import socket
    import sqlite3

    from coopsim.agents.topological import global_feature_names
    from coopsim.scenario import load

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp/127.0.0.1:{port}"
    names = ",".join(global_feature_names(load(EARTHQUAKE)))
    db = tmp_path / "server.db"
    srv = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "coopsim",
            "-q",
            "serve",
            "--insecure",
            "--listen",
            addr,
            "--db",
            str(db),
            "--feature-names",
            names,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        opts = MissionOptions(
            seed=0, time_limit_s=30.0, server=addr, policy_kwargs={"config": TopologicalConfig(learn_s=8.0)}
        )
        res = run_mission(EARTHQUAKE, opts)
    finally:
        srv.terminate()
        srv.communicate(timeout=30)
    assert res.metrics["comms_delivered"] > 0
    assert res.metrics["n_states"] >= 1  # the robots got maps from the server process
    with sqlite3.connect(db) as con:
        (n,) = con.execute("select count(*) from observations").fetchone()
    assert n > 50
    # what the server acked to this run (was 0); acks still in flight at the end are not counted
    assert n - 10 <= res.metrics["observations_stored"] <= n


@pytest.mark.slow
def test_same_seed_same_run() -> None:
    opts = dict(seed=3, time_limit_s=20.0, policy_kwargs={"config": TopologicalConfig(learn_s=6.0)})
    a, b = run_mission(EARTHQUAKE, MissionOptions(**opts)), run_mission(EARTHQUAKE, MissionOptions(**opts))
    wall = {"wall_s", "real_time_factor", "server_latency_s"}
    ma = {k: v for k, v in a.metrics.items() if k not in wall}
    mb = {k: v for k, v in b.metrics.items() if k not in wall}
    assert ma.keys() == mb.keys()
    for k in ma:
        assert ma[k] == mb[k] or (isinstance(ma[k], float) and math.isnan(ma[k]) and math.isnan(mb[k])), k
    assert a.reports == b.reports
    for robot in a.trajectories:
        np.testing.assert_array_equal(a.trajectories[robot], b.trajectories[robot])
