"""Topological localization (thesis ch. 3): forward-backward, Viterbi and the windowed online Localizer.

All recursions run in log form.  The forward and backward steps use a scaled matrix product
(exp of log-values shifted by their maximum); the columns (rows) whose scaled sum underflows are
recomputed with a product scaled e^690 higher, and those that still underflow with an exact
log-sum-exp, so that blocked transitions (a_ij = 0) and extreme emissions
(|log b| ~ 1000) stay exact while the common case costs one BLAS matrix-vector product per step.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import sparse
from scipy.special import logsumexp
from scipy.stats import chi2

from coopsim.errors import CoopsimError
from coopsim.topo import _kernels

log = logging.getLogger(__name__)

_TINY = 1e-250  # scaled sums below this are recomputed at a second scale, then exactly in log space
_SHIFT = 690.0  # second scale: exp(log alpha - max + 690) <= e^690 cannot overflow a sum of < 1e8 terms


class LocalizationError(CoopsimError):
    """Bad localization input, or an observation sequence impossible under the model."""


# --------------------------------------------------------------------------------------------------
# input checks


def _check(log_b: Any, A: Any, pi: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    log_b = np.asarray(log_b, dtype=float)
    A = np.asarray(A, dtype=float)
    pi = np.asarray(pi, dtype=float).reshape(-1)
    if log_b.ndim != 2:
        raise LocalizationError(f"log_b must be (T, N), got shape {log_b.shape}")
    T, N = log_b.shape
    if A.shape != (N, N):
        raise LocalizationError(f"A must be ({N}, {N}) to match log_b, got {A.shape}")
    if pi.shape != (N,):
        raise LocalizationError(f"pi must have {N} entries, got {pi.shape}")
    if T == 0 or N == 0:
        raise LocalizationError("log_b must have at least one row and one state")
    if np.any(np.isnan(log_b)) or np.any(log_b == np.inf):
        raise LocalizationError("log_b must not contain NaN or +inf")
    if not np.all(np.isfinite(A)) or np.any(A < 0) or not np.allclose(A.sum(1), 1.0, atol=1e-6):
        raise LocalizationError("A must be row-stochastic (non-negative rows summing to 1)")
    if not np.all(np.isfinite(pi)) or np.any(pi < 0) or not math.isclose(pi.sum(), 1.0, abs_tol=1e-6):
        raise LocalizationError("pi must be a probability vector")
    return log_b, A, pi


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


# --------------------------------------------------------------------------------------------------
# one-step recursions (log form)


def _lse0(Z: np.ndarray) -> np.ndarray:
    """log sum exp over axis 0 of a 2-D array; -inf for all -inf columns (no scipy call overhead)."""
    M = Z.max(axis=0)
    M = np.where(M > -np.inf, M, 0.0)
    with np.errstate(divide="ignore"):
        return M + np.log(np.exp(Z - M).sum(axis=0))


def _scaled_exp(x: np.ndarray) -> np.ndarray:
    """exp(x) for x <= 690 with the values below e^-700 flushed to 0.

    Subnormal numbers (below ~e^-708) make BLAS products up to ~20x slower; terms that small cannot
    change a sum the callers keep (>= _TINY) by more than N * 1e-54 relative.
    """
    e = np.exp(x)
    e[x < -700.0] = 0.0
    return e


def _predict(la: np.ndarray, A: np.ndarray, logA: np.ndarray, e: np.ndarray | None = None) -> np.ndarray:
    """log sum_i exp(la_i) a_ij for every j (the bracket of (3.18)).

    Scaled matrix product, exact log-sum-exp for the columns whose scaled sum underflows.
    e: exp(la - max la) when the caller already has it.
    """
    m = la.max()
    if m == -np.inf:
        return np.full(A.shape[1], -np.inf)
    s = (_scaled_exp(la - m) if e is None else e) @ A
    bad = s < _TINY
    if not bad.any():
        return np.log(s) + m
    out = _log(s) + m
    # second level: the same product scaled by exp(_SHIFT) more, then exact log-sum-exp if needed
    s2 = _scaled_exp(la - (m - _SHIFT)) @ A[:, bad]
    r = _log(s2) + (m - _SHIFT)
    still = s2 < _TINY
    if still.any():
        r[still] = _lse0(la[:, None] + logA[:, bad][:, still])
    out[bad] = r
    return out


def _back(v: np.ndarray, A: np.ndarray, logA: np.ndarray) -> np.ndarray:
    """log sum_j a_ij exp(v_j) for every i ((3.19) with v = log b(o_{t+1}) + log beta_{t+1})."""
    m = v.max()
    if m == -np.inf:
        return np.full(A.shape[0], -np.inf)
    s = A @ _scaled_exp(v - m)
    bad = s < _TINY
    if not bad.any():
        return np.log(s) + m
    out = _log(s) + m
    s2 = A[bad, :] @ _scaled_exp(v - (m - _SHIFT))
    r = _log(s2) + (m - _SHIFT)
    still = s2 < _TINY
    if still.any():
        r[still] = _lse0(logA[bad, :][still].T + v[:, None])
    out[bad] = r
    return out


#: the Localizer steps over a CSR copy of A when the map has at least this many states and at most
#: this share of non-zero transitions (O(nnz) per step instead of O(N^2))
SPARSE_MIN_N = 256
SPARSE_MAX_DENSITY = 0.1


class SparseTransitions:
    """A row-stochastic A held as CSR (rows of A) and CSR of A^T (its columns), for O(nnz) steps.

    :meth:`predict` and :meth:`back` are :func:`_predict` and :func:`_back` over the non-zero a_ij
    only - the same scaled products with the same second-scale and exact log-sum-exp fall-backs, so
    the results equal the dense ones up to the summation order (zeros add nothing to either sum).
    """

    def __init__(self, A: Any) -> None:
        self.rows = sparse.csr_matrix(A, dtype=float)
        self.rows.eliminate_zeros()
        self.rows.sort_indices()
        self.cols = self.rows.T.tocsr()
        self.cols.sort_indices()
        self.shape = self.rows.shape
        self._log_rows = np.log(self.rows.data)
        self._log_cols = np.log(self.cols.data)
        self._seg_rows = self._segments(self.rows)
        self._seg_cols = self._segments(self.cols)

    @property
    def nnz(self) -> int:
        return int(self.rows.nnz)

    @staticmethod
    def _segments(M: sparse.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
        """(rows with a non-zero, their first entry) of M, for segmented reductions over all rows."""
        rows = np.flatnonzero(np.diff(M.indptr) > 0)
        return rows, M.indptr[rows]

    def _exact(
        self, M: sparse.csr_matrix, logdata: np.ndarray, seg: tuple, picks: np.ndarray, x: np.ndarray
    ) -> np.ndarray:
        """log sum_k exp(x_k + log m_rk) over the non-zeros of rows ``picks`` of M (-inf if none):
        one vectorised segmented log-sum-exp, over all rows at once when most are asked for."""
        if picks.size * 4 >= M.shape[0]:
            rows, starts = seg
            lens = np.diff(np.append(starts, M.nnz))
            v = x[M.indices] + logdata
            full = np.full(M.shape[0], -np.inf)
            if rows.size:
                full[rows] = _segment_lse(v, starts, lens)
            return full[picks]
        out = np.full(picks.size, -np.inf)
        lens = M.indptr[picks + 1] - M.indptr[picks]
        has = lens > 0
        if has.any():
            lens = lens[has]
            offs = np.cumsum(lens) - lens
            pos = np.repeat(M.indptr[picks[has]] - offs, lens) + np.arange(int(lens.sum()))
            out[has] = _segment_lse(x[M.indices[pos]] + logdata[pos], offs, lens)
        return out

    def _apply(
        self, M: sparse.csr_matrix, logdata: np.ndarray, seg: tuple, x: np.ndarray, e: np.ndarray | None
    ) -> np.ndarray:
        """log sum_k m_rk exp(x_k) for every row r of M: the scaled product, the second scale for the
        rows whose sum underflows, the exact log-sum-exp for those that still do."""
        if _kernels.AVAILABLE:
            return _kernels.sparse_apply(M.indptr, M.indices, M.data, logdata, x)
        m = x.max()
        if m == -np.inf:
            return np.full(M.shape[0], -np.inf)
        s = M @ (_scaled_exp(x - m) if e is None else e)
        bad = s < _TINY
        if not bad.any():
            return np.log(s) + m
        out = _log(s) + m
        s2 = M @ _scaled_exp(x - (m - _SHIFT))
        out[bad] = _log(s2[bad]) + (m - _SHIFT)
        still = np.flatnonzero(bad & (s2 < _TINY))
        if still.size:
            out[still] = self._exact(M, logdata, seg, still, x)
        return out

    def predict(self, la: np.ndarray, e: np.ndarray | None = None) -> np.ndarray:
        """log sum_i exp(la_i) a_ij for every j, as :func:`_predict`."""
        return self._apply(self.cols, self._log_cols, self._seg_cols, la, e)

    def back(self, v: np.ndarray) -> np.ndarray:
        """log sum_j a_ij exp(v_j) for every i, as :func:`_back`."""
        return self._apply(self.rows, self._log_rows, self._seg_rows, v, None)


def _segment_lse(v: np.ndarray, starts: np.ndarray, lens: np.ndarray) -> np.ndarray:
    """log-sum-exp of the consecutive non-empty segments of v starting at ``starts``."""
    mx = np.maximum.reduceat(v, starts)
    shift = np.where(mx > -np.inf, mx, 0.0)
    with np.errstate(divide="ignore"):
        return shift + np.log(np.add.reduceat(np.exp(v - np.repeat(shift, lens)), starts))


def sparse_transitions(A: np.ndarray) -> SparseTransitions | None:
    """CSR form of A when it is big and sparse enough to gain (:data:`SPARSE_MIN_N`,
    :data:`SPARSE_MAX_DENSITY`), else None (the dense BLAS product is the faster step)."""
    N = A.shape[0]
    if N < SPARSE_MIN_N:
        return None
    nnz = int(np.count_nonzero(A))
    if nnz > SPARSE_MAX_DENSITY * N * N:
        return None
    return SparseTransitions(A)


def _backward_sparse(log_b: np.ndarray, S: SparseTransitions) -> np.ndarray:
    """:func:`_backward_log` over a :class:`SparseTransitions`."""
    T, N = log_b.shape
    lbeta = np.zeros((T, N))
    for t in range(T - 2, -1, -1):
        cur = S.back(log_b[t + 1] + lbeta[t + 1])
        mm = cur.max()
        lbeta[t] = cur - mm if mm > -np.inf else cur
    return lbeta


def _use_kernels(N: int) -> bool:
    """The compiled recursions (:mod:`coopsim.topo._kernels`) serve small maps when numba is present."""
    return _kernels.AVAILABLE and N <= _kernels.SMALL_N


def _forward_log(log_b: np.ndarray, A: np.ndarray, log_pi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised log alpha (T, N) and the log scale factors log c_t (T,) with sum = log P(O)."""
    T, N = log_b.shape
    logA = _log(A)
    if _use_kernels(N):
        la, logc, bad_t = _kernels.forward(np.ascontiguousarray(log_b), A, logA, log_pi)
        if bad_t >= 0:
            raise LocalizationError(f"observation sequence impossible under the model at t={bad_t}")
        return la, logc
    la = np.empty((T, N))
    logc = np.empty(T)
    cur = log_pi + log_b[0]  # (3.20)
    e = None  # exp(la[t-1] - max): alpha in scaled linear form
    for t in range(T):
        if t > 0:
            cur = _predict(la[t - 1], A, logA, e) + log_b[t]  # (3.18)
        m = cur.max()
        if m == -np.inf:
            raise LocalizationError(f"observation sequence impossible under the model at t={t}")
        e = _scaled_exp(cur - m)
        z = m + math.log(e.sum())
        la[t] = cur - z
        logc[t] = z
    return la, logc


