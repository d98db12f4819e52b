"""The shared topological map: states (Gaussian mixtures over named features) and per-robot links.

A state s_i is a place described by a Gaussian mixture over the map's global feature dimensions,
b_i(o) = sum_l k_il N(o; mu_il, R_il) (3.6)-(3.7).  Observations may cover only some dimensions
(NaN = not observed); the likelihood is then the marginal over the observed dimensions, i.e. the
"part of the map a robot can understand given its sensors" (7.2).

Links (3.3) are kept per robot ("atrvjr_0") and per robot kind ("kind:atrv_jr"): a row-stochastic
transition matrix ``A`` (a_ij), the heading ``theta`` of i->j transitions with its sample count, and
the expected transition counts they were learned from.  Arrays of a :class:`Links` are indexed in the
order of :attr:`TopologicalMap.state_ids`.

The file format (``save``/``load``) is described in ``docs/map-format.md``.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import logging
import math
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import logsumexp

from coopsim.errors import CoopsimError
from coopsim.topo import _kernels
from coopsim.topo.em_core import unique_rows

log = logging.getLogger(__name__)

FORMAT_NAME = "coopsim.topomap"
FORMAT_VERSION = 1
#: :meth:`TopologicalMap.recognisability` evaluates every state at every mean up to this many states
RECOGNISABILITY_DENSE_N = 256
_LOG_2PI = math.log(2.0 * math.pi)


class MapError(CoopsimError):
    """Invalid map content or operation (unknown state id, bad shapes, non-SPD covariance...)."""


class MapFileError(CoopsimError):
    """A map file that cannot be loaded: foreign, truncated, inconsistent or corrupt."""


# --------------------------------------------------------------------------------------------------
# configuration


@dataclass
class InitialLinksConfig:
    """Parameters of the initial transition model (3.4).

    c: probability a_ii of remaining in the same state.
    """

    c: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.c <= 1.0:
            raise MapError(f"InitialLinksConfig.c must be in [0, 1], got {self.c}")


# --------------------------------------------------------------------------------------------------
# data


def moment_match(k: Any, mu: Any, R: Any) -> tuple[np.ndarray, np.ndarray]:
    """The single Gaussian with the mean and covariance of the mixture sum_l k_l N(mu_l, R_l):
    (sum_l k_l mu_l, sum_l k_l (R_l + (mu_l - m)(mu_l - m)^T)); ``k`` (G,) sums to 1."""
    k, mu, R = np.asarray(k, dtype=float), np.asarray(mu, dtype=float), np.asarray(R, dtype=float)
    m = k @ mu
    dm = mu - m
    return m, np.einsum("g,gij->ij", k, R) + np.einsum("g,gi,gj->ij", k, dm, dm)


@dataclass
class StateModel:
    """One place s_i: a Gaussian mixture b_i(o) = sum_l k_il N(o; mu_il, R_il) (3.6)."""

    id: int
    weights: np.ndarray  # (G,) k_il, sum 1
    means: np.ndarray  # (G, D) mu_il
    covariances: np.ndarray  # (G, D, D) R_il, SPD
    prior: float = 0.0  # mixing weight of the state in the map (sum over states = 1)
    annotations: dict = field(default_factory=dict)

    @property
    def n_components(self) -> int:
        return int(self.weights.shape[0])

    @property
    def mean(self) -> np.ndarray:
        """Overall mean of the mixture, sum_l k_il mu_il (D,)."""
        return self.weights @ self.means

    @property
    def covariance(self) -> np.ndarray:
        """Overall covariance of the mixture, its moment match (:func:`moment_match`) (D, D)."""
        return moment_match(self.weights, self.means, self.covariances)[1]

    def copy(self) -> StateModel:
        return StateModel(
            id=self.id,
            weights=self.weights.copy(),
            means=self.means.copy(),
            covariances=self.covariances.copy(),
            prior=self.prior,
            annotations=copy.deepcopy(self.annotations),
        )


@dataclass
class Links:
    """Links of one robot (or robot kind), indexed in ``map.state_ids`` order.

    A: (N, N) row-stochastic a_ij = P(q_{t+1}=s_j | q_t=s_i) (3.3); zeros allowed (blocked).
    theta: (N, N) heading of i->j transitions in radians, NaN where unknown.
    theta_count: (N, N) number of heading samples behind theta.
    counts: (N, N) expected transition counts accumulated (sum of xi_t(i, j)).
    """

    A: np.ndarray
    theta: np.ndarray
    theta_count: np.ndarray
    counts: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.A.shape[0])

    @classmethod
    def from_A(cls, A: np.ndarray) -> Links:
        """Links with transition matrix A, no headings and no counts."""
        A = np.asarray(A, dtype=float)
        n = A.shape[0]
        return cls(
            A=A.copy(), theta=np.full((n, n), np.nan), theta_count=np.zeros((n, n)), counts=np.zeros((n, n))
        )

    def copy(self) -> Links:
        return Links(self.A.copy(), self.theta.copy(), self.theta_count.copy(), self.counts.copy())

    def validate(self, n: int | None = None, where: str = "links") -> None:
        """Raise MapError unless shapes agree, A is row-stochastic and counts are non-negative."""
        arrays = {"A": self.A, "theta": self.theta, "theta_count": self.theta_count, "counts": self.counts}
        for name, arr in arrays.items():
            if not isinstance(arr, np.ndarray) or arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
                raise MapError(f"{where}.{name} must be a square 2-D array, got shape {np.shape(arr)}")
            if n is not None and arr.shape[0] != n:
                raise MapError(f"{where}.{name} has {arr.shape[0]} rows but the map has {n} states")
        m = self.A.shape[0]
        if any(arr.shape[0] != m for arr in arrays.values()):
            raise MapError(f"{where}: A, theta, theta_count and counts differ in shape")
        if m == 0:
            return
        if not np.all(np.isfinite(self.A)) or np.any(self.A < 0):
            raise MapError(f"{where}.A must be finite and non-negative")
        rows = self.A.sum(axis=1)
        if not np.allclose(rows, 1.0, atol=1e-6):
            bad = int(np.argmax(np.abs(rows - 1.0)))
            raise MapError(f"{where}.A is not row-stochastic: row {bad} sums to {rows[bad]:.6g}")
        for name in ("theta_count", "counts"):
            arr = arrays[name]
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise MapError(f"{where}.{name} must be finite and non-negative")
        finite_theta = self.theta[np.isfinite(self.theta)]
        if np.any(np.isinf(self.theta)) or np.any(np.abs(finite_theta) > 2 * math.pi + 1e-9):
            raise MapError(f"{where}.theta must be radians in [-2pi, 2pi] or NaN")


def initial_transition_matrix(means: np.ndarray, c: float = 0.5) -> np.ndarray:
    """Initial transition matrix from the distances between states (3.4).

    a_ii = c;  a_ij = (1-c)/(N-2) * (1 - ||s_i - s_j|| / sum_j ||s_i - s_j||)  for i != j,
    with ||s_i - s_j|| the Euclidean distance between the state means (N, D).  Rows sum to 1 for
    N >= 3.  Degenerate cases: N = 1 -> [[1]]; N = 2 -> off-diagonal 1-c; all states at the same
    point -> the off-diagonal mass (1-c) shared uniformly.
    """
    means = np.asarray(means, dtype=float)
    n = means.shape[0]
    if n == 0:
        return np.zeros((0, 0))
    if n == 1:
        return np.ones((1, 1))
    if n == 2:
        return np.array([[c, 1.0 - c], [1.0 - c, c]])
    d = np.sqrt(np.maximum(((means[:, None, :] - means[None, :, :]) ** 2).sum(-1), 0.0))
    np.fill_diagonal(d, 0.0)
    total = d.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        off = (1.0 - c) / (n - 2) * (1.0 - d / total)
    degenerate = total[:, 0] <= 0.0
    off[degenerate] = (1.0 - c) / (n - 1)
    np.fill_diagonal(off, c)
    return off


# --------------------------------------------------------------------------------------------------
# the map


def _as_float_array(x: Any, name: str) -> np.ndarray:
    try:
        arr = np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MapError(f"{name} must be numeric: {exc}") from None
    return arr


def lambda_max_bound(R: np.ndarray, slack: float = 1.1) -> np.ndarray:
    """An upper bound of the largest eigenvalue of each SPD matrix of ``R`` (K, d, d), within a factor
    ``slack`` of it: ``(trace(R^m))^(1/m) >= lambda_max`` (the trace sums the m-th powers of the
    eigenvalues) and ``<= d^(1/m) lambda_max``; m, a power of two with ``d^(1/m) <= slack``, is
    reached by repeated squaring of ``R / trace(R)`` (eigenvalues in (0, 1], the largest >= 1/d: no
    underflow).  A few batched products instead of an eigen-decomposition per matrix (5x cheaper at
    d = 8); the result is raised by 1e-9 relative against the products' rounding."""
    R = np.asarray(R, dtype=float)
    if R.shape[0] == 0:
        return np.zeros(0)
    d = R.shape[-1]
    t = np.trace(R, axis1=1, axis2=2)
    M = R / t[:, None, None]
    m = 1
    while d ** (1.0 / m) > slack:
        M = M @ M
        m *= 2
    tr = np.maximum(np.trace(M, axis1=1, axis2=2), 0.0)
    return t * tr ** (1.0 / m) * (1.0 + 1e-9)


