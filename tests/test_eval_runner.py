"""The batch runner: streaming results, resuming, torn lines, failures as rows, summary and plots.

These test the runner layer with a small run function; the end-to-end batch on real missions is in
tests/test_eval_e2e.py.
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coopsim.eval.report import aggregate, write_summary
from coopsim.eval.runner import EvalError, RunSpec, plan_runs, read_results, run_batch

CALLS = Path("calls.jsonl")


def toy_run(spec: RunSpec) -> dict:
    """Appends its run id to $PWD/calls.jsonl and returns metrics that depend on the seed."""
    with CALLS.open("a") as f:
        f.write(json.dumps(spec.run_id) + "\n")
    if spec.overrides.get("fail"):
        raise RuntimeError("asked to fail")
    if spec.overrides.get("die"):
        os._exit(1)  # a worker killed under the batch (OOM killer, kill -9)
    time.sleep(spec.overrides.get("sleep", 0))
    return {
        "victims_found": spec.seed % 3 + (1 if spec.variant == "team" else 0),
        "time_to_all": 10.0 * spec.seed,
    }


TARGET = f"{__name__}:toy_run"
METRICS = ("victims_found", "time_to_all")


def _specs():
    return plan_runs(["a.toml", "b.toml"], [0, 1, 2], {"ground": {}, "team": {"team": "both"}})


def test_plan_is_the_product_and_ids_unique():
    specs = _specs()
    assert len(specs) == 12 and len({s.run_id for s in specs}) == 12
    with pytest.raises(EvalError, match="duplicate"):
        plan_runs(["x/a.toml", "y/a.toml"], [0], {"v": {}})


def test_batch_writes_rows_and_resumes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rows = run_batch(
        _specs()[:5], tmp_path / "out", target=TARGET, metric_columns=METRICS, workers=1, progress=False
    )
    assert len(rows) == 5 and all(r["status"] == "ok" for r in rows)
    rows = run_batch(
        _specs(), tmp_path / "out", target=TARGET, metric_columns=METRICS, workers=1, progress=False
    )
    calls = [json.loads(x) for x in CALLS.read_text().splitlines()]
    assert len(calls) == 12 and len(set(calls)) == 12  # the first five were not run again
    assert len(rows) == 12


def test_torn_last_line_dropped_and_rerun(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    run_batch(_specs()[:3], out, target=TARGET, metric_columns=METRICS, workers=1, progress=False)
    with (out / "results.csv").open("a") as f:
        f.write("b|team|2,b.toml,team,2,o")  # a crash while writing a row
    rows = read_results(out / "results.csv")
    assert len(rows) == 3
    assert (out / "results.csv").read_text().endswith("\n")


def test_failures_are_rows_and_retried(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    specs = plan_runs(["a.toml"], [0, 1], {"bad": {"fail": True}})
    rows = run_batch(
        specs, tmp_path / "out", target=TARGET, metric_columns=METRICS, workers=1, progress=False
    )
    assert [r["status"] for r in rows] == ["error", "error"]
    assert "asked to fail" in rows[0]["error"]
    run_batch(specs, tmp_path / "out", target=TARGET, metric_columns=METRICS, workers=1, progress=False)
    assert len(CALLS.read_text().splitlines()) == 4  # errors are not "finished": they run again


def test_parallel_workers_give_the_same_table(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    serial = run_batch(
        _specs(), tmp_path / "s", target=TARGET, metric_columns=METRICS, workers=1, progress=False
    )
    par = run_batch(
        _specs(), tmp_path / "p", target=TARGET, metric_columns=METRICS, workers=2, progress=False
    )

    def key(rows):
        return sorted((r["run_id"], r["victims_found"], r["time_to_all"]) for r in rows)

    assert key(serial) == key(par)


def test_foreign_table_refused(tmp_path):
    (tmp_path / "results.csv").write_text("a,b\n1,2\n")
    with pytest.raises(EvalError, match="not a coopsim results table"):
        read_results(tmp_path / "results.csv")


def test_summary_and_plots(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rows = run_batch(
        _specs(), tmp_path / "out", target=TARGET, metric_columns=METRICS, workers=1, progress=False
    )
    agg = aggregate(rows, METRICS)
    mean, half, n = agg[("a", "team")]["victims_found"]
    assert n == 3 and mean == pytest.approx((1 + 2 + 3) / 3)  # seeds 0,1,2 → 0,1,2 plus 1
    files = write_summary(rows, tmp_path / "out", METRICS)
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "| team | 3 |" in text and "## b" in text
    assert text.index("| ground | 3 |") < text.index("| team | 3 |")
    write_summary(rows, tmp_path / "out", METRICS, variant_order=["team", "ground"])
    text = (tmp_path / "out" / "summary.md").read_text()
    assert text.index("| team | 3 |") < text.index("| ground | 3 |")
    assert {f.name for f in files} >= {"summary.md", "plot_victims_found.png", "plot_time_to_all.png"}
    with (tmp_path / "out" / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 12


def test_ctrl_c_stops_at_once_and_starts_nothing_more(tmp_path):
    """SIGINT to the batch and its workers: it exits within seconds, no queued run starts, and the
    table keeps what had finished."""
    code = (
        "import sys, faulthandler, signal; sys.path.insert(0, sys.argv[1]);"
        # a terminal's Ctrl-C: SIGINT raises KeyboardInterrupt even when the suite was started with
        # SIGINT ignored (a non-interactive shell's background job ignores it, and every process it
        # starts inherits that): in the fresh-clone suites started so, the batch's stacks showed its
        # main thread still waiting 20 s after the SIGINT
        "signal.signal(signal.SIGINT, signal.default_int_handler);"
        # every thread's stack on SIGUSR1: what the batch waits on, should it not exit
        "faulthandler.register(signal.SIGUSR1, file=open('stacks.txt', 'w'), all_threads=True);"
        "from coopsim.eval.runner import plan_runs, run_batch;"
        "specs = plan_runs(['a.toml'], range(6), {'v': {'sleep': 30}});"
        "run_batch(specs, __import__('pathlib').Path('out'), target='test_eval_runner:toy_run',"
        " metric_columns=('victims_found', 'time_to_all'), workers=2, progress=False)"
    )
    here = str(Path(__file__).parent)
    proc = subprocess.Popen([sys.executable, "-c", code, here], cwd=tmp_path, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if (tmp_path / CALLS).is_file() and len((tmp_path / CALLS).read_text().splitlines()) >= 2:
                break
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        t0 = time.monotonic()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGUSR1)
            time.sleep(1.0)
            stacks = (tmp_path / "stacks.txt").read_text() if (tmp_path / "stacks.txt").is_file() else ""
            pytest.fail(f"the batch did not exit 20 s after SIGINT; its threads:\n{stacks}")
        assert time.monotonic() - t0 < 8
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode != 0
    assert len((tmp_path / CALLS).read_text().splitlines()) == 2  # the two running; nothing queued ran
    assert read_results(tmp_path / "out" / "results.csv") == []


def test_dead_worker_is_a_clear_error_and_keeps_finished_rows(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    specs = plan_runs(["a.toml"], [0, 1], {"ok": {}}) + plan_runs(["a.toml"], [0], {"dies": {"die": True}})
    with pytest.raises(EvalError, match="worker process died"):
        run_batch(specs, tmp_path / "out", target=TARGET, metric_columns=METRICS, workers=2, progress=False)
    rows = read_results(tmp_path / "out" / "results.csv")
    assert all(r["status"] == "ok" for r in rows) and {r["variant"] for r in rows} <= {"ok"}


def test_unreachable_ray_address_fails_fast():
    from coopsim.eval.runner import EvalError, check_ray_address

    with pytest.raises(EvalError, match="no Ray cluster answering"):
        check_ray_address("127.0.0.1:9", timeout_s=2.0)
    with pytest.raises(EvalError, match="expected HOST:PORT"):
        check_ray_address("bogus")
    check_ray_address("auto")  # left to Ray
