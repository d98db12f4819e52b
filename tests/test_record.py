"""Recorder → .rrd → review reader round trip, `rerun rrd verify`, and bad recordings refused."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from coopsim import cli
from coopsim.record import SCHEMA, Recorder, RecordError
from coopsim.review import RecordingError, read_recording, summary, write_plots

ROBOTS = {"atrvjr_0": "atrv_jr", "blimp_0": "blimp"}


def _make(path: Path, steps: int = 12) -> dict:
    rng = np.random.default_rng(3)
    truth = np.cumsum(rng.normal(size=(steps, 2)), axis=0)
    post = rng.dirichlet(np.ones(3), size=steps)
    A = rng.dirichlet(np.ones(3), size=3)
    theta = rng.uniform(-np.pi, np.pi, size=(3, 3))
    with Recorder(path, robots=ROBOTS, image_every=4) as rec:
        rec.log_static_world(
            [
                dict(
                    shape="box",
                    center=[5, 5, 2],
                    half_size=[2, 3, 2],
                    quaternion=[0, 0, 0.15, 0.99],
                    color=[0.7, 0.2, 0.2],
                    role="building",
                )
            ],
            None,
            victims=[("v_a", [1, 2]), ("v_b", [3, 4, 0.2])],
        )
        for k in range(steps):
            rec.set_time(k, 0.125 * k)
            rec.log_pose(
                "atrvjr_0",
                [truth[k, 0], truth[k, 1], 0.2, 0.0, 0.0, 0.1 * k],
                [truth[k, 0] + 0.5, truth[k, 1], 0.2, 0],
            )
            rec.log_pose("blimp_0", [0, 0, 10, 0, 0, 0])
            rec.log_posterior("atrvjr_0", [4, 7, 9], post[k])
            rec.log_image("atrvjr_0", "camera", np.full((30, 40, 3), 200, np.uint8))
            if k == steps - 1:
                rec.log_map(
                    5,
                    [4, 7, 9],
                    np.zeros((3, 3)),
                    {"atrv_jr": (A, theta), "blimp": (A.T / A.T.sum(1, keepdims=True), theta)},
                )
            elif k % 4 == 0:
                rec.log_map(k, [4, 7, 9], np.zeros((3, 3)), {"atrv_jr": (np.eye(3), np.zeros((3, 3)))})
        rec.log_event("victim_reported", "t=1.0s atrvjr_0 reports a victim at (4.9, 2.0) from its camera")
        rec.log_event("victim_reported", "t=1.2s atrvjr_0 reports a victim at (1.5, 2.5) from its camera")
        rec.log_event("victim_reported", "t=1.4s blimp_0 reports a victim at (8.2, 4.0) from its down_camera")
        rec.log_keyframe("atrvjr_0", "camera", np.full((30, 40, 3), 50, np.uint8))
        rec.log_victims([("v_a", [1, 2], "found by atrvjr_0 at 1 s"), ("v_b", [3, 4, 0.2], "unfound")])
    return dict(truth=truth, post=post, A=A, theta=theta, steps=steps)


def test_round_trip_values(tmp_path):
    ref = _make(tmp_path / "run.rrd")
    run = read_recording(tmp_path / "run.rrd")
    assert run.robots == ["atrvjr_0", "blimp_0"]
    np.testing.assert_allclose(run.poses["atrvjr_0"]["x"].v, ref["truth"][:, 0])
    np.testing.assert_allclose(run.poses["atrvjr_0"]["x_est"].v, ref["truth"][:, 0] + 0.5)
    np.testing.assert_allclose(run.poses["atrvjr_0"]["x"].t, 0.125 * np.arange(ref["steps"]))
    for j, sid in enumerate([4, 7, 9]):
        np.testing.assert_allclose(run.posteriors["atrvjr_0"][sid].v, ref["post"][:, j])
    np.testing.assert_array_equal(run.membership["atrvjr_0"].v, np.array([4, 7, 9])[ref["post"].argmax(1)])
    ids, A, theta = run.links["atrv_jr"]  # the LAST map version wins
    np.testing.assert_array_equal(ids, [4, 7, 9])
    np.testing.assert_allclose(A, ref["A"])
    np.testing.assert_allclose(theta, np.degrees(ref["theta"]))
    assert run.n_states is not None and len(run.n_states.v) == 4
    assert run.n_images == 3  # 12 frames, one in four
    t_end = 0.125 * (ref["steps"] - 1)
    assert run.events_of("victim_reported")[0] == (
        t_end,
        "[victim_reported] t=1.0s atrvjr_0 reports a victim at (4.9, 2.0) from its camera",
    )
    assert run.victim_reports() == [(t_end, 4.9, 2.0), (t_end, 1.5, 2.5), (t_end, 8.2, 4.0)]
    assert run.victims_true.shape == (2, 3)
    assert run.victim_names == ["v_a", "v_b"]
    assert run.victim_status == ["found by atrvjr_0 at 1 s", "unfound"]  # the last status row wins
    assert run.keyframes == {"atrvjr_0": {"camera": 1}}
    np.testing.assert_allclose(run.poses["atrvjr_0"]["yaw"].v, 0.1 * np.arange(ref["steps"]), atol=1e-6)
    pm = run.posterior_matrix("atrvjr_0")
    np.testing.assert_array_equal(pm.ids, [4, 7, 9])
    np.testing.assert_allclose(pm.P, ref["post"], rtol=1e-6)
    # 5 m rule against the true victims (1, 2) and (3, 4): the first report finds (3, 4) (1.9 m), the
    # second (1, 2), the third is 5.2 m from (3, 4) — a false report
    score = run.victim_score()
    assert (score.n_found, score.n_false, score.n_duplicates) == (2, 1, 0)
    text = summary(run)
    assert "map states over time: 0 s: 3" in text
    assert "victims found: 2 of 2" in text and "1 false" in text and "atrvjr_0" in text


def test_rerun_verify_accepts_the_file(tmp_path):
    _make(tmp_path / "run.rrd")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    out = subprocess.run([exe, "rrd", "verify", str(tmp_path / "run.rrd")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_plots_written(tmp_path):
    _make(tmp_path / "run.rrd")
    paths = write_plots(read_recording(tmp_path / "run.rrd"), tmp_path / "plots")
    names = {p.name for p in paths}
    assert {
        "posterior_atrvjr_0.png",
        "n_states.png",
        "victims.png",
        "transitions_atrv_jr.png",
        "headings_blimp.png",
        "trajectories.png",
    } <= names
    assert all(p.stat().st_size > 1000 for p in paths)


def test_bad_inputs_rejected(tmp_path):
    with pytest.raises(ValueError, match="posterior"):
        Recorder(tmp_path / "x.rrd", robots={}).log_posterior("r", [1, 2], np.ones(3))
    with pytest.raises(ValueError, match="event kind"):
        Recorder(tmp_path / "y.rrd", robots={}).log_event("nonsense", "x")


def test_unwritable_recording_path_is_a_clear_error(tmp_path):
    """--record under a file, onto a folder or under /proc: RecordError (CLI exit 2) naming the path."""
    (tmp_path / "file").write_text("x")
    for bad in (tmp_path / "file" / "run.rrd", tmp_path, Path("/proc/coopsim-qa/run.rrd")):
        with pytest.raises(RecordError, match=re.escape(str(bad)) + ": cannot write the recording"):
            Recorder(bad, robots={"r": "k"})


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
@pytest.mark.parametrize(
    "kind", ["missing", "garbage", "truncated", "foreign", "no_schema", "other_schema", "foreign_layout"]
)
def test_bad_recordings_refused(tmp_path, kind, capsys):
    path = tmp_path / "bad.rrd"
    if kind == "garbage":
        path.write_bytes(b"this is not a rerun file\n" * 40)
    elif kind == "truncated":
        _make(tmp_path / "good.rrd")
        data = (tmp_path / "good.rrd").read_bytes()
        path.write_bytes(data[: len(data) // 3])
    elif kind == "foreign":
        rec = rr.RecordingStream("someone_else", recording_id="x")
        rec.save(path)
        rec.log("/a", rr.Scalars(1.0))
        rec.flush()
        rec.disconnect()
    elif kind in ("no_schema", "other_schema", "foreign_layout"):
        # application id "coopsim" but not our layout: an older schema, a future one, or entities whose
        # components are not the ones the reader expects (issue 12, case 9: was a KeyError)
        rec = rr.RecordingStream("coopsim", recording_id="x", send_properties=False)
        rec.save(path)
        if kind != "no_schema":
            text = "coopsim.recording/99" if kind == "other_schema" else SCHEMA
            rec.log("/coopsim", rr.TextDocument(text), static=True)
        rec.set_time("step", sequence=0)
        rec.log("/world/robots/atrvjr_0", rr.Scalars(1.0))  # a pose entity holding scalars
        rec.log("/posterior/atrvjr_0", rr.Points3D([[0, 0, 0]]))
        rec.flush()
        rec.disconnect()
    if kind == "truncated":
        # a truncated file (a crashed run) may still hold a readable prefix: then it reads as a shorter run
        try:
            run = read_recording(path)
        except RecordingError as exc:
            assert str(path) in str(exc)
        else:
            x = run.poses.get("atrvjr_0", {}).get("x")
            assert x is None or len(x.v) < 12
    else:
        with pytest.raises(RecordingError, match="bad.rrd") as info:
            read_recording(path)
        what = {
            "no_schema": "no /coopsim schema entry",
            "other_schema": "schema 'coopsim.recording/99'",
            "foreign_layout": r"entity /(world/robots|posterior)/atrvjr_0: not the coopsim layout",
        }.get(kind, "")
        assert re.search(what, str(info.value))
        assert cli.main(["review", str(path), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert "bad.rrd" in err and "Traceback" not in err


def test_review_cli_prints_summary_and_plots(tmp_path, capsys):
    _make(tmp_path / "run.rrd")
    assert cli.main(["review", str(tmp_path / "run.rrd"), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "robots: atrvjr_0, blimp_0" in out
    assert (tmp_path / "o" / "posterior_atrvjr_0.png").is_file()


def test_review_open_needs_a_display(tmp_path, capsys, monkeypatch):
    _make(tmp_path / "run.rrd")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["review", str(tmp_path / "run.rrd"), "--out", str(tmp_path / "o"), "--open"]) == 2
    assert "needs a display" in capsys.readouterr().err


def _content(path: Path) -> list:
    """Every chunk of a recording as (entity, static, columns other than the SDK's random row ids)."""
    import rerun.chunk as rc

    reader = rc.RrdReader(path)
    out = []
    for ch in reader.stream(store=reader.recordings()[0]).to_chunks():
        rb = ch.to_record_batch()
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names if n != "rerun.controls.RowId"}
        out.append((ch.entity_path, ch.is_static, repr(sorted(cols.items()))))
    return sorted(out)


