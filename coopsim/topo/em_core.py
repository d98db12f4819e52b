"""Numerical core of the dynamic EM (thesis 5.2): missing-data E- and M-steps on a Gaussian mixture.

One Gaussian per state, N(mu_j, R_j), with mixing probabilities c_j (5.5).  Observations may have
missing dimensions (NaN, the thesis's o_t(v_j) = empty, a robot that lacks a sensor).  Rows are
grouped by missingness pattern once per data set (:class:`PatternData`) so that every step is a few
BLAS calls per (pattern, state):

* E-step (5.10): w_ij = eta c_j N(o_i^obs; mu_j^obs, R_j^obs,obs), the marginal over the observed
  dimensions of row i, evaluated through the Cholesky factor of the marginal covariance
  (``scipy.linalg.solve_triangular``).
* M-step (5.11)-(5.13) of the missing-data EM: the missing part of o_i is replaced by its
  conditional expectation under state j, E[o^mis | o^obs, s_j] = mu^mis + R^mis,obs (R^obs,obs)^-1
  (o^obs - mu^obs), and the covariance gets the conditional-covariance correction
  R^mis,mis - R^mis,obs (R^obs,obs)^-1 R^obs,mis weighted by w_ij.

Nothing here imports pybullet; all functions work on plain arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coopsim.errors import CoopsimError

_LOG_2PI = math.log(2.0 * math.pi)

CondCache = list[list[tuple[np.ndarray, np.ndarray] | None]]


class EMInputError(CoopsimError, ValueError):
    """Observations the dynamic EM cannot use (inf, empty, all-NaN row, unobserved column, bad shape)."""


@dataclass
class Pattern:
    """Rows sharing one missingness pattern.

    rows: indices of the rows in the data set (``None`` = all rows, the complete-data fast path).
    obs, mis: observed / missing dimension indices.  X_obs: (n_p, |obs|) the observed values.
    """

    rows: np.ndarray | None
    obs: np.ndarray
    mis: np.ndarray
    X_obs: np.ndarray
    products: np.ndarray | None = None  # [x_a x_b]_(a<=b) per row, cached by _weighted_moments

    @property
    def n(self) -> int:
        return int(self.X_obs.shape[0])


def unique_rows(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(mask, axis=0, return_inverse=True)`` for a boolean (n, d) mask (missingness
    patterns): the same unique rows in the same (lexicographic) order and the same inverse (n,).

    The rows are packed to bits, most significant first, so comparing the packed bytes orders them as
    the rows; NumPy's ``axis=0`` path sorts a structured view of the bools instead, 36 ms against
    0.4 ms for 2000 rows of 60 dims."""
    m = np.ascontiguousarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"unique_rows: a 2-D mask expected, got shape {m.shape}")
    if m.shape[0] == 0 or m.shape[1] == 0:
        uniq, inverse = np.unique(m, axis=0, return_inverse=True)
        return uniq, inverse.reshape(-1)
    packed = np.packbits(m, axis=1)
    keys = packed.view(np.dtype((np.void, packed.shape[1]))).reshape(-1)
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return m[first], inverse.reshape(-1)


class PatternData:
    """A data set grouped by missingness pattern (built once, reused by every EM iteration)."""

    def __init__(self, X: np.ndarray):
        self.X = X
        self.n, self.D = X.shape
        #: the dynamic EM's per-view structure search caches its views and their rows' data here
        self.views: list[tuple[np.ndarray, np.ndarray]] | None = None
        self.view_data: dict[bytes, PatternData] = {}
        missing = np.isnan(X)
        if not missing.any():
            allo = np.arange(self.D)
            self.patterns = [Pattern(None, allo, np.empty(0, dtype=int), X)]
            return
        uniq, inverse = unique_rows(missing)
        order = np.argsort(inverse, kind="stable")
        bounds = np.searchsorted(inverse[order], np.arange(len(uniq) + 1))
        self.patterns = []
        for p, m in enumerate(uniq):
            rows = order[bounds[p] : bounds[p + 1]]
            obs = np.flatnonzero(~m)
            mis = np.flatnonzero(m)
            self.patterns.append(Pattern(rows, obs, mis, np.ascontiguousarray(X[np.ix_(rows, obs)])))

    @property
    def complete(self) -> bool:
        return len(self.patterns) == 1 and self.patterns[0].rows is None


