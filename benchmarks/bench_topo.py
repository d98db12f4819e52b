"""Benchmarks of the topological core: localization (ch. 3) and navigation (ch. 4).

    python benchmarks/bench_topo.py [--quick] [--only-navigation] [--map MAP --robot R --kind K]

1. ``forward_backward`` vs both hmmlearn implementations (``implementation="log"`` and
   ``"scaling"``, compiled C++) on the same log_b, A, pi: CPU-time ratios (hmmlearn / ours, > 1 = we
   are faster) and the max |posterior difference| to each, for N in {10, 100, 500} and
   T in {100, 10 000}; random A with ~30 % of the transitions blocked (a_ij = 0), plus cases with
   extreme emissions (|log b| ~ 1000), where hmmlearn's scaling posteriors are NaN. At small N ours
   runs the compiled kernels of ``coopsim.topo._kernels`` (issue 14: at N = 10, T = 1e4 at least as
   fast as hmmlearn's scaling implementation, equal to 1e-9).
2. ``Localizer.update`` cost in us/step vs the number of states N (8 observed features).
3. ``best_sequence`` (max-product DP, O(Delta N^2)) vs ``best_sequence_bruteforce`` (the
   enumeration, O(N^Delta)): speed-up at N = 8, Delta = 6 (and smaller cases).
4. DP time at N = 1000, Delta = 20.
5. ``Navigator`` on experienced links vs N (issue 11.2): states on a square grid, the kind's counts on
   grid neighbours, learned A with the (3.4) prior everywhere; time of ``plan`` (mask + renormalise +
   variable-Delta DP, L = 20) and of ``frontier_detail``, the plan's distinct states, and the raw-A
   plan (the old planner) for comparison.
6. With ``--map``: every ordered pair of states of a saved map planned by the old planner (raw A of
   the robot's links) and by the ``Navigator`` (experienced transitions of its kind): share of
   one-hop plans, mean distinct states, share unreachable, and the old plans' transitions that the
   kind never made (count < min_count).

Targets (issue 4): forward_backward no slower than hmmlearn for N >= 100; DP >= 1000x faster than the
enumeration at N = 8, Delta = 6; DP at N = 1000, Delta = 20 under 1 s.  Timings are the best CPU time
of a few repeats (the machine is shared); ratios are measured in the same process.  BLAS runs single-threaded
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
    Links,
    Localizer,
    LocalizerConfig,
    Navigator,
    NavigatorConfig,
    TopologicalMap,
    best_sequence,
    best_sequence_bruteforce,
    best_sequence_variable,
    collapse,
    forward_backward,
    initial_transition_matrix,
    kind_counts,
)
from coopsim.topo.links import transition_matrix


class _LogEmissionHMM(BaseHMM):
    """hmmlearn HMM whose 'observations' are the precomputed log emissions log b_t (rows of X)."""

    def _compute_log_likelihood(self, X: np.ndarray) -> np.ndarray:
        return X

    def _init(self, X: np.ndarray, lengths: object = None) -> None:  # never fitted
        pass

    def _check(self) -> None:
        pass


def hmmlearn_posteriors(
    log_b: np.ndarray, A: np.ndarray, pi: np.ndarray, implementation: str = "log"
) -> tuple[np.ndarray, float]:
    """hmmlearn's ``score_samples`` ("log": log-space C++ recursions; "scaling": the scaled linear
    ones, which underflow to NaN on extreme emissions)."""
    h = _LogEmissionHMM(n_components=A.shape[0], implementation=implementation)
    h.startprob_ = pi
    h.transmat_ = A
    with np.errstate(all="ignore"):
        ll, post = h.score_samples(log_b)
    return post, ll


def best_time(repeats: int, fn: Callable[..., object], *args: object) -> tuple[float, object]:
    """Best CPU time (this process) of ``fn(*args)`` over ``repeats`` calls, and its result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn(*args)
        best = min(best, time.process_time() - t0)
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
    cases = [(N, T, 5.0) for N in (10, 100, 500) for T in (100, 10_000)] + [
        (10, 10_000, 1000.0),
        (100, 10_000, 1000.0),
    ]
    if quick:
        cases = [c for c in cases if c[0] * c[0] * c[1] <= 100 * 100 * 10_000]
    forward_backward(*random_model(rng, 10, 50))  # load the compiled kernels before timing
    rows = []
    print("\n1. forward_backward vs hmmlearn's log and scaling implementations, same log_b (CPU time)")
    head = f"{'N':>5}{'T':>8}{'|log b|':>9}{'ours s':>10}{'log s':>9}{'ratio':>7}{'max|dp|':>9}"
    print(head + f"{'scaling s':>11}{'ratio':>7}{'max|dp|':>9}{'|dll|':>9}")
    for N, T, scale in cases:
        log_b, A, pi = random_model(rng, N, T, scale)
        big = N * N * T > 100 * 100 * 10_000
        reps = 1 if big else 5
        t_ours, (gamma, ll) = best_time(reps, forward_backward, log_b, A, pi)
        t_log, (post, ll_ref) = best_time(reps, hmmlearn_posteriors, log_b, A, pi, "log")
        t_sc, (post_sc, _) = best_time(reps, hmmlearn_posteriors, log_b, A, pi, "scaling")
        d = float(np.max(np.abs(gamma - post)))
        d_sc = float(np.max(np.abs(gamma - post_sc))) if np.all(np.isfinite(post_sc)) else np.nan
        rows.append((N, T, scale, t_ours, t_log, t_log / t_ours, d, t_sc, t_sc / t_ours, d_sc))
        sc_txt = f"{d_sc:>9.1e}" if np.isfinite(d_sc) else f"{'NaN':>9}"
        print(
            f"{N:>5}{T:>8}{scale:>9g}{t_ours:>10.4f}{t_log:>9.4f}{t_log / t_ours:>7.2f}{d:>9.1e}"
            f"{t_sc:>11.4f}{t_sc / t_ours:>7.2f}{sc_txt}{abs(ll - ll_ref):>9.1e}",
            flush=True,
        )
    print(
        "   ratio = hmmlearn / ours (> 1: ours faster); max|dp| = max |posterior difference|; "
        "NaN: hmmlearn's "
        "scaling posteriors are NaN (underflow) where ours match the log implementation"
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


def grid_map(side: int) -> TopologicalMap:
    """side x side places 3 m apart; the kind "g" made the grid-neighbour transitions (5 each way)."""
    m = TopologicalMap(["x", "y"])
    for r in range(side):
        for c in range(side):
            m.add_state([c * 3.0, r * 3.0], np.eye(2) * 0.3)
    N = side * side
    counts = np.zeros((N, N))
    np.fill_diagonal(counts, 90.0)
    for i in range(N):
        r, c = divmod(i, side)
        if c + 1 < side:
            counts[i, i + 1] = counts[i + 1, i] = 5.0
        if r + 1 < side:
            counts[i, i + side] = counts[i + side, i] = 5.0
    A0 = initial_transition_matrix(m.state_means(), m.init_links.c)
    m.set_links("kind:g", Links(transition_matrix(counts, A0, 10.0), np.full((N, N), np.nan), counts, counts))
    return m


def bench_navigator(quick: bool) -> list[tuple]:
    print("\n5. Navigator.plan over experienced links (L = 20), grid maps, corner to a state 10+10 hops away")
    print(f"{'N':>6}{'plan s':>10}{'frontier s':>12}{'states':>8}{'raw-A plan states':>19}")
    rows = []
    for side in (4, 10, 20) if quick else (4, 10, 20, 32):
        m = grid_map(side)
        N = side * side
        k = min(side - 1, 10)
        goal = k * side + k
        nav = Navigator(m, "g_0", "g", NavigatorConfig(L=20))
        t_plan, (seq, _) = best_time(3, nav.plan, 0, goal)
        t_front, _ = best_time(3, nav.frontier_detail, 0, goal)
        raw, _ = best_sequence_variable(m.links["kind:g"].A, m.recognisability(), 0, goal, 20)
        rows.append((N, t_plan, t_front, len(seq), len(collapse(raw))))
        print(f"{N:>6}{t_plan:>10.4f}{t_front:>12.4f}{len(seq):>8}{len(collapse(raw)):>19}", flush=True)
    return rows


def bench_saved_map(path: str, robot: str, kind: str, L: int, min_count: float) -> None:
    m = TopologicalMap.load(path)
    N = m.n_states
    P = N * (N - 1)
    A_old = m.get_links(robot, kind).A
    w = m.recognisability()
    counts = kind_counts(m, robot, kind)
    print(f"\n6. {path}: {N} states, {P} ordered pairs, robot {robot}, kind {kind}, L = {L}")
    print(f"{'planner':>34}{'one-hop':>9}{'mean states':>13}{'unreachable':>13}{'unexperienced':>15}")
    variants = [("old (raw A)", None, False)]
    variants += [
        (f"Navigator min_count={mc:g}", mc, sym) for mc, sym in ((min_count, False), (min_count, True))
    ]
    variants += [(f"Navigator min_count={mc:g}", mc, False) for mc in (0.25, 1.0) if mc != min_count]
    for name, mc, sym in variants:
        nav = (
            None
            if mc is None
            else Navigator(m, robot, kind, NavigatorConfig(L=L, min_count=mc, symmetric=sym))
        )
        floor = min_count if mc is None else mc
        lengths, one, unreach, unexp, trans = [], 0, 0, 0, 0
        for i in range(N):
            for j in range(N):
                if i == j:
                    continue
                if nav is None:
                    raw, _ = best_sequence_variable(A_old, w, i, j, L)
                    seq = collapse(raw)
                else:
                    ids, _ = nav.plan(m.state_ids[i], m.state_ids[j])
                    seq = [m.index_of(s) for s in ids]
                if not seq:
                    unreach += 1
                    continue
                lengths.append(len(seq))
                one += len(seq) == 2
                for a, b in zip(seq[:-1], seq[1:], strict=True):
                    trans += 1
                    unexp += counts[a, b] < floor
        label = name + (" symmetric" if sym else "")
        if nav is not None and mc == min_count and not sym:
            frontier_stats = _frontier_stats(m, nav)
        mean = f"{np.mean(lengths):.2f}" if lengths else "-"
        print(
            f"{label:>34}{f'{one}/{P - unreach}':>9}{mean:>13}{f'{unreach}/{P}':>13}{f'{unexp}/{trans}':>15}",
            flush=True,
        )
    n, none, other, at_start = frontier_stats
    print(
        f"   frontier (min_count={min_count:g}) for the {n} unreachable pairs: none {none}, "
        f"from another kind's links {other}, from the prior {n - none - other}, "
        f"at the start itself {at_start}"
    )


def _frontier_stats(m: TopologicalMap, nav: Navigator) -> tuple[int, int, int, int]:
    """(unreachable pairs, without a frontier, frontier from another kind, frontier = start)."""
    n = none = other = at_start = 0
    for i in m.state_ids:
        for j in m.state_ids:
            if i == j or nav.plan(i, j)[0]:
                continue
            n += 1
            f = nav.frontier_detail(i, j)
            none += f.state is None
            other += f.source == "other-kind"
            at_start += f.state == i
    return n, none, other, at_start


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip the cases where hmmlearn takes > 10 s")
    ap.add_argument("--only-navigation", action="store_true", help="run parts 3-6 only")
    ap.add_argument("--map", help="a saved map (coopsim run writes map.topomap) for part 6")
    ap.add_argument("--robot", default="atrvjr_0", help="robot id whose plans part 6 evaluates")
    ap.add_argument("--kind", default="atrv_jr", help="that robot's kind")
    ap.add_argument("--L", type=int, default=16, help="variable horizon of part 6")
    ap.add_argument("--min-count", type=float, default=0.5, help="NavigatorConfig.min_count of part 6")
    args = ap.parse_args(argv)
    with threadpool_limits(limits=1):
        if args.only_navigation:
            speedup, t_big = bench_navigation()
            bench_navigator(args.quick)
            if args.map:
                bench_saved_map(args.map, args.robot, args.kind, args.L, args.min_count)
            print(f"\ntargets: DP vs enumeration {speedup:.0f}x (>= 1000), DP N = 1000: {t_big:.3f} s (< 1)")
            return 0 if speedup >= 1000 and t_big < 1 else 1
        rows = bench_forward_backward(args.quick)
        bench_localizer(args.quick)
        speedup, t_big = bench_navigation()
        bench_navigator(args.quick)
        if args.map:
            bench_saved_map(args.map, args.robot, args.kind, args.L, args.min_count)
    slow = [r for r in rows if r[0] >= 100 and r[5] < 1.0]
    worst = max(r[6] for r in rows)
    small = [r for r in rows if r[0] == 10 and r[1] == 10_000 and r[2] == 5.0]
    nan_cases = [r for r in rows if not np.isfinite(r[9])]
    small_ok = bool(small) and small[0][8] >= 1.0 and small[0][9] <= 1e-9
    print("\ntargets:")
    print(
        f"  forward_backward >= hmmlearn (log) speed for N >= 100: {'met' if not slow else 'NOT met'}"
        f" (min ratio {min(r[5] for r in rows if r[0] >= 100):.2f})"
    )
    if small:
        r = small[0]
        print(
            f"  N = 10, T = 1e4 vs hmmlearn scaling: {r[8]:.2f}x, max |d posterior| {r[9]:.1e} "
            f"({'met' if small_ok else 'NOT met'}: >= 1x and <= 1e-9)"
        )
    print(
        f"  cases where hmmlearn scaling is NaN: {len(nan_cases)}, "
        "ours equal to its log implementation there "
        f"to {max((r[6] for r in nan_cases), default=0.0):.1e}"
    )
    print(f"  max |d posterior| over all cases: {worst:.1e} ({'<=' if worst <= 1e-8 else '>'} 1e-8)")
    print(
        f"  DP vs enumeration at N = 8, Delta = 6: {speedup:.0f}x ({'met' if speedup >= 1000 else 'NOT met'})"
    )
    print(f"  DP at N = 1000, Delta = 20: {t_big:.3f} s ({'met' if t_big < 1 else 'NOT met'})")
    ok = not slow and worst <= 1e-8 and speedup >= 1000 and t_big < 1
    return 0 if ok and (small_ok or not small) else 1


if __name__ == "__main__":
    sys.exit(main())
