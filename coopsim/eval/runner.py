"""Batches of runs: scenarios × seeds × variants, in worker processes or on a Ray cluster (DESIGN.md §9).

Results stream to ``<out>/results.csv``, one row per finished run, appended and fsync'ed as each run
ends, so a crash loses nothing finished and a re-run skips what is done (rows with ``status = ok``).
Workers open their own PyBullet clients and transport sessions: runs are started with the ``spawn``
method and nothing but the :class:`RunSpec` crosses the process boundary.
"""

from __future__ import annotations

import csv
import importlib
import io
import json
import logging
import os
import socket
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from tqdm import tqdm

from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)

RESULTS_FILE = "results.csv"
#: identifying columns of a row; the metric columns follow (see coopsim.eval.METRICS)
ID_COLUMNS = ("run_id", "scenario", "variant", "seed", "status", "error", "wall_s")


class EvalError(CoopsimError):
    """Bad evaluation config or arguments."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch. ``overrides`` are keyword options of :func:`coopsim.mission.run_mission`."""

    scenario: str
    seed: int
    variant: str
    overrides: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)

    @property
    def run_id(self) -> str:
        return f"{Path(self.scenario).stem}|{self.variant}|{self.seed}"


def plan_runs(
    scenarios: Iterable[str], seeds: Iterable[int], variants: dict[str, dict[str, Any]]
) -> list[RunSpec]:
    """Every (scenario, variant, seed), in a stable order; raises on duplicate run ids."""
    specs = [
        RunSpec(str(sc), int(seed), name, dict(ov))
        for sc in scenarios
        for name, ov in variants.items()
        for seed in seeds
    ]
    ids = [s.run_id for s in specs]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise EvalError(f"duplicate runs in the batch: {', '.join(dup)} (two scenarios with one file name?)")
    return specs


# --------------------------------------------------------------------------------------- results file


def read_results(path: Path) -> list[dict[str, str]]:
    """Rows of a results file; a torn last line (a crash mid-write) is dropped and the file mended."""
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    if not text:
        return []
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        log.warning("%s: dropping a torn last line (a run was interrupted while writing)", path)
        lines = lines[:-1]
        path.write_text("".join(lines), encoding="utf-8")
    reader = csv.DictReader(io.StringIO("".join(lines)))
    if reader.fieldnames is None or list(reader.fieldnames[: len(ID_COLUMNS)]) != list(ID_COLUMNS):
        raise EvalError(f"{path}: not a coopsim results table (header {reader.fieldnames})")
    return list(reader)


def final_rows(rows: Iterable[dict[str, str]]) -> list[dict[str, str]]:
    """One row per run id: its ``ok`` row if it has one (a failed run retried later), else its last row;
    in first-seen order."""
    out: dict[str, dict[str, str]] = {}
    for r in rows:
        rid = r["run_id"]
        if rid not in out or out[rid].get("status") != "ok":
            out[rid] = r
    return list(out.values())


class ResultsWriter:
    """Appends rows to the results CSV, durably (flush + fsync per row)."""

    def __init__(self, path: Path, metric_columns: Iterable[str]):
        self.path = path
        self.columns = list(ID_COLUMNS) + [c for c in metric_columns if c not in ID_COLUMNS]
        exists = path.is_file() and path.stat().st_size > 0
        if exists:
            with path.open(encoding="utf-8") as f:
                header = next(csv.reader(f), [])
            if header != self.columns:
                raise EvalError(
                    f"{path}: its columns differ from this coopsim's ({len(header)} vs {len(self.columns)}); "
                    "use another --out folder"
                )
        self._f = path.open("a", encoding="utf-8", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=self.columns, extrasaction="ignore")
        if not exists:
            self._w.writeheader()
            self._sync()

    def _sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow({k: _cell(row.get(k)) for k in self.columns})
        self._sync()

    def close(self) -> None:
        self._f.close()


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return str(v)


# --------------------------------------------------------------------------------------------- running


def resolve(target: str) -> Callable[[RunSpec], dict[str, Any]]:
    """``"package.module:function"`` → the function (the worker imports it by name)."""
    mod, _, fn = target.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as exc:
        raise EvalError(f"cannot find run function {target!r}: {exc}") from None


