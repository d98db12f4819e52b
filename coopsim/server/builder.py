"""The seam between the mapping server and the map-building algorithms.

A :class:`MapBuilder` turns observations (rows in the server's global feature space, NaN = missing) into
the states of a :class:`~coopsim.topo.map.TopologicalMap` with stable ids. The server calls
:meth:`MapBuilder.update` at a low rate (figure 2.3) with the observations that arrived since the last
call and its bounded buffer of recent ones; it learns the links and annotations itself
(:func:`learn_links`).

:class:`DynamicEMBuilder` is the default: the dynamic EM of chapter 5 (:mod:`coopsim.topo.dynamic_em`),
warm-started from its previous fit (``partial_fit``) with its own bounded recency buffer, so the cost
per update stays flat over a long mission. The map covers the *active* feature dimensions: those
observed at least once in the server's recent buffer (a dimension no robot has sent yet cannot be
estimated). When the active set changes (a robot of a new kind joins), the EM is refitted from the
recent buffer and state ids continue from the previous ones (ids are never reused, but matching of old
to new states across a change of dimensions is not attempted).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from scipy.special import logsumexp

from coopsim.topo.map import Links, TopologicalMap, initial_transition_matrix

log = logging.getLogger(__name__)


class MapBuilder(Protocol):
    """What the server needs from a map-building algorithm."""

    def update(self, X_new: np.ndarray, X_recent: np.ndarray) -> TopologicalMap | None:
        """Learn from ``X_new`` (rows since the last call; ``X_recent`` = the server's bounded buffer, which
        ends with X_new). Return the current map (states with stable ids, feature_names a subset of the
        global ones in global order), or None when there is not enough data yet."""
        ...

    def warm_start(self, topo_map: TopologicalMap, memory: int = 0) -> None:
        """Continue from a stored map (server restart, or a map file given at start). ``memory`` > 0:
        the map stands for that many past observations (a map file has no observations behind it)."""
        ...


class DynamicEMBuilder:
    """Dynamic EM (thesis 5.2) behind the :class:`MapBuilder` seam."""

    def __init__(
        self,
        feature_names: Sequence[str],
        random_state: int = 0,
        min_observations: int = 30,
        **em_params: Any,
    ) -> None:
        self.feature_names = tuple(feature_names)
        self.random_state = int(random_state)
        self.min_observations = int(min_observations)
        self.em_params = dict(em_params)
        self.em: Any = None
        self.active: tuple[int, ...] = ()
        self.map: TopologicalMap | None = None
        self._refill = False
        self._next_id = 0

    def _new_em(self) -> Any:
        from coopsim.topo.dynamic_em import DynamicEM

        em = DynamicEM(random_state=np.random.default_rng(self.random_state), **self.em_params)
        return em

    def warm_start(self, topo_map: TopologicalMap, memory: int = 0) -> None:
        """Continue from ``topo_map``. With ``memory`` > 0 (a map file given at start, 5.5) the EM's
        buffer is seeded with ``memory`` rows drawn from the map's states (in proportion to their priors,
        at least 20 each): otherwise the first refit, on the few observations of the places the robots
        are at, would drop every state they have not revisited yet. New observations replace these rows
        as they replace old ones in a long mission."""
        from coopsim.topo.dynamic_em import DynamicEM

        unknown = [n for n in topo_map.feature_names if n not in self.feature_names]
        if unknown:
            raise ValueError(f"map has feature dims the server does not know: {unknown[:5]}")
        self.active = tuple(self.feature_names.index(n) for n in topo_map.feature_names)
        self.em = DynamicEM.from_map(
            topo_map, random_state=np.random.default_rng(self.random_state), **self.em_params
        )
        self.map = topo_map.copy()
        self._next_id = topo_map.next_id
        self._refill = True
        if memory > 0 and topo_map.n_states:
            rng = np.random.default_rng(self.random_state)
            pri = topo_map.priors() / max(topo_map.priors().sum(), 1e-300)
            rows = []
            for st, p in zip(topo_map.states(), pri, strict=True):
                comp = rng.choice(len(st.weights), size=max(20, round(p * memory)), p=st.weights)
                rows += [rng.multivariate_normal(st.means[g], st.covariances[g]) for g in comp]
            self.em.partial_fit(np.array(rows))

    def update(self, X_new: np.ndarray, X_recent: np.ndarray) -> TopologicalMap | None:
        active = tuple(int(i) for i in np.flatnonzero(~np.isnan(X_recent).all(axis=0)))
        if not active:
            return None
        names = [self.feature_names[i] for i in active]
        if self.em is None or active != self.active:
            rows = X_recent[:, list(active)]
            rows = rows[~np.isnan(rows).all(axis=1)]
            if rows.shape[0] < self.min_observations:
                return None
            if self.em is not None:
                log.info(
                    "mapping: active feature dims changed (%d -> %d); refitting",
                    len(self.active),
                    len(active),
                )
            em = self._new_em()
            em._next_id = self._next_id  # ids never reused across refits
            em.fit(rows)
            self.em, self.active, base = em, active, None
        else:
            rows = (X_recent if self._refill else X_new)[:, list(active)]
            rows = rows[~np.isnan(rows).all(axis=1)]
            if rows.shape[0] == 0:
                return self.map
            self.em.partial_fit(rows)
            base = self.map
        self._refill = False
        self._next_id = max(self._next_id, int(getattr(self.em, "_next_id", 0)))
        self.map = self.em.to_map(names, base_map=base)
        return self.map


# ------------------------------------------------------------------------------------------- links


def assign_states(topo_map: TopologicalMap, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posterior over states (n, N) and the most probable state's index (n,) for rows of X given in the
    map's feature space (NaN = missing), using the state priors."""
    lb = topo_map.log_emission(X)
    p = topo_map.priors()
    with np.errstate(divide="ignore"):
        logp = (
            np.log(p / p.sum()) if p.sum() > 0 else np.full(topo_map.n_states, -math.log(topo_map.n_states))
        )
    lj = lb + logp[None, :]
    post = np.exp(lj - logsumexp(lj, axis=1, keepdims=True))
    return post, np.argmax(post, axis=1)