def _backward_log(log_b: np.ndarray, A: np.ndarray) -> np.ndarray:
    """log beta (T, N), each row shifted to max 0 (posteriors are scale free) (3.19), (3.21)."""
    T, N = log_b.shape
    logA = _log(A)
    if _use_kernels(N):
        return _kernels.backward(np.ascontiguousarray(log_b), A, logA)
    lbeta = np.zeros((T, N))
    for t in range(T - 2, -1, -1):
        cur = _back(log_b[t + 1] + lbeta[t + 1], A, logA)
        mm = cur.max()
        lbeta[t] = cur - mm if mm > -np.inf else cur
    return lbeta


def _lse(x: np.ndarray) -> float:
    """log sum exp of a 1-D array (scipy's logsumexp costs ~20 us a call, this ~3)."""
    m = x.max()
    if m == -np.inf:
        return -math.inf
    return float(m + math.log(np.exp(x - m).sum()))


def _normalise_rows(x: np.ndarray) -> np.ndarray:
    return np.exp(x - logsumexp(x, axis=1, keepdims=True))


# --------------------------------------------------------------------------------------------------
# public batch functions


def forward_filter(log_b: Any, A: Any, pi: Any) -> np.ndarray:
    """Filtered posteriors P(q_t = s_i | o_1..o_t), (T, N): the normalised alpha of (3.17)-(3.20).

    log_b: (T, N) log emission likelihoods log b_i(o_t); A: (N, N) row-stochastic a_ij (zeros
    allowed); pi: (N,) initial distribution (3.8).
    """
    log_b, A, pi = _check(log_b, A, pi)
    la, _ = _forward_log(log_b, A, _log(pi))
    return np.exp(la)