def _weighted_rows(k: np.ndarray, mu: np.ndarray, owner: np.ndarray, n: int) -> np.ndarray:
    """(n, D): row l is sum over the rows c with owner[c] == l of k[c] mu[c] (the mixtures' means)."""
    km = k[:, None] * mu
    return np.stack([np.bincount(owner, weights=km[:, j], minlength=n) for j in range(mu.shape[1])], axis=1)


def _pairs_within(
    tree: Any, centres: np.ndarray, radius: np.ndarray, use: np.ndarray
) -> tuple[np.ndarray, ...]:
    """(c, l) index arrays of the points l of ``tree`` within ``radius[c]`` of ``centres[c]`` (for the c
    with ``use[c]``), possibly with a few pairs a little beyond it (the callers test each pair's bound).
    The centres are grouped by radius (within a factor 2 per group) and each group's pairs found at
    once by ``sparse_distance_matrix`` at the group's largest radius: flat arrays, no per-centre lists."""
    from scipy.spatial import cKDTree

    sel = np.flatnonzero(use & (radius > 0))
    if not sel.size:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    if centres.shape == tree.data.shape and np.array_equal(centres, tree.data):
        # the centres are the tree's points (one-component states): the unordered pairs within the
        # largest radius, both ways (3x cheaper than sparse_distance_matrix per pair)
        pairs = tree.query_pairs(float(radius[sel].max()), output_type="ndarray").astype(np.intp)
        i, j = pairs[:, 0], pairs[:, 1]
        c, ll = np.concatenate([i, j, sel]), np.concatenate([j, i, sel])
        keep = use[c]
        return c[keep], ll[keep]
    band = np.floor(np.log2(radius[sel] / radius[sel].min())).astype(np.intp)
    cs, ls = [], []
    for b in np.unique(band):
        grp = sel[band == b]
        r = float(radius[grp].max())
        pairs = cKDTree(centres[grp]).sparse_distance_matrix(tree, r, output_type="ndarray")
        i = pairs["i"].astype(np.intp)
        j = pairs["j"].astype(np.intp)
        keep = pairs["v"] <= radius[grp][i]
        cs.append(grp[i[keep]])
        ls.append(j[keep])
    return np.concatenate(cs), np.concatenate(ls)


