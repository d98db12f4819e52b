"""`coopsim eval` end to end on real missions: 2 scenarios × 3 seeds × 2 variants with 2 workers, killed
mid-way and resumed (only the missing runs run), and the same batch on a local Ray instance."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coopsim import cli

ROOT = Path(__file__).resolve().parents[1]
#: metric columns that depend only on the seed (not on wall time or scheduling)
DETERMINISTIC = ("victims_found", "false_reports", "collisions", "path_length_ground_m", "path_length_air_m")

CONFIG = f"""
title = "e2e"
scenarios = ["{ROOT / "scenarios" / "earthquake.toml"}", "{ROOT / "scenarios" / "indoor_lab.toml"}"]
seeds = "0-2"
time_limit_s = 6
[variants.topological]
policy = "topological"
[variants.random_walk]
policy = "random_walk"
"""


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "results.csv").open() as f:
        return list(csv.DictReader(f))


def _key(rows):
    return {r["run_id"]: tuple(r[m] for m in DETERMINISTIC) for r in rows}


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cfg") / "e2e.toml"
    p.write_text(CONFIG)
    return p


@pytest.fixture(scope="module")
def process_batch(config, tmp_path_factory):
    out = tmp_path_factory.mktemp("proc")
    status = cli.main(["eval", str(config), "--workers", "2", "--out", str(out), "--no-progress"])
    return status, out


@pytest.mark.slow
def test_batch_with_two_workers_writes_table_summary_and_plots(process_batch):
    status, out = process_batch
    assert status == 0
    rows = _rows(out)
    assert len(rows) == 12 and len({r["run_id"] for r in rows}) == 12
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows if r["error"]]
    assert {r["variant"] for r in rows} == {"topological", "random_walk"}
    for r in rows:
        assert float(r["sim_time_s"]) == pytest.approx(6.0, abs=0.2)
        assert float(r["path_length_ground_m"]) > 0.5  # every ground robot moved
        if int(r["victims_found"]):
            assert float(r["time_to_last_s"]) >= float(r["time_to_first_s"])
    text = (out / "summary.md").read_text()
    assert "## earthquake" in text and "## indoor_lab" in text
    assert "| topological | 3 |" in text and "| random_walk | 3 |" in text
    assert "±" in text  # 95 % intervals over the 3 seeds
    for m in ("victims_found", "path_length_ground_m", "real_time_factor"):
        png = out / f"plot_{m}.png"
        assert png.is_file() and png.stat().st_size > 2000


@pytest.mark.slow
def test_killed_mid_way_then_rerun_completes_only_the_missing_runs(config, process_batch, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "coopsim", "-q", "eval", str(config), "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(
        cmd + ["--no-progress"], start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 120
        n = 0
        while time.monotonic() < deadline and proc.poll() is None:
            n = len(_rows(out)) if (out / "results.csv").is_file() else 0
            if n >= 3:
                break
            time.sleep(0.2)
        assert proc.poll() is None and 3 <= n < 12, f"batch not mid-way ({n} rows)"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the batch and its worker processes
        proc.wait()
    before = _rows(out)
    done = {r["run_id"] for r in before if r["status"] == "ok"}
    assert 3 <= len(done) < 12
    assert cli.main(["eval", str(config), "--workers", "2", "--out", str(out), "--no-progress"]) == 0
    after = _rows(out)
    # the finished rows are untouched, each missing run ran once, nothing finished ran again
    assert after[: len(before)] == before
    assert len(after) == 12 and len({r["run_id"] for r in after}) == 12
    # and the resumed table holds the same numbers as the uninterrupted batch
    assert _key(after) == _key(_rows(process_batch[1]))


@pytest.mark.slow
def test_same_batch_on_a_local_ray_instance(config, process_batch, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    args = ["eval", str(config), "--backend", "ray", "--workers", "2", "--out", str(out), "--no-progress"]
    assert cli.main(args) == 0
    rows = _rows(out)
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows)
    assert _key(rows) == _key(_rows(process_batch[1]))
