"""Link learning (3.4, 4.2, 6.2): per-robot transition matrices and headings from observation streams.

Start from the initial matrix (3.4); then, for each robot, accumulate the expected transition counts
xi_t(i, j) = P(q_t = s_i, q_{t+1} = s_j | O) of its own observation stream (the Baum-Welch E-step,
computed with the forward-backward of localization.py) and set

    a_ij = (counts_ij + kappa * a0_ij) / (sum_j counts_ij + kappa),

i.e. (3.4) acts as a Dirichlet prior of strength kappa pseudo-transitions per row.  A link the robot
never takes (a debris field for the ATRV-Jr) gets counts ~ 0 and a_ij -> 0 as its row fills up, while
the blimp's links over the same place stay open.  The heading theta_ij is the circular mean of the
robot's heading at its i->j transitions, weighted by xi, with the weight sum as its count.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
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
    n_iter: Baum-Welch iterations per batch (E-step with the current A, then the A update).
    """

    kappa: float = 10.0
    n_iter: int = 3

    def __post_init__(self) -> None:
        if self.kappa < 0 or self.n_iter < 1:
            raise LinkLearningError("LinkLearnerConfig: kappa must be >= 0 and n_iter >= 1")


def expected_transitions(
    log_b: Any, A: Any, pi: Any, headings: Any = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sum over t of xi_t(i, j) = P(q_t=s_i, q_{t+1}=s_j | O) (Baum-Welch E-step).

    xi_t(i, j) = alpha_t(i) a_ij b_j(o_{t+1}) beta_{t+1}(j) / P(O), computed in log form.
    With ``headings`` (T,) radians (NaN = unknown), also returns the xi-weighted sums of
    cos and sin of the heading at time t for every (i, j): (xi_sum, cos_sum, sin_sum).
    """
    log_b, A, pi = _check(log_b, A, pi)
    T, N = log_b.shape
    cs = np.zeros((N, N))
    sn = np.zeros((N, N))
    if T < 2:
        return np.zeros((N, N)), cs, sn
    la, _ = _forward_log(log_b, A, _log(pi))
    lbeta = _backward_log(log_b, A)
    logA = _log(A)
    h = None if headings is None else np.asarray(headings, dtype=float).reshape(-1)
    if h is not None and h.shape != (T,):
        raise LinkLearningError(f"headings must have {T} entries, got {h.shape}")
    xi_sum = np.zeros((N, N))
    step = max(1, 2_000_000 // max(N * N, 1))
    for s0 in range(0, T - 1, step):
        s1 = min(T - 1, s0 + step)
        lx = la[s0:s1, :, None] + logA[None] + (log_b[s0 + 1 : s1 + 1] + lbeta[s0 + 1 : s1 + 1])[:, None, :]
        lx -= logsumexp(lx.reshape(s1 - s0, -1), axis=1)[:, None, None]
        xi = np.exp(lx)
        xi_sum += xi.sum(0)
        if h is not None:
            hh = h[s0:s1]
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
    """Update and store the links of ``key`` (a robot) from its observation stream X (T, D).

    E-step with the robot's current A (falling back to its kind's or the (3.4) links), then
    a_ij from the accumulated expected counts with (3.4) as prior; repeated ``n_iter`` times on the
    batch, the counts of the last E-step being added to the stored ones.  Returns the new Links.
    """
    cfg = config if config is not None else LinkLearnerConfig()
    N = topo_map.n_states
    if N == 0:
        raise LinkLearningError("cannot learn links on an empty map")
    log_b = topo_map.log_emission(X)
    if log_b.shape[0] < 2:
        raise LinkLearningError("need at least two observations to learn transitions")
    prev = topo_map.get_links(key, kind).copy()
    A0 = initial_transition_matrix(topo_map.state_means(), topo_map.init_links.c)
    p0 = np.full(N, 1.0 / N) if pi is None else np.asarray(pi, dtype=float)
    base_counts = prev.counts if accumulate else np.zeros((N, N))
    A = prev.A
    for _ in range(cfg.n_iter):
        xi, cs, sn = expected_transitions(log_b, A, p0, headings)
        A = transition_matrix(base_counts + xi, A0, cfg.kappa)
    off = xi.copy()
    np.fill_diagonal(off, 0.0)
    if headings is not None:
        theta, tc = merge_headings(
            prev.theta if accumulate else np.full((N, N), np.nan),
            prev.theta_count if accumulate else np.zeros((N, N)),
            cs,
            sn,
            off,
        )
    else:
        theta, tc = prev.theta, prev.theta_count
    links = Links(A=A, theta=theta, theta_count=tc, counts=base_counts + xi)
    topo_map.set_links(key, links)
    return links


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