def minimal_patterns(patterns: list[tuple[frozenset[int], int]], threshold: float) -> list[frozenset[int]]:
    """The *views* of a data set with missing dims: its missingness patterns (observed dims, row count)
    held by at least ``threshold`` rows, less those whose dims strictly contain another such pattern's
    (a co-observation row, several robot kinds' blocks at once); sorted by their dims. With no pattern
    that frequent, the most frequent one. A view is the set of dims one robot kind observes, "the part
    of the map it can understand given the installed sensors" (7.2)."""
    if not patterns:
        return []
    freq = [p for p, n in patterns if n >= threshold] or [max(patterns, key=lambda pn: pn[1])[0]]
    sets = set(freq)
    return sorted((v for v in sets if not any(o < v for o in sets)), key=sorted)


def validate_observations(X: object, n_features: int | None = None, what: str = "X") -> np.ndarray:
    """Return X as a float (n, D) array or raise :class:`EMInputError`.

    NaN marks a missing dimension; inf is never allowed, nor a row with no observed dimension, nor an
    empty array, nor a column count different from ``n_features`` (when given).
    """
    try:
        X = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EMInputError(f"{what} must be a numeric array: {exc}") from None
    if X.ndim == 1 and n_features is not None and X.shape[0] == n_features:
        X = X[None, :]
    if X.ndim != 2:
        raise EMInputError(f"{what} must be 2-D (n_samples, n_features), got shape {X.shape}")
    if X.shape[0] == 0 or X.shape[1] == 0:
        raise EMInputError(f"{what} is empty (shape {X.shape}); at least one observation is needed")
    if n_features is not None and X.shape[1] != n_features:
        raise EMInputError(f"{what} has {X.shape[1]} features but the model was fitted with {n_features}")
    if np.isinf(X).any():
        r, c = np.argwhere(np.isinf(X))[0]
        raise EMInputError(f"{what} contains inf (row {r}, column {c}); use NaN for a missing value")
    allnan = np.isnan(X).all(axis=1)
    if allnan.any():
        raise EMInputError(
            f"{what} row {int(np.flatnonzero(allnan)[0])} has no observed dimension "
            f"(all NaN); drop such rows before mapping"
        )
    return X


def check_columns_observed(X: np.ndarray, what: str = "X") -> None:
    """Raise :class:`EMInputError` if a column of X is never observed (no data to estimate it)."""
    never = np.isnan(X).all(axis=0)
    if never.any():
        raise EMInputError(
            f"{what} column(s) {np.flatnonzero(never).tolist()} are never observed; "
            f"the mixture cannot be estimated on them"
        )


