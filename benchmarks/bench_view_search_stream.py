"""CPU per map update and states of the dynamic EM over a long stream, default vs the per-view search.

    python benchmarks/bench_view_search_stream.py [--passes 8] [--out docs/results/view_search_stream.json]

The stream: the rows of tests/data/earthquake_seed2_rows.npz (one earthquake mission, 1 200 rows of the
ATRV-Jr and the blimp) in time order, replayed ``--passes`` times with a little noise (5 % of each
feature's spread: a static site revisited), fed to ``DynamicEM.partial_fit`` in batches of 30 rows with
the server's buffer (2 000 rows) and ``em_max_work`` (400 000), warm-started from a fit on the first 60
rows. For each variant (``default``: the server's EM; ``view``: ``view_search`` + ``view_weights``)
it prints the mean CPU time per update (``time.process_time``, one process, one BLAS thread) and the
number of states at the end of each pass: the cost per update should stay flat and the states
plateau. docs/mapping.md "Per-view structure search" cites this."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from coopsim.topo.dynamic_em import DynamicEM

ROWS = Path(__file__).resolve().parents[1] / "tests" / "data" / "earthquake_seed2_rows.npz"
VARIANTS = {"default": {}, "view": {"view_search": True, "view_weights": True}}


def stream(passes: int, seed: int = 0) -> dict[str, dict[str, list]]:
    with np.load(ROWS) as f:
        X0 = f["X"][np.argsort(f["t"], kind="stable")]
    rng = np.random.default_rng(seed)
    sd = np.nanstd(X0, axis=0)
    X = np.vstack([X0 + rng.normal(scale=0.05, size=X0.shape) * sd for _ in range(passes)])
    out: dict[str, dict[str, list]] = {}
    with threadpool_limits(1):
        for name, params in VARIANTS.items():
            em = DynamicEM(
                random_state=np.random.default_rng(seed), buffer_size=2000, partial_max_work=400_000, **params
            )
            em.fit(X[:60])
            cpu, states = [], []
            for a in range(60, len(X), 30):
                t0 = time.process_time()
                em.partial_fit(X[a : a + 30])
                cpu.append(time.process_time() - t0)
                states.append(em.n_states_)
            k = len(cpu) // passes
            out[name] = {
                "cpu_ms_per_update_by_pass": [
                    round(1e3 * float(np.mean(cpu[i * k : (i + 1) * k])), 1) for i in range(passes)
                ],
                "states_end_of_pass": [int(states[min((i + 1) * k, len(states)) - 1]) for i in range(passes)],
            }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=8)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.passes < 1:
        ap.error("--passes must be >= 1")
    res = stream(args.passes)
    for name, r in res.items():
        print(name, json.dumps(r))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"passes": args.passes, **res}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