def test_same_run_same_file(tmp_path):
    """No wall time in the file (log_time off, the batcher flushes by size and rows only) and the SDK's
    random ids replaced on close (coopsim.record_canon): the same calls give the same chunks with the
    same rows and the same bytes up to the footer once the blueprint store's id (the one id the SDK
    draws that cannot be rewritten) is masked (issue 14: the size depended on the machine's speed,
    then on the SDK's random ids)."""
    import time

    from coopsim.record_canon import content_digest, message_stream

    _make(tmp_path / "a.rrd")
    time.sleep(0.3)  # past the SDK's default 200-ms wall-clock flush tick
    _make(tmp_path / "b.rrd")
    a, b = _content(tmp_path / "a.rrd"), _content(tmp_path / "b.rrd")
    assert len(a) == len(b) and a == b
    assert message_stream(tmp_path / "a.rrd") == message_stream(tmp_path / "b.rrd")
    # the footer's manifest: the SDK encodes its columns in an order of its own (0 or 64 bytes apart)
    assert abs((tmp_path / "a.rrd").stat().st_size - (tmp_path / "b.rrd").stat().st_size) <= 256
    assert content_digest(tmp_path / "a.rrd") == content_digest(tmp_path / "b.rrd")


def test_sdk_file_without_canonical_differs_in_bytes(tmp_path):
    """The control for the test above: with ``canonical=False`` (the file as the SDK writes it) the same
    calls give the same content but different bytes (random row ids, chunk ids, log times)."""
    from coopsim.record_canon import content_digest, message_stream

    for name in ("a", "b"):
        with Recorder(tmp_path / f"{name}.rrd", robots={"atrvjr_0": "atrv_jr"}, canonical=False) as rec:
            for k in range(30):
                rec.set_time(k, 0.125 * k)
                rec.log_pose("atrvjr_0", [0.1 * k, 0, 0.2, 0, 0, 0])
                rec.log_score(k, 0)
    assert content_digest(tmp_path / "a.rrd") == content_digest(tmp_path / "b.rrd")
    assert message_stream(tmp_path / "a.rrd") != message_stream(tmp_path / "b.rrd")


