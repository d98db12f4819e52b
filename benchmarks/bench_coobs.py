"""The server's co-observation join (``coopsim.server.coobs``): the compiled outward walk in time
against the k-d tree join it replaced as the default and the per-row NumPy loop before that (the
tests' oracle), on the same rows, in one process, as ratios of CPU time.

Layouts of the two robots' buffered rows (``--n`` rows each, times uniform over the buffer's span,
radius 8 m, ``coobs_dt_s`` = inf as in the default server):

* ``together``: both robots within a few metres the whole time (the blimp following the ATRV-Jr late
  in a long mission): every pair is a candidate;
* ``apart``: 100 m apart (no pair);
* ``half``: the blimp near the ATRV-Jr for half of its rows.

    python benchmarks/bench_coobs.py [--n 1000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from coopsim.server.coobs import coobs_partners_kdtree, coobs_partners_walk  # noqa: E402


def _loop(ta, xa, tb, xb, dt_s, r2):  # noqa: ANN001, ANN202 - the tests' oracle, imported lazily
    from test_server_mapping import _coobs_partners_loop

    return _coobs_partners_loop(ta, xa, tb, xb, dt_s, r2)


def layouts(n: int, seed: int = 0) -> dict[str, tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    ta, tb = np.sort(rng.uniform(0, 1000, n)), np.sort(rng.uniform(0, 1000, n))
    xa, xb = rng.normal(0, 2, (n, 2)), rng.normal(0, 2, (n, 2))
    half = np.where(rng.random((n, 1)) < 0.5, xb, xb + 100.0)
    return {"together": (ta, xa, tb, xb), "apart": (ta, xa, tb, xb + 100.0), "half": (ta, xa, tb, half)}


def cpu_per_call(fn, args, repeat: int) -> tuple[float, list[int]]:  # noqa: ANN001
    out = fn(*args)  # warm-up (the walk's compilation is cached on disk)
    c0 = time.process_time()
    for _ in range(repeat):
        fn(*args)
    return (time.process_time() - c0) / repeat, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000, help="rows per robot")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    r2, dt = 8.0**2, math.inf
    print(f"co-observation join, {a.n} x {a.n} rows, CPU ms per call (ratio to the walk)")
    print(f"{'layout':10s} {'walk':>9s} {'k-d tree':>16s} {'loop':>16s}  same partners")
    for name, (ta, xa, tb, xb) in layouts(a.n).items():
        args = (ta, xa, tb, xb, dt, r2)
        w, pw = cpu_per_call(coobs_partners_walk, args, a.repeat)
        k, pk = cpu_per_call(coobs_partners_kdtree, args, a.repeat)
        lp, pl = cpu_per_call(_loop, args, 1)
        same = pw == pk == pl
        kd, lo = f"{1e3 * k:9.2f} ({k / w:5.1f}x)", f"{1e3 * lp:9.2f} ({lp / w:5.1f}x)"
        print(f"{name:10s} {1e3 * w:9.2f} {kd} {lo}  {same}")
        if not same:
            print("  MISMATCH", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
