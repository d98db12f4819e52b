"""Topological navigation (thesis ch. 4): best state sequence to a goal and a per-robot Navigator.

The thesis maximises (4.23) over the observation sequence o_{t+1..t+Delta}; taking the observation at
each state at its best (the state mean, (4.26)) turns (4.19)-(4.20) into a product of transitions and
state weights along a state sequence l(0)=start, ..., l(Delta)=goal:

    prod_{k=1..Delta} a[l(k-1), l(k)] * w[l(k)],

with w[l] the recognisability P(q = s_l | o = mu_l).  Its maximum over sequences is a max-product
dynamic programme in O(Delta N^2) (the Viterbi form of the recursion (4.24)-(4.25)), whereas the
literal enumeration costs O((2N)^Delta) (4.1.2); both are here, the enumeration as the test oracle.

The :class:`Navigator` plans over **experienced** transitions only (DESIGN.md 5 "Navigation"): the
(3.4) prior keeps every a_ij > 0, and one ~1e-3 prior "teleport" between far states beats any chain
of real links (~0.05 per hop), so a plan on the raw A degenerates to [current, goal].  The planning
matrix keeps a_ij where the expected transition count of the robot's kind is >= ``min_count`` (and
a_ii), renormalised per row (:func:`experienced_mask`, :func:`planning_matrix`).  A goal with no
experienced path is "unreachable for this robot", and :meth:`Navigator.frontier` proposes a state at
the edge of the robot's own experience to explore from.  See docs/navigation.md.
"""

from __future__ import annotations

import copy
import itertools
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import shortest_path

from coopsim.errors import CoopsimError
from coopsim.topo.map import initial_transition_matrix

log = logging.getLogger(__name__)


#: the Navigator plans over a sparse (CSR) planning matrix from this many states on
SPARSE_MIN_N = 256

#: floor of the state weights in the Navigator: a state whose recognisability underflows to 0 stays
#: plannable (as the least attractive place) instead of silently cutting every path through it
_W_FLOOR = 1e-12


class NavigationError(CoopsimError):
    """Bad navigation input (unknown goal, bad horizon, bad matrix)."""


def _check(A: Any, weights: Any, start: int, goal: int, horizon: int) -> tuple[Any, np.ndarray]:
    if sparse.issparse(A):
        A = sparse.csr_matrix(A, dtype=float)
        vals = A.data
    else:
        A = np.asarray(A, dtype=float)
        vals = A
    w = np.asarray(weights, dtype=float).reshape(-1)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise NavigationError(f"A must be square, got {A.shape}")
    N = A.shape[0]
    if w.shape != (N,):
        raise NavigationError(f"weights must have {N} entries, got {w.shape}")
    finite = vals.size == 0 or (0.0 <= vals.min() and vals.max() < np.inf)
    if N and not (finite and 0.0 <= w.min() and w.max() < np.inf):
        raise NavigationError("A and weights must be finite and non-negative")  # (NaN fails too)
    if not (0 <= int(start) < N and 0 <= int(goal) < N):
        raise NavigationError(f"start {start} and goal {goal} must be state indices in [0, {N})")
    if int(horizon) < 1:
        raise NavigationError(f"horizon must be >= 1, got {horizon}")
    return A, w


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


