"""Thesis section 3.4, experiments 1, 2 and 4: windowed localization on a 6-state, 5-attribute map.

    python -m coopsim.experiments.localization --out DIR [--seeds 5] [--sigma 0.05] [--state-sd 0.1]

Setting (3.4): six states s1..s6, each one Gaussian over five attributes v1..v5 with diagonal
covariance; a robot follows a path given by via points at 0.125 s per iteration; at each iteration it
observes all the attributes of one state, chosen with probability proportional to the inverse of its
Euclidean distance to the states (a blend, see ExperimentConfig.p_dist), plus Gaussian noise of
standard deviation k*sigma.  The metric layout
is used only to simulate observations and to score the result (the true state = the nearest one).

Experiment 1: noise sigma, windows T in {14, 10, 15, 22}, without the alpha normalisation (3.53)
(every window restarts from pi, (3.44)) - figures 3.9-3.12.
Experiment 2: with the normalisation (3.53), T = 14, noise sigma, 2 sigma, 4 sigma, 8 sigma -
figures 3.13-3.16.
Experiment 4: a path through the middle of states (ambiguous places), T = 14, normalised - figs
3.20-3.21.

Printed: localization accuracy (fraction of iterations whose estimate is the nearest state) of the
window-smoothed estimate (argmax alpha*beta within each window, what the thesis computes) and of the
filtered estimate (argmax alpha, the online estimate; the figures plot its log P), and the
window-start peak statistic (see ``boundary_peak_ratio``) and the fraction of "ambiguous" iterations
(filtered max posterior < 0.9), which experiment 4's path between states raises.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from coopsim.topo import Links, Localizer, LocalizerConfig, TopologicalMap, initial_transition_matrix

log = logging.getLogger(__name__)

ATTRIBUTES = ("v1", "v2", "v3", "v4", "v5")

#: metric positions of s1..s6 (m), for simulation and scoring only
POSITIONS = np.array([[0.0, 0.0], [4.0, 0.0], [7.0, 1.5], [8.0, 5.0], [3.0, 7.0], [4.0, 3.5]])

#: attribute means of s1..s6 (the coloured bars of figure 3.8); s4-s6 resemble s1/s2
MEANS = np.array(
    [
        [0.9, 0.2, 0.5, 0.3, 0.7],
        [0.3, 0.8, 0.4, 0.6, 0.2],
        [0.6, 0.5, 0.9, 0.1, 0.4],
        [0.8, 0.3, 0.4, 0.4, 0.6],
        [0.4, 0.7, 0.2, 0.7, 0.3],
        [0.2, 0.4, 0.6, 0.8, 0.8],
    ]
)

#: experiment 1/2 via points: through the states s1 s2 s3 s4 s5 s6 s2 s1
VIA_1 = POSITIONS[[0, 1, 2, 3, 4, 5, 1, 0]]


def _mid(a: int, b: int) -> np.ndarray:
    return (POSITIONS[a] + POSITIONS[b]) / 2


#: experiment 4 via points: between states (ambiguous places)
VIA_4 = np.array(
    [
        POSITIONS[0],
        _mid(0, 1),
        _mid(1, 5) * 0.5 + _mid(0, 1) * 0.5,
        _mid(1, 2),
        _mid(2, 5),
        _mid(1, 5),
        _mid(5, 4),
        _mid(4, 3),
        _mid(3, 5),
        _mid(3, 2),
        _mid(2, 1),
        _mid(1, 0),
        _mid(2, 3),
        _mid(3, 4) * 0.5 + _mid(2, 3) * 0.5,
        POSITIONS[3],
    ]
)


@dataclass
class ExperimentConfig:
    """Parameters of the 3.4 experiments (symbols as in the thesis where it has them).

    sigma: base observation noise standard deviation (the sensor's; experiments use k*sigma).
    state_sd: standard deviation of every attribute in the map's states (the diagonal covariance of
        3.4: how much a place's attributes spread).  With state_sd = sigma the emissions are so
        decisive (~100 nats between states) that the prior, and so the window restart (3.44), hardly
        matters; with state_sd = 2 sigma one observation is worth a few nats, like the transition
        prior, and the restart peaks of figures 3.9-3.12 appear.
    c: a_ii of the initial transition matrix (3.4) used as the robot's A.
    speed, dt: robot speed (m/s) and iteration period (s) (0.125 s in the thesis).
    p_dist: the observation blends the attributes of the states with weights proportional to
        1 / d_k ** p_dist (d_k: distance to state k).  The thesis says "proportional to the inverse
        of the Euclidean distance" and "measures all the attributes of the closest state"; with
        p_dist = 1 six states blend so much that even at a state only ~70% of the observation is its
        own, so we use 2 (at a state the observation is that state's; midway it is an even blend).
    log_floor: floor of log P in the plots and in the peak statistic.
    """

    sigma: float = 0.05
    state_sd: float = 0.1
    c: float = 0.99
    speed: float = 0.4
    dt: float = 0.125
    p_dist: float = 2.0
    log_floor: float = -10.0
    windows: tuple[int, ...] = (14, 10, 15, 22)
    noise_levels: tuple[int, ...] = (1, 2, 4, 8)
    seeds: int = 5
    extra: dict = field(default_factory=dict)


def build_map(cfg: ExperimentConfig) -> TopologicalMap:
    """The 6-state map: one Gaussian per state, diagonal covariance state_sd^2, A from (3.4)."""
    m = TopologicalMap(ATTRIBUTES)
    for mu in MEANS:
        m.add_state(mu, np.eye(len(ATTRIBUTES)) * cfg.state_sd**2)
    A = initial_transition_matrix(m.state_means(), cfg.c)
    m.set_links("robot_0", Links.from_A(A))
    return m


def path_points(via: np.ndarray, cfg: ExperimentConfig) -> tuple[np.ndarray, list[int]]:
    """Positions at every iteration along the via points, and the iteration at each via point."""
    step = cfg.speed * cfg.dt
    pts = [via[0]]
    marks = [0]
    for a, b in zip(via[:-1], via[1:], strict=True):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
        for k in range(1, n + 1):
            pts.append(a + (b - a) * k / n)
        marks.append(len(pts) - 1)
    return np.array(pts), marks


def simulate_observations(
    pts: np.ndarray, noise_sd: float, cfg: ExperimentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Observations (n, 5) and true (nearest) state indices (n,) along the path."""
    d = np.linalg.norm(pts[:, None, :] - POSITIONS[None, :, :], axis=-1)
    truth = d.argmin(axis=1)
    w = 1.0 / np.maximum(d, 1e-3) ** cfg.p_dist
    w /= w.sum(axis=1, keepdims=True)
    X = w @ MEANS + rng.normal(size=(len(pts), len(ATTRIBUTES))) * noise_sd
    return X, truth


def run_localizer(m: TopologicalMap, X: np.ndarray, T: int, normalise: bool) -> dict[str, np.ndarray]:
    """Run the online Localizer; returns window-smoothed and filtered posteriors (n, N)."""
    loc = Localizer(m, "robot_0", config=LocalizerConfig(T=T, normalise=normalise))
    n = len(X)
    smooth = np.zeros((n, m.n_states))
    filt = np.zeros((n, m.n_states))
    starts = []
    for t, x in enumerate(X):
        loc.update(x)
        filt[t] = loc.filtered()
        if loc.window_start == t:
            starts.append(t)
        full = t - loc.window_start + 1 == loc.T
        if full or t == n - 1:
            smooth[loc.window_start : t + 1] = loc.window_posteriors()
    return {"smoothed": smooth, "filtered": filt, "window_starts": np.array(starts)}


def accuracy(post: np.ndarray, truth: np.ndarray) -> float:
    return float(np.mean(post.argmax(axis=1) == truth))


def log_jumps(post: np.ndarray, log_floor: float = -10.0) -> np.ndarray:
    """jump[t-1] = max_i |L_t(i) - L_{t-1}(i)|, L = max(log P, log_floor): the step-to-step change."""
    with np.errstate(divide="ignore"):
        L = np.maximum(np.log(post), log_floor)
    return np.abs(np.diff(L, axis=0)).max(axis=1)


def jump_by_phase(post: np.ndarray, T: int, log_floor: float = -10.0) -> np.ndarray:
    """Mean log jump into step t grouped by the position t mod T in the window, (T,).

    Entry 0 is the jump into a window's first step (windows start at multiples of T); a flat profile
    means the windows are invisible, a spike at 0 is the restart peak of figures 3.9-3.12.
    """
    jump = log_jumps(post, log_floor)
    phase = np.arange(1, len(post)) % T
    return np.array([jump[phase == k].mean() if np.any(phase == k) else np.nan for k in range(T)])


def boundary_peak_ratio(post: np.ndarray, window_starts: np.ndarray, log_floor: float = -10.0) -> float:
    """Peaks at window starts: mean jump of log P at window starts over the mean jump elsewhere.

    jump_t = max_i |L_t(i) - L_{t-1}(i)| with L = max(log P, log_floor) (default floor -10: the
    states that matter).  About 1 when the window boundaries are invisible; above 1 when window
    starts show peaks (figures 3.9-3.12).  Computed on the filtered (online) posterior, which with
    (3.53) equals the full-sequence filter, so boundaries are invisible by construction.
    """
    jump = log_jumps(post, log_floor)
    starts = window_starts[window_starts > 0]
    at = np.zeros(len(jump), dtype=bool)
    at[starts - 1] = True
    if not at.any() or at.all():
        return float("nan")
    inner = jump[~at].mean()
    return float(jump[at].mean() / max(inner, 1e-12))


def run_case(
    m: TopologicalMap,
    via: np.ndarray,
    noise_k: float,
    T: int,
    normalise: bool,
    cfg: ExperimentConfig,
    seed: int,
) -> dict:
    rng = np.random.default_rng(seed)
    pts, marks = path_points(via, cfg)
    X, truth = simulate_observations(pts, noise_k * cfg.sigma, cfg, rng)
    r = run_localizer(m, X, T, normalise)
    return {
        "acc_smoothed": accuracy(r["smoothed"], truth),
        "acc_filtered": accuracy(r["filtered"], truth),
        "peak_ratio": boundary_peak_ratio(r["filtered"], r["window_starts"], cfg.log_floor),
        "peak_ratio_smoothed": boundary_peak_ratio(r["smoothed"], r["window_starts"], cfg.log_floor),
        "ambiguous": float(np.mean(r["filtered"].max(axis=1) < 0.9)),
        "posteriors": r["filtered"],
        "smoothed": r["smoothed"],
        "truth": truth,
        "window_starts": r["window_starts"],
        "marks": marks,
        "pts": pts,
    }


def summarise(
    m: TopologicalMap, via: np.ndarray, noise_k: float, T: int, normalise: bool, cfg: ExperimentConfig
) -> tuple[dict, dict]:
    """Mean (and std) over seeds; returns (summary, the run of the first seed for plotting)."""
    runs = [run_case(m, via, noise_k, T, normalise, cfg, seed) for seed in range(cfg.seeds)]
    out = {"noise": f"{noise_k:g}sigma", "T": T, "normalised": normalise}
    for key in ("acc_smoothed", "acc_filtered", "peak_ratio", "peak_ratio_smoothed", "ambiguous"):
        vals = np.array([r[key] for r in runs])
        out[key] = float(np.nanmean(vals))
        out[key + "_std"] = float(np.nanstd(vals))
    return out, runs[0]


# --------------------------------------------------------------------------------------------------
# plots


def _plot_posteriors(run: dict, title: str, path: Path, cfg: ExperimentConfig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    post = run["posteriors"]
    floor = cfg.log_floor
    with np.errstate(divide="ignore"):
        L = np.maximum(np.log(post), floor)
    fig, axes = plt.subplots(post.shape[1], 1, figsize=(9, 8), sharex=True)
    marks = np.asarray(run["marks"])
    for i, ax in enumerate(axes):
        ax.vlines(run["window_starts"][1:], floor - 1, 1, color="C3", lw=0.3, alpha=0.4)
        ax.plot(L[:, i], lw=0.8)
        truth_i = run["truth"] == i
        ax.fill_between(np.arange(len(L)), floor, 0, where=truth_i, color="0.85", step="mid")
        ax.plot(marks, L[marks, i], "o", ms=4, mfc="none", color="k")
        ax.set_ylim(floor - 1, 1)
        ax.set_ylabel(f"s{i + 1}", rotation=0, labelpad=12)
    for k, t in enumerate(marks):
        axes[0].annotate(str(k + 1), (t, 0), fontsize=6, ha="center", va="bottom")
    axes[-1].set_xlabel("iteration (0.125 s)")
    sub = "log P(q_t = s_i | o_1..o_t), online; grey: true nearest state; red: window starts"
    axes[0].set_title(f"{title}\n{sub}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_map(via: np.ndarray, run: dict, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(9, 4.5))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(run["pts"][:, 0], run["pts"][:, 1], "-", color="0.5", lw=1)
    for k, p in enumerate(via):
        ax.plot(*p, "ko", ms=3)
        ax.annotate(f"P{k + 1}", p, fontsize=7, xytext=(3, 3), textcoords="offset points")
    for i, p in enumerate(POSITIONS):
        ax.plot(*p, "s", ms=10, color=f"C{i}")
        ax.annotate(f"s{i + 1}", p, fontsize=9, xytext=(6, -10), textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    width = 0.8 / len(ATTRIBUTES)
    for j in range(len(ATTRIBUTES)):
        ax2.bar(np.arange(6) + j * width, MEANS[:, j], width, label=ATTRIBUTES[j])
    ax2.set_xticks(np.arange(6) + 0.4 - width / 2, [f"s{i + 1}" for i in range(6)])
    ax2.legend(fontsize=7)
    ax2.set_title("state attributes", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_phase(m: TopologicalMap, cfg: ExperimentConfig, path: Path) -> None:
    """Mean log jump by position in the window, with and without (3.53), for every window T."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cfg.windows), figsize=(3 * len(cfg.windows), 3), sharey=True)
    for ax, T in zip(np.atleast_1d(axes), cfg.windows, strict=True):
        for norm, style in ((False, "o-C3"), (True, "s-C0")):
            prof = np.nanmean(
                [
                    jump_by_phase(run_case(m, VIA_1, 1, T, norm, cfg, seed)["posteriors"], T, cfg.log_floor)
                    for seed in range(cfg.seeds)
                ],
                axis=0,
            )
            ax.plot(np.arange(T), prof, style, ms=3, lw=0.8, label="(3.53)" if norm else "restart (3.44)")
        ax.set_title(f"T = {T}", fontsize=9)
        ax.set_xlabel("step in window (t mod T)")
    np.atleast_1d(axes)[0].set_ylabel("mean max_i |log P_t - log P_t-1|")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.suptitle(
        "Experiment 1, noise sigma: the peak at window starts without the normalisation (3.53)", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------


def run_all(cfg: ExperimentConfig, out: Path | None) -> list[dict]:
    m = build_map(cfg)
    rows: list[dict] = []
    figs = {}
    # experiment 1: windows, no normalisation (and the normalised counterpart for comparison)
    for T, fig in zip(cfg.windows, ("3.9", "3.10", "3.11", "3.12"), strict=False):
        for norm in (False, True):
            s, run = summarise(m, VIA_1, 1, T, norm, cfg)
            s["experiment"] = "1" if not norm else "1 (+3.53)"
            rows.append(s)
            if not norm:
                figs[fig] = (run, f"Experiment 1: T = {T}, noise sigma, no normalisation")
            elif T == 14:
                figs["3.13"] = (run, "Experiment 2-a: T = 14, noise sigma, normalisation (3.53)")
    # experiment 2: noise, normalised (and without, for comparison)
    for k, fig in zip(cfg.noise_levels, ("3.13", "3.14", "3.15", "3.16"), strict=False):
        for norm in (True, False):
            if k == 1:
                continue  # same as experiment 1 at T = 14
            s, run = summarise(m, VIA_1, k, 14, norm, cfg)
            s["experiment"] = "2" if norm else "2 (no 3.53)"
            rows.append(s)
            if norm:
                figs[fig] = (run, f"Experiment 2: T = 14, noise {k} sigma (variance {k * k} sigma^2), (3.53)")
    # experiment 4: ambiguous path
    s, run4 = summarise(m, VIA_4, 1, 14, True, cfg)
    s["experiment"] = "4"
    rows.append(s)
    figs["3.21"] = (run4, "Experiment 4: path between states, T = 14, (3.53)")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        _plot_map(
            VIA_1,
            figs["3.9"][0],
            "Experiment 1: states, via points, path (fig. 3.8)",
            out / "fig3_08_map_exp1.png",
        )
        _plot_map(
            VIA_4, run4, "Experiment 4: states, via points, path (fig. 3.20)", out / "fig3_20_map_exp4.png"
        )
        for fig, (run, title) in figs.items():
            major, minor = fig.split(".")
            _plot_posteriors(run, f"Figure {fig} - {title}", out / f"fig{major}_{int(minor):02d}.png", cfg)
        _plot_phase(m, cfg, out / "fig3_peaks_by_phase.png")
        with open(out / "results.json", "w") as fh:
            json.dump({"config": asdict(cfg), "rows": rows}, fh, indent=1)
    return rows


def format_table(rows: list[dict]) -> str:
    head = (
        f"{'exp':<12}{'noise':>7}{'T':>4}{'(3.53)':>8}{'acc smooth':>14}{'acc filter':>14}{'peak ratio':>14}"
        f"{'ambiguous':>11}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['experiment']:<12}{r['noise']:>7}{r['T']:>4}{'yes' if r['normalised'] else 'no':>8}"
            f"{r['acc_smoothed']:>9.3f}±{r['acc_smoothed_std']:.3f}"
            f"{r['acc_filtered']:>9.3f}±{r['acc_filtered_std']:.3f}"
            f"{r['peak_ratio']:>9.2f}±{r['peak_ratio_std']:.2f}"
            f"{r['ambiguous']:>11.3f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="directory for the PNG figures and results.json")
    ap.add_argument("--seeds", type=int, default=5, help="random seeds averaged per case")
    ap.add_argument("--sigma", type=float, default=0.05, help="base observation noise standard deviation")
    ap.add_argument("--state-sd", type=float, default=0.1, help="attribute standard deviation of the states")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    cfg = ExperimentConfig(seeds=args.seeds, sigma=args.sigma, state_sd=args.state_sd)
    rows = run_all(cfg, args.out)
    sys.stdout.write(format_table(rows) + "\n")
    if args.out is not None:
        sys.stdout.write(f"figures and results.json in {args.out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