def forward_backward(log_b: Any, A: Any, pi: Any) -> tuple[np.ndarray, float]:
    """Smoothed posteriors gamma_t(i) = P(q_t = s_i | O_T) (3.16) and log P(O_T) (3.22).

    Returns (gamma (T, N), log_likelihood).
    """
    log_b, A, pi = _check(log_b, A, pi)
    if _use_kernels(A.shape[0]):
        gamma, ll, exact = _kernels.forward_backward_scaled(np.ascontiguousarray(log_b), A, pi)
        if exact:
            return gamma, float(ll)
    la, logc = _forward_log(log_b, A, _log(pi))
    lbeta = _backward_log(log_b, A)
    gamma = _kernels.posteriors(la, lbeta) if _use_kernels(A.shape[0]) else _normalise_rows(la + lbeta)
    return gamma, float(logc.sum())


def viterbi(log_b: Any, A: Any, pi: Any) -> tuple[np.ndarray, float]:
    """Most probable state sequence argmax_Q P(Q | O_T) (3.24) and its log joint log P(Q*, O_T).

    Returns (path (T,) of state indices, log_prob).
    """
    log_b, A, pi = _check(log_b, A, pi)
    T, N = log_b.shape
    logA = _log(A)
    if _use_kernels(N):
        path, log_prob = _kernels.viterbi(np.ascontiguousarray(log_b), logA, _log(pi))
        if log_prob == -np.inf:
            raise LocalizationError("observation sequence impossible under the model (Viterbi)")
        return path, float(log_prob)
    back = np.empty((T, N), dtype=np.intp)
    delta = _log(pi) + log_b[0]
    back[0] = -1
    for t in range(1, T):
        scores = delta[:, None] + logA  # (i, j)
        arg = np.argmax(scores, axis=0)
        back[t] = arg
        delta = scores[arg, np.arange(N)] + log_b[t]
    last = int(np.argmax(delta))
    log_prob = float(delta[last])
    if log_prob == -np.inf:
        raise LocalizationError("observation sequence impossible under the model (Viterbi)")
    path = np.empty(T, dtype=np.intp)
    path[-1] = last
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, log_prob


