"""CPU time of a mission's end-of-run work: the metrics, the report with its plots, the recording's
deterministic re-encoding.

    python benchmarks/bench_report.py [--minutes 5] [--scenario earthquake] [--seed 0]

Runs the mission (recording on, no early stop), then times in this process (CPU time of this thread,
``time.thread_time``; the re-encoding with ``time.process_time``, the SDK writes on its own threads):
``collect_metrics`` and ``write_report`` with the BLAS library's default threads and with one thread
(twice each, alternating; ``matplotlib.figure`` is imported before, to time each plot, so only the
first drawing's set-up falls in the first call, where the mission's report also pays the import),
the map measures alone (``coopsim.eval.map_measures.map_measures``, the part of the metrics that reads
every stored observation) and each plot's drawing and encoding (``Figure.savefig``), the
row-assigning map measures against :func:`coopsim.eval.map_measures.map_part_plain` with the rows
grouped by ``np.unique(axis=0)`` (the computation before the reuse and ``unique_rows``), alternating,
and ``coopsim.record_canon.canonicalize`` on a copy of the recording.
docs/mission.md ("Long missions", Report) cites it.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--scenario", default="earthquake")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from coopsim.eval.map_measures import map_measures
    from coopsim.mission import MissionOptions, _Mission
    from coopsim.mission_report import collect_metrics, write_report
    from coopsim.record_canon import canonicalize
    from coopsim.scenario import load, override

    tmp = Path(tempfile.mkdtemp(prefix="bench_report_"))
    try:
        sc = override(load(args.scenario), {"mission.time_limit_s": 60.0 * args.minutes})
        rec = tmp / "run.rrd"
        opts = MissionOptions(seed=args.seed, record=rec, out_dir=tmp / "report", stop_when_reached=False)
        run = _Mission(sc, opts)
        run.loop()
        run.close()
        n_obs = run.server.store.count_observations() if run.server is not None else 0
        n_states = run.server.map.n_states if run.server is not None and run.server.map is not None else 0
        print(
            f"{args.scenario} seed {args.seed}, {args.minutes:g} simulated minutes "
            f"({n_obs} stored observations, {n_states} states)"
        )
        from matplotlib.figure import Figure

        savefig, drawn = Figure.savefig, []

        def timed_savefig(fig, fname, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
            c = time.thread_time()
            out = savefig(fig, fname, *a, **kw)
            drawn.append(f"{Path(str(fname)).name} {time.thread_time() - c:.3f}")
            return out

        for limit in (None, 1, None, 1):
            drawn.clear()
            with threadpool_limits(limits=limit, user_api="blas"):
                c0 = time.thread_time()
                m = collect_metrics(run)
                c1 = time.thread_time()
                Figure.savefig = timed_savefig
                try:
                    write_report(run, m, tmp / "report")
                finally:
                    Figure.savefig = savefig
                c2 = time.thread_time()
            label = "default BLAS threads" if limit is None else "one BLAS thread     "
            print(
                f"  {label}: metrics {c1 - c0:.3f} s, report with plots {c2 - c1:.3f} s CPU "
                f"(savefig: {', '.join(drawn)})"
            )
        with threadpool_limits(limits=1, user_api="blas"):
            cpu = []
            for _ in range(3):
                c0 = time.thread_time()
                map_measures(run)
                cpu.append(time.thread_time() - c0)
        print(f"  map measures alone (one BLAS thread): {min(cpu):.3f} s CPU (best of 3)")
        # the row-assigning map measures against the plain computation as it ran before (every
        # assignment from scratch, rows grouped by np.unique(axis=0)), alternating, in this process
        import numpy as np

        import coopsim.topo.map as topo_map
        from coopsim.eval.map_measures import _map_part, map_part_plain

        def np_unique_rows(mask):  # noqa: ANN001, ANN202 - the grouping before unique_rows
            u, inv = np.unique(mask, axis=0, return_inverse=True)
            return u, inv.reshape(-1)

        places = [p.polygon for p in run.sc.places]
        now, plain = [], []
        grouping = topo_map.unique_rows
        with threadpool_limits(limits=1, user_api="blas"):
            for _ in range(3):
                c0 = time.thread_time()
                _map_part(run, places)
                now.append(time.thread_time() - c0)
                topo_map.unique_rows = np_unique_rows
                try:
                    c0 = time.thread_time()
                    map_part_plain(run)
                    plain.append(time.thread_time() - c0)
                finally:
                    topo_map.unique_rows = grouping
        print(
            f"  row-assigning map measures: {min(now):.3f} s CPU, the plain computation with "
            f"np.unique(axis=0) (as before) {min(plain):.3f} s (best of 3, alternating): "
            f"x{min(plain) / min(now):.1f}"
        )
        copy = tmp / "copy.rrd"
        shutil.copy(rec, copy)
        p0 = time.process_time()
        canonicalize(copy)
        print(
            f"  re-encoding the recording ({rec.stat().st_size / 2**20:.1f} MB): "
            f"{time.process_time() - p0:.2f} s CPU"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