def _chol(S: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor, with growing jitter if S is numerically not positive definite."""
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        scale = max(float(np.trace(S)) / S.shape[0], 1e-300)
        for jit in (1e-10, 1e-8, 1e-6, 1e-4, 1e-2):
            try:
                return np.linalg.cholesky(S + jit * scale * np.eye(S.shape[0]))
            except np.linalg.LinAlgError:
                continue
    raise CoopsimError("covariance is not positive definite even after regularisation")


@dataclass
class EStepResult:
    """Output of one E-step.

    log_prob: (n, N) log c_j + log N(o_i^obs; ...);  log_norm: (n,) log p(o_i | S);
    resp: (n, N) w_ij (5.10);  cond: per (pattern, state) (B, C) with B = R^mis,obs (R^obs,obs)^-1 and
    C the conditional covariance of the missing block (None for complete patterns).
    """

    log_prob: np.ndarray
    log_norm: np.ndarray
    resp: np.ndarray
    cond: list[list[tuple[np.ndarray, np.ndarray] | None]]

    @property
    def log_likelihood(self) -> float:
        """L(S) = sum_i log p(o_i | S) (5.4)-(5.5)."""
        return float(self.log_norm.sum())


def _batched_chol(S: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of a stack (N, d, d); a state that fails gets :func:`_chol`'s jitter."""
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return np.stack([_chol(s) for s in S])


#: rows x states x dims handled per block of the E-step (bounds the temporary memory to ~32 MB)
_BLOCK_ELEMENTS = 1 << 22
#: largest per-pattern table of second-moment products kept between EM iterations (~32 MB)
_CACHE_ELEMENTS = 1 << 22


def log_gaussian(
    data: PatternData, means: np.ndarray, covariances: np.ndarray, need_cond: bool = True
) -> tuple[np.ndarray, CondCache]:
    """log N(o_i^obs; mu_j^obs, R_j^obs,obs) for every row i and state j (marginal over observed dims).

    Per missingness pattern, the Cholesky factors L_j of the marginal covariances are computed as one
    batch and the whitened residuals of all states come from a single matrix product
    X_obs [L_1^-T ... L_N^-T], so (x - mu_j)^T R_j^-1 (x - mu_j) = |x L_j^-T - mu_j L_j^-T|^2.

    Returns the (n, N) log densities and, when ``need_cond``, the per (pattern, state) conditional
    regression ``B`` and covariance ``C`` of the missing block used by the M-step (5.11)-(5.12).
    """
    N = means.shape[0]
    out = np.empty((data.n, N))
    cond: CondCache = []
    for pat in data.patterns:
        o, m = pat.obs, pat.mis
        d = len(o)
        if pat.rows is None:
            S, mu = covariances, means
        else:
            S, mu = covariances[:, o[:, None], o[None, :]], means[:, o]
        L = _batched_chol(S)
        # P_j = L_j^-T (precision Cholesky); W = [P_1 ... P_N] is (d, N d)
        P = np.swapaxes(np.linalg.inv(L), 1, 2)
        W = np.ascontiguousarray(np.swapaxes(P, 0, 1).reshape(d, N * d))
        shift = np.einsum("jd,jde->je", mu, P).reshape(N * d)
        logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
        const = -0.5 * (d * _LOG_2PI + logdet)
        step = max(1, _BLOCK_ELEMENTS // (N * d))
        for a in range(0, pat.n, step):
            Y = pat.X_obs[a : a + step] @ W
            Y -= shift
            Y3 = Y.reshape(-1, N, d)
            val = np.einsum("ijk,ijk->ij", Y3, Y3)
            val *= -0.5
            val += const
            if pat.rows is None:
                out[a : a + step] = val
            else:
                out[pat.rows[a : a + step]] = val
        if need_cond and len(m):
            S_mo = covariances[:, m[:, None], o[None, :]]
            B = (S_mo @ P) @ np.swapaxes(P, 1, 2)  # R^mis,obs (R^obs,obs)^-1
            C = covariances[:, m[:, None], m[None, :]] - B @ np.swapaxes(S_mo, 1, 2)
            cond.append([(B[j], C[j]) for j in range(N)])
        else:
            cond.append([None] * N)
    return out, cond


def e_step(
    data: PatternData, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray, need_cond: bool = True
) -> EStepResult:
    """Expectation step (5.10): responsibilities w_ij = eta c_j N(o_i - mu_j, R_j) on observed dims.

    ``weights``: c_j (N,), or one row of c_j per missingness pattern of ``data`` (P, N) (the dynamic
    EM's per-view state probabilities, ``DynamicEM.view_weights``)."""
    log_prob, cond = log_gaussian(data, means, covariances, need_cond=need_cond)
    with np.errstate(divide="ignore"):
        lw = np.log(weights)
    if lw.ndim == 1:
        log_prob += lw
    else:
        for p, pat in enumerate(data.patterns):
            if pat.rows is None:
                log_prob += lw[p]
            else:
                log_prob[pat.rows] += lw[p]
    top = log_prob.max(axis=1, keepdims=True)
    resp = np.exp(log_prob - top)
    tot = resp.sum(axis=1, keepdims=True)
    resp /= tot
    log_norm = (top + np.log(tot)).ravel()
    return EStepResult(log_prob=log_prob, log_norm=log_norm, resp=resp, cond=cond)


def _weighted_moments(pat: Pattern, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-state moments of a pattern's observed values: sum_i w_ij, sum_i w_ij x_i, sum_i w_ij x_i x_i^T.

    The second moments come from one matrix product W^T [x_i,a x_i,b]_(a<=b) per block of rows (the
    upper triangle of every x_i x_i^T as a row), instead of one weighted outer product per state.  The
    products do not change between EM iterations: they are kept on the pattern when they hold at most
    ``_CACHE_ELEMENTS`` values, else recomputed block by block.
    """
    N, d = W.shape[1], pat.X_obs.shape[1]
    iu0, iu1 = np.triu_indices(d)
    M0 = W.sum(axis=0)
    M1 = W.T @ pat.X_obs
    M2u = np.zeros((N, iu0.size))
    cache = pat.n * iu0.size <= _CACHE_ELEMENTS
    if cache and pat.products is None:
        pat.products = pat.X_obs[:, iu0] * pat.X_obs[:, iu1]
    step = max(1, _BLOCK_ELEMENTS // iu0.size)
    for a in range(0, pat.n, step):
        Xb = pat.X_obs[a : a + step]
        prod = pat.products[a : a + step] if cache else Xb[:, iu0] * Xb[:, iu1]
        M2u += W[a : a + step].T @ prod
    M2 = np.empty((N, d, d))
    M2[:, iu0, iu1] = M2u
    M2[:, iu1, iu0] = M2u
    return M0, M1, M2


def sufficient_statistics(
    data: PatternData, resp: np.ndarray, means: np.ndarray, cond: CondCache
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Expected complete-data sufficient statistics of the missing-data EM (the sums behind (5.11)-(5.13)).

    S0_j = sum_i w_ij, S1_j = sum_i w_ij E[o_i | o_i^obs, s_j], S2_j = sum_i w_ij E[o_i o_i^T | o_i^obs, s_j].
    ``means`` and ``cond`` are those of the E-step that gave ``resp``: under state j a row's missing
    block is completed by its conditional expectation x^mis = mu^mis + B_j (x^obs - mu^obs), linear in
    x^obs, so the completed moments follow exactly from the moments of x^obs
    (:func:`_weighted_moments`), and the conditional covariance C_j is added to the missing block of
    the second moment.  These sums are what :class:`~coopsim.topo.dynamic_em.DynamicEM` keeps for rows
    that left its buffer (they add up over any split of the rows).
    """
    N, D = means.shape
    S0 = np.zeros(N)
    S1 = np.zeros((N, D))
    S2 = np.zeros((N, D, D))
    for p, pat in enumerate(data.patterns):
        o, m = pat.obs, pat.mis
        W = resp if pat.rows is None else resp[pat.rows]
        M0, M1, M2 = _weighted_moments(pat, W)
        S0 += M0
        if len(m) == 0:
            S1 += M1
            S2 += M2
            continue
        B = np.stack([cond[p][j][0] for j in range(N)])  # (N, |m|, d)
        C = np.stack([cond[p][j][1] for j in range(N)])  # (N, |m|, |m|)
        c = means[:, m] - np.einsum("jmd,jd->jm", B, means[:, o])  # x^mis = B x^obs + c
        BM1 = np.einsum("jmd,jd->jm", B, M1)
        BM2 = B @ M2  # (N, |m|, d)
        S1[:, o] += M1
        S1[:, m] += BM1 + M0[:, None] * c
        S2[:, o[:, None], o[None, :]] += M2
        cross = BM2 + c[:, :, None] * M1[:, None, :]  # sum w x^mis x^obs^T
        S2[:, m[:, None], o[None, :]] += cross
        S2[:, o[:, None], m[None, :]] += np.swapaxes(cross, 1, 2)
        cm = BM1[:, :, None] * c[:, None, :]
        S2[:, m[:, None], m[None, :]] += (
            BM2 @ np.swapaxes(B, 1, 2)
            + cm
            + np.swapaxes(cm, 1, 2)
            + M0[:, None, None] * (c[:, :, None] * c[:, None, :] + C)
        )
    return S0, S1, S2


def m_step(
    data: PatternData,
    resp: np.ndarray,
    means: np.ndarray,
    covariances: np.ndarray,
    cond: CondCache,
    reg: np.ndarray,
    min_mass: float = 1e-10,
    prior: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Maximization step (5.11)-(5.13) of the missing-data EM.

    The moments come from :func:`sufficient_statistics`; ``prior`` = (S0, S1, S2) of rows that are
    not in ``data`` any more (the statistics a stream keeps for rows that left its buffer) is added to
    them, so those rows count in the means, covariances and c_j exactly as when they were last seen.
    ``reg`` (D,) is added to each covariance's diagonal.  A state whose total responsibility is below
    ``min_mass`` keeps its old mean and covariance.

    Returns (c, mu, R, occupancy) with occupancy_j = sum_i w_ij (+ the prior's S0_j).
    """
    N, D = means.shape
    S0, S1, S2 = sufficient_statistics(data, resp, means, cond)
    if prior is not None:
        S0 = S0 + prior[0]
        S1 = S1 + prior[1]
        S2 = S2 + prior[2]
    occupancy = S0.copy()
    new_means = means.copy()
    new_covs = covariances.copy()
    ok = S0 > min_mass
    if ok.any():
        mu = S1[ok] / S0[ok, None]
        new_means[ok] = mu
        R = S2[ok] / S0[ok, None, None] - mu[:, :, None] * mu[:, None, :]
        R = 0.5 * (R + np.swapaxes(R, 1, 2))
        R[:, np.arange(D), np.arange(D)] += reg
        new_covs[ok] = R
    w = np.maximum(S0, 0.0)  # (5.13) with lambda = t (the normalisation below)
    tot = w.sum()
    w = w / tot if tot > 0 else np.full(N, 1.0 / N)
    return w, new_means, new_covs, occupancy


def state_entropy(resp: np.ndarray, eps: float = 1e-300) -> np.ndarray:
    """H_j = sum_i w_ij log w_ij (5.16) for every state j (non-positive)."""
    return np.sum(resp * np.log(np.maximum(resp, eps)), axis=0)


def bhattacharyya(mu1: np.ndarray, R1: np.ndarray, mu2: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Bhattacharyya distance between every pair of Gaussians of two sets: (N1, N2) array.

    D_B = 1/8 d^T R^-1 d + 1/2 log(|R| / sqrt(|R1||R2|)), R = (R1 + R2)/2 (a symmetric Gaussian
    distance used to match old and new states by ``linear_sum_assignment``).
    """
    n1, n2 = mu1.shape[0], mu2.shape[0]
    if n1 == 0 or n2 == 0:
        return np.empty((n1, n2))
    ld1 = np.linalg.slogdet(R1)[1]
    ld2 = np.linalg.slogdet(R2)[1]
    # every pair at once (was a Python double loop: 70 ms for 17 x 17 states, the server's id matching)
    R = 0.5 * (R1[:, None] + R2[None, :]).reshape(n1 * n2, *R1.shape[1:])
    L = _batched_chol(R)
    d = (mu1[:, None, :] - mu2[None, :, :]).reshape(n1 * n2, -1)
    z = np.linalg.solve(L, d[:, :, None])[:, :, 0]  # L z = d (L lower triangular)
    ld = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    out = (0.125 * (z * z).sum(axis=1) + 0.5 * ld).reshape(n1, n2) - 0.25 * (ld1[:, None] + ld2[None, :])
    return out
