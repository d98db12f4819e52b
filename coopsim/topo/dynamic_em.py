"""Dynamic EM map building (thesis ch. 5, 5.2): states, their Gaussians and how many there are.

:class:`DynamicEM` fits a Gaussian mixture with one Gaussian per state (5.1), by EM (5.10)-(5.13),
stopping when the responsibilities stop oscillating (5.14)-(5.15), and adjusts the number of states
with the entropy test (5.16) and the initialisations of 5.2.3.  It handles observations with missing
dimensions (NaN) by the missing-data EM (see :mod:`coopsim.topo.em_core`), learns incrementally from a
stream with :meth:`DynamicEM.partial_fit` (bounded recency buffer, warm start, stable state ids) and
converts to and from :class:`coopsim.topo.map.TopologicalMap`.  The rules are described in
``docs/mapping.md``.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from coopsim.topo.em_core import (
    EMInputError,
    EStepResult,
    PatternData,
    bhattacharyya,
    check_columns_observed,
    e_step,
    m_step,
    minimal_patterns,
    state_entropy,
    sufficient_statistics,
    validate_observations,
)

log = logging.getLogger(__name__)

__all__ = ["DynamicEM", "EMInputError", "NotFittedError"]

_INIT_METHODS = ("residual", "split", "combination", "uniform")

#: floor of reg_covar: keeps a state whose members coincide positive definite (the M-step's moment
#: sums lose ~1e-16 * |mu|^2 of a variance to rounding)
_MIN_REG = 1e-10


@dataclass
class _Blocks:
    """Rows kept as sufficient statistics (z units): block h holds n_h soft rows with sums s1_h (D,),
    s2_h (D, D) of their completed values and H_h = sum w log w of their responsibilities."""

    n: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    H: np.ndarray

    @classmethod
    def empty(cls, D: int) -> _Blocks:
        return cls(np.zeros(0), np.zeros((0, D)), np.zeros((0, D, D)), np.zeros(0))

    def extend(self, other: _Blocks) -> _Blocks:
        return _Blocks(
            np.concatenate([self.n, other.n]),
            np.concatenate([self.s1, other.s1]),
            np.concatenate([self.s2, other.s2]),
            np.concatenate([self.H, other.H]),
        )


class NotFittedError(EMInputError):
    """The estimator was used before ``fit``/``partial_fit``/``from_map``."""


class DynamicEM:
    """Dynamic EM topological mapping (thesis 5.2, (5.10)-(5.17)); scikit-learn style estimator.

    One Gaussian N(mu_j, R_j) per state with probability c_j.  The fit alternates EM stages and
    structure changes (figure 5.4):

    1. EM (5.10)-(5.13) until the oscillation of the responsibilities over the last ``L``
       iterations, delta = sum_j sum_i sum_l |w_ij(k) - w_ij(k-l)| (5.14)-(5.15), divided by the
       number of observations t, is below ``tol`` (Delta_delta per observation), or ``max_iter``.
    2. Entropy test (5.16).  H_j = sum_i w_ij log w_ij is ~0 both for a state that owns its
       observations and for one that owns none, so it is read together with the occupancy
       n_j = sum_i w_ij:

       * **empty**: n_j < max(``occupancy_min`` * t, ``min_count``) -> the state is pruned;
       * **ambiguous**: the normalised entropy h_j = H_j / n_j (the mean log-responsibility of the
         state's soft members, 0 = it owns them outright, log 1/2 = they are shared half/half with
         another state) is below ``H_min`` -> pruned (the worst one first, then EM again).

       If no state fails, a new state is added (when fewer than ``max_states``) and EM runs again.
       An addition whose result fails the test -- or, with ``improvement="bic"``, does not raise
       L(S) (5.4) by more than the BIC price of one state's parameters, 1/2 (D + D(D+1)/2 + 1) log t,
       our reading of "check if the new state improved (or not) the representation" (5.2.2) -- is
       undone (the model before it is restored) and counted as a rejection; after
       ``max_add_attempts`` consecutive rejections the fit stops (the number of states has stopped
       growing, the oscillation of figure 5.9).
    3. New states are initialised in turn by the methods of 5.2.3 listed in ``init_methods``:
       ``"residual"`` (1 - P(O|S): a seed observation drawn with probability proportional to
       -log P_i with P_i = p(o_i|S) / max_k p(o_k|S) per observed dimension, so observations the map
       explains badly dominate), ``"combination"`` (5.17: the average of the means and
       covariances of N_sel randomly chosen states, N_sel uniform in 2..max(2, N-1)) and
       ``"uniform"`` (mean uniform in the observed range of each feature).  We add ``"split"``: a
       seed in the tighter half (weighted 2-means) of the state whose members are the least
       Gaussian along its main axis (kurtosis below the Gaussian 3, the signature of a state
       spanning two places), which the three thesis methods rarely find in more than 2-3
       dimensions.  For residual, split and uniform the
       covariance is that of the observations nearest to the seed (the scale of a local cluster).

    Missing data: NaN marks an unobserved dimension.  inf is refused, as are all-NaN rows, never
    observed columns, empty input and a wrong number of columns (:class:`EMInputError`, a
    ``ValueError`` and ``CoopsimError``).

    Streams: :meth:`partial_fit` keeps a fixed-size **recency buffer** (ring buffer, the last
    ``buffer_size`` observations) and refits on it warm-started from the current states, with at
    most ``partial_max_iter`` EM iterations per stage and ``partial_max_add_attempts`` additions, so
    its cost depends on ``buffer_size`` and not on the length of the stream.  An EM iteration costs
    n x N Gaussian evaluations (rows x states), so with a fixed buffer the cost still grows with the
    map; ``partial_max_work`` (None: no bound) caps a call's EM iterations, over all its stages, at
    ``partial_max_work / (n N)`` (at least L + 1, so that convergence can be seen): the cost per call
    is then flat in N too.  The fit is warm-started, so a stage cut short goes on at the next call
    from where it stopped (every iteration raises the likelihood); an addition is tried only on a
    converged fit, and one whose EM has not converged when the budget runs out is undone untested
    (the map grows only when its EM has settled).  With
    ``keep_statistics`` (default) a row that leaves the buffer is not forgotten: under the model of
    that moment its expected sufficient statistics -- w_ij, w_ij E[o | o^obs, s_j],
    w_ij E[o o^T | o^obs, s_j] (missing dimensions completed as in the M-step) and w_ij log w_ij --
    are added to a **block** per state (a Gaussian summary with a soft count n_h).  Every E-step
    re-assigns the blocks to the current states as n_h virtual samples of their Gaussian
    (hierarchical EM), every M-step adds the assigned blocks' sums to the buffer's
    (``em_core.m_step(prior=...)``), and the entropy test counts them in n_j and H_j; after each
    call the blocks of one state are merged, so there are at most N of them.  So a place whose rows
    left the buffer keeps its state, mean, covariance and c_j, and a block follows its place when the
    states change (a state that spanned two places when the rows left cannot hold on to them).
    Without ``keep_statistics`` a place that is no longer observed loses its rows from the buffer
    and its state is pruned as empty (a map that follows a changing world).

    Missing data in the structure search (``missing_aware``, off by default): heterogeneous robots' rows
    share few dims (the ATRV-Jr's and the blimp's blocks meet only in the ground surface), so a
    state that owns one kind's rows has no data on the other block. The BIC price of an addition
    then counts only the parameters the new state's rows inform (:meth:`_informed_parameters`), and
    the covariance of a new state comes from its nearest rows with a dim a row does not observe
    counting as distance 1 (:meth:`_local_covariance`). With ``missing_aware=False`` (the default:
    in a 2-hour mission the aware search's larger map made the server's update cost grow 3x, see
    docs/mapping.md "The BIC price with missing data") the price is that of all D
    dims and neighbours are ranked on their observed dims only: on one earthquake mission's rows it
    kept 7-8 states where a Gaussian mixture of each kind's rows alone has its lowest BIC at 10 and
    15 components (docs/mapping.md; 6-14 with the aware search).

    Per-view structure search (``view_search``, off by default) and per-view state probabilities
    (``view_weights``, off by default), docs/mapping.md "Per-view structure search". A *view* is the
    set of dims one robot kind observes, found from the missingness patterns (:meth:`_views`). With
    ``view_search`` the additions take the views in turn: the new state is seeded by the 5.2.3
    methods on that view's rows only, with the features' whole variance on the other views' dims
    (:meth:`_view_new_state`), and it is kept when the gain in L(S) (5.4) on that view's rows exceeds
    that view's BIC price 1/2 (d_v + d_v(d_v+1)/2 + 1) log t_v and L(S) of all rows rises; the search
    stops after ``max_add_attempts`` consecutive rejections per view. With ``view_weights`` the
    E-step (5.10) uses c_j^(v), (5.13) on view v's rows (:meth:`_view_probabilities`), in place of
    the shared c_j: with one c_j a state holding one kind's place and the other kind's (any other)
    place saves weight against two single-kind states, so the likelihood pairs the kinds' places
    in states at random. Rows of several views (co-observation rows) and of none use c_j; the map
    keeps c_j as its priors. On one mission's rows the two together keep 15-19 states where the
    default keeps 7-9; the search alone, or the weights alone, do not raise the pooled purity.

    State ids are stable: after each fit the new states are matched to the states before it by
    ``scipy.optimize.linear_sum_assignment`` on the Bhattacharyya distance; pairs closer than
    ``match_threshold`` keep the old id, the others get fresh ids; an id is never reused.

    Covariances are regularised by ``reg_covar`` (at least 1e-10) times each feature's variance (fixed
    at the first fit), so the estimator is robust to data that were not standardised.

    Learned attributes: ``n_states_``, ``weights_`` (c_j), ``means_``, ``covariances_``,
    ``state_ids_``, ``n_iter_`` (EM iterations of the last call), ``converged_`` (last EM stage),
    ``n_states_history_`` (number of states at every EM iteration of the last fit, figure 5.9; appended
    by partial_fit, bounded), ``entropy_`` (h_j), ``occupancy_`` (n_j), ``lower_bound_`` (mean log
    p(o_i|S)), ``n_features_in_``, ``n_seen_`` (observations received), ``events_`` (structure changes
    of the last call: ("add", id) / ("remove", id, reason)), ``tests_`` (every entropy test of the last
    call: iteration, n_states, occupancy, h, empty and ambiguous state indices, whether it judged an
    addition and whether that addition failed the likelihood-gain check).
    """

    def __init__(
        self,
        n_init_states: int = 2,
        n_init: int = 1,
        max_states: int = 50,
        min_states: int = 1,
        H_min: float = -0.45,
        occupancy_min: float = 0.01,
        min_count: int | None = None,
        tol: float = 1e-3,
        L: int = 3,
        max_iter: int = 100,
        max_total_iter: int = 5000,
        max_add_attempts: int = 6,
        improvement: str = "bic",
        init_methods: tuple[str, ...] = _INIT_METHODS,
        reg_covar: float = 1e-4,
        buffer_size: int = 5000,
        partial_max_iter: int = 30,
        partial_max_add_attempts: int = 1,
        partial_max_work: int | None = None,
        match_threshold: float = 2.0,
        history_size: int = 100_000,
        keep_statistics: bool = True,
        missing_aware: bool = False,
        view_search: bool = False,
        view_min_share: float = 0.1,
        view_weights: bool = False,
        random_state: int | np.random.Generator | None = None,
    ):
        self.n_init_states = n_init_states
        self.n_init = n_init
        self.max_states = max_states
        self.min_states = min_states
        self.H_min = H_min
        self.occupancy_min = occupancy_min
        self.min_count = min_count
        self.tol = tol
        self.L = L
        self.max_iter = max_iter
        self.max_total_iter = max_total_iter
        self.max_add_attempts = max_add_attempts
        self.improvement = improvement
        self.init_methods = init_methods
        self.reg_covar = reg_covar
        self.buffer_size = buffer_size
        self.partial_max_iter = partial_max_iter
        self.partial_max_add_attempts = partial_max_add_attempts
        self.partial_max_work = partial_max_work
        self.match_threshold = match_threshold
        self.missing_aware = missing_aware
        self.view_search = view_search
        self.view_min_share = view_min_share
        self.view_weights = view_weights
        self.history_size = history_size
        self.keep_statistics = keep_statistics
        self.random_state = random_state

    # ---- scikit-learn plumbing ---------------------------------------------------------------------

    _PARAMS = (
        "n_init_states",
        "n_init",
        "max_states",
        "min_states",
        "H_min",
        "occupancy_min",
        "min_count",
        "tol",
        "L",
        "max_iter",
        "max_total_iter",
        "max_add_attempts",
        "improvement",
        "init_methods",
        "reg_covar",
        "buffer_size",
        "partial_max_iter",
        "partial_max_add_attempts",
        "partial_max_work",
        "match_threshold",
        "history_size",
        "keep_statistics",
        "missing_aware",
        "view_search",
        "view_min_share",
        "view_weights",
        "random_state",
    )

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Constructor parameters (scikit-learn convention)."""
        return {k: getattr(self, k) for k in self._PARAMS}

    def set_params(self, **params: Any) -> DynamicEM:
        """Set constructor parameters (scikit-learn convention)."""
        for k, v in params.items():
            if k not in self._PARAMS:
                raise ValueError(f"unknown parameter {k!r} for DynamicEM")
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        return (
            f"DynamicEM(n_init_states={self.n_init_states}, max_states={self.max_states}, "
            f"H_min={self.H_min}, buffer_size={self.buffer_size})"
        )

    def _check_params(self) -> None:
        if self.n_init_states < 1 or self.max_states < 1 or self.min_states < 1 or self.n_init < 1:
            raise ValueError("n_init_states, n_init, max_states and min_states must be >= 1")
        if self.min_states > self.max_states:
            raise ValueError("min_states must be <= max_states")
        if not self.H_min < 0:
            raise ValueError(f"H_min must be negative (normalised entropy threshold), got {self.H_min}")
        if self.L < 1 or self.max_iter < 1 or self.partial_max_iter < 1:
            raise ValueError("L, max_iter and partial_max_iter must be >= 1")
        if self.buffer_size < 2:
            raise ValueError("buffer_size must be >= 2")
        if self.partial_max_work is not None and self.partial_max_work < 1:
            raise ValueError(f"partial_max_work must be >= 1 or None, got {self.partial_max_work}")
        if self.reg_covar < 0 or self.tol <= 0:
            raise ValueError("reg_covar must be >= 0 and tol > 0")
        if self.improvement not in ("bic", "none"):
            raise ValueError(f"improvement must be 'bic' or 'none', got {self.improvement!r}")
        if type(self.view_search) is not bool:
            raise ValueError(f"view_search must be a bool, got {self.view_search!r}")
        if type(self.view_weights) is not bool:
            raise ValueError(f"view_weights must be a bool, got {self.view_weights!r}")
        if not 0 < self.view_min_share <= 1:
            raise ValueError(f"view_min_share must be in (0, 1], got {self.view_min_share}")
        bad = [m for m in self.init_methods if m not in _INIT_METHODS]
        if bad or not self.init_methods:
            raise ValueError(f"init_methods must be a non-empty subset of {_INIT_METHODS}, got {bad}")

    def _rng(self) -> np.random.Generator:
        if getattr(self, "_rng_", None) is None:
            self._rng_ = np.random.default_rng(self.random_state)  # a Generator is returned as it is
        return self._rng_

    @property
    def _fitted(self) -> bool:
        return hasattr(self, "means_")

    def _check_fitted(self) -> None:
        if not self._fitted:
            raise NotFittedError("DynamicEM is not fitted yet: call fit, partial_fit or from_map first")

    # ---- public API --------------------------------------------------------------------------------

    def fit(self, X: Any, y: Any = None) -> DynamicEM:
        """Cold-start dynamic EM on X (n, D), NaN = missing (thesis 5.2, figure 5.4).

        Starts from ``n_init_states`` random states (uniform means in the data range (5.2.1)) and
        adjusts their number; with ``n_init`` > 1 the whole search is run that many times (from new
        random draws) and the model with the lowest BIC, -2 L(S) + (free parameters) log t, is kept.
        The buffer for later :meth:`partial_fit` calls is set to the last ``buffer_size`` rows of X; with
        ``keep_statistics`` the rows before them are kept as sufficient statistics under the fitted
        model.  Statistics of earlier calls are discarded (a cold start).  Ids continue from previous
        fits (never reused).
        """
        self._check_params()
        X = validate_observations(X)
        check_columns_observed(X)
        rng = self._rng()
        n, D = X.shape
        self._setup_scale(X)
        self.n_features_in_ = D
        self.n_seen_ = n
        self._next_id = getattr(self, "_next_id", 0)
        self._buf = np.empty((self.buffer_size, D))
        self._buf_n = 0
        self._buf_pos = 0
        self._reset_statistics(D)
        Z = self._z(X)
        self._push(Z)
        data = PatternData(Z)
        N0 = min(self.n_init_states, self.max_states, n)
        first_id = self._next_id
        best: dict[str, Any] | None = None
        best_bic = np.inf
        try:
            for _ in range(self.n_init):
                self._next_id = first_id
                self.weights_ = np.full(N0, 1.0 / N0)
                self.means_ = self._uniform_means(N0, rng)
                self.covariances_ = np.repeat(np.diag(self._var * N0 ** (-2.0 / D))[None], N0, axis=0)
                self.state_ids_ = np.full(N0, -1, dtype=int)
                self._view_c = None
                self.n_states_history_ = deque(maxlen=self.history_size)
                self._run(data, rng, self.max_iter, self.max_add_attempts, old=None)
                bic = self._bic(n)
                if bic < best_bic:
                    best_bic, best = bic, {k: getattr(self, k) for k in self._RUN_STATE}
            if best is not None:
                for k, v in best.items():
                    setattr(self, k, v)
            if self.keep_statistics and n > self.buffer_size:
                self._absorb(Z[: n - self.buffer_size])
                self._merge_blocks()
        finally:
            self._params_from_z()
        return self

    #: what one cold-start run of :meth:`fit` produces (the best of ``n_init`` runs is kept)
    _RUN_STATE = (
        "weights_",
        "means_",
        "covariances_",
        "state_ids_",
        "_next_id",
        "n_iter_",
        "converged_",
        "n_states_history_",
        "events_",
        "tests_",
        "occupancy_",
        "entropy_",
        "lower_bound_",
        "_past_occ",
        "_view_c",
    )

    def _bic(self, n: int) -> float:
        """BIC of the current model on its last fit data: -2 L(S) + (free parameters) log t."""
        N, D = self.means_.shape
        return -2.0 * self.lower_bound_ * n + (N * (D + D * (D + 1) / 2 + 1) - 1) * np.log(n)

    def partial_fit(self, X: Any, y: Any = None) -> DynamicEM:
        """Add observations and refit warm-started on the bounded recency buffer (stable state ids).

        The first call on an unfitted estimator is a :meth:`fit`.  Cost per call is bounded by
        ``buffer_size`` x states x (``partial_max_iter`` per stage), independent of the stream length.
        """
        self._check_params()
        if not self._fitted:
            return self.fit(X)
        X = validate_observations(X, self.n_features_in_)
        rng = self._rng()
        saved = (self._buf.copy(), self._buf_n, self._buf_pos, self._lo.copy(), self._hi.copy())
        Z = self._z(X)
        leaving = self._leaving(Z)
        self._push(Z)
        B = self._buffer()
        try:
            seen = self._s_seen if self.keep_statistics else None
            if seen is None or not seen.all():
                check_columns_observed(
                    B if seen is None else np.where(seen, 0.0, B), what="the observation buffer"
                )
        except EMInputError:
            self._buf, self._buf_n, self._buf_pos, self._lo, self._hi = saved
            raise
        self.n_seen_ += X.shape[0]
        self._params_to_z()
        try:
            if self.keep_statistics and leaving.shape[0]:
                self._absorb(leaving)
            old = (self.means_.copy(), self.covariances_.copy(), self.state_ids_.copy())
            self.state_ids_ = self.state_ids_.copy()
            data = PatternData(B)
            total = None
            if self.partial_max_work is not None:  # EM iterations this call may spend: work / (n N)
                per_iter = data.n * max(1, self.means_.shape[0])
                total = max(self.L + 1, int(self.partial_max_work) // per_iter)
            self._run(data, rng, self.partial_max_iter, self.partial_max_add_attempts, old=old, total=total)
        finally:
            self._params_from_z()
        return self

    def predict_proba(self, X: Any) -> np.ndarray:
        """w_ij (5.10): (n, N) posterior state probabilities, columns in ``state_ids_`` order."""
        return self._estep(X).resp

    def predict(self, X: Any) -> np.ndarray:
        """Index (column of ``state_ids_``) of the most probable state of every row."""
        return np.argmax(self.predict_proba(X), axis=1)

    def predict_ids(self, X: Any) -> np.ndarray:
        """Stable state id of the most probable state of every row."""
        return self.state_ids_[self.predict(X)]

    def score_samples(self, X: Any) -> np.ndarray:
        """log p(o_i | S) (5.5) of every row, marginal over its observed dims."""
        return self._estep(X).log_norm

    def score(self, X: Any, y: Any = None) -> float:
        """Mean log-likelihood per observation (5.4)/t."""
        return float(np.mean(self.score_samples(X)))

    @property
    def n_states_(self) -> int:
        self._check_fitted()
        return int(self.means_.shape[0])

    @property
    def past_occupancy_(self) -> np.ndarray:
        """Soft count per state of the rows kept as sufficient statistics (rows that left the buffer;
        for a map warm start, the observations the map stood for)."""
        self._check_fitted()
        return self._past_occ.copy()

    # ---- map conversion ----------------------------------------------------------------------------

    def to_map(self, feature_names: Any, base_map: Any = None) -> Any:
        """The states as a :class:`~coopsim.topo.map.TopologicalMap` with this estimator's state ids.

        With ``base_map``, a copy of it is updated: states that survive keep their annotations and
        links, vanished states are removed, new states are added (links grow by the (3.4) rule); the
        priors become c_j (5.13).  ``base_map`` must not have used the ids of new states (true when
        this estimator was made by :meth:`from_map` on it or on an earlier version of it).
        """
        from coopsim.topo.map import MapError, TopologicalMap

        self._check_fitted()
        names = list(feature_names)
        if len(names) != self.n_features_in_:
            raise EMInputError(f"{len(names)} feature names for a model with {self.n_features_in_} features")
        ids = [int(i) for i in self.state_ids_]
        if base_map is None:
            m = TopologicalMap(names)
            for k, sid in enumerate(ids):
                m.add_state(self.means_[k], self.covariances_[k][None], prior=float(self.weights_[k]), id=sid)
            return m
        if list(base_map.feature_names) != names:
            raise MapError("base_map has different feature names than the ones given")
        m = base_map.copy()
        for sid in list(m.state_ids):
            if sid not in ids:
                m.remove_state(sid)
        for k, sid in enumerate(ids):
            if sid in m:
                m.update_state(
                    sid,
                    means=self.means_[k][None],
                    covariances=self.covariances_[k][None],
                    weights=np.ones(1),
                )
            else:
                m.add_state(self.means_[k], self.covariances_[k][None], id=sid)
        prior = {sid: float(self.weights_[k]) for k, sid in enumerate(ids)}
        m.set_priors(np.array([prior[sid] for sid in m.state_ids]))
        return m

    @classmethod
    def from_map(cls, topo_map: Any, n_observations: float = 0, **params: Any) -> DynamicEM:
        """A fitted estimator warm-started from a map's states (ids, means, covariances, priors).

        A state with several components is collapsed to the moment-matched single Gaussian.  The
        buffer starts empty; feed observations with :meth:`partial_fit`.  ``n_observations`` > 0 (with
        ``keep_statistics``): the map stands for that many past observations; they become the
        sufficient statistics of the states, c_j * n_observations rows at each state's mean and
        covariance, so the states keep their weight until new rows outnumber them (a map file, or a
        server restart whose buffer holds only the recent rows).
        """
        est = cls(**params)
        est._check_params()
        if topo_map.n_states == 0:
            raise EMInputError("the map has no state to warm-start from")
        D = topo_map.n_features
        mus, Rs = [], []
        for s in topo_map.states():
            mus.append(s.mean)
            Rs.append(s.covariance)
        est.means_ = np.array(mus)
        est.covariances_ = np.array(Rs)
        pri = np.asarray(topo_map.priors(), dtype=float)
        est.weights_ = pri / pri.sum() if pri.sum() > 0 else np.full(len(pri), 1.0 / len(pri))
        est.state_ids_ = np.array(topo_map.state_ids, dtype=int)
        est._next_id = int(topo_map.next_id)
        est.n_features_in_ = D
        est.n_seen_ = 0
        # internal standardisation from the map seen as a mixture (mean and variance per feature)
        mbar = est.weights_ @ est.means_
        dm = est.means_ - mbar
        tot = np.einsum("k,kii->i", est.weights_, est.covariances_) + est.weights_ @ (dm**2)
        est._loc = mbar
        est._scale = np.sqrt(np.maximum(tot, 1e-300))
        est._var = np.ones(D)
        zm = (est.means_ - mbar) / est._scale
        est._lo = zm.min(axis=0) - 2.0
        est._hi = zm.max(axis=0) + 2.0
        est._buf = np.empty((est.buffer_size, D))
        est._buf_n = 0
        est._buf_pos = 0
        est.n_states_history_ = deque([est.means_.shape[0]], maxlen=est.history_size)
        est.n_iter_ = 0
        est.converged_ = False
        est.events_ = []
        N = est.means_.shape[0]
        est.entropy_ = np.zeros(N)
        est._reset_statistics(D)
        est._past_occ = np.zeros(N)
        if est.keep_statistics and n_observations > 0:
            est._params_to_z()
            n_j = est.weights_ * float(n_observations)
            mm = est.means_[:, :, None] * est.means_[:, None, :]
            keep = n_j > 0
            est._blocks = _Blocks(
                n_j[keep],
                (n_j[:, None] * est.means_)[keep],
                (n_j[:, None, None] * (est.covariances_ + mm))[keep],
                np.zeros(int(keep.sum())),
            )
            est._s_seen[:] = True
            est._past_occ = n_j.copy()
            est._params_from_z()
        est.occupancy_ = est._past_occ.copy()
        return est

    # ---- internals ---------------------------------------------------------------------------------

    def _reset_statistics(self, D: int) -> None:
        """No rows kept outside the buffer."""
        self._blocks = _Blocks.empty(D)
        self._s_seen = np.zeros(D, dtype=bool)
        self._past_occ = np.zeros(getattr(self, "means_", np.zeros((0, D))).shape[0])

    def _leaving(self, Z: np.ndarray) -> np.ndarray:
        """Rows (z units) that pushing Z will drop: the oldest of the buffer, then Z's own first rows
        when Z is longer than the buffer."""
        cap = self.buffer_size
        drop = max(0, self._buf_n + Z.shape[0] - cap)
        k = min(self._buf_n, drop)
        if k == 0:
            old = Z[:0]
        else:
            start = self._buf_pos if self._buf_n == cap else 0
            old = self._buf[(start + np.arange(k)) % cap]
        return np.concatenate([old, Z[: max(0, Z.shape[0] - cap)]]) if Z.shape[0] > cap else old

    def _absorb(self, Z: np.ndarray) -> None:
        """Keep rows Z (z units, leaving the buffer) as sufficient statistics: one block per state of
        the current model (z units too) with the rows' expected sums under that state (S0, S1, S2 of
        :func:`~coopsim.topo.em_core.sufficient_statistics`) and their sum of w log w."""
        data = PatternData(Z)
        es = e_step(data, self.weights_, self.means_, self.covariances_)
        S0, S1, S2 = sufficient_statistics(data, es.resp, self.means_, es.cond)
        keep = S0 > 1e-9
        self._blocks = self._blocks.extend(
            _Blocks(S0[keep], S1[keep], S2[keep], state_entropy(es.resp)[keep])
        )
        self._s_seen = self._s_seen | ~np.isnan(Z).all(axis=0)

    def _block_resp(self) -> np.ndarray | None:
        """Responsibilities (B, N) of the kept blocks under the current states (z units), as n_h virtual
        samples each of the block's Gaussian (hierarchical EM, Vasconcelos & Lippman 1999):
        log rho_hj = log c_j + n_h (log N(m_h; mu_j, R_j) - tr(R_j^-1 S_h) / 2) + const_h."""
        bl = self._blocks
        if not self.keep_statistics or bl.n.size == 0:
            return None
        m = bl.s1 / bl.n[:, None]
        S = bl.s2 / bl.n[:, None, None] - m[:, :, None] * m[:, None, :]
        from coopsim.topo.em_core import _batched_chol

        L = _batched_chol(self.covariances_)
        Linv = np.linalg.inv(L)
        P = np.swapaxes(Linv, 1, 2) @ Linv  # R_j^-1
        logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
        diff = m[:, None, :] - self.means_[None, :, :]  # (B, N, D)
        z = np.einsum("jab,hjb->hja", Linv, diff)
        ell = -0.5 * (np.einsum("hja,hja->hj", z, z) + np.einsum("jab,hab->hj", P, S) + logdet[None, :])
        with np.errstate(divide="ignore"):
            lr = np.log(self.weights_)[None, :] + bl.n[:, None] * ell
        lr -= lr.max(axis=1, keepdims=True)
        r = np.exp(lr)
        return r / r.sum(axis=1, keepdims=True)

    def _statistics(self, rho: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The kept blocks' sums per state under responsibilities rho (the M-step's prior)."""
        if rho is None:
            return None
        bl = self._blocks
        w = rho * bl.n[:, None]
        return w.sum(axis=0), rho.T @ bl.s1, np.einsum("hj,hab->jab", rho, bl.s2)

    def _merge_blocks(self) -> None:
        """Merge the blocks that belong to the same state (argmax rho): at most one block per state."""
        rho = self._block_resp()
        if rho is None:
            self._past_occ = np.zeros(self.means_.shape[0])
            return
        self._past_occ = (rho * self._blocks.n[:, None]).sum(axis=0)
        owner = np.argmax(rho, axis=1)
        if np.unique(owner).size == owner.size:
            return
        bl = self._blocks
        uniq, inv = np.unique(owner, return_inverse=True)
        n = np.zeros(uniq.size)
        s1 = np.zeros((uniq.size, bl.s1.shape[1]))
        s2 = np.zeros((uniq.size, *bl.s2.shape[1:]))
        H = np.zeros(uniq.size)
        np.add.at(n, inv, bl.n)
        np.add.at(s1, inv, bl.s1)
        np.add.at(s2, inv, bl.s2)
        np.add.at(H, inv, bl.H)
        self._blocks = _Blocks(n, s1, s2, H)

    def _setup_scale(self, X: np.ndarray) -> None:
        """Internal standardisation z = (x - loc) / scale, fixed at the first fit (constant columns: 1)."""
        self._loc = np.nanmean(X, axis=0)
        std = np.nanstd(X, axis=0)
        self._scale = np.where(std > 0, std, 1.0)
        self._var = np.ones(X.shape[1])  # feature variances in z units (regulariser, init scale)
        Z = self._z(X)
        self._lo = np.nanmin(Z, axis=0)
        self._hi = np.nanmax(Z, axis=0)

    def _z(self, X: np.ndarray) -> np.ndarray:
        return (X - self._loc) / self._scale

    def _params_to_z(self) -> None:
        s = self._scale
        self.means_ = (self.means_ - self._loc) / s
        self.covariances_ = self.covariances_ / np.outer(s, s)

    def _params_from_z(self) -> None:
        s = self._scale
        self.means_ = self.means_ * s + self._loc
        self.covariances_ = self.covariances_ * np.outer(s, s)

    def _push(self, X: np.ndarray) -> None:
        """Append rows to the ring buffer (the oldest leave it) and widen the observed range."""
        cap = self.buffer_size
        self._lo = np.fmin(self._lo, np.fmin.reduce(X, axis=0))
        self._hi = np.fmax(self._hi, np.fmax.reduce(X, axis=0))
        if X.shape[0] >= cap:
            self._buf[:] = X[-cap:]
            self._buf_n, self._buf_pos = cap, 0
            return
        n = X.shape[0]
        end = self._buf_pos + n
        if end <= cap:
            self._buf[self._buf_pos : end] = X
        else:
            k = cap - self._buf_pos
            self._buf[self._buf_pos :] = X[:k]
            self._buf[: n - k] = X[k:]
        self._buf_pos = end % cap
        self._buf_n = min(cap, self._buf_n + n)

    def _buffer(self) -> np.ndarray:
        return self._buf[: self._buf_n]

    def _estep(self, X: Any) -> EStepResult:
        """E-step in original units (the log densities include the Jacobian of the standardisation)."""
        self._check_fitted()
        X = validate_observations(X, self.n_features_in_)
        s = self._scale
        es = e_step(
            PatternData(self._z(X)),
            self.weights_,
            (self.means_ - self._loc) / s,
            self.covariances_ / np.outer(s, s),
            need_cond=False,
        )
        jac = np.where(np.isnan(X), 0.0, np.log(s)).sum(axis=1)
        es.log_prob -= jac[:, None]
        es.log_norm -= jac
        return es

    def _uniform_means(self, k: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self._lo, self._hi, size=(k, len(self._lo)))

    def _thresholds(self, n: int) -> float:
        D = self.n_features_in_
        mc = D + 1 if self.min_count is None else self.min_count
        return max(self.occupancy_min * n, float(mc))

    def _em(self, data: PatternData, max_iter: int, budget: list[int]) -> EStepResult:
        """EM (5.10)-(5.13) until the oscillation (5.14)-(5.15) per observation is below tol."""
        reg = max(self.reg_covar, _MIN_REG) * self._var
        past: deque[np.ndarray] = deque(maxlen=self.L)
        self.converged_ = False
        while True:
            es = e_step(data, self._pattern_weights(data), self.means_, self.covariances_)
            if len(past) == self.L:
                delta = sum(float(np.abs(es.resp - w).sum()) for w in past)
                if delta / data.n < self.tol:
                    self.converged_ = True
                    return es
            if max_iter <= 0 or budget[0] <= 0:
                return es
            past.append(es.resp)
            self.weights_, self.means_, self.covariances_, _ = m_step(
                data,
                es.resp,
                self.means_,
                self.covariances_,
                es.cond,
                reg,
                prior=self._statistics(self._block_resp()),
            )
            if self.view_weights:
                self._view_c = self._view_probabilities(data, es.resp)
            max_iter -= 1
            budget[0] -= 1
            self.n_iter_ += 1
            self.n_states_history_.append(self.means_.shape[0])

    def _assess(self, es: EStepResult, n: int) -> tuple[np.ndarray, np.ndarray, list[int], list[int]]:
        """Occupancy n_j, normalised entropy h_j = H_j/n_j (5.16), empty and ambiguous states; rows kept
        as statistics count in n_j and H_j, the threshold stays a share of the buffer's t."""
        occ = es.resp.sum(axis=0)
        H = state_entropy(es.resp)
        rho = self._block_resp()
        if rho is not None:
            bl = self._blocks
            occ = occ + rho.T @ bl.n
            # a block's rows keep their entropy; its virtual samples add n_h rho log rho
            H = H + rho.T @ bl.H + (bl.n[:, None] * rho * np.log(np.maximum(rho, 1e-300))).sum(axis=0)
        h = np.where(occ > 0, H / np.maximum(occ, 1e-300), 0.0)
        empty = [int(j) for j in np.flatnonzero(occ < self._thresholds(n))]
        amb = [int(j) for j in np.flatnonzero(h < self.H_min) if j not in empty]
        return occ, h, empty, amb

    def _snapshot(self) -> tuple[np.ndarray, ...]:
        vc = getattr(self, "_view_c", None)
        return (
            self.weights_.copy(),
            self.means_.copy(),
            self.covariances_.copy(),
            self.state_ids_.copy(),
            self.converged_,
            None if vc is None else vc.copy(),
        )

    def _restore(self, snap: tuple) -> None:
        self.weights_, self.means_, self.covariances_, self.state_ids_ = (a.copy() for a in snap[:4])
        self.converged_ = snap[4]
        self._view_c = snap[5]
        self.n_states_history_.append(self.means_.shape[0])

    #: share of the pooled c_j mixed into each view's c_j^(v) (``view_weights``), so that a state no
    #: row of a view belongs to yet can still win that view's rows
    VIEW_PRIOR_SHARE = 0.05

    def _view_of_patterns(self, data: PatternData) -> np.ndarray:
        """Index of each pattern's view in ``_view_dims`` (the one view whose dims it observes), or
        len(_view_dims) for a pattern of no view or of several (co-observation rows): pooled c_j."""
        views = getattr(self, "_view_dims", [])
        out = np.full(len(data.patterns), len(views), dtype=int)
        for p, pat in enumerate(data.patterns):
            obs = set(int(i) for i in pat.obs)
            hit = [v for v, dims in enumerate(views) if set(int(i) for i in dims) <= obs]
            if len(hit) == 1:
                out[p] = hit[0]
        return out

    def _view_probabilities(self, data: PatternData, resp: np.ndarray) -> np.ndarray:
        """c_j^(v) = (1 - a) sum_{i in v} w_ij / t_v + a c_j per view v (rows: views, then the pooled
        c_j): (5.13) on each view's rows, a = :attr:`VIEW_PRIOR_SHARE`."""
        G = len(getattr(self, "_view_dims", []))
        N = resp.shape[1]
        out = np.repeat(self.weights_[None], G + 1, axis=0)
        if G == 0:
            return out
        S = np.zeros((G + 1, N))
        t = np.zeros(G + 1)
        for pat, g in zip(data.patterns, self._view_of_patterns(data), strict=True):
            S[g] += resp.sum(axis=0) if pat.rows is None else resp[pat.rows].sum(axis=0)
            t[g] += pat.n
        a = self.VIEW_PRIOR_SHARE
        ok = t[:G] > 0
        out[:G][ok] = (1 - a) * S[:G][ok] / t[:G][ok, None] + a * self.weights_[None]
        return out

    def _pattern_weights(self, data: PatternData) -> np.ndarray:
        """The E-step's state probabilities: c_j (5.13), or with ``view_weights`` c_j^(v) of each
        pattern's view (P, N)."""
        vc = getattr(self, "_view_c", None)
        if not self.view_weights or vc is None or vc.shape[1] != self.weights_.shape[0]:
            return self.weights_
        return vc[self._view_of_patterns(data)]

    def _remove(self, idx: list[int]) -> None:
        keep = np.setdiff1d(np.arange(self.means_.shape[0]), idx)
        vc = getattr(self, "_view_c", None)
        if vc is not None and vc.shape[1] == self.means_.shape[0]:
            vc = vc[:, keep]
            self._view_c = vc / vc.sum(axis=1, keepdims=True)
        self.weights_ = self.weights_[keep] / self.weights_[keep].sum()
        self.means_ = self.means_[keep]
        self.covariances_ = self.covariances_[keep]
        self.state_ids_ = self.state_ids_[keep]

    def _new_state(
        self, method: str, data: PatternData, es: EStepResult, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Initial mean and covariance of a new state (5.2.3).

        "combination" is (5.17).  For "residual" and "uniform" the mean is drawn as described in the
        class docstring and the covariance is the (regularised) covariance of the observations
        nearest to that mean, so the new state starts at the scale of a local cluster.
        """
        N, D = self.means_.shape
        if method == "combination" and N >= 2:
            n_sel = int(rng.integers(2, max(2, N - 1) + 1))
            sel = rng.choice(N, size=n_sel, replace=False)
            return self.means_[sel].mean(axis=0), self.covariances_[sel].mean(axis=0)  # (5.17)
        mu = self._seed_mean(method, data, es, rng)
        return mu, self._local_covariance(data, mu)

    def _seed_mean(
        self, method: str, data: PatternData, es: EStepResult, rng: np.random.Generator
    ) -> np.ndarray:
        """A new state's mean by ``method`` (5.2.3): residual, split, or uniform in the observed range."""
        if method == "residual":
            return self._residual_seed(data, es, rng)
        if method == "split":
            return self._split_seed(data, es, rng)
        return self._uniform_means(1, rng)[0]

    def _views(self, data: PatternData) -> list[tuple[np.ndarray, np.ndarray]]:
        """The views of the per-view structure search (``view_search``): (dims, rows) pairs.

        A view is the set of dims one robot kind observes -- "the part of the map it can understand
        given its sensors" (7.2) -- found without kinds from the missingness patterns: the patterns
        holding at least ``view_min_share`` of the rows (and the empty test's count), less those whose
        dims strictly contain another such pattern's (a co-observation row, both kinds' blocks at
        once). A view's rows are all rows that observe its dims (co-observation rows belong to every
        view they cover). Complete data: one view, all dims and rows."""
        if data.views is not None:
            return data.views
        thr = max(self.view_min_share * data.n, self._thresholds(data.n))
        minimal = minimal_patterns([(frozenset(int(i) for i in p.obs), p.n) for p in data.patterns], thr)
        views = []
        for v in minimal:
            rows = [
                np.arange(data.n) if p.rows is None else p.rows
                for p in data.patterns
                if v <= frozenset(int(i) for i in p.obs)
            ]
            views.append((np.array(sorted(v), dtype=int), np.sort(np.concatenate(rows))))
        data.views = views
        return views

    def _view_new_state(
        self,
        method: str,
        data: PatternData,
        es: EStepResult,
        rng: np.random.Generator,
        view: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """A new state (5.2.3) seeded on one view's rows (``view_search``).

        "residual" (1 - P(O|S)) and "split" draw their seed among the view's rows only, so a kind whose
        rows are few, or explained well enough on the pooled likelihood, still gets its turn;
        "combination" (5.17) and "uniform" are as without views. The covariance on the view's dims is
        that of the seed's nearest rows of the view; on the other dims it is the features' whole
        variance, uncorrelated with the view's: the new state explains nothing of another kind's
        rows until EM gives it some, so it does not start as a blend of both kinds' rows that EM then
        drains (it is tied to other views by co-observation rows and the shared dims)."""
        dims, rows = view
        if method == "combination" and self.means_.shape[0] >= 2:
            return self._new_state(method, data, es, rng)
        sub = data.view_data.get(dims.tobytes())
        if sub is None:
            sub = data.view_data[dims.tobytes()] = PatternData(data.X[rows])
        sub_es = EStepResult(es.log_prob[rows], es.log_norm[rows], es.resp[rows], cond=[])
        mu = self._seed_mean(method, sub, sub_es, rng)
        R = self._local_covariance(sub, mu)
        out = np.setdiff1d(np.arange(data.D), dims)
        if out.size:
            R[out, :] = 0.0
            R[:, out] = 0.0
            R[out, out] = self._var[out]
        return mu, R

    def _split_seed(self, data: PatternData, es: EStepResult, rng: np.random.Generator) -> np.ndarray:
        """Seed on the principal axis of the state that fits its members worst (our addition to 5.2.3).

        The members of each state (responsibility weighted) are projected on the state's largest
        principal axis v_1; their kurtosis there, k_j = E[z^4] / E[z^2]^2, is 3 for a Gaussian and
        falls towards 1 for a state spanning two places along v_1.  The state is drawn with
        probability ~ n_j * max(0, 1 - k_j / 3) (~ n_j if no state is platykurtic) and the seed is
        found by :meth:`_two_means_seed` from mu_j +- sqrt(lambda_1) v_1, where for two places one
        of them sits.  (Mardia's multivariate kurtosis would dilute the signal of one axis over all
        d dimensions.)  With missing dimensions a row is projected on the observed part of v_1.
        """
        N = self.means_.shape[0]
        lam, V = np.linalg.eigh(self.covariances_)
        axis, sd = V[:, :, -1], np.sqrt(np.maximum(lam[:, -1], 0.0))
        m2 = np.zeros(N)
        m4 = np.zeros(N)
        wsum = np.zeros(N)
        for pat in data.patterns:
            w = es.resp if pat.rows is None else es.resp[pat.rows]
            proj = pat.X_obs @ axis[:, pat.obs].T - np.einsum(
                "jd,jd->j", self.means_[:, pat.obs], axis[:, pat.obs]
            )
            z2 = proj * proj
            m2 += np.einsum("ij,ij->j", w, z2)
            m4 += np.einsum("ij,ij->j", w, z2 * z2)
            wsum += w.sum(axis=0)
        ok = (wsum > 1e-6) & (m2 > 1e-12 * np.maximum(wsum, 1e-300))
        kurt = np.full(N, 3.0)
        v = m2[ok] / wsum[ok]
        kurt[ok] = m4[ok] / wsum[ok] / (v * v)
        score = wsum * np.maximum(0.0, 1.0 - kurt / 3.0)
        if score.sum() <= 0:
            score = wsum.copy()
        j = int(rng.choice(N, p=score / score.sum()))
        return self._two_means_seed(data, es.resp[:, j], self.means_[j], sd[j] * axis[j])

    @staticmethod
    def _two_means_seed(
        data: PatternData, w: np.ndarray, mu: np.ndarray, half_axis: np.ndarray, n_iter: int = 5
    ) -> np.ndarray:
        """Centroid of the tighter half of a state's members after a weighted 2-means.

        The two centroids start at mu +- half_axis; distances and centroids use the observed
        dimensions only.  When a state spans three places or more, mu +- half_axis can fall between
        them, but the tighter of the two 2-means halves is then (close to) a single place.
        """
        sel = np.flatnonzero(w > 0.1)
        if sel.size < 4:
            return mu + half_axis
        X, w = data.X[sel], w[sel]
        obs = ~np.isnan(X)
        X0 = np.where(obs, X, 0.0)
        cent = np.stack([mu + half_axis, mu - half_axis])
        for _ in range(n_iter):
            d2 = np.stack([np.where(obs, (X0 - c) ** 2, 0.0).sum(axis=1) / obs.sum(axis=1) for c in cent])
            lab = np.argmin(d2, axis=0)
            for k in range(2):
                wk = np.where(lab == k, w, 0.0)[:, None] * obs
                tot = wk.sum(axis=0)
                if tot.sum() > 0:
                    cent[k] = np.where(tot > 0, (wk * X0).sum(axis=0) / np.maximum(tot, 1e-300), cent[k])
        spread = [
            np.sum(np.where(lab == k, w * d2[k], 0.0)) / max(np.sum(np.where(lab == k, w, 0.0)), 1e-300)
            if np.any(lab == k)
            else np.inf
            for k in range(2)
        ]
        return cent[int(np.argmin(spread))]

    def _local_covariance(self, data: PatternData, mu: np.ndarray) -> np.ndarray:
        """Covariance of the k observations nearest to mu: mean squared standardised distance over all
        dims, a dim the row does not observe counting 1 (the least a standardised value's squared
        distance to mu is expected to be). Averaged over the observed dims only, a row of another
        robot kind that shares a few dims with mu (the ground surface) and is close on them would
        count as near as a row of the seed's own kind close on all of them, and the new state would
        start as a blend of both kinds' rows that EM then drains (docs/mapping.md, "The BIC price
        with missing data")."""
        X = data.X
        k = int(min(data.n, max(2 * self._thresholds(data.n), 4 * (X.shape[1] + 1))))
        z = (X - mu) / np.sqrt(self._var)
        obs = ~np.isnan(z)
        if self.missing_aware:
            d2 = np.where(obs, z * z, 1.0).mean(axis=1)
        else:
            d2 = np.where(obs, z * z, 0.0).sum(axis=1) / np.maximum(obs.sum(axis=1), 1)
        near = X[np.argpartition(d2, k - 1)[:k]]
        seen = (~np.isnan(near)).sum(axis=0)
        ctr = np.where(seen > 0, np.nansum(near, axis=0) / np.maximum(seen, 1), mu)
        dev = np.where(np.isnan(near), 0.0, near - ctr)
        cnt = (~np.isnan(near)).astype(float)
        R = (dev.T @ dev) / np.maximum(cnt.T @ cnt - 1.0, 1.0)
        var_floor = np.where(cnt.sum(axis=0) > 1, 0.0, self._var / max(self.means_.shape[0], 1))
        R[np.diag_indices_from(R)] += var_floor + max(self.reg_covar, 1e-3) * self._var
        # make sure it is positive definite (pairwise-deletion covariances need not be)
        w, V = np.linalg.eigh(0.5 * (R + R.T))
        w = np.maximum(w, 1e-3 * max(float(w.max()), 1e-12))
        return (V * w) @ V.T

    def _residual_seed(self, data: PatternData, es: EStepResult, rng: np.random.Generator) -> np.ndarray:
        """Seed for the 1 - P(O|S) initialisation (5.2.3).

        P(o_i|S) is taken relative to the best-explained observation, P_i = p(o_i|S) / max_k p(o_k|S),
        and the seed is drawn with probability proportional to -log P_i (large where 1 - P_i -> 1):
        observations in regions the map explains badly (diffuse states, outliers) dominate.
        """
        ll = es.log_norm
        # per-dimension normalisation so rows observing fewer dims are comparable
        nobs = np.array([len(p.obs) for p in data.patterns], dtype=float)
        dims = np.empty(data.n)
        for pat, k in zip(data.patterns, nobs, strict=True):
            if pat.rows is None:
                dims[:] = k
            else:
                dims[pat.rows] = k
        ll = ll / dims
        seed_w = np.maximum(ll.max() - ll, 0.0)
        tot = seed_w.sum()
        if tot > 0 and np.isfinite(tot):
            i = int(rng.choice(data.n, p=seed_w / tot))
        else:
            i = int(rng.integers(data.n))
        x = data.X[i].copy()
        miss = np.isnan(x)
        if miss.any():  # fill missing dims with the conditional mean under the row's best state
            j = int(np.argmax(es.resp[i]))
            o, m = np.flatnonzero(~miss), np.flatnonzero(miss)
            S = self.covariances_[j]
            x[m] = self.means_[j, m] + S[np.ix_(m, o)] @ np.linalg.solve(
                S[np.ix_(o, o)], x[o] - self.means_[j, o]
            )
        return x

    def _add(self, mu: np.ndarray, R: np.ndarray) -> None:
        N = self.means_.shape[0]
        c_new = 1.0 / (N + 1)
        self.weights_ = np.append(self.weights_ * (1 - c_new), c_new)
        vc = getattr(self, "_view_c", None)
        if vc is not None and vc.shape[1] == N:
            self._view_c = np.hstack([vc * (1 - c_new), np.full((vc.shape[0], 1), c_new)])
        self.means_ = np.vstack([self.means_, mu[None]])
        self.covariances_ = np.concatenate([self.covariances_, R[None]], axis=0)
        self.state_ids_ = np.append(self.state_ids_, -1)
        self.n_states_history_.append(N + 1)

    def _run(
        self,
        data: PatternData,
        rng: np.random.Generator,
        max_iter: int,
        max_attempts: int,
        old: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
        total: int | None = None,
    ) -> None:
        """Figure 5.4: EM stages, entropy test, pruning and additions; then id matching. ``total``: EM
        iterations this call may spend at most (besides ``max_total_iter``)."""
        self.n_iter_ = 0
        self.events_: list[tuple] = []
        self.tests_: list[dict] = []
        budget = [self.max_total_iter if total is None else min(self.max_total_iter, total)]
        es = self._em(data, max_iter, budget)
        snap: tuple | None = None
        snap_es: EStepResult | None = None
        rejections = 0
        views = self._views(data) if self.view_search or self.view_weights else []
        if [v.tobytes() for v, _ in views] != [v.tobytes() for v in getattr(self, "_view_dims", [])]:
            self._view_c = None  # the views changed: start again from the pooled c_j
        self._view_dims = [v for v, _ in views]
        if not self.view_search:
            views = []
        self._adding: tuple[np.ndarray, np.ndarray] | None = None
        while True:
            if snap is not None and total is not None and budget[0] <= 0 and not self.converged_:
                # the budget ran out before the addition's EM settled: its test would judge an unfinished
                # fit (and accept more states than a converged one would), so it is undone, untested
                self._restore(snap)
                es, snap = snap_es, None
                break
            occ, h, empty, amb = self._assess(es, data.n)
            N = self.means_.shape[0]
            worse = snap is not None and not (empty or amb) and not self._improved(es, snap_es, data)
            self.tests_.append(
                {
                    "iteration": self.n_iter_,
                    "n_states": N,
                    "occupancy": occ,
                    "h": h,
                    "empty": empty,
                    "ambiguous": amb,
                    "after_addition": snap is not None,
                    "no_gain": bool(worse),
                    "log_likelihood": es.log_likelihood,
                }
            )
            if empty or amb or worse:
                if snap is not None:  # the last addition did not give a good representation: undo it
                    self._restore(snap)
                    es = snap_es
                    snap = None
                    rejections += 1
                    log.debug("addition rejected (%d/%d)", rejections, max_attempts)
                else:
                    worst = sorted(amb, key=lambda j: h[j])[:1]
                    drop = (empty + worst)[: max(0, N - self.min_states)]
                    if drop:
                        for j in drop:
                            why = "empty" if j in empty else "ambiguous"
                            self.events_.append(("remove", int(self.state_ids_[j]), why))
                        self._remove(drop)
                        self.n_states_history_.append(self.means_.shape[0])
                        es = self._em(data, max_iter, budget)
                        continue
            elif snap is not None:
                self.events_.append(("add", -1))
                snap = None
                rejections = 0
            N = self.means_.shape[0]
            # with the per-view search every view gets max_attempts consecutive attempts, in turn
            attempts = max_attempts * max(1, len(views))
            if N >= self.max_states or rejections >= attempts or budget[0] <= 0 or N >= data.n:
                break
            if total is not None and not self.converged_:  # with a budget: add only to a settled fit
                break
            snap, snap_es = self._snapshot(), es
            if views:
                turn = getattr(self, "_view_turn", 0)
                self._view_turn = turn + 1
                self._adding = views[turn % len(views)]
                method = self.init_methods[(rejections // len(views)) % len(self.init_methods)]
                mu, R = self._view_new_state(method, data, es, rng, self._adding)
            else:
                method = self.init_methods[rejections % len(self.init_methods)]
                mu, R = self._new_state(method, data, es, rng)
            self._add(mu, R)
            es = self._em(data, max_iter, budget)
        occ, h, _, _ = self._assess(es, data.n)
        self.occupancy_, self.entropy_ = occ, h
        # mean log p(o_i|S) in the caller's units (minus the Jacobian of the internal standardisation)
        jac = (~np.isnan(data.X)) @ np.log(self._scale)
        self.lower_bound_ = float(es.log_norm.mean() - jac.mean())
        self._merge_blocks()
        self._assign_ids(old)

    def _improved(self, es: EStepResult, before: EStepResult, data: PatternData) -> bool:
        """Did the added state improve the representation?  BIC-style: the gain in L(S) (5.4) must
        exceed 1/2 (number of parameters of a state) log t; always true when improvement="none"."""
        if self.improvement == "none":
            return True
        if self.view_search and getattr(self, "_adding", None) is not None:
            dims, rows = self._adding
            d = len(dims)
            gain = float(es.log_norm[rows].sum() - before.log_norm[rows].sum())
            price = 0.5 * (d + d * (d + 1) / 2 + 1) * np.log(max(len(rows), 2))
            return gain > price and es.log_likelihood > before.log_likelihood
        if self.missing_aware:
            p = self._informed_parameters(es, data, es.resp.shape[1] - 1)
        else:
            D = self.n_features_in_
            p = D + D * (D + 1) / 2 + 1
        return es.log_likelihood - before.log_likelihood > 0.5 * p * np.log(data.n)

    #: a dimension (or a pair of dimensions) of a state counts in its BIC price when the rows observing
    #: it carry at least this share of the state's occupancy n_j
    INFORMED_SHARE = 0.05

    def _informed_parameters(self, es: EStepResult, data: PatternData, j: int) -> float:
        """Free parameters of state ``j`` that its rows determine: the means and variances of the
        dims, and the covariances of the dim pairs, observed together by rows holding at least
        :attr:`INFORMED_SHARE` of its occupancy, plus its weight.

        With complete data this is the usual D + D(D+1)/2 + 1.  With missing data (heterogeneous
        robots: the ATRV-Jr's and the blimp's blocks share few dims) a state that owns one kind's rows
        has the other block's mean and covariance, and the cross covariances, left where its
        initialisation put them -- no data fits them -- so charging them would price every
        single-kind state as if it spanned both kinds, and the map would stop growing early
        (docs/mapping.md, "The BIC price with missing data")."""
        w = es.resp[:, j]
        n_j = float(w.sum())
        D = data.D
        pair = np.zeros((D, D))
        for pat in data.patterns:
            m = float(w.sum()) if pat.rows is None else float(w[pat.rows].sum())
            if m > 0:
                pair[np.ix_(pat.obs, pat.obs)] += m
        informed = pair >= self.INFORMED_SHARE * max(n_j, 1e-300)
        d = int(np.count_nonzero(np.diagonal(informed)))
        pairs = int(np.count_nonzero(np.triu(informed)))
        return float(d + pairs + 1)

    def _assign_ids(self, old: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
        """Match new states to the previous ones (linear_sum_assignment on Bhattacharyya distance)."""
        N = self.means_.shape[0]
        ids = np.full(N, -1, dtype=int)
        if old is not None and len(old[2]):
            cost = bhattacharyya(old[0], old[1], self.means_, self.covariances_)
            r, c = linear_sum_assignment(cost)
            for a, b in zip(r, c, strict=True):
                if cost[a, b] <= self.match_threshold:
                    ids[b] = old[2][a]
        for b in np.flatnonzero(ids < 0):
            ids[b] = self._next_id
            self._next_id += 1
        # translate the provisional events to ids
        events = []
        for ev in self.events_:
            if ev[0] == "add":
                continue
            events.append(ev)
        old_ids = set() if old is None else {int(i) for i in old[2]}
        for i in ids:
            if int(i) not in old_ids:
                events.append(("add", int(i)))
        for i in sorted(old_ids - {int(i) for i in ids}):
            if not any(ev[0] == "remove" and ev[1] == i for ev in events):
                events.append(("remove", i, "unmatched"))
        order = np.argsort(ids, kind="stable")
        self.state_ids_ = ids[order]
        self.weights_ = self.weights_[order]
        self.means_ = self.means_[order]
        self.covariances_ = self.covariances_[order]
        self.occupancy_ = self.occupancy_[order]
        self.entropy_ = self.entropy_[order]
        self._past_occ = self._past_occ[order]
        vc = getattr(self, "_view_c", None)
        if vc is not None and vc.shape[1] == N:
            self._view_c = vc[:, order]
        self.events_ = [ev for ev in events if ev[0] == "add" or ev[1] >= 0]
        if self.events_:
            log.info("dynamic EM: %d states after %d iterations; changes %s", N, self.n_iter_, self.events_)
