"""Reproduction of the simulation of thesis 5.3: table 5.1 and figures 5.6-5.9.

Six 2-D Gaussians (the ones of table 5.1, used here as generators) produce mixed observations; the
dynamic EM starts from 2 states and adjusts their number with the entropy test (5.16).  The script
writes:

* ``fig5_09_states_per_iteration.png`` -- number of states along the EM iterations (figure 5.9);
* ``fig5_08_map.png`` -- the observations and the 1-sigma ellipses of the estimated states (figure 5.8-b);
* ``table5_1.md`` -- the estimated Gaussians next to table 5.1, ARI against the generating Gaussian,
  the entropy test of the final states (occupancy n_j and normalised entropy h_j) and the tests that
  pruned states or rejected additions during the fit.

Run: ``python -m coopsim.experiments.table51 --out DIR [--seed S] [--n 300]``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: Table 5.1 of the thesis: means mu_j and covariances R_j of the six states (Feature A, Feature B).
TABLE51_MEANS = np.array(
    [
        [0.9517, 3.5260],
        [3.4447, 1.7646],
        [2.3192, 1.2264],
        [0.5385, 3.0846],
        [1.0182, 1.0147],
        [2.4205, 3.6809],
    ]
)
TABLE51_COVS = np.array(
    [
        [[0.1174, 0.0157], [0.0157, 0.0218]],
        [[0.5837, 0.0962], [0.0962, 0.8647]],
        [[0.0455, 0.0023], [0.0023, 0.0531]],
        [[0.1564, 0.0515], [0.0515, 0.8831]],
        [[0.0097, 0.0141], [0.0141, 0.3549]],
        [[0.0062, 0.0129], [0.0129, 0.6779]],
    ]
)


def sample_table51(n_per_state: int = 300, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mixed observations from the six table-5.1 Gaussians (figure 5.7): (X (6n, 2), labels (6n,))."""
    rng = np.random.default_rng(seed)
    X = np.vstack([rng.multivariate_normal(TABLE51_MEANS[k], TABLE51_COVS[k], n_per_state) for k in range(6)])
    y = np.repeat(np.arange(6), n_per_state)
    p = rng.permutation(len(y))
    return X[p], y[p]


