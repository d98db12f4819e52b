"""CPU time of the EM's typical BLAS product with the BLAS library's default threads and with one thread.

    python benchmarks/bench_blas_threads.py [--rows 2000] [--states 15] [--dims 18] [--repeat 50]

The M-step's second moments are one product W^T P of the responsibilities W (rows x states) and the
rows' pairwise products P (rows x d(d+1)/2); the E-step's whitened residuals another of the same size.
OpenBLAS splits such products over its threads; on a busy machine (the mission's other work, other
processes) the threads wait for each other and the product costs far more CPU than on one thread.
Prints CPU time (this thread, ``time.thread_time``) and wall time per product, default threads and
one thread (threadpoolctl), and their ratio. docs/mapping.md cites this (``blas_threads``)."""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits


def per_product(W: np.ndarray, P: np.ndarray, repeat: int) -> tuple[float, float]:
    """(CPU s, wall s) per W^T P."""
    W.T @ P  # warm-up
    c, w = time.thread_time(), time.perf_counter()
    for _ in range(repeat):
        W.T @ P
    return (time.thread_time() - c) / repeat, (time.perf_counter() - w) / repeat


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", type=int, default=2000)
    ap.add_argument("--states", type=int, default=15)
    ap.add_argument("--dims", type=int, default=18)
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    W = rng.random((args.rows, args.states))
    P = rng.random((args.rows, args.dims * (args.dims + 1) // 2))
    libs = ", ".join(f"{i['internal_api']} {i['num_threads']} threads" for i in threadpool_info())
    print(f"W^T P: ({args.rows} x {args.states})^T ({args.rows} x {P.shape[1]}); BLAS: {libs}")
    default = per_product(W, P, args.repeat)
    with threadpool_limits(limits=1, user_api="blas"):
        one = per_product(W, P, args.repeat)
    print(f"  default threads: {1e3 * default[0]:.2f} ms CPU, {1e3 * default[1]:.2f} ms wall")
    print(f"  one thread:      {1e3 * one[0]:.2f} ms CPU, {1e3 * one[1]:.2f} ms wall")
    print(f"  CPU ratio default / one thread: {default[0] / max(one[0], 1e-12):.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