def execute(spec: RunSpec, target: str) -> dict[str, Any]:
    """Run one spec in this process and return its row (never raises: errors become ``status=error``)."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {
        "run_id": spec.run_id,
        "scenario": spec.scenario,
        "variant": spec.variant,
        "seed": spec.seed,
    }
    try:
        metrics = resolve(target)(spec)
        row.update(metrics)
        row["status"] = "ok"
    except Exception as exc:  # a failed run is a result, not a crash of the batch
        row["status"] = "error"
        row["error"] = f"{type(exc).__name__}: {exc}"
        log.debug("run %s failed:\n%s", spec.run_id, traceback.format_exc())
    row["wall_s"] = time.perf_counter() - t0
    return row


def _run_processes(specs: list[RunSpec], target: str, workers: int) -> Iterator[dict[str, Any]]:
    if workers <= 1:
        for s in specs:
            yield execute(s, target)
        return
    # at most `workers` runs are submitted at a time, so that on Ctrl-C or an error nothing is queued
    # behind the running ones (the pool would start a queued run before stopping); a re-run does the rest
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))
    todo = iter(specs)
    pending: set[Future] = set()
    stopped = True  # until the loop ends normally: an interrupt or an error stops the workers at once
    try:
        while True:
            for s in todo:
                pending.add(pool.submit(execute, s, target))
                if len(pending) >= workers:
                    break
            if not pending:
                break
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
        stopped = False
    except BrokenProcessPool:
        raise EvalError(
            "a worker process died (killed, or out of memory); the finished runs are saved — run the same "
            "command again to do the rest"
        ) from None
    finally:
        _shutdown(pool, stopped)


def _shutdown(pool: ProcessPoolExecutor, stopped: bool) -> None:
    """Shut the pool down; when ``stopped`` (Ctrl-C, an error) without waiting for the running runs:
    their workers are terminated (a worker that took the SIGINT between two runs, or is busy in C code,
    can otherwise hold ``shutdown(wait=True)`` for as long as its run lasts)."""
    if not stopped:
        pool.shutdown(wait=True, cancel_futures=True)
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())  # the pool's worker processes
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5.0)


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast on a Ray address nobody answers at (``ray.init`` retries for minutes).

    ``host:port`` and ``ray://host:port`` are probed with a TCP connect; ``auto``/``local`` are left to Ray.
    """
    if address in ("auto", "local"):
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise EvalError(f"--address {address!r}: expected HOST:PORT, ray://HOST:PORT, auto or local")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise EvalError(f"--address {address!r}: no Ray cluster answering ({exc})") from None


def _run_ray(
    specs: list[RunSpec], target: str, workers: int, address: str | None
) -> Iterator[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise EvalError("--backend ray needs the optional extra: pip install 'coopsim[ray]'") from None
    if address and not ray.is_initialized():
        check_ray_address(address)
    started = False
    pending: list = []
    if not ray.is_initialized():
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
        )
        started = True
    try:
        remote = ray.remote(num_cpus=1)(execute)
        pending = [remote.remote(s, target) for s in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)
    finally:
        for ref in pending:  # interrupted: drop what has not finished (a re-run does it)
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def run_batch(
    specs: list[RunSpec],
    out_dir: Path,
    *,
    target: str = "coopsim.eval.runs:run_spec",
    metric_columns: Iterable[str] = (),
    workers: int = 2,
    backend: str = "process",
    address: str | None = None,
    progress: bool = True,
) -> list[dict[str, str]]:
    """Run what is not done yet of ``specs``; returns every row of the results table afterwards."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / RESULTS_FILE
    done = {r["run_id"] for r in read_results(path) if r.get("status") == "ok"}
    todo = [s for s in specs if s.run_id not in done]
    log.info(
        "%d runs in the batch, %d done already, %d to run", len(specs), len(specs) - len(todo), len(todo)
    )
    if backend not in ("process", "ray"):
        raise EvalError(f"unknown backend {backend!r}; expected 'process' or 'ray'")
    writer = ResultsWriter(path, metric_columns)
    try:
        rows = (
            _run_ray(todo, target, workers, address)
            if backend == "ray"
            else _run_processes(todo, target, workers)
        )
        with tqdm(total=len(todo), desc="runs", unit="run", disable=not progress) as bar:
            for row in rows:
                writer.write(row)
                bar.update(1)
                bar.set_postfix_str(f"last {row['run_id']} {row['status']} in {row['wall_s']:.0f} s")
                if row["status"] != "ok":
                    log.warning("run %s failed: %s", row["run_id"], row.get("error"))
    finally:
        writer.close()
    return read_results(path)
