"""Topological navigation (thesis ch. 4): best state sequence to a goal and a per-robot Navigator.

The thesis maximises (4.23) over the observation sequence o_{t+1..t+Delta}; taking the observation at
each state at its best (the state mean, (4.26)) turns (4.19)-(4.20) into a product of transitions and
state weights along a state sequence l(0)=start, ..., l(Delta)=goal:

    prod_{k=1..Delta} a[l(k-1), l(k)] * w[l(k)],

with w[l] the recognisability P(q = s_l | o = mu_l).  Its maximum over sequences is a max-product
dynamic programme in O(Delta N^2) (the Viterbi form of the recursion (4.24)-(4.25)), whereas the
literal enumeration costs O((2N)^Delta) (4.1.2); both are here, the enumeration as the test oracle.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)


class NavigationError(CoopsimError):
    """Bad navigation input (unknown goal, bad horizon, bad matrix)."""


def _check(A: Any, weights: Any, start: int, goal: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    w = np.asarray(weights, dtype=float).reshape(-1)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise NavigationError(f"A must be square, got {A.shape}")
    N = A.shape[0]
    if w.shape != (N,):
        raise NavigationError(f"weights must have {N} entries, got {w.shape}")
    if N and not (0.0 <= A.min() and A.max() < np.inf and 0.0 <= w.min() and w.max() < np.inf):
        raise NavigationError("A and weights must be finite and non-negative")  # (NaN fails too)
    if not (0 <= int(start) < N and 0 <= int(goal) < N):
        raise NavigationError(f"start {start} and goal {goal} must be state indices in [0, {N})")
    if int(horizon) < 1:
        raise NavigationError(f"horizon must be >= 1, got {horizon}")
    return A, w


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


def best_sequence_log(A: Any, weights: Any, start: int, goal: int, horizon: int) -> tuple[list[int], float]:
    """Max-product DP in log space; returns (states, log_prob) with log_prob = -inf when infeasible.

    states has length horizon+1, states[0] = start, states[-1] = goal, and maximises
    sum_k log a[l(k-1), l(k)] + log w[l(k)] ((4.19)-(4.25) at the state means).
    """
    A, w = _check(A, weights, start, goal, horizon)
    N = A.shape[0]
    M = _log(A) + _log(w)[None, :]  # M[i, j] = log a_ij + log w_j
    V = M[start].copy()  # after one step
    back = np.empty((horizon, N), dtype=np.intp)
    back[0] = start
    for k in range(1, horizon):
        scores = V[:, None] + M
        back[k] = scores.argmax(axis=0)
        V = scores.max(axis=0)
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
    M = _log(A) + _log(w)[None, :]
    V = M[start].copy()
    backs = [np.full(N, start, dtype=np.intp)]
    best_lp, best_k = V[goal], 1
    for k in range(2, L + 1):
        scores = V[:, None] + M
        backs.append(scores.argmax(axis=0))
        V = scores.max(axis=0)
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
# the per-robot navigator


@dataclass
class NavigatorConfig:
    """Parameters of topological navigation (ch. 4).

    Delta: fixed horizon (number of transitions of the planned sequence).
    L: when set, variable horizon Delta in 1..L (4.3) instead of the fixed Delta.
    """

    Delta: int = 4
    L: int | None = None

    def __post_init__(self) -> None:
        if self.Delta < 1 or (self.L is not None and self.L < 1):
            raise NavigationError("NavigatorConfig: Delta and L must be >= 1")


@dataclass
class NavigationCommand:
    """Output of one navigator step."""

    current: int  # state id the robot is localized in
    next_state: int | None  # next state id to head for (None when the goal is reached or no plan)
    theta_d: float  # desired heading theta_ij in radians, NaN if not learned yet
    sequence: list[int] = field(default_factory=list)  # remaining planned state ids, from current
    prob: float = 0.0  # probability of the plan
    replanned: bool = False
    reached: bool = False


class Navigator:
    """Plans with the robot's own links ``map.get_links(robot, kind)`` and follows the sequence.

    Re-plans when the goal changes, the map changes, or localization leaves the sequence; while the
    robot stays on the sequence the plan is truncated to start at the current state (4.4).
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
        self._map_version = -1

    def set_goal(self, goal_id: int) -> None:
        if goal_id not in self.map.state_ids:
            raise NavigationError(f"goal state {goal_id} is not in the map")
        if goal_id != self.goal:
            self.goal = goal_id
            self.sequence = []

    def plan(self, current: int) -> tuple[list[int], float]:
        """Best sequence of state ids from ``current`` to the goal with the robot's own A."""
        if self.goal is None:
            raise NavigationError("no goal set")
        ids = self.map.state_ids
        if current not in ids or self.goal not in ids:
            raise NavigationError(f"state {current} or goal {self.goal} not in the map")
        A = self.map.get_links(self.robot, self.kind).A
        w = self.map.recognisability()
        i, j = ids.index(current), ids.index(self.goal)
        if self.config.L is not None:
            seq, p = best_sequence_variable(A, w, i, j, self.config.L)
        else:
            seq, p = best_sequence(A, w, i, j, self.config.Delta)
        self._map_version = self.map.version
        self.n_replans += 1
        return [ids[k] for k in seq], p

    def step(self, current: int) -> NavigationCommand:
        """Given the localized state id, return the next state and desired heading theta_ij."""
        if self.goal is None:
            raise NavigationError("no goal set")
        if current == self.goal:
            self.sequence = [current]
            return NavigationCommand(current, None, math.nan, [current], 1.0, False, True)
        replanned = False
        if self.map.version != self._map_version or current not in self.sequence:
            self.sequence, self.prob = self.plan(current)
            replanned = True
            if self.sequence:
                log.debug("%s: re-planned %s", self.robot, self.sequence)
        else:
            self.sequence = self.sequence[self.sequence.index(current) :]
        nxt = next((s for s in self.sequence if s != current), None)
        theta = math.nan
        if nxt is not None:
            ids = self.map.state_ids
            links = self.map.get_links(self.robot, self.kind)
            theta = float(links.theta[ids.index(current), ids.index(nxt)])
        return NavigationCommand(current, nxt, theta, list(self.sequence), self.prob, replanned, False)