class _SparseScores:
    """M[i, j] = log a_ij + log w_j over the non-zero a_ij, by column (CSR of M^T, rows sorted): one
    max-product step costs O(nnz) and picks, like ``argmax(axis=0)`` on the dense M, the lowest i
    among the maximisers (columns without any entry: -inf, predecessor 0, never backtracked)."""

    def __init__(self, A: sparse.csr_matrix, w: np.ndarray) -> None:
        A = A.copy()
        A.eliminate_zeros()
        MT = A.T.tocsr()
        MT.sort_indices()
        N = A.shape[0]
        self.N = N
        self.indptr, self.indices = MT.indptr, MT.indices
        counts = np.diff(MT.indptr)
        self.col = np.repeat(np.arange(N), counts)  # the column j of every entry
        self.data = np.log(MT.data) + _log(w)[self.col]
        self.nonempty = np.flatnonzero(counts > 0)
        self.starts = MT.indptr[:-1][self.nonempty]
        self._A = A
        self._logw = _log(w)

    def first_row(self, start: int) -> np.ndarray:
        """M[start] as a dense (N,) vector (-inf off the non-zeros)."""
        out = np.full(self.N, -np.inf)
        a, b = self._A.indptr[start], self._A.indptr[start + 1]
        js = self._A.indices[a:b]
        out[js] = np.log(self._A.data[a:b]) + self._logw[js]
        return out

    def step(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(max_i V_i + M_ij, first maximising i) for every j."""
        out = np.full(self.N, -np.inf)
        arg = np.zeros(self.N, dtype=np.intp)
        if self.nonempty.size == 0:
            return out, arg
        sc = V[self.indices] + self.data
        out[self.nonempty] = np.maximum.reduceat(sc, self.starts)
        hit = np.flatnonzero(sc == out[self.col])
        cols = self.col[hit]
        first = np.ones(hit.size, dtype=bool)
        first[1:] = cols[1:] != cols[:-1]
        arg[cols[first]] = self.indices[hit[first]]
        return out, arg


def _scores(A: Any, w: np.ndarray) -> tuple[Any, Any]:
    """The DP's step function and first row: sparse O(nnz) for a scipy sparse A, else dense."""
    if sparse.issparse(A):
        S = _SparseScores(A, w)
        return S.step, S.first_row
    M = _log(A) + _log(w)[None, :]  # M[i, j] = log a_ij + log w_j

    def step(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        scores = V[:, None] + M
        return scores.max(axis=0), scores.argmax(axis=0)

    return step, lambda start: M[start].copy()


def best_sequence_log(A: Any, weights: Any, start: int, goal: int, horizon: int) -> tuple[list[int], float]:
    """Max-product DP in log space; returns (states, log_prob) with log_prob = -inf when infeasible.

    states has length horizon+1, states[0] = start, states[-1] = goal, and maximises
    sum_k log a[l(k-1), l(k)] + log w[l(k)] ((4.19)-(4.25) at the state means).  A may be a dense
    array or a scipy sparse matrix (then each step costs O(nnz) instead of O(N^2); same result).
    """
    A, w = _check(A, weights, start, goal, horizon)
    N = A.shape[0]
    step, first_row = _scores(A, w)
    V = first_row(start)  # after one step
    back = np.empty((horizon, N), dtype=np.intp)
    back[0] = start
    for k in range(1, horizon):
        V, back[k] = step(V)
    lp = float(V[goal])
    if lp == -np.inf:
        return [], -math.inf
    states = [int(goal)]
    for k in range(horizon - 1, -1, -1):
        states.append(int(back[k, states[-1]]))
    states.reverse()
    return states, lp


def best_sequence(A: Any, weights: Any, start: int, goal: int, horizon: int) -> tuple[list[int], float]:
    """Best state sequence start -> goal over exactly ``horizon`` = Delta steps (max-product DP).

    Returns (states, prob): states of length horizon+1 from start to goal maximising
    prod_k a[l(k-1), l(k)] * weights[l(k)] ((4.19), (4.23) at the state means), and prob that product.
    When no sequence has positive probability: ([], 0.0).
    """
    states, lp = best_sequence_log(A, weights, start, goal, horizon)
    return states, (math.exp(lp) if lp > -math.inf else 0.0)


def best_sequence_bruteforce(
    A: Any, weights: Any, start: int, goal: int, horizon: int
) -> tuple[list[int], float]:
    """The same optimum by enumerating every sequence (the literal (4.19), O((2N)^Delta), 4.1.2).

    Test oracle: every sequence l(1..Delta) of N^Delta from ``start`` is scored with its Delta
    products a*w and those ending at ``goal`` compete; the first maximum in lexicographic order wins.
    """
    A, w = _check(A, weights, start, goal, horizon)
    N = A.shape[0]
    a = A.tolist()
    wl = w.tolist()
    best, best_p = [], 0.0
    for seq in itertools.product(range(N), repeat=horizon):
        p = 1.0
        prev = start
        for s in seq:
            p *= a[prev][s] * wl[s]
            prev = s
        if prev == goal and p > best_p:
            best_p = p
            best = [start, *seq]
    return best, best_p


def best_sequence_variable(A: Any, weights: Any, start: int, goal: int, L: int) -> tuple[list[int], float]:
    """Best sequence over every horizon Delta = 1..L (variable Delta, (4.3)).

    Returns the (states, prob) of the Delta with the highest product (shortest on ties).
    """
    A, w = _check(A, weights, start, goal, L)
    N = A.shape[0]
    step, first_row = _scores(A, w)
    V = first_row(start)
    backs = [np.full(N, start, dtype=np.intp)]
    best_lp, best_k = V[goal], 1
    for k in range(2, L + 1):
        V, arg = step(V)
        backs.append(arg)
        if V[goal] > best_lp:
            best_lp, best_k = V[goal], k
    if best_lp == -np.inf:
        return [], 0.0
    states = [int(goal)]
    for k in range(best_k - 1, -1, -1):
        states.append(int(backs[k][states[-1]]))
    states.reverse()
    return states, math.exp(float(best_lp))


# --------------------------------------------------------------------------------------------------
# experienced transitions: the planning matrix


def collapse(states: list[int]) -> list[int]:
    """The sequence the robot follows: repeated states collapsed and loops cut.

    With self-transitions a_ii in the max-product, a sequence over Delta steps may "wait" in a state
    (l(k) = l(k-1)) or, in a fixed horizon, come back to a state; neither is something to drive.
    Consecutive repeats are merged and a revisit of state s cuts the loop since its first visit, so
    every state appears once.  Removing waits and loops removes factors a*w <= 1, so the result is at
    least as probable as the input (as a shorter Delta).
    """
    out: list[int] = []
    pos: dict[int, int] = {}
    for s in states:
        if s in pos:
            k = pos[s]
            for dropped in out[k + 1 :]:
                del pos[dropped]
            del out[k + 1 :]
        else:
            pos[s] = len(out)
            out.append(s)
    return out


def kind_counts(topo_map: Any, robot: str, kind: str | None = None) -> np.ndarray:
    """Expected transition counts of the robot's kind, (N, N) in ``map.state_ids`` order.

    c_ij = max(counts of ``robot``, counts of ``"kind:<kind>"``): the kind's pool is what decides
    (two ATRV-Jrs share abilities; the server pools a kind's robots), and the robot's own counts
    cover a pool that lags behind it.  No other kind's links ever enter (the blimp's counts across
    debris or water must not open a transition for a ground robot).  Zeros when neither exists.
    """
    N = topo_map.n_states
    c = np.zeros((N, N))
    for key in (robot, None if kind is None else f"kind:{kind}"):
        if key is not None and key in topo_map.links:
            c = np.maximum(c, topo_map.links[key].counts)
    return c


def experienced_mask(
    topo_map: Any, robot: str, kind: str | None = None, min_count: float = 0.5, symmetric: bool = False
) -> np.ndarray:
    """(N, N) bool: transitions the robot's kind has experienced, c_ij >= ``min_count``, plus i -> i.

    c_ij from :func:`kind_counts`.  The diagonal is always True (staying is always possible); this is
    the mask :class:`Navigator` plans with (before excluding its failed transitions).  ``symmetric``
    also opens j -> i wherever i -> j was experienced (a ground robot can usually drive back the way
    it came; not down a one-way drop).
    """
    if not (isinstance(min_count, (int, float)) and math.isfinite(min_count) and min_count >= 0):
        raise NavigationError(f"min_count must be a finite number >= 0, got {min_count!r}")
    mask = kind_counts(topo_map, robot, kind) >= min_count
    if symmetric:
        mask |= mask.T
    np.fill_diagonal(mask, True)
    return mask


def drivable_states(
    topo_map: Any, kind: str, min_rows: float = 3.0, max_d2: float = 11.34, prefix: str = "surface."
) -> set[int]:
    """The states a robot of ``kind`` can drive, for ``NavigatorConfig.aerial_links``: those it has
    been in (the map's ``visits`` annotation counts >= ``min_rows`` of its rows), and those whose
    ground-surface colour (the dims named ``prefix``*, which the blimp's down camera and the ATRV-Jr's
    tilted camera both read) lies within Mahalanobis distance^2 ``max_d2`` (chi^2_3 at 0.99) of a
    visited state's surface Gaussian -- traversability learned from the robot's own experience. No
    surface dims: the visited states only."""
    ids = topo_map.state_ids
    visited = [
        s
        for s in ids
        if float(((topo_map.state(s).annotations or {}).get("visits") or {}).get(kind, 0)) >= min_rows
    ]
    out = set(visited)
    dims = [k for k, n in enumerate(topo_map.feature_names) if str(n).startswith(prefix)]
    if not dims or not visited:
        return out
    ref = []
    for s in visited:
        st = topo_map.state(s)
        R = st.covariance[np.ix_(dims, dims)]  # a sum of Gaussians: its moment match
        ref.append((st.mean[dims], np.linalg.inv(R + 1e-9 * np.eye(len(dims)))))
    for s in ids:
        if s in out:
            continue
        mu = topo_map.state(s).mean[dims]
        if any(float((mu - m) @ P @ (mu - m)) <= max_d2 for m, P in ref):
            out.add(s)
    return out


def planning_matrix(A: Any, mask: Any) -> np.ndarray:
    """a_ij kept where ``mask`` (and on the diagonal), 0 elsewhere, rows renormalised to sum 1.

    A row left with no mass (a_ii = 0 and nothing experienced) stays all zero: no plan leaves it.
    """
    A = np.asarray(A, dtype=float)
    m = np.asarray(mask, dtype=bool)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or m.shape != A.shape:
        raise NavigationError(f"A {A.shape} and mask {m.shape} must be the same square shape")
    m = m.copy()
    np.fill_diagonal(m, True)
    P = np.where(m, A, 0.0)
    rs = P.sum(axis=1, keepdims=True)
    return np.divide(P, rs, out=np.zeros_like(P), where=rs > 0)


def _hops_from(adj: np.ndarray, source: int, reverse: bool = False) -> np.ndarray:
    """Number of transitions from ``source`` to every state over ``adj`` (to, if reverse); inf if none."""
    g = adj.T if reverse else adj
    g = g.copy()
    np.fill_diagonal(g, False)
    return shortest_path(g.astype(float), unweighted=True, directed=True, indices=int(source))


# --------------------------------------------------------------------------------------------------
# the per-robot navigator


@dataclass
class NavigatorConfig:
    """Parameters of topological navigation (ch. 4).

    Delta: fixed horizon (number of transitions of the planned sequence).
    L: when set, variable horizon Delta in 1..L (4.3) instead of the fixed Delta.
    min_count: a transition carries plans only when the expected count of the robot's kind is >= this
        (:func:`experienced_mask`); everything else is 0 for planning (the prior still serves
        localization).
    symmetric: also plan over j -> i where only i -> j was experienced (its a_ji is then mostly the
        prior's, so plans use it only where no experienced direction exists); such transitions count
        as ``unexperienced`` in the plan statistics.
    max_steps_on_link: when set, :meth:`Navigator.step` marks the next planned transition failed after
        this many consecutive calls that found the robot still in its start state (the robot pushed
        toward theta_ij but localization never moved to j); None leaves it to the caller
        (:meth:`Navigator.mark_failed`).
    failed_ttl_steps: a failed transition is excluded for this many ``step`` calls (None: until
        :meth:`Navigator.clear_failed`), or until the kind's count on it grows by ``min_count``.
    frontier_k: size of the (3.4) prior neighbourhood of a state (its k most likely prior successors).
    frontier_gamma: per-hop discount of the frontier score (hops to the frontier and beyond it).
    frontier_prior_weight: value of an opening suggested by the prior only (1 for another kind's link).
    frontier_revisit_weight: value of an opening toward a state the kind has already been in.
    aerial_links: also plan over transitions another robot kind experienced (the blimp's) between two
        states the robot can drive (:meth:`Navigator.set_drivable`), with that kind's theta_ij where
        the robot's own kind has none (appendix A: the aerial map chooses the land robot's path where
        the ground allows). Off by default; such transitions count as unexperienced in
        :meth:`Navigator.plan_stats`.
    """

    Delta: int = 4
    L: int | None = None
    min_count: float = 0.5
    symmetric: bool = False
    max_steps_on_link: int | None = None
    failed_ttl_steps: int | None = 2400
    frontier_k: int = 4
    frontier_gamma: float = 0.7
    frontier_prior_weight: float = 0.25
    frontier_revisit_weight: float = 0.5
    aerial_links: bool = False

    def __post_init__(self) -> None:
        bad = []
        if not _is_int(self.Delta) or self.Delta < 1:
            bad.append(f"Delta={self.Delta!r} (integer >= 1)")
        if self.L is not None and (not _is_int(self.L) or self.L < 1):
            bad.append(f"L={self.L!r} (integer >= 1 or None)")
        if not _is_num(self.min_count) or self.min_count < 0:
            bad.append(f"min_count={self.min_count!r} (number >= 0)")
        for name in ("max_steps_on_link", "failed_ttl_steps"):
            v = getattr(self, name)
            if v is not None and (not _is_int(v) or v < 1):
                bad.append(f"{name}={v!r} (integer >= 1 or None)")
        if not _is_int(self.frontier_k) or self.frontier_k < 1:
            bad.append(f"frontier_k={self.frontier_k!r} (integer >= 1)")
        for name in ("frontier_gamma", "frontier_prior_weight", "frontier_revisit_weight"):
            v = getattr(self, name)
            if not _is_num(v) or not 0.0 < v <= 1.0:
                bad.append(f"{name}={v!r} (number in (0, 1])")
        if not isinstance(self.symmetric, bool):
            bad.append(f"symmetric={self.symmetric!r} (true or false)")
        if not isinstance(self.aerial_links, bool):
            bad.append(f"aerial_links={self.aerial_links!r} (true or false)")
        if bad:
            raise NavigationError("NavigatorConfig: bad " + ", ".join(bad))

    @property
    def horizon(self) -> int:
        """Longest plan in transitions: L with a variable horizon, else Delta."""
        return self.L if self.L is not None else self.Delta


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return (
        isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)
    )


@dataclass
class NavigationCommand:
    """Output of one navigator step.

    ``sequence`` is the collapsed plan still ahead (from ``current``; every state once); ``n_states``
    its number of distinct states; ``unexperienced`` the number of its transitions whose count for the
    robot's kind is below ``min_count`` (0 by construction of the mask; computed from the counts so a
    regression shows).  ``unreachable``: no experienced path from ``current`` to the goal within the
    horizon (``next_state`` None, ``sequence`` empty; see :meth:`Navigator.frontier`).
    ``theta_count``: heading samples behind ``theta_d`` (the caller's trust threshold).
    """

    current: int  # state id the robot is localized in
    next_state: int | None  # next state id to head for (None when the goal is reached or no plan)
    theta_d: float  # desired heading theta_ij in radians, NaN if not learned yet
    sequence: list[int] = field(default_factory=list)  # remaining planned state ids, from current
    prob: float = 0.0  # value of the criterion (4.19) the plan maximises (DP over the masked A)
    replanned: bool = False
    reached: bool = False
    unreachable: bool = False
    n_states: int = 0
    unexperienced: int = 0
    theta_count: float = 0.0


@dataclass
class Frontier:
    """Where to explore from (:meth:`Navigator.frontier_detail`).

    state: the frontier state id (None when there is none); sequence: the plan to it over experienced
    transitions (``[current]`` when the robot is already there); score: its frontier score;
    hops: experienced transitions from current (BFS); toward: the state its best opening leads to;
    theta: the heading of that opening from another kind's links (NaN when only the prior suggests
    it); source: "other-kind" or "prior".
    """

    state: int | None
    sequence: list[int]
    score: float = 0.0
    hops: int = 0
    toward: int | None = None
    theta: float = math.nan
    source: str = ""


@dataclass
class _Model:
    """Per-map-version planning inputs, indexed in ``ids`` order."""

    ids: list[int]
    index: dict[int, int]
    A: np.ndarray  # the kind's (else the robot's, else (3.4)) transition matrix
    theta: np.ndarray
    theta_count: np.ndarray
    counts: np.ndarray  # kind_counts
    experienced: np.ndarray  # experienced_mask (diag True)
    w: np.ndarray  # recognisability
    extra: dict[str, Any] = field(default_factory=dict)  # lazily computed (prior, other kinds)


class Navigator:
    """Plans with the links of the robot's kind over experienced transitions and follows the plan.

    Planning links: ``"kind:<kind>"`` when the map has them (their A and theta come from the pooled
    counts of the kind's robots), else ``map.get_links(robot, kind)``.  Re-plans when the goal changes,
    the map version changes, localization leaves the sequence, or a transition is marked failed;
    while the robot stays on the sequence the plan is truncated to start at the current state (4.4).
    """

    def __init__(
        self, topo_map: Any, robot: str, kind: str | None = None, config: NavigatorConfig | None = None
    ):
        self.map = topo_map
        self.robot = robot
        self.kind = kind
        self.config = config if config is not None else NavigatorConfig()
        self.goal: int | None = None
        self.sequence: list[int] = []
        self.prob = 0.0
        self.n_replans = 0
        self.n_steps = 0  # calls of step (the clock of failures and of the link counter)
        self.steps_on_link = 0  # consecutive steps in current with the same next state
        self.failed: dict[tuple[int, int], tuple[int, float]] = {}  # (i_id, j_id) -> (step, count then)
        self._failed_version = 0
        self._link: tuple[int, int] | None = None
        self._map_version = -1
        self._model_key: tuple | None = None
        self._model_cache: _Model | None = None
        self._plan_key: tuple | None = None
        self._plan_from: int | None = None
        #: states the robot can drive (``aerial_links``): :meth:`set_drivable`
        self.drivable: frozenset[int] = frozenset()

    # ---- model ------------------------------------------------------------------------------------

    def _links(self) -> Any:
        key = None if self.kind is None else f"kind:{self.kind}"
        if key is not None and key in self.map.links:
            return self.map.links[key]
        return self.map.get_links(self.robot, self.kind)

    def set_drivable(self, state_ids: Any) -> None:
        """The states the robot can drive (``aerial_links``: another kind's transitions between two of
        them carry plans); e.g. :func:`drivable_states`."""
        ids = frozenset(int(s) for s in state_ids)
        if ids != self.drivable:
            self.drivable = ids

    def _model(self) -> _Model:
        cfg = self.config
        aerial = self.drivable if cfg.aerial_links else frozenset()
        key = (id(self.map), int(self.map.version), cfg.min_count, cfg.symmetric, aerial)
        if self._model_cache is None or self._model_key != key:
            ids = self.map.state_ids
            links = self._links()
            experienced = experienced_mask(self.map, self.robot, self.kind, cfg.min_count, cfg.symmetric)
            theta, theta_count = links.theta, links.theta_count
            if aerial:
                other, other_theta, other_tc = self._other_kind_links()
                d = np.array([s in aerial for s in ids], dtype=bool)
                add = other & d[:, None] & d[None, :] & ~experienced
                experienced = experienced | add
                use = add & ~np.isfinite(theta)
                theta = np.where(use, other_theta, theta)
                theta_count = np.where(use, other_tc, theta_count)
            self._model_cache = _Model(
                ids=ids,
                index={s: k for k, s in enumerate(ids)},
                A=np.asarray(links.A, dtype=float),
                theta=theta,
                theta_count=theta_count,
                counts=kind_counts(self.map, self.robot, self.kind),
                experienced=experienced,
                w=np.maximum(self.map.recognisability(), _W_FLOOR),
            )
            self._model_key = key
            self._forget_vanished(set(ids))
        return self._model_cache

    def _forget_vanished(self, ids: set[int]) -> None:
        gone = [k for k in self.failed if k[0] not in ids or k[1] not in ids]
        for k in gone:
            del self.failed[k]
        if gone:
            self._failed_version += 1

    def _failed_mask(self, m: _Model) -> np.ndarray:
        f = np.zeros(m.experienced.shape, dtype=bool)
        for i, j in self.failed:
            if i in m.index and j in m.index:
                f[m.index[i], m.index[j]] = True
        return f

    def _plan_mask(self, m: _Model) -> np.ndarray:
        """Experienced transitions minus the failed ones (diagonal True)."""
        mask = m.experienced & ~self._failed_mask(m)
        np.fill_diagonal(mask, True)
        return mask

    def _planning(self, m: _Model) -> Any:
        """The planning matrix as :meth:`planning_A` builds it; on a big map (>= ``SPARSE_MIN_N``
        states) as CSR from the experienced transitions, O(nnz) per failure change instead of O(N^2)."""
        if len(m.ids) < SPARSE_MIN_N:
            return planning_matrix(m.A, self._plan_mask(m))
        hit = m.extra.get("plan_csr")
        if hit is not None and hit[0] == self._failed_version:
            return hit[1]
        if "experienced_ij" not in m.extra:
            ii, jj = np.nonzero(m.experienced)
            m.extra["experienced_ij"] = (ii, jj, m.A[ii, jj])
        ii, jj, vals = m.extra["experienced_ij"]
        N = len(m.ids)
        if self.failed:
            bad = [m.index[a] * N + m.index[b] for a, b in self.failed if a in m.index and b in m.index]
            keep = ~np.isin(ii * N + jj, bad)
            ii, jj, vals = ii[keep], jj[keep], vals[keep]
        rs = np.bincount(ii, weights=vals, minlength=N)[ii]
        P = sparse.csr_matrix(
            (np.divide(vals, rs, out=np.zeros_like(vals), where=rs > 0), (ii, jj)), shape=(N, N)
        )
        m.extra["plan_csr"] = (self._failed_version, P)
        return P

    def planning_A(self) -> np.ndarray:
        """The matrix plans use: :func:`planning_matrix` of the kind's A on the plan mask."""
        m = self._model()
        return planning_matrix(m.A, self._plan_mask(m))

    def _index(self, m: _Model, state_id: int, what: str) -> int:
        try:
            return m.index[state_id]
        except (KeyError, TypeError):
            raise NavigationError(f"{what} state {state_id} is not in the map") from None

    # ---- failed transitions -------------------------------------------------------------------------

    def mark_failed(self, i_id: int, j_id: int) -> None:
        """Exclude the transition i -> j from this robot's plans for ``config.failed_ttl_steps`` steps.

        For the caller that pushed toward theta_ij for too long without localization ever reaching j
        (or for :attr:`NavigatorConfig.max_steps_on_link`).  Lifted early when the kind's count on
        i -> j grows by ``min_count`` (the kind made the transition after all).  The next step re-plans.
        """
        m = self._model()
        i, j = (
            self._index(m, i_id, "failed transition's start"),
            self._index(m, j_id, "failed transition's end"),
        )
        if i == j:
            raise NavigationError(f"cannot mark the self-transition {i_id} -> {j_id} as failed")
        self.failed[(int(i_id), int(j_id))] = (self.n_steps, float(m.counts[i, j]))
        self._failed_version += 1
        log.debug("%s: transition %s -> %s marked failed", self.robot, i_id, j_id)

    def clear_failed(self) -> None:
        """Forget every failed transition."""
        if self.failed:
            self.failed.clear()
            self._failed_version += 1

    def _expire_failed(self, m: _Model) -> None:
        ttl = self.config.failed_ttl_steps
        gone = []
        for (i_id, j_id), (since, c0) in self.failed.items():
            if ttl is not None and self.n_steps - since >= ttl:
                gone.append((i_id, j_id))
            elif i_id in m.index and j_id in m.index:
                if m.counts[m.index[i_id], m.index[j_id]] >= c0 + self.config.min_count:
                    gone.append((i_id, j_id))
        for k in gone:
            del self.failed[k]
        if gone:
            self._failed_version += 1

    # ---- planning -----------------------------------------------------------------------------------

    def set_goal(self, goal_id: int) -> None:
        if goal_id not in self.map.state_ids:
            raise NavigationError(f"goal state {goal_id} is not in the map")
        if goal_id != self.goal:
            self.goal = goal_id
            self.sequence = []
            self._plan_key = None

    def plan(self, current: int, goal: int | None = None) -> tuple[list[int], float]:
        """Best collapsed sequence of state ids from ``current`` to ``goal`` (default: the set goal).

        Max-product (4.19)-(4.25) of a_ij * w_j over the planning matrix (experienced transitions of the
        robot's kind, minus failed ones, rows renormalised), fixed Delta or variable Delta <= L (4.3);
        waits and loops collapsed (:func:`collapse`).  ``([], 0.0)`` when no experienced path exists
        within the horizon.  Does not change what the navigator follows.
        """
        goal = self.goal if goal is None else goal
        if goal is None:
            raise NavigationError("no goal set")
        m = self._model()
        i, j = self._index(m, current, "current"), self._index(m, goal, "goal")
        if i == j:
            return [m.ids[i]], 1.0
        A = self._planning(m)
        if self.config.L is not None:
            seq, p = best_sequence_variable(A, m.w, i, j, self.config.L)
        else:
            seq, p = best_sequence(A, m.w, i, j, self.config.Delta)
        return [m.ids[k] for k in collapse(seq)], p

    def plan_stats(self, sequence: list[int]) -> tuple[int, int]:
        """(distinct states, transitions whose count for the robot's kind is < min_count)."""
        m = self._model()
        idx = [m.index[s] for s in sequence]
        unexp = sum(
            1
            for a, b in zip(idx[:-1], idx[1:], strict=True)
            if a != b and m.counts[a, b] < self.config.min_count
        )
        return len(set(sequence)), unexp

    def step(self, current: int) -> NavigationCommand:
        """Given the localized state id, return the next state and desired heading theta_ij."""
        if self.goal is None:
            raise NavigationError("no goal set")
        m = self._model()
        self._index(m, current, "current")
        self._index(m, self.goal, "goal")
        self.n_steps += 1
        self._expire_failed(m)
        if current == self.goal:
            self.sequence = [current]
            self._link, self.steps_on_link = None, 0
            return NavigationCommand(current, None, math.nan, [current], 1.0, False, True, False, 1, 0)
        replanned = self._follow(current, m)
        if self.sequence and self.config.max_steps_on_link is not None:
            link = (current, self.sequence[1])
            self.steps_on_link = self.steps_on_link + 1 if link == self._link else 1
            self._link = link
            if self.steps_on_link > self.config.max_steps_on_link:
                log.info(
                    "%s: no progress on %s -> %s for %d steps", self.robot, *link, self.steps_on_link - 1
                )
                self.mark_failed(*link)
                self._link, self.steps_on_link = None, 0
                replanned = self._follow(current, m) or replanned
        if not self.sequence:
            return NavigationCommand(current, None, math.nan, [], 0.0, replanned, False, True, 0, 0)
        nxt = self.sequence[1]
        i, j = m.index[current], m.index[nxt]
        theta, tc = float(m.theta[i, j]), float(m.theta_count[i, j])
        n, unexp = self.plan_stats(self.sequence)
        return NavigationCommand(
            current, nxt, theta, list(self.sequence), self.prob, replanned, False, False, n, unexp, tc
        )

    def _follow(self, current: int, m: _Model) -> bool:
        """Truncate the plan at ``current`` or re-plan; True when it re-planned."""
        cfg = self.config
        key = (self._model_key, self._failed_version, self.goal, cfg.min_count, cfg.symmetric)
        if key == self._plan_key and (
            current in self.sequence or (not self.sequence and current == self._plan_from)
        ):
            if self.sequence:
                self.sequence = self.sequence[self.sequence.index(current) :]
            return False
        self.sequence, self.prob = self.plan(current)
        if not self.sequence:
            self.prob = 0.0
        self._plan_key, self._plan_from = key, current
        self._map_version = self.map.version
        self.n_replans += 1
        log.debug("%s: re-planned %s", self.robot, self.sequence or "(unreachable)")
        return True

    def link_heading(self, i_id: int, j_id: int) -> tuple[float, float]:
        """(theta_ij, theta_count_ij) of the planning links (the kind's pool when present), as ``step``
        reports them; for following a frontier plan with the same headings as a goal plan."""
        m = self._model()
        i, j = self._index(m, i_id, "link start"), self._index(m, j_id, "link end")
        return float(m.theta[i, j]), float(m.theta_count[i, j])

    # ---- exploration --------------------------------------------------------------------------------

    def _other_kind_links(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mask of transitions another kind experienced (off-diagonal), heading and heading count of
        the best-counted kind), in ``map.state_ids`` order."""
        N = self.map.n_states
        best = np.zeros((N, N))
        theta = np.full((N, N), np.nan)
        tc = np.zeros((N, N))
        for key, links in self.map.links.items():
            if not key.startswith("kind:") or (self.kind is not None and key == f"kind:{self.kind}"):
                continue
            if self.kind is None:
                continue  # the robot's kind is unknown: no pool is surely "another kind"
            better = links.counts > best
            best = np.where(better, links.counts, best)
            theta = np.where(better, links.theta, theta)
            tc = np.where(better, links.theta_count, tc)
        mask = best >= self.config.min_count
        np.fill_diagonal(mask, False)
        return mask, theta, tc

    def _other_kinds(self, m: _Model) -> tuple[np.ndarray, np.ndarray]:
        """(mask of transitions another kind experienced (off-diagonal), heading of the best-counted)."""
        if "other" not in m.extra:
            mask, theta, _ = self._other_kind_links()
            m.extra["other"] = (mask, theta)
        return m.extra["other"]

    def _prior(self, m: _Model) -> np.ndarray:
        if "A0" not in m.extra:
            m.extra["A0"] = initial_transition_matrix(self.map.state_means(), self.map.init_links.c)
        return m.extra["A0"]

    def frontier(self, current: int, goal: int | None = None) -> tuple[int | None, list[int]]:
        """(frontier state id or None, plan to it from ``current``) - see :meth:`frontier_detail`."""
        f = self.frontier_detail(current, goal)
        return f.state, f.sequence

    def frontier_detail(self, current: int, goal: int | None = None) -> Frontier:
        """A state at the edge of the robot's own links to explore from, and the plan to it.

        Candidates: states s reachable from ``current`` over the plan mask in h(s) <= horizon
        transitions.  An *opening* of s is a transition s -> j out of the reachable set R (j not
        reachable over experienced links), not failed, suggested by another kind's experience
        (count >= min_count; value 1) or by the (3.4) prior neighbourhood of s (j among the
        ``frontier_k`` largest a0_sj; value ``frontier_prior_weight``), times
        ``frontier_revisit_weight`` when the kind has been in j before, times (with a goal)
        gamma^d(j) with d(j) the transitions from j to the goal over the optimistic graph (the kind's
        experienced transitions plus other kinds'), or gamma^(horizon+1) * a0[j, goal] / max_k a0[k, goal]
        when the goal is not reachable there either.  score(s) = gamma^h(s) * max over openings;
        the best score wins (ties: fewer hops, then map order).
        """
        m = self._model()
        i = self._index(m, current, "current")
        g = None if goal is None else self._index(m, goal, "goal")
        key = (self._model_key, self._failed_version, current, goal, tuple(vars(self.config).values()))
        hit = m.extra.get("frontier")
        if hit is not None and hit[0] == key:
            return copy.deepcopy(hit[1])
        f = self._frontier(m, i, g)
        m.extra["frontier"] = (key, copy.deepcopy(f))
        return f

    def _frontier(self, m: _Model, i: int, g: int | None) -> Frontier:
        cfg = self.config
        N, H, gamma = len(m.ids), cfg.horizon, cfg.frontier_gamma
        plan_mask = self._plan_mask(m)
        failed = self._failed_mask(m)
        h = _hops_from(plan_mask, i)
        reach = np.isfinite(h)
        cand = h <= H
        other, other_theta = self._other_kinds(m)
        A0 = self._prior(m)
        prior_nb = np.zeros((N, N), dtype=bool)
        if N > 1:
            off = A0.copy()
            np.fill_diagonal(off, -np.inf)
            k = min(cfg.frontier_k, N - 1)
            top = np.argpartition(-off, k - 1, axis=1)[:, :k]
            prior_nb[np.arange(N)[:, None], top] = True
            np.fill_diagonal(prior_nb, False)
        opening = (other | prior_nb) & ~failed & ~reach[None, :] & cand[:, None]
        if not opening.any():
            return Frontier(None, [])
        visited = (m.counts.sum(axis=0) + m.counts.sum(axis=1)) >= cfg.min_count
        value = (
            np.where(other, 1.0, cfg.frontier_prior_weight)
            * np.where(visited, cfg.frontier_revisit_weight, 1.0)[None, :]
        )
        if g is not None:
            optimistic = ((m.experienced & ~failed) | other) & ~failed
            d = _hops_from(optimistic, g, reverse=True)
            a0g = A0[:, g].copy()
            a0g[g] = 0.0
            top_a0 = a0g.max() if a0g.max() > 0 else 1.0
            far = gamma ** (H + 1) * a0g / top_a0
            gterm = np.where(np.isfinite(d), gamma ** np.where(np.isfinite(d), d, 0.0), far)
            gterm[g] = 1.0
            value = value * gterm[None, :]
        V = np.where(opening, value, 0.0)
        best_j = V.argmax(axis=1)
        score = np.where(cand, gamma ** np.where(cand, h, 0.0), 0.0) * V.max(axis=1)
        order = np.lexsort((np.arange(N), np.where(cand, h, np.inf), -score))
        s = int(order[0])
        if score[s] <= 0.0:
            return Frontier(None, [])
        j = int(best_j[s])
        if s == i:
            seq = [m.ids[i]]
        else:
            A = planning_matrix(m.A, plan_mask)
            states, _ = best_sequence_variable(A, m.w, i, s, H)
            seq = [m.ids[k] for k in collapse(states)]
        from_other = bool(other[s, j])
        return Frontier(
            state=m.ids[s],
            sequence=seq,
            score=float(score[s]),
            hops=int(h[s]),
            toward=m.ids[j],
            theta=float(other_theta[s, j]) if from_other else math.nan,
            source="other-kind" if from_other else "prior",
        )
