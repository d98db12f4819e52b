"""Benchmarks of the topological core: localization (ch. 3) and navigation (ch. 4).

    python benchmarks/bench_topo.py [--quick]

1. ``forward_backward`` vs hmmlearn's log implementation (``implementation="log"``, compiled C++)
   on the same log_b, A, pi: time ratio (hmmlearn / ours, > 1 = we are faster) and the max
   |posterior difference|, for N in {10, 100, 500} and T in {100, 10 000}; random A with ~30 % of the
   transitions blocked (a_ij = 0), plus one case with extreme emissions (|log b| ~ 1000).
2. ``Localizer.update`` cost in us/step vs the number of states N (8 observed features).
3. ``best_sequence`` (max-product DP, O(Delta N^2)) vs ``best_sequence_bruteforce`` (the
   enumeration, O(N^Delta)): speed-up at N = 8, Delta = 6 (and smaller cases).
4. DP time at N = 1000, Delta = 20.

Targets (issue 4): forward_backward no slower than hmmlearn for N >= 100; DP >= 1000x faster than the
enumeration at N = 8, Delta = 6; DP at N = 1000, Delta = 20 under 1 s.  Timings are the best of a few
repeats (the machine is shared); ratios are measured in the same process.  BLAS runs single-threaded
(threadpoolctl) like hmmlearn's C++ loops: a per-step matrix-vector product gains nothing from
threads, and on a loaded 2-core machine a 2-thread OpenBLAS gemv at N = 1000 took 20x longer.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

import numpy as np
from hmmlearn.base import BaseHMM
from threadpoolctl import threadpool_limits

from coopsim.topo import (
    Localizer,
    LocalizerConfig,
    TopologicalMap,
    best_sequence,
    best_sequence_bruteforce,
    forward_backward,
)


class _LogEmissionHMM(BaseHMM):
    """hmmlearn HMM whose 'observations' are the precomputed log emissions log b_t (rows of X)."""

    def _compute_log_likelihood(self, X: np.ndarray) -> np.ndarray:
        return X

    def _init(self, X: np.ndarray, lengths: object = None) -> None:  # never fitted
        pass

    def _check(self) -> None:
        pass


def hmmlearn_posteriors(log_b: np.ndarray, A: np.ndarray, pi: np.ndarray) -> tuple[np.ndarray, float]:
    h = _LogEmissionHMM(n_components=A.shape[0], implementation="log")
    h.startprob_ = pi
    h.transmat_ = A
    ll, post = h.score_samples(log_b)
    return post, ll


def best_time(repeats: int, fn: Callable[..., object], *args: object) -> tuple[float, object]:
    """Best wall time of ``fn(*args)`` over ``repeats`` calls, and its result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def random_model(
    rng: np.random.Generator, N: int, T: int, scale: float = 5.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = rng.random((N, N)) * (rng.random((N, N)) > 0.3)
    A[np.arange(N), np.arange(N)] += 0.05
    A /= A.sum(1, keepdims=True)
    pi = rng.random(N)
    pi /= pi.sum()
    return rng.normal(size=(T, N)) * scale, A, pi


def bench_forward_backward(quick: bool) -> list[tuple]:
    rng = np.random.default_rng(0)
    cases = [(N, T, 5.0) for N in (10, 100, 500) for T in (100, 10_000)] + [(100, 10_000, 1000.0)]
    if quick:
        cases = [c for c in cases if c[0] * c[0] * c[1] <= 100 * 100 * 10_000]
    rows = []
    print("\n1. forward_backward vs hmmlearn (log implementation), same log_b")
    head = f"{'N':>5}{'T':>8}{'|log b|':>9}{'ours s':>10}{'hmmlearn s':>12}{'ratio':>8}{'max|dpost|':>12}"
    print(head + f"{'|dll|':>10}")
    for N, T, scale in cases:
        log_b, A, pi = random_model(rng, N, T, scale)
        big = N * N * T > 100 * 100 * 10_000
        t_ours, (gamma, ll) = best_time(1 if big else 3, forward_backward, log_b, A, pi)
        t_ref, (post, ll_ref) = best_time(1 if big else 3, hmmlearn_posteriors, log_b, A, pi)
        d = float(np.max(np.abs(gamma - post)))
        rows.append((N, T, scale, t_ours, t_ref, t_ref / t_ours, d))
        print(
            f"{N:>5}{T:>8}{scale:>9g}{t_ours:>10.4f}{t_ref:>12.4f}{t_ref / t_ours:>8.2f}{d:>12.1e}"
            f"{abs(ll - ll_ref):>10.1e}",
            flush=True,
        )
    return rows


def bench_localizer(quick: bool) -> None:
    rng = np.random.default_rng(1)
    D = 8
    print("\n2. Localizer.update (window T = 20, D = 8 features, 3 of them missing every 4th step)")
    print(f"{'N':>6}{'us/step':>10}")
    for N in (10, 100, 500) if quick else (10, 100, 500, 1000):
        m = TopologicalMap([f"f{k}" for k in range(D)])
        for _ in range(N):
            m.add_state(rng.normal(size=D) * 3, np.eye(D))
        m.set_links("r", m.initial_links())
        X = rng.normal(size=(400, D)) * 3
        X[::4, :3] = np.nan
        loc = Localizer(m, "r", config=LocalizerConfig(T=20))
        for x in X[:40]:  # warm the per-pattern caches
            loc.update(x)

        def run(loc: Localizer = loc, X: np.ndarray = X) -> None:
            for x in X[40:]:
                loc.update(x)

        t, _ = best_time(3, run)
        print(f"{N:>6}{t / (len(X) - 40) * 1e6:>10.1f}", flush=True)


def bench_navigation() -> tuple[float, float]:
    rng = np.random.default_rng(2)
    print("\n3. best_sequence (DP) vs best_sequence_bruteforce (enumeration)")
    print(f"{'N':>4}{'Delta':>7}{'DP s':>12}{'enum s':>10}{'speed-up':>11}{'same prob':>11}")
    speedup = np.nan
    for N, Delta in ((4, 4), (6, 5), (8, 6)):
        A = rng.random((N, N)) * (rng.random((N, N)) > 0.3)
        A[np.arange(N), np.arange(N)] += 0.01
        A /= A.sum(1, keepdims=True)
        w = rng.random(N)
        t_dp, (s_dp, p_dp) = best_time(20, best_sequence, A, w, 0, N - 1, Delta)
        t_bf, (s_bf, p_bf) = best_time(1, best_sequence_bruteforce, A, w, 0, N - 1, Delta)
        same = abs(p_dp - p_bf) <= 1e-12 * max(p_bf, 1e-300)
        speedup = t_bf / t_dp
        print(
            f"{N:>4}{Delta:>7}{t_dp:>12.6f}{t_bf:>10.4f}{speedup:>11.0f}{'yes' if same else 'NO':>11}",
            flush=True,
        )
    N, Delta = 1000, 20
    A = rng.random((N, N))
    A /= A.sum(1, keepdims=True)
    w = rng.random(N)
    t_big, _ = best_time(3, best_sequence, A, w, 0, N - 1, Delta)
    print(f"\n4. DP at N = {N}, Delta = {Delta}: {t_big:.3f} s")
    return speedup, t_big


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip the cases where hmmlearn takes > 10 s")
    args = ap.parse_args(argv)
    with threadpool_limits(limits=1):
        rows = bench_forward_backward(args.quick)
        bench_localizer(args.quick)
        speedup, t_big = bench_navigation()
    slow = [r for r in rows if r[0] >= 100 and r[5] < 1.0]
    worst = max(r[6] for r in rows)
    print("\ntargets:")
    print(
        f"  forward_backward >= hmmlearn speed for N >= 100: {'met' if not slow else 'NOT met'}"
        f" (min ratio {min(r[5] for r in rows if r[0] >= 100):.2f})"
    )
    print(f"  max |d posterior| over all cases: {worst:.1e} ({'<=' if worst <= 1e-8 else '>'} 1e-8)")
    print(
        f"  DP vs enumeration at N = 8, Delta = 6: {speedup:.0f}x ({'met' if speedup >= 1000 else 'NOT met'})"
    )
    print(f"  DP at N = 1000, Delta = 20: {t_big:.3f} s ({'met' if t_big < 1 else 'NOT met'})")
    return 0 if not slow and worst <= 1e-8 and speedup >= 1000 and t_big < 1 else 1


if __name__ == "__main__":
    sys.exit(main())
