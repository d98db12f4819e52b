"""Feature selection by cross-correlation between feature groups, thesis (5.22)-(5.26).

The thesis measures the correlation of two feature types o^a, o^b by the cross-covariance matrix
M = 1/(n+1) sum_t (o^a_t - mu_a)(o^b_t - mu_b)^T (5.24) and corr(o^a, o^b) ∝ sum_ij |M_ij| (5.25), then
keeps the lc least correlated types for mapping. Taken literally, (5.25) depends on units (metres vs
radians vs pixel counts) and on the number of dimensions D_a * D_b of the pair, so groups cannot be
compared. Here every measure is computed from *normalised* correlation coefficients
rho_ij = M_ij / (sigma_i sigma_j), i.e. (5.24) on standardised data, and normalised for group size:

- ``"rv"`` (default): Escoufier's RV coefficient, sum_ij rho_ab,ij^2 / sqrt(sum rho_aa^2 * sum rho_bb^2):
  (5.25) with squares instead of absolute values, divided by the same sum within each group. In [0, 1],
  1 for a group against itself or an orthogonal re-mixing of its standardised dimensions (e.g. ICA
  sources against whitened PCA projections), high (not 1) for a non-orthogonal re-mixing -- the
  "redundant features" of figure 5.20 --, ~0 for independent groups. Biased upwards
  by about sqrt(D_a D_b)/n for small samples.
- ``"mean_abs"``: the literal (5.25) on correlation coefficients divided by D_a D_b (mean |rho_ij|).
  Caution: between two uncorrelated-within bases it is at most 1/max(D_a, D_b) even when one group is a
  permutation of the other.
- ``"cca"``: mean canonical correlation (ridge-regularised), invariant to any linear re-mixing of either
  group.

Missing values (NaN) are handled pairwise: each rho_ij uses the rows where both dimensions are present
(at least ``min_rows`` of them; otherwise the entry is undefined and left out of the sums), so groups of
different robot kinds are usable. Caution: a dimension present in only a few rows gives noisy
coefficients (|rho| ~ 1/sqrt(rows)) that inflate "rv" and "cca"; prefer value padding for slots that are
often empty (see ``VerticalEdgesConfig.pad``) and keep ``min_rows`` well above 10. Dimensions with no
spread are left out; groups with no spread at all (or too few observations) are dropped before selection.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from coopsim.features.base import FeatureError

logger = logging.getLogger(__name__)

__all__ = [
    "SelectionConfig",
    "SelectionResult",
    "pairwise_correlation",
    "group_correlation",
    "select_features",
]

Method = Literal["rv", "mean_abs", "cca"]


@dataclass(frozen=True)
class SelectionConfig:
    """Parameters of :func:`select_features`.

    Attributes:
        lc: number of groups kept (the lc least correlated, 5.4.3).
        method: group correlation measure ("rv", "mean_abs", "cca"; see module docstring).
        min_rows: minimum number of rows with both dimensions present for a coefficient to be defined
            (and of observations for a group to be kept).
        min_spread: a dimension whose standard deviation is below this has no spread.
        ridge: regularisation of the within-group correlation matrices for "cca".
        max_combinations: exhaustive search over subsets up to this many, greedy beyond.
    """

    lc: int = 2
    method: Method = "rv"
    min_rows: int = 30
    min_spread: float = 1e-9
    ridge: float = 1e-3
    max_combinations: int = 200_000

    def __post_init__(self) -> None:
        if self.lc < 1:
            raise FeatureError("lc must be >= 1")
        if self.method not in ("rv", "mean_abs", "cca"):
            raise FeatureError(f"unknown correlation method {self.method!r}")


@dataclass
class SelectionResult:
    """Outcome of :func:`select_features`.

    Attributes:
        groups: candidate group names (order of ``corr``).
        corr: (G, G) symmetric group correlation matrix (diagonal 1; NaN for dropped groups or pairs
            never observed together).
        selected: the chosen groups, in candidate order.
        dropped: group name -> reason ("no spread", "too few observations").
        method: correlation measure used.
        group_dims: group name -> dimension names used (after removing zero-spread dims).
    """

    groups: tuple[str, ...]
    corr: np.ndarray
    selected: tuple[str, ...]
    dropped: dict[str, str] = field(default_factory=dict)
    method: str = "rv"
    group_dims: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def pair(self, a: str, b: str) -> float:
        """Correlation between two groups."""
        return float(self.corr[self.groups.index(a), self.groups.index(b)])

    def pairs(self) -> list[tuple[str, str, float]]:
        """All pairs (a, b, corr) with a before b in candidate order, highest correlation first."""
        out = [
            (self.groups[i], self.groups[j], float(self.corr[i, j]))
            for i, j in itertools.combinations(range(len(self.groups)), 2)
        ]
        return sorted(out, key=lambda t: -np.nan_to_num(t[2], nan=-1.0))

    def selected_dims(self) -> tuple[str, ...]:
        """Dimension names of the selected groups (zero-spread dims excluded)."""
        return tuple(d for g in self.selected for d in self.group_dims.get(g, ()))

    def format_table(self) -> str:
        """Plain-text table of the pairwise group correlations (like the thesis's table 6.3)."""
        width = max([len(a) + len(b) + 3 for a, b, _ in self.pairs()] + [10])
        lines = [f"{'pair':<{width}}  {self.method}"]
        for a, b, c in sorted(self.pairs(), key=lambda t: (self.groups.index(t[0]), self.groups.index(t[1]))):
            lines.append(f"{a + ' & ' + b:<{width}}  {c:.3f}")
        lines.append(f"selected (lc={len(self.selected)}): {', '.join(self.selected)}")
        if self.dropped:
            lines.append("dropped: " + ", ".join(f"{g} ({r})" for g, r in self.dropped.items()))
        return "\n".join(lines)


def pairwise_correlation(x: np.ndarray, min_rows: int = 10) -> np.ndarray:
    """(D, D) Pearson correlation with pairwise-complete rows (NaN = missing).

    rho_ij is computed on the rows where both i and j are finite -- the normalised form of (5.26). Entries
    with fewer than ``min_rows`` such rows, or with zero variance on them, are NaN.
    """
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2:
        raise FeatureError(f"expected an (n, D) matrix, got shape {arr.shape}")
    if np.isinf(arr).any():
        raise FeatureError("feature data contains inf (use NaN for missing values)")
    m = np.isfinite(arr).astype(np.float64)
    # centre and scale each column first (numerical conditioning only; rho is invariant to it)
    cnt = np.maximum(m.sum(axis=0), 1.0)
    mu = np.where(m > 0, arr, 0.0).sum(axis=0) / cnt
    z = np.where(m > 0, arr - mu, 0.0)
    sd = np.sqrt((z**2).sum(axis=0) / cnt)
    z = z / np.where(sd > 0, sd, 1.0)
    n = m.T @ m
    sx = z.T @ m  # sx[i, j] = sum of z_i over rows where j present (z_i = 0 where i missing)
    sxx = (z**2).T @ m
    sxy = z.T @ z
    with np.errstate(invalid="ignore", divide="ignore"):
        nn = np.where(n > 0, n, np.nan)
        cov = sxy / nn - (sx / nn) * (sx.T / nn)
        vi = sxx / nn - (sx / nn) ** 2
        vj = vi.T
        rho = cov / np.sqrt(vi * vj)
    bad = (n < min_rows) | ~(vi > 1e-12) | ~(vj > 1e-12)
    rho[bad] = np.nan
    return np.clip(rho, -1.0, 1.0)


def _inv_sqrt(r: np.ndarray, ridge: float) -> np.ndarray:
    w, v = np.linalg.eigh(0.5 * (r + r.T) + ridge * np.eye(r.shape[0]))
    w = np.maximum(w, ridge)
    return (v / np.sqrt(w)) @ v.T


def group_correlation(
    rho: np.ndarray, ia: np.ndarray, ib: np.ndarray, method: Method = "rv", ridge: float = 1e-3
) -> float:
    """Correlation between two groups from the dimension correlation matrix ``rho`` (undefined = NaN).

    ``ia``, ``ib`` index the dimensions of each group; see the module docstring for the measures.
    """
    rab = rho[np.ix_(ia, ib)]
    if not np.isfinite(rab).any():
        return float("nan")
    if method == "mean_abs":
        return float(np.nanmean(np.abs(rab)))
    raa = np.nan_to_num(rho[np.ix_(ia, ia)], nan=0.0)
    rbb = np.nan_to_num(rho[np.ix_(ib, ib)], nan=0.0)
    np.fill_diagonal(raa, 1.0)
    np.fill_diagonal(rbb, 1.0)
    rab0 = np.nan_to_num(rab, nan=0.0)
    if method == "rv":
        return float(np.sum(rab0**2) / math.sqrt(np.sum(raa**2) * np.sum(rbb**2)))
    k = _inv_sqrt(raa, ridge) @ rab0 @ _inv_sqrt(rbb, ridge)
    s = np.clip(np.linalg.svd(k, compute_uv=False), 0.0, 1.0)
    return float(np.mean(s[: min(len(ia), len(ib))]))


def _choose(c: np.ndarray, lc: int, max_combinations: int) -> list[int]:
    """Indices of the lc groups with the least total pairwise correlation (ties: least correlated to
    the others on average). Exhaustive when C(G, lc) <= max_combinations, greedy otherwise."""
    g = c.shape[0]
    c0 = np.nan_to_num(c, nan=0.0)
    np.fill_diagonal(c0, 0.0)
    mean_other = c0.sum(axis=1) / max(g - 1, 1)
    if lc >= g:
        return list(range(g))
    if math.comb(g, lc) <= max_combinations:
        best, best_key = None, None
        for comb in itertools.combinations(range(g), lc):
            idx = np.array(comb)
            key = (round(float(c0[np.ix_(idx, idx)].sum()) / 2.0, 12), float(mean_other[idx].sum()))
            if best_key is None or key < best_key:
                best, best_key = comb, key
        return list(best)  # type: ignore[arg-type]
    logger.info("feature selection: %d subsets, using greedy search", math.comb(g, lc))
    chosen = [int(np.argmin(mean_other))]
    while len(chosen) < lc:
        rest = [i for i in range(g) if i not in chosen]
        chosen.append(min(rest, key=lambda i: (c0[i, chosen].sum(), mean_other[i])))
    return sorted(chosen)


def select_features(
    x: np.ndarray,
    names: Sequence[str],
    groups: Mapping[str, Sequence[str]],
    config: SelectionConfig | None = None,
) -> SelectionResult:
    """Select the lc least correlated feature groups from learning-phase data, (5.22)-(5.26).

    Args:
        x: (n, D) learning-phase feature vectors (global vectors; NaN = missing). Raw units are fine:
            only correlation coefficients are used.
        names: the D dimension names (e.g. ``FeatureSpace.names``).
        groups: candidate group name -> its dimension names (e.g. ``FeatureSpace.groups``, or merged
            groups such as {"histograms": hue dims + sat dims}).
        config: :class:`SelectionConfig` (lc, method, ...).

    Returns:
        :class:`SelectionResult` with the group correlation matrix and the selected group names.
    """
    cfg = config or SelectionConfig()
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise FeatureError(f"expected data of shape (n, {len(names)}), got {arr.shape}")
    if not groups:
        raise FeatureError("no candidate feature groups")
    index = {n: i for i, n in enumerate(names)}
    rho = pairwise_correlation(arr, cfg.min_rows)
    finite = np.isfinite(arr)
    n_obs = finite.sum(axis=0)
    cnt = np.maximum(n_obs, 1)
    mu = np.where(finite, arr, 0.0).sum(axis=0) / cnt
    sd = np.sqrt((np.where(finite, arr - mu, 0.0) ** 2).sum(axis=0) / cnt)
    spread = (n_obs >= cfg.min_rows) & (sd >= cfg.min_spread)

    gnames = tuple(groups)
    dropped: dict[str, str] = {}
    gidx: dict[str, np.ndarray] = {}
    gdims: dict[str, tuple[str, ...]] = {}
    for g in gnames:
        unknown = [d for d in groups[g] if d not in index]
        if unknown:
            raise KeyError(f"group {g!r}: unknown dimensions {unknown[:5]}")
        ii = np.array([index[d] for d in groups[g]], dtype=np.intp)
        if ii.size == 0:
            dropped[g] = "empty group"
            continue
        if int(n_obs[ii].max()) < cfg.min_rows:
            dropped[g] = "too few observations"
            continue
        keep = ii[spread[ii]]
        if keep.size == 0:
            dropped[g] = "no spread"
            continue
        gidx[g] = keep
        gdims[g] = tuple(names[i] for i in keep)
    for g, why in dropped.items():
        logger.info("feature selection: dropping group %s (%s)", g, why)

    G = len(gnames)
    corr = np.full((G, G), np.nan)
    for i, a in enumerate(gnames):
        if a not in gidx:
            continue
        corr[i, i] = 1.0
        for j in range(i + 1, G):
            b = gnames[j]
            if b in gidx:
                corr[i, j] = corr[j, i] = group_correlation(rho, gidx[a], gidx[b], cfg.method, cfg.ridge)
    live = [i for i, g in enumerate(gnames) if g in gidx]
    undefined = [(gnames[i], gnames[j]) for i, j in itertools.combinations(live, 2) if np.isnan(corr[i, j])]
    if undefined:
        logger.warning(
            "feature selection: %d group pairs never observed together (counted as 0): %s",
            len(undefined),
            undefined[:5],
        )
    sub = corr[np.ix_(live, live)]
    chosen = _choose(sub, cfg.lc, cfg.max_combinations) if live else []
    selected = tuple(gnames[live[i]] for i in sorted(chosen))
    logger.info("feature selection (%s, lc=%d): %s", cfg.method, cfg.lc, selected)
    return SelectionResult(gnames, corr, selected, dropped, cfg.method, gdims)
