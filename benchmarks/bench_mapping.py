"""Map building speed and quality: dynamic EM vs scikit-learn's mixtures (DESIGN.md §10, issue 5).

All figures come from one process, on the same data, as ratios:

1. **One EM iteration** on 20 000 x 12 observations with 20 states: our E-step (5.10) + oscillation
   (5.14)-(5.15) + M-step (5.11)-(5.13) (one pass of ``DynamicEM``'s EM loop) vs the body of
   ``GaussianMixture.fit``'s loop (``_e_step`` + ``_m_step``) from the same parameters.  Also our
   iteration on the same data with two missingness patterns (half the rows miss 3 dimensions each).
2. **Full fit**: ``DynamicEM().fit`` (number of states found by itself, started from 2) vs
   ``GaussianMixture(20).fit`` (told the answer) and vs a BIC sweep over k (what one needs without
   knowing it).
3. **Quality** on synthetic places (K places in 6-D, several seeds, three separations): ARI and number
   of states of the dynamic EM vs ``GaussianMixture`` chosen by BIC and ``BayesianGaussianMixture``,
   and the Bayes rule with the true parameters (the best achievable ARI); and on the same rows with
   missing blocks (two robot kinds sharing dims 2-3; only the dynamic EM can fit NaN rows, so it is
   compared with the true-parameter rule).  The entropy-test verdicts (5.16) of all these fits are
   counted: additions undone (new state empty, ambiguous, no BIC gain), states pruned.
4. **Stream**: ``partial_fit`` cost per update (batches of 250) when 10^3, 10^4, 10^5 and 10^6
   observations have gone through it (the stream between checkpoints is fed in large batches); CPU
   time of this process, mean of 40 updates, and per EM iteration.

Targets (issue 5): EM iteration <= 1.5x GaussianMixture's; partial_fit cost flat (<= 1.5x from 10^4
to 10^6).  BLAS runs single-threaded by default (``--threads``) and times are CPU times of this
process (``time.process_time``): the 2-core machine is shared, and wall times there vary with the other
jobs.  With ``--threads`` > 1 CPU time adds up the threads' work.

    python benchmarks/bench_mapping.py [--quick] [--threads 1] [--seeds 5] [--only 1234]
"""

from __future__ import annotations

import argparse
import copy
import time
import warnings
from collections import Counter
from collections.abc import Callable

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.metrics import adjusted_rand_score
from sklearn.mixture import BayesianGaussianMixture, GaussianMixture
from threadpoolctl import threadpool_limits

from coopsim.topo.dynamic_em import DynamicEM
from coopsim.topo.em_core import PatternData, e_step, m_step