def learn_links(
    topo_map: TopologicalMap,
    posts: Sequence[np.ndarray],
    headings: Sequence[np.ndarray],
    prior_weight: float = 1.0,
) -> tuple[Links, np.ndarray, np.ndarray, np.ndarray]:
    """Links of one robot from its ordered observation segments (a segment = consecutive seqs).

    ``posts[k]`` is the (T_k, N) state posterior of segment k, ``headings[k]`` its (T_k,) headings (NaN
    unknown). Expected transition counts c_ij = sum_t post_t(i) post_{t+1}(j) (a soft xi); A is the row
    normalisation of c + prior_weight * A0, A0 the initial model (3.4). theta_ij is the circular mean of
    the headings at i->j transitions (i != j) weighted by the same products; theta_count their weight.
    Returns (links, counts, sum of sin, sum of cos) — the sums let per-kind links pool robots.
    """
    N = topo_map.n_states
    counts = np.zeros((N, N))
    s_sin = np.zeros((N, N))
    s_cos = np.zeros((N, N))
    for post, head in zip(posts, headings, strict=True):
        if post.shape[0] < 2:
            continue
        xi = np.einsum("ti,tj->ij", post[:-1], post[1:])
        counts += xi
        h = np.asarray(head, dtype=float)
        hmid = np.where(np.isnan(h[1:]), h[:-1], h[1:])
        ok = np.isfinite(hmid)
        if ok.any():
            w = np.einsum("ti,tj->tij", post[:-1][ok], post[1:][ok])
            s_sin += np.einsum("tij,t->ij", w, np.sin(hmid[ok]))
            s_cos += np.einsum("tij,t->ij", w, np.cos(hmid[ok]))
    return links_from_counts(topo_map, counts, s_sin, s_cos, prior_weight), counts, s_sin, s_cos


def links_from_counts(
    topo_map: TopologicalMap, counts: np.ndarray, s_sin: np.ndarray, s_cos: np.ndarray, prior_weight: float
) -> Links:
    N = topo_map.n_states
    A0 = initial_transition_matrix(topo_map.state_means(), topo_map.init_links.c)
    M = counts + prior_weight * A0
    rs = M.sum(axis=1, keepdims=True)
    A = np.where(rs > 0, M / np.where(rs > 0, rs, 1.0), A0)
    weight = np.hypot(s_sin, s_cos)
    theta_count = counts.copy()
    np.fill_diagonal(theta_count, 0.0)
    theta = np.where(weight > 1e-9, np.arctan2(s_sin, s_cos), np.nan)
    np.fill_diagonal(theta, np.nan)
    theta = np.where(theta_count > 1e-9, theta, np.nan)
    theta_count = np.where(np.isnan(theta), 0.0, theta_count)
    return Links(A=A, theta=theta, theta_count=theta_count, counts=counts.copy() if N else counts)
