"""Link learning (3.4, 4.2, 6.2): per-robot transition matrices and headings from observation streams.

Start from the initial matrix (3.4); then, for each robot, accumulate the expected transition counts
xi_t(i, j) = P(q_t = s_i, q_{t+1} = s_j | O) of its own observation stream (the Baum-Welch E-step,
computed with the forward-backward of localization.py) and set

    a_ij = (counts_ij + kappa * a0_ij) / (sum_j counts_ij + kappa),

i.e. (3.4) acts as a Dirichlet prior of strength kappa pseudo-transitions per row.  A link the robot
never takes (a debris field for the ATRV-Jr) gets counts ~ 0 and a_ij -> 0 as its row fills up, while
the blimp's links over the same place stay open.  The heading theta_ij is the circular mean of the
robot's heading at its i->j transitions, weighted by xi, with the weight sum as its count.

This is the one implementation of link learning: the mapping server calls :func:`learn_stream_links`
on each robot's new observations (segments of consecutive seqs, counting only transitions it has not
counted before) and keeps the counts across map updates with :func:`remap_links`; per-kind links pool
the robots' counts (:func:`aggregate_links`).  Why the temporal model matters: with ambiguous
observations (static posteriors 1/2 : 1/2 at every step) the product of independent posteriors
post_t(i) post_{t+1}(j) puts 1/4 of a transition on every pair at every step, while xi from the
forward-backward with a sticky A keeps the robot where it was (``tests/test_topo_links.py``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import logsumexp

from coopsim.errors import CoopsimError
from coopsim.topo.localization import _backward_log, _check, _forward_log, _log
from coopsim.topo.map import Links, initial_transition_matrix

log = logging.getLogger(__name__)


class LinkLearningError(CoopsimError):
    """Bad input to link learning."""


@dataclass
class LinkLearnerConfig:
    """Parameters of link learning.

    kappa: strength of the (3.4) prior in pseudo-transitions per row.
    n_iter: Baum-Welch iterations per batch (E-step with the current A, then the A update), at most.
    tol: stop earlier when no a_ij changed by more than this in an iteration (0: always n_iter).
    """

    kappa: float = 10.0
    n_iter: int = 3
    tol: float = 0.0

    def __post_init__(self) -> None:
        if self.kappa < 0 or self.n_iter < 1 or self.tol < 0:
            raise LinkLearningError("LinkLearnerConfig: kappa must be >= 0, n_iter >= 1 and tol >= 0")


def expected_transitions(
    log_b: Any, A: Any, pi: Any, headings: Any = None, count: Any = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sum over t of xi_t(i, j) = P(q_t=s_i, q_{t+1}=s_j | O) (Baum-Welch E-step).

    xi_t(i, j) = alpha_t(i) a_ij b_j(o_{t+1}) beta_{t+1}(j) / P(O), computed in log form.
    With ``headings`` (T,) radians (NaN = unknown), also returns the xi-weighted sums of
    cos and sin of the heading at time t for every (i, j): (xi_sum, cos_sum, sin_sum).
    ``count`` (T-1,) bool: sum only the transitions t -> t+1 where it is True (the others are
    context for alpha and beta, e.g. transitions already counted in an earlier batch).
    """
    log_b, A, pi = _check(log_b, A, pi)
    T, N = log_b.shape
    cs = np.zeros((N, N))
    sn = np.zeros((N, N))
    if T < 2:
        return np.zeros((N, N)), cs, sn
    h = None if headings is None else np.asarray(headings, dtype=float).reshape(-1)
    if h is not None and h.shape != (T,):
        raise LinkLearningError(f"headings must have {T} entries, got {h.shape}")
    use = np.ones(T - 1, dtype=bool) if count is None else np.asarray(count, dtype=bool).reshape(-1)
    if use.shape != (T - 1,):
        raise LinkLearningError(f"count must have {T - 1} entries (one per transition), got {use.shape}")
    xi_sum = np.zeros((N, N))
    if not use.any():
        return xi_sum, cs, sn
    la, _ = _forward_log(log_b, A, _log(pi))
    lbeta = _backward_log(log_b, A)
    logA = _log(A)
    idx = np.flatnonzero(use)
    step = max(1, 2_000_000 // max(N * N, 1))
    for s0 in range(0, idx.size, step):
        t = idx[s0 : s0 + step]
        lx = la[t, :, None] + logA[None] + (log_b[t + 1] + lbeta[t + 1])[:, None, :]
        lx -= logsumexp(lx.reshape(t.size, -1), axis=1)[:, None, None]
        xi = np.exp(lx)
        xi_sum += xi.sum(0)
        if h is not None:
            hh = h[t]
            ok = np.isfinite(hh)
            if ok.any():
                cs += np.einsum("tij,t->ij", xi[ok], np.cos(hh[ok]))
                sn += np.einsum("tij,t->ij", xi[ok], np.sin(hh[ok]))
    return xi_sum, cs, sn


def transition_matrix(counts: np.ndarray, A0: np.ndarray, kappa: float) -> np.ndarray:
    """a_ij = (counts_ij + kappa a0_ij) / (sum_j counts_ij + kappa), rows without data -> a0."""
    num = counts + kappa * A0
    rs = num.sum(axis=1, keepdims=True)
    out = np.where(rs > 0, num / np.where(rs > 0, rs, 1.0), A0)
    return out


def merge_headings(
    theta: np.ndarray, count: np.ndarray, cos_sum: np.ndarray, sin_sum: np.ndarray, weight: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Circular mean of the old heading (count unit vectors at theta) and new weighted samples."""
    old = np.where(np.isfinite(theta), theta, 0.0)
    C = count * np.cos(old) + cos_sum
    S = count * np.sin(old) + sin_sum
    n = count + weight
    new_theta = np.where(n > 1e-9, np.arctan2(S, C), np.nan)
    np.fill_diagonal(new_theta, np.nan)
    n = n.copy()
    np.fill_diagonal(n, 0.0)
    return new_theta, n


@dataclass
class LinkSegment:
    """A run of one robot's consecutive observations for link learning.

    X: (T, D) rows in the map's feature space (NaN = missing; the marginal over the robot's dims).
    headings: (T,) radians, NaN = unknown, or None.
    count: (T-1,) bool, which transitions t -> t+1 to count (None = all); the others are context.
    """

    X: Any
    headings: Any = None
    count: Any = None


def learn_stream_links(
    topo_map: Any,
    key: str,
    segments: Sequence[LinkSegment],
    kind: str | None = None,
    config: LinkLearnerConfig | None = None,
    pi: Any = None,
    accumulate: bool = True,
) -> Links:
    """Update and store the links of ``key`` (a robot) from segments of its observation stream.

    Baum-Welch: the E-step runs the forward-backward of every segment (log form, uniform start unless
    ``pi``) with the robot's current A -- its own links, else its kind's (``"kind:<kind>"``), else
    (3.4) -- and sums xi over the transitions each segment counts; then
    a_ij = (c_ij + kappa a0_ij) / (sum_j c_ij + kappa) with c = the robot's stored counts + xi and a0
    the (3.4) matrix; ``n_iter`` times at most (fewer when A moved less than ``tol``).  The counts of
    the last E-step are added to the robot's own stored counts (never to its kind's) and its headings
    merged (circular mean weighted by the off-diagonal xi).  Segments with fewer than two rows are
    skipped.  Returns the new Links.
    """
    cfg = config if config is not None else LinkLearnerConfig()
    N = topo_map.n_states
    if N == 0:
        raise LinkLearningError("cannot learn links on an empty map")
    segs = []
    for seg in segments:
        X = np.asarray(seg.X, dtype=float)
        if X.ndim != 2 or X.shape[0] < 2:
            continue
        segs.append((topo_map.log_emission(X), seg.headings, seg.count))
    own = topo_map.links.get(key) if accumulate else None
    A0 = initial_transition_matrix(topo_map.state_means(), topo_map.init_links.c)
    p0 = np.full(N, 1.0 / N) if pi is None else np.asarray(pi, dtype=float)
    base_counts = own.counts if own is not None else np.zeros((N, N))
    A = topo_map.get_links(key, kind).A
    xi = np.zeros((N, N))
    cs = np.zeros((N, N))
    sn = np.zeros((N, N))
    has_heading = any(h is not None for _, h, _ in segs)
    for _ in range(cfg.n_iter if segs else 0):
        xi, cs, sn = np.zeros((N, N)), np.zeros((N, N)), np.zeros((N, N))
        for lb, h, c in segs:
            x, a, b = expected_transitions(lb, A, p0, h, c)
            xi += x
            cs += a
            sn += b
        A_new = transition_matrix(base_counts + xi, A0, cfg.kappa)
        done = np.abs(A_new - A).max() < cfg.tol
        A = A_new
        if done:
            break
    off = xi.copy()
    np.fill_diagonal(off, 0.0)
    theta0 = own.theta if own is not None else np.full((N, N), np.nan)
    count0 = own.theta_count if own is not None else np.zeros((N, N))
    if has_heading:
        theta, tc = merge_headings(theta0, count0, cs, sn, off)
    else:
        theta, tc = theta0.copy(), count0.copy()
    links = Links(A=A, theta=theta, theta_count=tc, counts=base_counts + xi)
    topo_map.set_links(key, links)
    return links


def learn_links(
    topo_map: Any,
    key: str,
    X: Any,
    headings: Any = None,
    kind: str | None = None,
    config: LinkLearnerConfig | None = None,
    pi: Any = None,
    accumulate: bool = True,
) -> Links:
    """:func:`learn_stream_links` on one segment: the robot's observations X (T, D) in order, every
    transition counted. Raises :class:`LinkLearningError` on fewer than two observations."""
    if np.asarray(X).shape[0] < 2:
        raise LinkLearningError("need at least two observations to learn transitions")
    return learn_stream_links(topo_map, key, [LinkSegment(X, headings)], kind, config, pi, accumulate)


def remap_links(links: Links, old_ids: Sequence[int], topo_map: Any, kappa: float) -> Links:
    """Links learned on a map with states ``old_ids``, carried over to ``topo_map``'s states by id.

    Counts, headings and heading counts of states in both maps are kept; rows/columns of removed
    states are dropped, new states start with zero counts and no heading; A is rebuilt from the
    counts with the (3.4) prior of ``topo_map`` (strength ``kappa``).
    """
    ids = topo_map.state_ids
    N = len(ids)
    pos = {int(s): k for k, s in enumerate(old_ids)}
    src = np.array([pos.get(int(s), -1) for s in ids], dtype=int)
    ok = src >= 0
    counts = np.zeros((N, N))
    theta = np.full((N, N), np.nan)
    tc = np.zeros((N, N))
    if ok.any() and links.n_states:
        ii = np.ix_(np.flatnonzero(ok), np.flatnonzero(ok))
        jj = np.ix_(src[ok], src[ok])
        counts[ii] = links.counts[jj]
        theta[ii] = links.theta[jj]
        tc[ii] = links.theta_count[jj]
    A0 = initial_transition_matrix(topo_map.state_means(), topo_map.init_links.c)
    return Links(A=transition_matrix(counts, A0, kappa), theta=theta, theta_count=tc, counts=counts)


def aggregate_links(
    topo_map: Any, keys: Iterable[str], kind: str, config: LinkLearnerConfig | None = None
) -> Links:
    """Links of a robot kind ("kind:<kind>") from the summed counts and headings of its robots."""
    cfg = config if config is not None else LinkLearnerConfig()
    N = topo_map.n_states
    counts = np.zeros((N, N))
    C = np.zeros((N, N))
    S = np.zeros((N, N))
    tc = np.zeros((N, N))
    for key in keys:
        if key not in topo_map.links:
            continue
        L = topo_map.links[key]
        counts += L.counts
        ok = np.isfinite(L.theta)
        C += np.where(ok, L.theta_count * np.cos(np.where(ok, L.theta, 0.0)), 0.0)
        S += np.where(ok, L.theta_count * np.sin(np.where(ok, L.theta, 0.0)), 0.0)
        tc += np.where(ok, L.theta_count, 0.0)
    A0 = initial_transition_matrix(topo_map.state_means(), topo_map.init_links.c)
    theta = np.where(tc > 1e-9, np.arctan2(S, C), np.nan)
    links = Links(A=transition_matrix(counts, A0, cfg.kappa), theta=theta, theta_count=tc, counts=counts)
    topo_map.set_links(f"kind:{kind}", links)
    return links


def circular_mean(angles: Any, weights: Any = None) -> float:
    """Weighted circular mean atan2(sum w sin, sum w cos) of angles in radians (NaN if empty)."""
    a = np.asarray(angles, dtype=float).reshape(-1)
    w = np.ones_like(a) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if a.size == 0 or w.sum() <= 0:
        return math.nan
    return float(np.arctan2((w * np.sin(a)).sum(), (w * np.cos(a)).sum()))