def entropy(p: np.ndarray) -> float:
    """Shannon entropy -sum p log p (nats)."""
    p = np.asarray(p, dtype=float)
    nz = p[p > 0]
    return float(-(nz * np.log(nz)).sum())


# --------------------------------------------------------------------------------------------------
# window length from the tau bound


def window_from_tau(
    A: np.ndarray, delta: np.ndarray, epsilon: float = 0.01, T_min: int = 4, T_max: int = 64
) -> tuple[int, float]:
    """Window length T from the decay bound beta <= tau^k (3.50)-(3.52).

    tau = max_i sum_j a_ij delta_j (3.50), where delta_j < 1 bounds the (normalised) emission of
    state j; T is the smallest k with tau^k <= epsilon, clipped to [T_min, T_max].
    Returns (T, tau).
    """
    A = np.asarray(A, dtype=float)
    delta = np.clip(np.asarray(delta, dtype=float), 0.0, 1.0)
    if A.size == 0:
        return T_min, 0.0
    tau = float(np.max(A @ delta))
    if tau <= 0.0:
        return T_min, tau
    if tau >= 1.0:
        return T_max, tau
    T = math.ceil(math.log(epsilon) / math.log(tau))
    return int(min(max(T, T_min), T_max)), tau


# --------------------------------------------------------------------------------------------------
# online localizer