class TopologicalMap:
    """States with stable ids, each a Gaussian mixture over named feature dimensions, and links.

    ``version`` is bumped on every change (states, priors, annotations, links).
    """

    def __init__(self, feature_names: Sequence[str], init_links: InitialLinksConfig | None = None):
        names = tuple(str(n) for n in feature_names)
        if len(set(names)) != len(names):
            raise MapError(f"feature names must be unique, got {list(names)}")
        self.feature_names: tuple[str, ...] = names
        self.init_links = init_links if init_links is not None else InitialLinksConfig()
        self.version: int = 0
        self.links: dict[str, Links] = {}
        #: free JSON about the map as a whole (optional in the file), e.g. ``{"feature_models": ...}``
        #: written by ``coopsim run`` so that a warm start extracts features as the map was built
        self.metadata: dict[str, Any] = {}
        self._states: dict[int, StateModel] = {}  # insertion order = state_ids order
        self._next_id: int = 0
        #: bumped by the changes of the states' mixtures and priors only (not by annotations or links):
        #: the emission factors and the recognisability are cached per states version
        self._states_version: int = 0
        self._cache_version = -1
        self._cache: dict[bytes, Any] = {}
        #: (version, row sums of the distance matrix of the state means, the means) kept by add_state
        self._dist_sums: tuple[int, np.ndarray, np.ndarray] = (
            0,
            np.zeros(0),
            np.zeros((0, self.n_features)),
        )

    # ---- basic access -----------------------------------------------------------------------------

    @property
    def n_features(self) -> int:
        return len(self.feature_names)

    @property
    def state_ids(self) -> list[int]:
        return list(self._states)

    @property
    def n_states(self) -> int:
        return len(self._states)

    @property
    def next_id(self) -> int:
        """Id the next added state gets (ids are never reused)."""
        return self._next_id

    def __contains__(self, state_id: int) -> bool:
        return state_id in self._states

    def state(self, state_id: int) -> StateModel:
        try:
            return self._states[state_id]
        except KeyError:
            raise MapError(f"no state with id {state_id} (map has {self.state_ids})") from None

    def states(self) -> list[StateModel]:
        return list(self._states.values())

    def index_of(self, state_id: int) -> int:
        for k, sid in enumerate(self._states):
            if sid == state_id:
                return k
        raise MapError(f"no state with id {state_id} (map has {self.state_ids})")

    def feature_index(self, names: Sequence[str]) -> np.ndarray:
        """Column indices of the named features (MapError for unknown names)."""
        pos = {n: k for k, n in enumerate(self.feature_names)}
        missing = [n for n in names if n not in pos]
        if missing:
            raise MapError(f"unknown feature names {missing}")
        return np.array([pos[n] for n in names], dtype=int)

    def state_means(self) -> np.ndarray:
        """(N, D) overall mixture means in state_ids order."""
        if not self._states:
            return np.zeros((0, self.n_features))
        return np.stack([s.mean for s in self._states.values()])

    def priors(self) -> np.ndarray:
        return np.array([s.prior for s in self._states.values()], dtype=float)

    def _touch(self, states: bool = True) -> None:
        """Bump ``version``; ``states`` False for a change that leaves every state's mixture and prior
        as they were (annotations, links): the per-states caches stay valid."""
        self.version += 1
        if states:
            self._states_version += 1

    # ---- states -----------------------------------------------------------------------------------

    def _make_state(
        self, sid: int, means: Any, covariances: Any, weights: Any, prior: float, annotations: dict | None
    ) -> StateModel:
        D = self.n_features
        mu = _as_float_array(means, "means")
        if mu.ndim == 1:
            mu = mu[None, :]
        if mu.ndim != 2 or mu.shape[1] != D or mu.shape[0] < 1:
            raise MapError(f"state {sid}: means must be (G, {D}) or ({D},), got {np.shape(means)}")
        G = mu.shape[0]
        R = _as_float_array(covariances, "covariances")
        if R.ndim == 2:
            R = np.broadcast_to(R, (G, D, D)).copy()
        if R.shape != (G, D, D):
            raise MapError(f"state {sid}: covariances must be ({G}, {D}, {D}), got {R.shape}")
        if weights is None:
            k = np.full(G, 1.0 / G)
        else:
            k = _as_float_array(weights, "weights").reshape(-1)
        if k.shape != (G,):
            raise MapError(f"state {sid}: weights must have {G} entries, got {k.shape}")
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(R)) and np.all(np.isfinite(k))):
            raise MapError(f"state {sid}: means, covariances and weights must be finite")
        if np.any(k < 0) or not math.isclose(float(k.sum()), 1.0, abs_tol=1e-6):
            raise MapError(f"state {sid}: component weights must be >= 0 and sum to 1, got {k.tolist()}")
        if not np.allclose(R, np.swapaxes(R, 1, 2), rtol=1e-9, atol=1e-12):
            raise MapError(f"state {sid}: covariances must be symmetric")
        if D:
            try:
                np.linalg.cholesky(R)
            except np.linalg.LinAlgError:
                raise MapError(f"state {sid}: covariances must be positive definite") from None
        if not (isinstance(prior, (int, float)) and math.isfinite(prior) and prior >= 0):
            raise MapError(f"state {sid}: prior must be a finite number >= 0, got {prior!r}")
        ann = {} if annotations is None else annotations
        if not isinstance(ann, dict):
            raise MapError(f"state {sid}: annotations must be a dict")
        try:
            json.dumps(ann, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise MapError(f"state {sid}: annotations must be JSON-serialisable: {exc}") from None
        return StateModel(
            id=sid, weights=k, means=mu, covariances=R, prior=float(prior), annotations=copy.deepcopy(ann)
        )

    def add_state(
        self,
        means: Any,
        covariances: Any,
        weights: Any = None,
        prior: float | None = None,
        annotations: dict | None = None,
        id: int | None = None,
    ) -> int:
        """Add a state and return its id (the next unused id unless ``id`` is given and unused).

        ``prior`` None -> 1/N_new for the new state with the others scaled by (N_new-1)/N_new.
        Every Links grows by one row/column: the new row is the (3.4) row, the new column of each old
        row gets its (3.4) entry and the row is renormalised (blocked links stay blocked).
        """
        if id is None:
            sid = self._next_id
        else:
            sid = int(id)
            if sid < self._next_id or sid in self._states:
                raise MapError(f"state id {sid} was already used (next unused id is {self._next_id})")
        n_new = self.n_states + 1
        if prior is None:
            scale = (n_new - 1) / n_new
            for s in self._states.values():
                s.prior *= scale
            prior = 1.0 / n_new
        st = self._make_state(sid, means, covariances, weights, prior, annotations)
        sums = self._dist_sums
        valid = sums[0] == self.version and sums[1].shape[0] == self.n_states
        self._states[sid] = st
        self._next_id = sid + 1
        kept = valid or bool(self.links)  # keep the running sums up to date (rebuilt if stale)
        if kept:
            d = self._update_dist_sums(valid)
            if self.links:
                row, col = self._prior_edges(d)
                for key, L in self.links.items():
                    self.links[key] = _grow_links(L, row, col)
        self._touch()
        if kept:
            self._dist_sums = (self.version, *self._dist_sums[1:])
        return sid

    def _update_dist_sums(self, valid: bool) -> np.ndarray:
        """Distances from the newest state to the others, (N-1,); the running row sums of the distance
        matrix of the state means grow by them in O(N D) (``valid``), else are rebuilt (O(N^2 D))."""
        new = next(reversed(self._states.values())).mean
        if valid:
            means = np.concatenate([self._dist_sums[2], new[None, :]])
        else:
            means = self.state_means()
        d = np.sqrt(np.maximum(((means[:-1] - new) ** 2).sum(-1), 0.0))
        sums = np.append(self._dist_sums[1] + d, d.sum()) if valid else _distance_sums(means)
        self._dist_sums = (self.version, sums, means)
        return d

    def _prior_edges(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of the newest state in the (3.4) matrix of the current states, i.e.
        ``initial_transition_matrix(state_means())[-1]`` and ``[:, -1]``, in O(N) from its distances
        ``d`` to the others and the running distance row sums."""
        n = self.n_states
        c = self.init_links.c
        if n <= 2:
            A0 = initial_transition_matrix(self.state_means(), c)
            return A0[-1].copy(), A0[:, -1].copy()
        total = self._dist_sums[1]
        scale = (1.0 - c) / (n - 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            col = scale * (1.0 - d / total[:-1])
            row = scale * (1.0 - d / total[-1])
        col[total[:-1] <= 0.0] = (1.0 - c) / (n - 1)
        if total[-1] <= 0.0:
            row[:] = (1.0 - c) / (n - 1)
        return np.append(row, c), np.append(col, c)

    def update_state(
        self,
        state_id: int,
        means: Any = None,
        covariances: Any = None,
        weights: Any = None,
        prior: float | None = None,
        annotations: dict | None = None,
    ) -> None:
        """Replace some parameters of a state (others kept); the id stays."""
        old = self.state(state_id)
        mu = old.means if means is None else means
        R = old.covariances if covariances is None else covariances
        if weights is None and means is not None and np.ndim(means) >= 1:
            g = 1 if np.ndim(means) == 1 else np.shape(means)[0]
            k = old.weights if g == old.n_components else None
        else:
            k = old.weights if weights is None else weights
        st = self._make_state(
            state_id,
            mu,
            R,
            k,
            old.prior if prior is None else prior,
            old.annotations if annotations is None else annotations,
        )
        self._states[state_id] = st
        self._touch()

    def annotate(self, state_id: int, **annotations: Any) -> None:
        """Merge key/values into a state's annotations (JSON-serialisable)."""
        st = self.state(state_id)
        merged = {**st.annotations, **annotations}
        try:
            json.dumps(merged, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise MapError(f"state {state_id}: annotations must be JSON-serialisable: {exc}") from None
        st.annotations = merged
        self._touch(states=False)

    def set_priors(self, priors: Any) -> None:
        p = _as_float_array(priors, "priors").reshape(-1)
        if p.shape != (self.n_states,) or np.any(p < 0) or not np.all(np.isfinite(p)):
            raise MapError(f"priors must be {self.n_states} finite non-negative numbers")
        for s, v in zip(self._states.values(), p, strict=True):
            s.prior = float(v)
        self._touch()

    def remove_state(self, state_id: int) -> None:
        """Remove a state; its row and column go from every Links (rows renormalised), priors too."""
        k = self.index_of(state_id)
        del self._states[state_id]
        tot = sum(s.prior for s in self._states.values())
        if tot > 0:
            for s in self._states.values():
                s.prior /= tot
        A0 = initial_transition_matrix(self.state_means(), self.init_links.c)
        for key, L in self.links.items():
            self.links[key] = _shrink_links(L, k, A0)
        self._touch()

    # ---- links ------------------------------------------------------------------------------------

    def initial_links(self) -> Links:
        """Links from the initial model (3.4) on the current states."""
        return Links.from_A(initial_transition_matrix(self.state_means(), self.init_links.c))

    def set_links(self, key: str, links: Links) -> None:
        """Store the links of a robot ("atrvjr_0") or robot kind ("kind:atrv_jr")."""
        if not isinstance(key, str) or not key:
            raise MapError("links key must be a non-empty string")
        links.validate(self.n_states, where=f"links[{key!r}]")
        self.links[key] = links.copy()
        self._touch(states=False)

    def get_links(self, key: str, kind: str | None = None) -> Links:
        """Links of ``key``; else of ``"kind:<kind>"`` when given; else the (3.4) initial links."""
        if key in self.links:
            return self.links[key]
        if kind is not None and f"kind:{kind}" in self.links:
            return self.links[f"kind:{kind}"]
        return self.initial_links()

    # ---- likelihoods ------------------------------------------------------------------------------

    def _check_cache(self) -> None:
        if self._cache_version != self._states_version:
            self._cache = {}
            self._cache_version = self._states_version

    def _stacked(self) -> tuple[np.ndarray, ...]:
        """(weights (K,), means (K, D), covariances (K, D, D), owner state index (K,), slot in its
        state (K,)) of every state component, stacked in state order (cached per states version;
        read-only)."""
        self._check_cache()
        hit = self._cache.get(b"stacked")
        if hit is not None:
            return hit
        states = list(self._states.values())
        D = self.n_features
        if states:
            k = np.concatenate([s.weights for s in states])
            mu = np.concatenate([s.means for s in states])
            R = np.concatenate([s.covariances for s in states])
        else:
            k, mu, R = np.zeros(0), np.zeros((0, D)), np.zeros((0, D, D))
        sizes = np.fromiter((s.weights.shape[0] for s in states), dtype=np.intp, count=len(states))
        owner = np.repeat(np.arange(len(states)), sizes)
        slot = np.arange(owner.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
        hit = (k, mu, R, owner, slot)
        for a in hit:
            a.flags.writeable = False
        self._cache[b"stacked"] = hit
        return hit

    def _pattern_factors(self, observed: np.ndarray) -> tuple[np.ndarray, ...]:
        """Stacked components of all states marginalised on the observed dims (cached per states
        version)."""
        self._check_cache()
        key = observed.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        o = np.flatnonzero(observed)
        k, mu, R, owner_a, slot = self._stacked()
        if o.size < self.n_features:
            mu = mu[:, o]
            R = R[:, o][:, :, o]
        with np.errstate(divide="ignore"):
            logk = np.log(k)
        L = np.linalg.cholesky(R)  # (K, d, d)
        logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
        # triangular inverse, small d: forward substitution (compiled), else LAPACK's general inverse
        Linv = _kernels.lower_inverse(L) if _kernels.AVAILABLE and L.shape[0] else np.linalg.inv(L)
        const = logk - 0.5 * (len(o) * _LOG_2PI + logdet)
        hit = (mu, Linv, const, owner_a, slot, o)
        self._cache[key] = hit
        return hit

    def log_emission(self, X: Any) -> np.ndarray:
        """log b_i(o_t) for every row of X (T, D) and state (3.6)-(3.7); returns (T, N).

        Each row's likelihood is the marginal over its non-NaN dimensions; a row with no observed
        dimension gives 0 (uninformative) for every state.  Rows are grouped by missingness pattern.
        """
        return self._emission(X, distance=False)[0]

    def log_emission_and_distance(self, X: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(log b (T, N), min squared Mahalanobis distance over all state components (T,),
        number of observed dimensions (T,)) - the latter two for the "outside the map" test."""
        return self._emission(X, distance=True)

    def _emission(self, X: Any, distance: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise MapError(f"observations must be (T, {self.n_features}), got {X.shape}")
        T, N = X.shape[0], self.n_states
        out = np.zeros((T, N))
        observed = ~np.isnan(X)
        n_obs = observed.sum(axis=1)
        maha = np.zeros(T)
        if N == 0 or T == 0:
            return out, maha, n_obs
        if np.any(np.isinf(X)):
            raise MapError("observations must be finite or NaN (missing)")
        if T == 1:  # the online case: one row, one pattern
            patterns, inverse = observed, np.zeros(1, dtype=np.intp)
        else:
            patterns, inverse = unique_rows(observed)
        step = 4096
        for p, pat in enumerate(patterns):
            if not pat.any():
                continue
            rows = np.flatnonzero(inverse == p)
            mu, Linv, const, owner, slot, o = self._pattern_factors(pat)
            Gmax = int(slot.max()) + 1
            Xo = X[np.ix_(rows, o)]
            for start in range(0, len(rows), step):
                chunk = Xo[start : start + step]
                r = rows[start : start + step]
                if T == 1 and _kernels.AVAILABLE:  # the online case: one compiled pass
                    m2 = _kernels.mahalanobis2(Linv, mu, chunk[0])[:, None]
                else:
                    diff = chunk[None, :, :] - mu[:, None, :]  # (K, t, d)
                    z = np.matmul(diff, Linv.transpose(0, 2, 1))  # L^-1 (o - mu): BLAS, 4-6x einsum's loop
                    m2 = np.einsum("kti,kti->kt", z, z)  # (K, t)
                comp = const[:, None] - 0.5 * m2
                if distance:
                    maha[r] = m2.min(axis=0)
                if Gmax == 1:
                    out[r] = comp.T
                else:
                    pad = np.full((N, Gmax, comp.shape[1]), -np.inf)
                    pad[owner, slot] = comp
                    out[r] = logsumexp(pad, axis=1).T
        return out, maha, n_obs

    def recognisability(self) -> np.ndarray:
        """P(q = s_l | o = mu_l) for every state l, from the map's emissions at the state means.

        Uses the state priors when they sum to > 0, else uniform priors (Bayes rule on (3.6)).
        Cached per states version (a change of annotations or links keeps it).  Up to
        :data:`RECOGNISABILITY_DENSE_N` states all N x N emissions are evaluated
        (:meth:`recognisability_dense`); above, only the (state component, state mean) pairs that
        can weigh at all (:meth:`_recognisability_pruned`), the same value to rounding.
        """
        self._check_cache()
        hit = self._cache.get(b"recognisability")
        if hit is None:
            if self.n_states <= RECOGNISABILITY_DENSE_N or self.n_features == 0:
                hit = self.recognisability_dense()
            else:
                hit = self._recognisability_pruned()
            self._cache[b"recognisability"] = hit
        return hit.copy()

    def _log_state_priors(self) -> np.ndarray:
        N = self.n_states
        p = self.priors()
        with np.errstate(divide="ignore"):
            return np.log(p / p.sum()) if p.sum() > 0 else np.full(N, -math.log(N))

    def recognisability_dense(self) -> np.ndarray:
        """:meth:`recognisability` from the full (N, N) matrix of emissions at the state means:
        O(N^2 D^2) time and O(N^2) memory (the reference the pruned computation is tested against)."""
        N = self.n_states
        if N == 0:
            return np.zeros(0)
        lb = self.log_emission(self.state_means())  # (N states as observations, N states)
        logp = self._log_state_priors()
        with np.errstate(divide="ignore"):
            lj = lb + logp[None, :]
        post = lj - logsumexp(lj, axis=1, keepdims=True)
        return np.exp(np.diagonal(post))

    def _recognisability_pruned(self, chunk: int = 65536) -> np.ndarray:
        """:meth:`recognisability` over the pairs (component c, mean mu_l) that can matter.

        The term of component c (of state j) at mean mu_l is bounded by p_j k_c N(mu_l; mu_c, R_c)
        <= exp(wconst_c - |mu_l - mu_c|^2 / (2 lambda_c)) for any lambda_c >= lambda_max(R_c) (here
        :func:`lambda_max_bound`, within 10 % of it).  Terms whose bound is below 1e-16 / K of the
        smallest numerator p_l b_l(mu_l) are left out of the denominators (together less than 1e-16
        of any denominator: rounding); the others are found with k-d trees on the means (the pairs
        within each component's ball, components grouped by radius) and evaluated exactly.  Time
        O(K D^3 + N k D^2) for k pairs per state, memory O(N k + chunk D); it degrades to O(N^2) only
        for a map whose states all overlap.
        """
        from scipy.spatial import cKDTree

        N = self.n_states
        logp = self._log_state_priors()
        mu, Linv, const, owner, _slot, _o = self._pattern_factors(np.ones(self.n_features, dtype=bool))
        k, _mu, R, _owner, _ = self._stacked()
        # the state means sum_c k_c mu_c (as state_means(), without the per-state calls)
        X = mu.copy() if owner.size == N else _weighted_rows(k, mu, owner, N)
        wconst = const + logp[owner]  # log p_j k_c (2 pi)^(-d/2) |R_c|^(-1/2)

        def log_terms(c: np.ndarray, ll: np.ndarray) -> np.ndarray:
            out = np.empty(c.size)
            for a in range(0, c.size, chunk):
                cc, lc = c[a : a + chunk], ll[a : a + chunk]
                z = np.einsum("pij,pj->pi", Linv[cc], X[lc] - mu[cc])
                out[a : a + chunk] = wconst[cc] - 0.5 * np.einsum("pi,pi->p", z, z)
            return out

        # numerators: each state's own components at its mean
        own_c = np.arange(owner.size)
        own_terms = log_terms(own_c, owner)
        num = np.full(N, -np.inf)
        np.logaddexp.at(num, owner, own_terms)
        finite = np.isfinite(num)
        if not finite.any():
            return self.recognisability_dense()
        lam = lambda_max_bound(R)
        # pair (c, l) can weigh only if wconst_c - |mu_l - mu_c|^2 / (2 lam_c) >= num_l + log(tol):
        # search each component's ball of the radius that bound gives with the smallest numerator
        log_tol = math.log(1e-16 / owner.size)  # all left-out terms together < 1e-16 of a numerator
        with np.errstate(invalid="ignore"):
            r2 = 2.0 * lam * (wconst - float(num[finite].min()) - log_tol)
        den = num.copy()
        c_all, l_all = _pairs_within(cKDTree(X), mu, np.sqrt(np.where(r2 > 0, r2, 0.0)), r2 > 0)
        if c_all.size:
            if _kernels.AVAILABLE:  # the same sums in one compiled pass over the pairs
                _kernels.add_pair_terms(den, c_all, l_all, X, mu, Linv, wconst, lam, owner, num + log_tol)
                with np.errstate(invalid="ignore"):
                    return np.where(np.isfinite(num), np.exp(num - den), 0.0)
            d2 = ((X[l_all] - mu[c_all]) ** 2).sum(axis=1)
            keep = (owner[c_all] != l_all) & (wconst[c_all] - 0.5 * d2 / lam[c_all] >= num[l_all] + log_tol)
            c_all, l_all = c_all[keep], l_all[keep]
            np.logaddexp.at(den, l_all, log_terms(c_all, l_all))
        with np.errstate(invalid="ignore"):
            return np.where(np.isfinite(num), np.exp(num - den), 0.0)

    # ---- serialisation ----------------------------------------------------------------------------

    def copy(self) -> TopologicalMap:
        return TopologicalMap.from_dict(self.to_dict())

    def _header_fields(self) -> dict[str, Any]:
        """The fields :meth:`to_dict` and the file header share (all but states and links)."""
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "feature_names": list(self.feature_names),
            "version": self.version,
            "next_id": self._next_id,
            "init_links": {"c": self.init_links.c},
            **({"metadata": copy.deepcopy(self.metadata)} if self.metadata else {}),
        }

    def to_dict(self) -> dict:
        """JSON-serialisable dict (floats exact via repr; NaN written as null)."""
        return {
            **self._header_fields(),
            "states": [
                {
                    "id": s.id,
                    "weights": s.weights.tolist(),
                    "means": s.means.tolist(),
                    "covariances": s.covariances.tolist(),
                    "prior": s.prior,
                    "annotations": copy.deepcopy(s.annotations),
                }
                for s in self._states.values()
            ],
            "links": {
                key: {
                    "A": L.A.tolist(),
                    "theta": _nan_to_none(L.theta),
                    "theta_count": L.theta_count.tolist(),
                    "counts": L.counts.tolist(),
                }
                for key, L in self.links.items()
            },
        }

    @classmethod
    def from_dict(cls, d: Any, source: str = "map dict") -> TopologicalMap:
        """Inverse of :meth:`to_dict`; raises MapFileError naming what is wrong."""
        try:
            return cls._from_dict(d, arrays=None, source=source)
        except MapFileError:
            raise
        except MapError as exc:
            raise MapFileError(f"{source}: inconsistent map: {exc}") from None

    @classmethod
    def _from_dict(cls, d: Any, arrays: dict[str, np.ndarray] | None, source: str) -> TopologicalMap:
        def bad(msg: str) -> MapFileError:
            return MapFileError(f"{source}: {msg}")

        if not isinstance(d, dict):
            raise bad("not a coopsim topological map (top level is not an object)")
        if d.get("format") != FORMAT_NAME:
            raise bad(
                f"not a coopsim topological map (format is {d.get('format')!r}, expected {FORMAT_NAME!r})"
            )
        fv = d.get("format_version")
        if not isinstance(fv, int) or isinstance(fv, bool):
            raise bad("missing or non-integer 'format_version'")
        if fv > FORMAT_VERSION or fv < 1:
            raise bad(f"unsupported format_version {fv} (this coopsim reads up to {FORMAT_VERSION})")
        for key, typ in (
            ("feature_names", list),
            ("version", int),
            ("next_id", int),
            ("states", list),
            ("links", (dict, list)),
        ):
            if key not in d:
                raise bad(f"missing field {key!r}")
            if not isinstance(d[key], typ) or isinstance(d[key], bool):
                raise bad(f"field {key!r} has the wrong type ({type(d[key]).__name__})")
        if not all(isinstance(n, str) for n in d["feature_names"]):
            raise bad("feature_names must be strings")
        c = d.get("init_links", {}).get("c", 0.5) if isinstance(d.get("init_links", {}), dict) else None
        if not isinstance(c, (int, float)):
            raise bad("init_links.c must be a number")
        if not isinstance(d.get("metadata", {}), dict):
            raise bad("field 'metadata' must be an object")
        try:
            m = cls(d["feature_names"], InitialLinksConfig(c=float(c)))
        except MapError as exc:
            raise bad(str(exc)) from None
        m.metadata = copy.deepcopy(d.get("metadata", {}))
        ids: list[int] = []
        for k, s in enumerate(d["states"]):
            if not isinstance(s, dict):
                raise bad(f"states[{k}] is not an object")
            for key in ("id", "prior", "annotations"):
                if key not in s:
                    raise bad(f"states[{k}] is missing {key!r}")
            sid = s["id"]
            if not isinstance(sid, int) or isinstance(sid, bool) or sid < 0:
                raise bad(f"states[{k}].id must be a non-negative integer, got {sid!r}")
            if sid in ids:
                raise bad(f"duplicate state id {sid}")
            if sid >= d["next_id"]:
                raise bad(f"state id {sid} is not below next_id {d['next_id']} (ids would be reused)")
            if arrays is None:
                parts = [s.get(n) for n in ("means", "covariances", "weights")]
                if any(p is None for p in parts):
                    raise bad(f"states[{k}] is missing means, covariances or weights")
            else:
                parts = [
                    _member(arrays, f"state_{sid}_{n}", source) for n in ("means", "covariances", "weights")
                ]
            mu, R, w = parts
            if np.ndim(mu) != 2:
                raise bad(f"state {sid}: means must be 2-D (G, D)")
            if np.ndim(R) != 3:
                raise bad(f"state {sid}: covariances must be 3-D (G, D, D)")
            try:
                st = m._make_state(sid, mu, R, w, s["prior"], s["annotations"])
            except MapError as exc:
                raise bad(f"inconsistent map: {exc}") from None
            m._states[sid] = st
            ids.append(sid)
        m._next_id = d["next_id"]
        n = len(ids)
        if arrays is None:
            if not isinstance(d["links"], dict):
                raise bad("field 'links' must be an object")
            items = list(d["links"].items())
        else:
            if not isinstance(d["links"], list) or not all(isinstance(k, str) for k in d["links"]):
                raise bad("field 'links' must be a list of keys")
            items = [(key, None) for key in d["links"]]
        for j, (key, ld) in enumerate(items):
            if arrays is None:
                if not isinstance(ld, dict) or any(
                    f not in ld for f in ("A", "theta", "theta_count", "counts")
                ):
                    raise bad(f"links[{key!r}] must have A, theta, theta_count and counts")
                try:
                    L = Links(
                        _as_float_array(ld["A"], "A"),
                        _as_float_array(_none_to_nan(ld["theta"]), "theta"),
                        _as_float_array(ld["theta_count"], "theta_count"),
                        _as_float_array(ld["counts"], "counts"),
                    )
                except MapError as exc:
                    raise bad(f"links[{key!r}]: {exc}") from None
            else:
                L = Links(
                    *[
                        _member(arrays, f"links_{j}_{f}", source)
                        for f in ("A", "theta", "theta_count", "counts")
                    ]
                )
            try:
                L.validate(n, where=f"links[{key!r}]")
            except MapError as exc:
                raise bad(f"inconsistent map: {exc}") from None
            m.links[key] = L
        m.version = d["version"]
        return m

    def save(self, path: str | Path) -> None:
        """Write the map to ``path`` (zip of .npy arrays + JSON header, see docs/map-format.md)."""
        path = Path(path)
        header: dict[str, Any] = {
            **self._header_fields(),
            "states": [
                {"id": s.id, "prior": s.prior, "annotations": s.annotations} for s in self._states.values()
            ],
            "links": list(self.links),
        }
        arrays: dict[str, np.ndarray] = {}
        for s in self._states.values():
            arrays[f"state_{s.id}_weights"] = s.weights
            arrays[f"state_{s.id}_means"] = s.means
            arrays[f"state_{s.id}_covariances"] = s.covariances
        for j, L in enumerate(self.links.values()):
            arrays[f"links_{j}_A"] = L.A
            arrays[f"links_{j}_theta"] = L.theta
            arrays[f"links_{j}_theta_count"] = L.theta_count
            arrays[f"links_{j}_counts"] = L.counts
        blobs: dict[str, bytes] = {}
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.save(buf, np.ascontiguousarray(arr, dtype="<f8"), allow_pickle=False)
            blobs[name + ".npy"] = buf.getvalue()
        header["checksums"] = {name: hashlib.sha256(b).hexdigest() for name, b in blobs.items()}
        tmp = path.with_name(path.name + ".tmp")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("header.json", json.dumps(header, allow_nan=False, indent=1))
            for name, b in blobs.items():
                zf.writestr(name, b)
        tmp.replace(path)
        log.debug("saved map with %d states to %s", self.n_states, path)

    @classmethod
    def load(cls, path: str | Path) -> TopologicalMap:
        """Read a map written by :meth:`save`; MapFileError says what is wrong with a bad file."""
        path = Path(path)
        src = str(path)
        if not path.is_file():
            raise MapFileError(f"{src}: no such map file")
        try:
            zf = zipfile.ZipFile(path)
        except (zipfile.BadZipFile, NotImplementedError, ValueError, EOFError, zlib.error):
            with open(path, "rb") as fh:
                head = fh.read(4)
            if head[:2] == b"PK":
                raise MapFileError(f"{src}: truncated or damaged map file (unreadable zip)") from None
            raise MapFileError(f"{src}: not a coopsim map file (not a zip archive)") from None
        except OSError as exc:
            raise MapFileError(f"{src}: cannot read map file: {exc}") from None
        with zf:
            names = set(zf.namelist())
            if "header.json" not in names:
                raise MapFileError(f"{src}: not a coopsim map file (no header.json member)")
            _check_member_sizes(zf, src)
            try:
                raw = zf.read("header.json")
            except _ZIP_ERRORS as exc:
                raise MapFileError(f"{src}: corrupt header.json member ({exc})") from None
            try:
                header = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise MapFileError(f"{src}: header.json is not valid JSON ({exc})") from None
            except RecursionError:
                raise MapFileError(f"{src}: header.json is nested too deep") from None
            except ValueError as exc:  # e.g. an integer of more than 4300 digits
                raise MapFileError(f"{src}: header.json: {str(exc)[:200]}") from None
            if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
                fmt = header.get("format") if isinstance(header, dict) else None
                raise MapFileError(
                    f"{src}: not a coopsim topological map (format is {fmt!r}, expected {FORMAT_NAME!r})"
                )
            _check_header_numbers(header, src)
            checks = header.get("checksums")
            if not isinstance(checks, dict):
                raise MapFileError(f"{src}: header has no 'checksums' object")
            arrays: dict[str, np.ndarray] = {}
            for name, digest in checks.items():
                if name not in names:
                    raise MapFileError(f"{src}: member {name!r} listed in the header is missing")
                try:
                    b = zf.read(name)
                except _ZIP_ERRORS as exc:
                    raise MapFileError(f"{src}: member {name!r} is corrupt ({exc})") from None
                if hashlib.sha256(b).hexdigest() != digest:
                    raise MapFileError(f"{src}: member {name!r} fails its checksum (file corrupt)")
                _check_npy_header(b, name, src)
                try:
                    arr = np.load(io.BytesIO(b), allow_pickle=False)
                except (ValueError, OSError, EOFError, MemoryError) as exc:
                    raise MapFileError(f"{src}: member {name!r} is not a valid .npy array ({exc})") from None
                if arr.dtype != np.dtype("<f8"):
                    raise MapFileError(f"{src}: member {name!r} has dtype {arr.dtype}, expected float64")
                _check_magnitude(arr, name, src)
                arrays[name[:-4] if name.endswith(".npy") else name] = arr
        return cls._from_dict(header, arrays=arrays, source=src)


#: what zipfile raises on a damaged archive (a flipped byte can give any of these)
_ZIP_ERRORS = (
    zipfile.BadZipFile,
    NotImplementedError,
    ValueError,
    EOFError,
    OSError,
    zlib.error,
    RuntimeError,
)

#: map file limits (docs/map-format.md, "Limits"): members are read only within them
MAX_MEMBER_BYTES = 1 << 30
MAX_HEADER_BYTES = 64 << 20
#: largest magnitude per kind of member: features are standardised, so a mean beyond 1e6 (or a
#: covariance beyond 1e12) is a broken file whose likelihoods would overflow
MAX_ABS = {"means": 1e6, "covariances": 1e12, "weights": 1.0, "counts": 1e15, "theta_count": 1e15}


MAX_HEADER_INT = 2**53  # ids, next_id, version: exact in float64 and in SQLite
MAX_PRIOR = 1e12


def _check_header_numbers(header: dict, src: str) -> None:
    """Every integer in the header within +-2**53, priors finite and <= 1e12 (walked iteratively, so a
    deep header cannot exhaust the stack)."""
    stack: list[tuple[str, Any]] = [("", header)]
    while stack:
        where, v = stack.pop()
        if isinstance(v, dict):
            stack.extend((f"{where}.{k}" if where else str(k), x) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((f"{where}[{i}]", x) for i, x in enumerate(v))
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_HEADER_INT:
            raise MapFileError(f"{src}: header field {where}: integer {str(v)[:30]}... is over 2**53")
    states = header.get("states")
    for k, st in enumerate(states if isinstance(states, list) else []):
        prior = st.get("prior") if isinstance(st, dict) else None
        if isinstance(prior, int | float) and not isinstance(prior, bool) and not 0 <= prior <= MAX_PRIOR:
            raise MapFileError(f"{src}: header field states[{k}].prior: {prior!r} not in [0, {MAX_PRIOR:g}]")


def _check_member_sizes(zf: zipfile.ZipFile, src: str) -> None:
    """Refuse members whose declared uncompressed size is over the limit (zip bombs) before reading."""
    for info in zf.infolist():
        limit = MAX_HEADER_BYTES if info.filename == "header.json" else MAX_MEMBER_BYTES
        if info.file_size > limit:
            raise MapFileError(f"{src}: member {info.filename!r} of {info.file_size} bytes is over {limit}")


def _check_npy_header(b: bytes, name: str, src: str) -> None:
    """The .npy header's shape must fit the member's bytes (a header claiming 1e13 elements would
    make numpy try to allocate them)."""
    buf = io.BytesIO(b)
    try:
        major, _ = np.lib.format.read_magic(buf)
        read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(buf, max_header_size=10_000)
    except (ValueError, OSError, EOFError, SyntaxError) as exc:
        raise MapFileError(f"{src}: member {name!r} is not a valid .npy array ({exc})") from None
    count = math.prod(int(n) for n in shape)
    if count * dtype.itemsize != len(b) - buf.tell():
        raise MapFileError(
            f"{src}: member {name!r}: its header claims shape {tuple(shape)} ({count} elements) but it "
            f"holds {len(b) - buf.tell()} bytes"
        )


def _check_magnitude(arr: np.ndarray, name: str, src: str) -> None:
    kind = name[:-4].rsplit("_", 1)[-1] if name.endswith(".npy") else ""
    if name.endswith("_theta_count.npy"):
        kind = "theta_count"
    limit = MAX_ABS.get(kind)
    if limit is None or arr.size == 0:
        return
    with np.errstate(invalid="ignore"):
        top = float(np.nanmax(np.abs(arr))) if not np.isnan(arr).all() else 0.0
    if top > limit:
        raise MapFileError(
            f"{src}: member {name!r}: a value of magnitude {top:.3g} is over the limit {limit:g}"
        )


def _member(arrays: dict[str, np.ndarray], name: str, source: str) -> np.ndarray:
    if name not in arrays:
        raise MapFileError(f"{source}: array {name!r} is missing")
    return arrays[name]


def _nan_to_none(a: np.ndarray) -> list:
    return [[None if math.isnan(v) else v for v in row] for row in a.tolist()]


def _none_to_nan(rows: Any) -> Any:
    if not isinstance(rows, list):
        return rows
    return [[math.nan if v is None else v for v in row] if isinstance(row, list) else row for row in rows]


def _distance_sums(means: np.ndarray, chunk: int = 512) -> np.ndarray:
    """Row sums of the Euclidean distance matrix of the state means, in row blocks (O(N) memory per
    row of the block)."""
    out = np.empty(means.shape[0])
    for a in range(0, means.shape[0], chunk):
        blk = means[a : a + chunk]
        d2 = ((blk[:, None, :] - means[None, :, :]) ** 2).sum(-1)
        out[a : a + chunk] = np.sqrt(np.maximum(d2, 0.0)).sum(axis=1)
    return out


def _grow_links(L: Links, row: np.ndarray, col: np.ndarray) -> Links:
    """L with the new state's (3.4) ``row`` and ``column`` appended; old rows renormalised."""
    n = L.n_states
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = L.A
    A[:n, n] = col[:n]
    A[n, :] = row
    rs = A.sum(axis=1, keepdims=True)
    A = A / np.where(rs > 0, rs, 1.0)
    theta = np.full((n + 1, n + 1), np.nan)
    theta[:n, :n] = L.theta
    tc = np.zeros((n + 1, n + 1))
    tc[:n, :n] = L.theta_count
    cnt = np.zeros((n + 1, n + 1))
    cnt[:n, :n] = L.counts
    return Links(A, theta, tc, cnt)


def _shrink_links(L: Links, k: int, A0: np.ndarray) -> Links:
    keep = np.array([i for i in range(L.n_states) if i != k], dtype=int)
    A = L.A[np.ix_(keep, keep)]
    rs = A.sum(axis=1)
    dead = rs <= 1e-300
    if np.any(dead):
        A[dead] = A0[dead]
        rs = A.sum(axis=1)
    A = A / rs[:, None]
    return Links(
        A, L.theta[np.ix_(keep, keep)], L.theta_count[np.ix_(keep, keep)], L.counts[np.ix_(keep, keep)]
    )