def test_flushes_do_not_depend_on_wall_time(tmp_path):
    """A pause in the middle of a run (a slow machine) makes no extra chunks: the recorder's batcher
    flushes by size and rows, never on the SDK's default 200-ms tick."""
    import time

    def run(path: Path, pause: float) -> int:
        with Recorder(path, robots={}) as rec:
            for k in range(40):
                rec.set_time(k, 0.125 * k)
                rec.log_score(k, 0)
                if k == 20:
                    time.sleep(pause)
        return len(_content(path))

    assert run(tmp_path / "slow.rrd", 0.5) == run(tmp_path / "fast.rrd", 0.0)


def test_summary_names_missed_victims_terminations_and_outages(tmp_path):
    with Recorder(tmp_path / "run.rrd", robots={"atrvjr_0": "atrv_jr"}) as rec:
        rec.log_static_world([], None, victims=[("v_a", [1, 2]), ("v_b", [30, 4])])
        for k in range(80):
            rec.set_time(k, 0.125 * k)
            rec.log_pose("atrvjr_0", [k * 0.1, 0, 0.1, 0, 0, 0])
            if k == 24:
                rec.log_event("link_lost", "t=3.0s atrvjr_0 out of radio contact")
            if k == 40:
                rec.log_event("link_restored", "t=5.0s atrvjr_0 back in radio contact")
                rec.log_victims([("v_a", [1, 2], "found by atrvjr_0 at 5 s"), ("v_b", [30, 4], "unfound")])
            if k == 56:
                rec.log_event("link_lost", "t=7.0s atrvjr_0 out of radio contact")
            if k == 79:
                rec.log_event("mission", "t=9.9s atrvjr_0 terminated")
    run = read_recording(tmp_path / "run.rrd")
    assert run.outages() == {"atrvjr_0": [(3.0, 5.0), (7.0, None)]}
    assert run.terminations() == [(9.875, "atrvjr_0")]
    text = summary(run)
    assert "missed victims: v_b" in text and "v_a: found by atrvjr_0 at 5 s" in text
    assert "terminated: atrvjr_0 at 9.9 s (flipped or crashed)" in text
    # 2 s + 2.875 s (still out at the end of the run, 9.875 s)
    assert "comms outages atrvjr_0: 2, 5 s out of contact: 3-5 s, 7-end s" in text