def run(out: Path, seed: int = 0, n_per_state: int = 300) -> dict:
    """Run the experiment, write the figures and the table into ``out``; return the figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse
    from sklearn.metrics import adjusted_rand_score
    from sklearn.mixture import GaussianMixture

    from coopsim.topo.dynamic_em import DynamicEM

    out.mkdir(parents=True, exist_ok=True)
    X, y = sample_table51(n_per_state, seed)
    em = DynamicEM(n_init_states=2, random_state=seed).fit(X)
    ari = adjusted_rand_score(y, em.predict(X))
    fits = [GaussianMixture(k, random_state=seed).fit(X) for k in range(1, 11)]
    best = min(fits, key=lambda g: g.bic(X))
    ari_bic = adjusted_rand_score(y, best.predict(X))

    hist = np.array(em.n_states_history_)
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.step(np.arange(len(hist)), hist, where="post")
    ax.set_xlabel("EM iteration")
    ax.set_ylabel("number of states")
    ax.set_title("Dynamic EM on the table 5.1 Gaussians (cf. figure 5.9)")
    ax.set_yticks(range(1, int(hist.max()) + 2))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "fig5_09_states_per_iteration.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 5))
    lab = em.predict(X)
    ax.scatter(X[:, 0], X[:, 1], c=lab, s=4, cmap="tab10", alpha=0.6)
    for k in range(em.n_states_):
        w, V = np.linalg.eigh(em.covariances_[k])
        ang = np.degrees(np.arctan2(V[1, -1], V[0, -1]))
        ax.add_patch(
            Ellipse(
                em.means_[k], 2 * np.sqrt(w[-1]), 2 * np.sqrt(w[0]), angle=ang, fill=False, lw=2, color="k"
            )
        )
        ax.annotate(f"s{em.state_ids_[k]}", em.means_[k], fontsize=9, weight="bold")
    for k in range(6):
        ax.plot(*TABLE51_MEANS[k], "r+", ms=10)
    ax.set_xlabel("Feature A")
    ax.set_ylabel("Feature B")
    ax.set_title("estimated states (black) vs table 5.1 means (+)")
    fig.tight_layout()
    fig.savefig(out / "fig5_08_map.png", dpi=120)
    plt.close(fig)

    lines = [
        f"# Table 5.1 reproduction (seed {seed}, {n_per_state} observations per Gaussian)",
        "",
        f"Dynamic EM: **{em.n_states_} states** after {em.n_iter_} EM iterations "
        f"(started from 2), ARI vs generating Gaussian **{ari:.3f}**.  "
        f"GaussianMixture selected by BIC (k=1..10): {best.n_components} components, ARI {ari_bic:.3f}.",
        "",
        "## Estimated states (ordered like table 5.1 by nearest mean)",
        "",
        "| table 5.1 state | mu (thesis) | mu (estimated) | R (thesis) | R (estimated) | n_j | h_j |",
        "|---|---|---|---|---|---|---|",
    ]
    used: set[int] = set()
    for t in range(6):
        d = np.linalg.norm(em.means_ - TABLE51_MEANS[t], axis=1)
        d[list(used)] = np.inf
        k = int(np.argmin(d))
        if not np.isfinite(d[k]):
            lines.append(f"| {t + 1} | {np.round(TABLE51_MEANS[t], 4).tolist()} | (none) | | | | |")
            continue
        used.add(k)
        R0, R1 = TABLE51_COVS[t], em.covariances_[k]
        iu = np.triu_indices(2)
        lines.append(
            f"| {t + 1} | {np.round(TABLE51_MEANS[t], 4).tolist()} | "
            f"{np.round(em.means_[k], 4).tolist()} | {np.round(R0[iu], 4).tolist()} | "
            f"{np.round(R1[iu], 4).tolist()} | {em.occupancy_[k]:.0f} | {em.entropy_[k]:.3f} |"
        )
    for k in sorted(set(range(em.n_states_)) - used):
        lines.append(
            f"| extra | | {np.round(em.means_[k], 4).tolist()} | | "
            f"{np.round(em.covariances_[k][np.triu_indices(2)], 4).tolist()} | "
            f"{em.occupancy_[k]:.0f} | {em.entropy_[k]:.3f} |"
        )
    thr = em._thresholds(len(X))
    lines += [
        "",
        f"R as [R11, R12, R22].  Entropy test: a state is pruned when n_j = sum_i w_ij < {thr:.1f} "
        f"(empty) or h_j = H_j / n_j < H_min = {em.H_min} (ambiguous).",
        "",
        "## Entropy tests that changed the structure during the fit",
        "",
        "| iteration | states | verdict | n_j | h_j |",
        "|---|---|---|---|---|",
    ]
    for t in em.tests_:
        if not (t["empty"] or t["ambiguous"] or t["no_gain"]):
            continue
        verdict = []
        if t["empty"]:
            verdict.append(f"empty {t['empty']}")
        if t["ambiguous"]:
            verdict.append(f"ambiguous {t['ambiguous']}")
        if t["no_gain"]:
            verdict.append("no likelihood gain")
        verdict.append("addition undone" if t["after_addition"] else "state pruned")
        lines.append(
            f"| {t['iteration']} | {t['n_states']} | {'; '.join(verdict)} | "
            f"{np.round(t['occupancy']).astype(int).tolist()} | {np.round(t['h'], 2).tolist()} |"
        )
    (out / "table5_1.md").write_text("\n".join(lines) + "\n")
    log.info(
        "table 5.1: %d states, ARI %.3f (BIC GaussianMixture: %d, ARI %.3f)",
        em.n_states_,
        ari,
        best.n_components,
        ari_bic,
    )
    return {
        "n_states": em.n_states_,
        "ari": ari,
        "ari_bic": ari_bic,
        "n_bic": best.n_components,
        "history": hist.tolist(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Reproduce thesis table 5.1 / figure 5.9 with the dynamic EM")
    ap.add_argument("--out", type=Path, required=True, help="output directory")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=300, help="observations per Gaussian")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    res = run(a.out, a.seed, a.n)
    log.info("wrote %s (states %d, ARI %.3f)", a.out, res["n_states"], res["ari"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