@dataclass
class LocalizerConfig:
    """Parameters of the windowed online localizer (3.39)-(3.53).

    T: window length in steps; None -> from the tau bound (3.50)-(3.52) with ``epsilon``.
    epsilon: influence bound tau^T <= epsilon used to choose T.
    T_min, T_max: clip of the automatic T.
    normalise: carry the normalised alpha of the previous window into the next one (3.53); when
        False every window restarts from pi without any connection to the previous one (3.44).
    H_lost: "ambiguous" when the filtered posterior's entropy exceeds H_lost * log N.
    outside_quantile: "outside the map" when no state component explains the observation:
        min_i Mahalanobis^2 > chi2.ppf(outside_quantile, d_observed).
    new_state_mass: total probability given to states that appear in a map update (then renormalised).
    emission_scale: β in (0, 1]: the filter uses β log b_i(o_t) (a tempered emission). The thesis's
        HMM takes consecutive observations as independent given the state; a robot's observations 0.5 s
        apart are strongly correlated, so with β = 1 each one counts as fresh evidence and a
        high-dimensional emission swamps the transition model (the posterior flips 0/1 between
        look-alike states). β < 1 discounts each observation; 1 is the thesis's filter.
    """

    T: int | None = None
    epsilon: float = 0.01
    T_min: int = 4
    T_max: int = 64
    normalise: bool = True
    H_lost: float = 0.9
    outside_quantile: float = 0.999
    new_state_mass: float = 0.05
    emission_scale: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.emission_scale <= 1:
            raise LocalizationError("LocalizerConfig.emission_scale must be in (0, 1]")
        if self.T is not None and self.T < 1:
            raise LocalizationError(f"LocalizerConfig.T must be >= 1, got {self.T}")
        if not 0 < self.epsilon < 1:
            raise LocalizationError("LocalizerConfig.epsilon must be in (0, 1)")
        if not 1 <= self.T_min <= self.T_max:
            raise LocalizationError("LocalizerConfig needs 1 <= T_min <= T_max")
        if not 0 < self.H_lost <= 1:
            raise LocalizationError("LocalizerConfig.H_lost must be in (0, 1]")


class Posterior(Mapping):
    """The filtered posterior by state id: a read-only mapping id -> probability over an array.

    Building a dict of N floats costs more than the whole sparse filter step on a map of thousands of
    states (~0.3 ms at N = 5000); this view holds the (N,) array and the Localizer's id index and
    answers ``post[id]``, ``list(post)``, ``post.values()``, ``dict(post)`` like the dict it replaces.
    """

    __slots__ = ("_ids", "_index", "_p")

    def __init__(self, ids: list[int], index: Mapping[int, int], p: np.ndarray) -> None:
        self._ids = ids
        self._index = index
        self._p = p

    def __getitem__(self, state_id: int) -> float:
        return float(self._p[self._index[state_id]])

    def __iter__(self) -> Iterator[int]:
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, state_id: object) -> bool:
        return state_id in self._index

    def __repr__(self) -> str:
        return f"Posterior({dict(self)!r})"

    def array(self) -> np.ndarray:
        """The probabilities (N,) in the order of the ids (a copy)."""
        return self._p.copy()


@dataclass
class LocalizationEstimate:
    """What the localizer says after one observation."""

    t: int  # steps seen so far - 1
    state_id: int  # argmax of the filtered posterior
    posterior: Mapping[int, float]  # filtered P(q_t = s_i | o_1..o_t) by state id (a Posterior)
    entropy: float  # of the filtered posterior (nats)
    ambiguous: bool  # entropy > H_lost log N
    outside: bool  # no state explains the observation
    lost: bool = field(default=False)  # ambiguous or outside

    def __post_init__(self) -> None:
        self.lost = self.ambiguous or self.outside