def places_params(
    rng: np.random.Generator, K: int, D: int, sep: float = 8.0, shared_sep: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Means (at least ``sep`` apart, uniform in [-6, 6]^D) and random covariances of K places.

    ``shared_sep``: the means are also at least that far apart on dims 2-3 (the block both robot kinds
    of :func:`hide_blocks` observe).
    """
    mus: list[np.ndarray] = []
    while len(mus) < K:
        m = rng.uniform(-6, 6, D)
        if all(np.linalg.norm(m - q) >= sep and np.linalg.norm(m[2:4] - q[2:4]) >= shared_sep for q in mus):
            mus.append(m)
    covs = []
    for _ in range(K):
        A = rng.normal(size=(D, D)) * 0.3
        covs.append(A @ A.T + 0.3 * np.eye(D))
    return np.array(mus), np.array(covs)


def sample(
    rng: np.random.Generator, mus: np.ndarray, covs: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """n observations of the places (equal probabilities) and their labels."""
    y = rng.integers(len(mus), size=n)
    X = np.empty((n, mus.shape[1]))
    for k in range(len(mus)):
        idx = np.flatnonzero(y == k)
        X[idx] = rng.multivariate_normal(mus[k], covs[k], idx.size)
    return X, y


def places(
    rng: np.random.Generator, K: int, D: int, n: int, sep: float = 8.0
) -> tuple[np.ndarray, np.ndarray]:
    """n observations of K random Gaussian places in D dims (see :func:`places_params`)."""
    return sample(rng, *places_params(rng, K, D, sep), n)


def hide_blocks(X: np.ndarray, a: slice, b: slice) -> np.ndarray:
    """Even rows lose block ``a``, odd rows block ``b`` (two robot kinds; the rest is shared)."""
    Xh = X.copy()
    Xh[0::2, a] = np.nan
    Xh[1::2, b] = np.nan
    return Xh


def best_time(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Minimum CPU time of each function over ``repeat`` interleaved rounds (after one warm-up)."""
    for f in fns.values():
        f()
    best = dict.fromkeys(fns, np.inf)
    for _ in range(repeat):
        for k, f in fns.items():
            t = time.process_time()
            f()
            best[k] = min(best[k], time.process_time() - t)
    return best


def bench_iteration(rng: np.random.Generator, n: int, D: int, K: int, repeat: int) -> None:
    X, _ = places(rng, K, D, n, sep=6.0)
    gm = GaussianMixture(K, max_iter=3, random_state=0).fit(X)
    w, mu, R = gm.weights_.copy(), gm.means_.copy(), gm.covariances_.copy()
    reg = np.full(D, 1e-6)
    data = PatternData(X)
    Xh = hide_blocks(X, slice(0, 3), slice(D - 3, D))
    data_h = PatternData(Xh)
    past = [np.full((n, K), 1.0 / K)] * 3

    def ours(d: PatternData) -> Callable[[], object]:
        def run() -> object:
            es = e_step(d, w, mu, R)
            sum(float(np.abs(es.resp - p).sum()) for p in past)  # (5.14)-(5.15)
            return m_step(d, es.resp, mu, R, es.cond, reg)

        return run

    def sklearn_iter() -> object:
        _, log_resp = gm._e_step(X)
        gm._m_step(X, log_resp)
        gm.weights_, gm.means_, gm.covariances_ = w, mu, R  # same parameters every round
        return None

    t = best_time({"sk": sklearn_iter, "ours": ours(data), "ours_nan": ours(data_h)}, repeat)
    print(f"\n[1] one EM iteration, {n} x {D}, {K} states (best of {repeat})")
    print(f"  GaussianMixture _e_step+_m_step   {t['sk'] * 1e3:8.1f} ms")
    print(
        f"  dynamic EM E+oscillation+M        {t['ours'] * 1e3:8.1f} ms   ratio {t['ours'] / t['sk']:.2f}"
        f"  (target <= 1.5)"
    )
    print(
        f"  dynamic EM, 2 missingness patt.   {t['ours_nan'] * 1e3:8.1f} ms   "
        f"ratio {t['ours_nan'] / t['sk']:.2f}"
    )


def bench_full_fit(rng: np.random.Generator, n: int, D: int, K: int, kmax: int) -> None:
    X, y = places(rng, K, D, n, sep=6.0)
    t = time.process_time()
    em = DynamicEM(random_state=0, max_states=2 * K).fit(X)
    t_em = time.process_time() - t
    t = time.process_time()
    gm = GaussianMixture(K, random_state=0).fit(X)
    t_gm = time.process_time() - t
    t = time.process_time()
    sweep = [GaussianMixture(k, random_state=0).fit(X) for k in range(2, kmax + 1, 2)]
    t_bic = time.process_time() - t
    best = min(sweep, key=lambda g: g.bic(X))
    print(f"\n[2] full fit, {n} x {D}, {K} places")
    print(
        f"  dynamic EM (from 2 states)        {t_em:8.2f} s   {em.n_states_} states, "
        f"{em.n_iter_} iterations, "
        f"ARI {adjusted_rand_score(y, em.predict(X)):.3f}"
    )
    print(
        f"  GaussianMixture(k={K}) k known     {t_gm:8.2f} s   "
        f"ARI {adjusted_rand_score(y, gm.predict(X)):.3f}"
        f"   ratio dynamic/GM {t_em / t_gm:.1f}"
    )
    print(
        f"  GaussianMixture BIC k=2..{kmax} step 2 {t_bic:8.2f} s   k={best.n_components}, "
        f"ARI {adjusted_rand_score(y, best.predict(X)):.3f}   ratio dynamic/BIC sweep {t_em / t_bic:.2f}"
    )
    print(f"  entropy test: {verdicts([em])}")


def verdicts(models: list[DynamicEM]) -> str:
    """Entropy-test (5.16) verdicts of fits: additions undone (and why), states pruned (and why)."""
    c: Counter[str] = Counter()
    for em in models:
        for t in em.tests_:
            if t["after_addition"] and (t["empty"] or t["ambiguous"] or t["no_gain"]):
                c["undone"] += 1
                c["undone_empty" if t["empty"] else "undone_amb" if t["ambiguous"] else "undone_bic"] += 1
            elif not t["after_addition"]:
                c["pruned_empty"] += len(t["empty"])
                c["pruned_amb"] += int(bool(t["ambiguous"]) and not t["empty"])
    return (
        f"additions undone {c['undone']} (new state empty {c['undone_empty']}, ambiguous {c['undone_amb']}, "
        f"no BIC gain {c['undone_bic']}); states pruned: empty {c['pruned_empty']}, "
        f"ambiguous {c['pruned_amb']}"
    )


def bench_quality(seeds: int, K: int, n: int, sep: float, shared_sep: float) -> None:
    D = 6
    keys = ("oracle", "dem", "bic", "bgm", "oracle_nan", "dem_nan", "dem_nan5")
    rows: dict[str, list[tuple[float, int]]] = {k: [] for k in keys}
    models = []
    for seed in range(seeds):
        rng = np.random.default_rng(100 + seed)
        mus, covs = places_params(rng, K, D, sep, shared_sep)
        X, y = sample(rng, mus, covs, n)
        Xh = hide_blocks(X, slice(0, 2), slice(4, 6))
        for key, data in (("oracle", X), ("oracle_nan", Xh)):  # Bayes rule with the true parameters
            lab = e_step(PatternData(data), np.full(K, 1 / K), mus, covs, need_cond=False).resp.argmax(axis=1)
            rows[key].append((adjusted_rand_score(y, lab), K))
        em = DynamicEM(random_state=seed).fit(X)
        emh = DynamicEM(random_state=seed).fit(Xh)
        models += [em, emh]
        rows["dem"].append((adjusted_rand_score(y, em.predict(X)), em.n_states_))
        rows["dem_nan"].append((adjusted_rand_score(y, emh.predict(Xh)), emh.n_states_))
        em5 = DynamicEM(random_state=seed, n_init=5).fit(Xh)
        rows["dem_nan5"].append((adjusted_rand_score(y, em5.predict(Xh)), em5.n_states_))
        fits = [GaussianMixture(k, random_state=seed).fit(X) for k in range(1, 2 * K + 1)]
        best = min(fits, key=lambda g: g.bic(X))
        rows["bic"].append((adjusted_rand_score(y, best.predict(X)), best.n_components))
        bgm = BayesianGaussianMixture(n_components=2 * K, random_state=seed, max_iter=500).fit(X)
        lab = bgm.predict(X)
        rows["bgm"].append((adjusted_rand_score(y, lab), len(np.unique(lab))))
    names = {
        "oracle": "true parameters (Bayes rule)",
        "dem": "dynamic EM",
        "bic": "GaussianMixture, BIC k=1..2K",
        "bgm": "BayesianGaussianMixture (2K)",
        "oracle_nan": "missing blocks: true parameters",
        "dem_nan": "missing blocks: dynamic EM",
        "dem_nan5": "missing blocks: dynamic EM, n_init=5",
    }
    print(
        f"\n[3] quality, {K} places in {D}-D (means >= {sep} apart, >= {shared_sep} on dims 2-3), "
        f"{n} observations, {seeds} seeds "
        f"(ARI mean / min; states per seed)"
    )
    for k, v in rows.items():
        a = np.array([r[0] for r in v])
        print(f"  {names[k]:38s} ARI {a.mean():.3f} / {a.min():.3f}   states {[r[1] for r in v]}")
    print(
        "  missing blocks: even rows lack dims 0-1, odd rows dims 4-5 (sklearn cannot fit NaN rows); only "
        "dims 2-3 link the two kinds' rows of a place"
    )
    print(f"  entropy test over the {len(models)} dynamic EM fits: {verdicts(models)}")


def bench_stream(batch: int, checkpoints: list[int], repeat: int) -> None:
    """partial_fit cost per update at growing stream lengths: CPU time of this process (immune to the
    other jobs on a shared machine; BLAS is single-threaded) and wall time, means of ``repeat`` updates
    (the number of EM iterations of an update varies with its addition attempt, so the per-iteration
    cost is printed too)."""
    rng = np.random.default_rng(7)
    K, D = 8, 6
    pool, _ = places(rng, K, D, 200_000)
    em = DynamicEM(random_state=0, buffer_size=5000)
    seen = 0
    # control for the load of the shared machine: the same update of a frozen model at every checkpoint
    ref = DynamicEM(random_state=1, buffer_size=5000).fit(pool[:5000])
    ref_batch = pool[5000 : 5000 + batch]

    def ref_wall() -> float:
        out = []
        for _ in range(5):
            r = copy.deepcopy(ref)
            w = time.perf_counter()
            r.partial_fit(ref_batch)
            out.append(time.perf_counter() - w)
        return float(np.mean(out))

    def feed(count: int) -> None:
        nonlocal seen
        while count > 0:
            m = min(count, 50_000)
            em.partial_fit(pool[rng.integers(len(pool), size=m)])
            seen += m
            count -= m

    print(f"\n[4] partial_fit cost per update (batch {batch}, buffer {em.buffer_size}, {K} places in {D}-D)")
    cpu, per_iter = {}, {}
    for cp in checkpoints:
        feed(cp - seen)
        ts, ws, iters = [], [], []
        for _ in range(repeat):
            b = pool[rng.integers(len(pool), size=batch)]
            t, w = time.process_time(), time.perf_counter()
            em.partial_fit(b)
            ts.append(time.process_time() - t)
            ws.append(time.perf_counter() - w)
            iters.append(max(em.n_iter_, 1))
            seen += batch
        cpu[cp] = float(np.mean(ts))
        wall, refw = float(np.mean(ws)), ref_wall()
        per_iter[cp] = float(np.median(np.array(ts) / np.array(iters)))
        print(
            f"  at {cp:>9d} observations: CPU {cpu[cp] * 1e3:6.1f} ms/update "
            f"(median {np.median(ts) * 1e3:.1f}, "
            f"wall {wall * 1e3:.1f}, fixed reference update wall {refw * 1e3:.1f}), "
            f"{np.mean(iters):.1f} EM iterations, "
            f"{per_iter[cp] * 1e3:.2f} ms/iteration; {em.n_states_} states, "
            f"buffer {em._buffer().nbytes / 1e6:.2f} MB, history {len(em.n_states_history_)}"
        )
    lo, hi = next((c for c in checkpoints if c >= 10_000), checkpoints[0]), checkpoints[-1]
    print(
        f"  ratio cost({hi:.0e}) / cost({lo:.0e}): per update {cpu[hi] / cpu[lo]:.2f}, "
        f"per EM iteration {per_iter[hi] / per_iter[lo]:.2f}  (target <= 1.5; wall times follow the "
        f"machine's load, see the fixed reference)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (smoke run)")
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only", default="1234", help="sections to run, e.g. 14")
    a = ap.parse_args()
    warnings.filterwarnings("ignore", category=ConvergenceWarning)
    rng = np.random.default_rng(0)
    n, D, K = (4000, 12, 20) if a.quick else (20_000, 12, 20)
    with threadpool_limits(a.threads):
        print(f"BLAS threads: {a.threads}")
        if "1" in a.only:
            bench_iteration(rng, n, D, K, repeat=3 if a.quick else 7)
        if "2" in a.only:
            bench_full_fit(rng, n, D, K, kmax=30)
        if "3" in a.only:
            for sep, shared_sep in ((8.0, 0.0), (4.0, 0.0), (6.0, 3.0)):
                bench_quality(2 if a.quick else a.seeds, K=8, n=2000, sep=sep, shared_sep=shared_sep)
        if "4" in a.only:
            cps = [1_000, 10_000, 100_000] if a.quick else [1_000, 10_000, 100_000, 1_000_000]
            bench_stream(250, cps, repeat=5 if a.quick else 40)


if __name__ == "__main__":
    main()