class Localizer:
    """Windowed online forward-backward on one robot's links (3.39)-(3.53).

    Observations arrive one at a time (``update``).  The stream is cut in windows of T steps; within a
    window alpha runs forward from the window's initial distribution (3.44)/(3.53) and beta backward
    from the latest observation (3.45)-(3.47).  With ``normalise`` the window starts from the
    normalised alpha of the previous window propagated by A, which makes the filtered estimate equal
    to the full forward filter; without it every window restarts from pi.

    The state of the filter is kept per state id, so a map update (states added or removed) does not
    reset it: new states get ``new_state_mass`` and removed states' mass is renormalised away.
    """

    def __init__(
        self,
        topo_map: Any,
        robot: str,
        kind: str | None = None,
        config: LocalizerConfig | None = None,
        pi: dict[int, float] | None = None,
    ):
        self.map = topo_map
        self.robot = robot
        self.kind = kind
        self.config = config if config is not None else LocalizerConfig()
        self._pi_user = dict(pi) if pi is not None else None
        self.t = -1
        self._ids: list[int] = []
        self._map_version = -1
        self._X: list[np.ndarray] = []  # raw observations of the current window
        self._start: dict[int, float] | None = None  # log initial distribution of the window, by id
        self._start_vec: tuple[dict, np.ndarray] | None = None  # (the _start it mirrors, its vector)
        self._la: list[np.ndarray] = []  # normalised log alpha rows (N,) of the current window
        self._lb: list[np.ndarray] = []  # log b rows (N,) of the current window
        self._chi2: dict[int, float] = {}
        self._window_start_t = 0
        self.T = 1
        self.tau = float("nan")
        self._sync_map(force=True)

    # ---- map synchronisation ------------------------------------------------------------------------

    def _uniform(self) -> dict[int, float]:
        n = len(self._ids)
        return {i: -math.log(n) for i in self._ids} if n else {}

    def _remap(self, logp: dict[int, float]) -> dict[int, float]:
        """Carry a log distribution keyed by id onto the current ids (3.53 across map updates)."""
        ids = self._ids
        old = {i: v for i, v in logp.items() if i in set(ids)}
        new = [i for i in ids if i not in logp]
        if not old or all(v == -np.inf for v in old.values()):
            return self._uniform()
        vals = np.array(list(old.values()))
        z = logsumexp(vals)
        out = {i: v - z for i, v in old.items()}
        if new:
            m = self.config.new_state_mass
            for i in out:
                out[i] += math.log1p(-m)
            for i in new:
                out[i] = math.log(m / len(new))
        return {i: out[i] for i in ids}

    def _sync_map(self, force: bool = False) -> None:
        if not force and self.map.version == self._map_version:
            return
        self._ids = list(self.map.state_ids)
        self._index = {i: k for k, i in enumerate(self._ids)}
        self._map_version = self.map.version
        links = self.map.get_links(self.robot, self.kind)
        self._A = links.A
        self._sparse = sparse_transitions(self._A)
        self._logA = None if self._sparse is not None else _log(self._A)
        # the compiled online step (emission + sparse predict + normalisation in one pass) serves
        # big sparse maps of one-component states; work arrays kept across steps
        self._fused = (
            _kernels.AVAILABLE
            and self._sparse is not None
            and hasattr(self.map, "_pattern_factors")
            and getattr(self.map, "n_states", -1) == len(self._ids)
        )
        self._work = (np.empty(len(self._ids), np.int64), np.empty(len(self._ids)))
        self._packed: dict[bytes, tuple] = {}  # pattern -> (Linv, muT, LT, work)
        if self.config.T is not None:
            self.T = self.config.T
        else:
            self.T, self.tau = window_from_tau(
                self._A, self.map.recognisability(), self.config.epsilon, self.config.T_min, self.config.T_max
            )
        if self._start is None:
            self._pi0 = self._uniform()  # unknown start (2.3)
            if self._pi_user is not None:
                p = np.array([max(float(self._pi_user.get(i, 0.0)), 0.0) for i in self._ids])
                if p.sum() > 0:
                    self._pi0 = dict(zip(self._ids, _log(p / p.sum()), strict=True))
            self._start = dict(self._pi0)
        else:
            self._start = self._remap(self._start)
            self._pi0 = self._remap(self._pi0)
        self._recompute_window()

    def on_map_update(self, topo_map: Any | None = None) -> None:
        """Adopt a new map object (or re-read the current one) keeping the estimate by state id."""
        if topo_map is not None:
            self.map = topo_map
        self._sync_map(force=True)

    # ---- the window ---------------------------------------------------------------------------------

    def _start_vector(self) -> np.ndarray:
        """The window's log initial distribution in state_ids order (kept with the dict it mirrors)."""
        if self._start_vec is None or self._start_vec[0] is not self._start:
            self._start_vec = (self._start, np.array([self._start.get(i, -np.inf) for i in self._ids]))
        return self._start_vec[1]

    def _predict(self, la: np.ndarray) -> np.ndarray:
        """The bracket of (3.18) over the robot's A: O(nnz) on a big sparse map, else dense."""
        if self._sparse is not None:
            return self._sparse.predict(la)
        return _predict(la, self._A, self._logA)

    def _filter_step(self, lb_row: np.ndarray) -> np.ndarray:
        """One forward step (3.18)/(3.20) from the window's last row (or its start): normalised log alpha.

        An observation impossible under the links (every state ruled out) restarts from uniform.
        """
        if self._la:
            cur = self._predict(self._la[-1]) + lb_row
        else:
            cur = self._start_vector() + lb_row
        z = _lse(cur)
        if z == -np.inf:
            log.debug("%s: observation impossible under the links at t=%d, restarting", self.robot, self.t)
            cur = lb_row - math.log(len(self._ids))
            z = _lse(cur)
        return cur - z

    def _recompute_window(self) -> None:
        """Forward pass over the stored window with the current map (after a map update)."""
        self._la, self._lb = [], []
        if not self._X or not self._ids:
            return
        for lb_row in self.map.log_emission(np.stack(self._X)):
            self._la.append(self._filter_step(lb_row))
            self._lb.append(lb_row)

    def update(self, x: Any) -> LocalizationEstimate:
        """Take one observation (D,) over the map's features (NaN = missing) and filter."""
        self._sync_map()
        x = np.asarray(x, dtype=float).reshape(-1)
        if not self._ids:
            raise LocalizationError("cannot localize on an empty map")
        self.t += 1
        if len(self._la) >= self.T:
            # close the window: carry the normalised alpha (3.53) or restart from pi (3.44)
            if self.config.normalise:
                start = self._predict(self._la[-1])
                self._start = dict(zip(self._ids, start.tolist(), strict=True))
                self._start_vec = (self._start, start)
            else:
                self._start = dict(self._pi0)
            self._X, self._la, self._lb = [], [], []
            self._window_start_t = self.t
        step = self._fused_step(x) if self._fused else None
        if step is not None:
            lb_row, row, post, maha2, d_obs, best, H = step
        else:
            lb_row, maha2, d_obs = self._emission_and_distance(x)
            if self.config.emission_scale != 1.0:
                lb_row = self.config.emission_scale * lb_row
            row = self._filter_step(lb_row)
            post = np.exp(row)
            H = entropy(post)
            best = int(np.argmax(post))
        self._la.append(row)
        self._lb.append(lb_row)
        self._X.append(x)
        n = len(self._ids)
        ambiguous = n > 1 and H > self.config.H_lost * math.log(n)
        outside = bool(d_obs > 0 and maha2 > self._outside_threshold(d_obs))
        return LocalizationEstimate(
            t=self.t,
            state_id=self._ids[best],
            posterior=Posterior(self._ids, self._index, post),
            entropy=float(H),
            ambiguous=bool(ambiguous),
            outside=outside,
        )

    def _fused_step(self, x: np.ndarray) -> tuple | None:
        """The update's emission and filter step by :func:`coopsim.topo._kernels.online_step`, or None
        where it does not apply (a mixture state, no or non-finite observed dimension, a bad shape:
        the general path handles and reports those).  Same arithmetic as the general path."""
        m = self.map
        if x.shape != (m.n_features,):
            return None
        observed = ~np.isnan(x)
        if not observed.any() or np.isinf(x).any():
            return None
        mu, Linv, const, owner, slot, o = m._pattern_factors(observed)
        N = len(self._ids)
        if mu.shape[0] != N:  # a state with several components: the general (logsumexp) path
            return None
        key = observed.tobytes()
        packed = self._packed.get(key)
        if packed is None or packed[0] is not Linv:  # the map's factors of this pattern changed
            muT, LT = _kernels.pack_factors(mu, Linv)
            packed = self._packed[key] = (Linv, muT, LT, np.empty_like(muT))
        S = self._sparse.cols
        predict = bool(self._la)
        prev = self._la[-1] if predict else self._start_vector()
        lb, row, post = np.empty(N), np.empty(N), np.empty(N)
        lev, e = self._work
        z, maha2, best, H = _kernels.online_step(
            S.indptr,
            S.indices,
            S.data,
            self._sparse._log_cols,
            prev,
            predict,
            packed[2],
            packed[1],
            const,
            np.ascontiguousarray(x[o]),
            float(self.config.emission_scale),
            lb,
            row,
            post,
            lev,
            e,
            packed[3],
        )
        if z == -np.inf:  # impossible under the links: the general step restarts from uniform
            row = self._filter_step(lb)
            post = np.exp(row)
            H = entropy(post)
            best = int(np.argmax(post))
        return lb, row, post, float(maha2), int(o.size), int(best), H

    def _outside_threshold(self, d_obs: int) -> float:
        """chi2 quantile for d_obs observed dimensions (cached: chi2.ppf costs ~50 us)."""
        thr = self._chi2.get(d_obs)
        if thr is None:
            thr = self._chi2[d_obs] = float(chi2.ppf(self.config.outside_quantile, d_obs))
        return thr

    def _emission_and_distance(self, x: np.ndarray) -> tuple[np.ndarray, float, int]:
        if hasattr(self.map, "log_emission_and_distance"):
            lb, m2, d = self.map.log_emission_and_distance(x[None, :])
            return lb[0], float(m2[0]), int(d[0])
        return self.map.log_emission(x[None, :])[0], 0.0, 0

    # ---- estimates ----------------------------------------------------------------------------------

    @property
    def state_ids(self) -> list[int]:
        return list(self._ids)

    @property
    def window_start(self) -> int:
        """Time index of the first observation of the current window."""
        return self._window_start_t

    def filtered(self) -> np.ndarray:
        """Filtered posterior at the latest step, (N,) in state_ids order (argmax alpha)."""
        self._sync_map()
        if not self._la:
            return np.exp(self._start_vector())
        return np.exp(self._la[-1])

    def window_posteriors(self) -> np.ndarray:
        """Smoothed posteriors (k, N) for the k steps of the current window, alpha*beta (3.41)."""
        self._sync_map()
        if not self._la:
            return np.zeros((0, len(self._ids)))
        lb = np.stack(self._lb)
        lbeta = _backward_log(lb, self._A) if self._sparse is None else _backward_sparse(lb, self._sparse)
        return _normalise_rows(np.stack(self._la) + lbeta)

    def smoothed(self, lag: int) -> tuple[int, np.ndarray]:
        """Fixed-lag estimate: (time index t-lag', posterior) with lag' = min(lag, steps in window - 1)."""
        if lag < 0:
            raise LocalizationError("lag must be >= 0")
        g = self.window_posteriors()
        if g.shape[0] == 0:
            raise LocalizationError("no observation yet")
        k = min(lag, g.shape[0] - 1)
        return self.t - k, g[-1 - k]

    def viterbi(self) -> tuple[list[int], float]:
        """Most probable state-id sequence over the current window (3.24) and its log joint."""
        self._sync_map()
        if not self._la:
            return [], float("-inf")
        start = np.exp(self._start_vector())
        start = start / start.sum()
        path, lp = viterbi(np.stack(self._lb), self._A, start)
        return [self._ids[k] for k in path], lp
