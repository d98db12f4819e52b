"""The seam between the mapping server and the map-building algorithms.

A :class:`MapBuilder` turns observations (rows in the server's global feature space, NaN = missing) into
the states of a :class:`~coopsim.topo.map.TopologicalMap` with stable ids. The server calls
:meth:`MapBuilder.update` at a low rate (figure 2.3) with the rows that are new since the last call and
its bounded buffer of recent ones (single observations and co-observation rows); it learns the links
(:mod:`coopsim.topo.links`, the one implementation) and the annotations itself.

:class:`DynamicEMBuilder` is the default: the dynamic EM of chapter 5 (:mod:`coopsim.topo.dynamic_em`),
warm-started from its previous fit (``partial_fit``) with its own bounded recency buffer and the
sufficient statistics of the rows that left it (no place is forgotten), so the cost per update stays
flat over a long mission. The map covers the *active* feature dimensions: those observed in the
server's buffer when the EM was (re)fitted (a dimension no robot has sent yet cannot be estimated; one
that stops arriving stays, estimated from the kept statistics). When a new dimension appears (a robot
of a new kind joins), the EM is refitted on the dimensions of the recent buffer and state ids continue
from the previous ones (ids are never reused, but matching of old to new states across a change of
dimensions is not attempted, and rows that left the buffer before it are not in the refit).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from scipy.special import logsumexp

from coopsim.topo.map import TopologicalMap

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
        the map stands for that many past observations besides the ones the server will refill."""
        ...


class DynamicEMBuilder:
    """Dynamic EM (thesis 5.2) behind the :class:`MapBuilder` seam: one EM over all dims, or with
    ``per_view`` one per robot kind's view joined into nodes by the co-observation rows
    (:mod:`coopsim.topo.view_map`)."""

    def __init__(
        self,
        feature_names: Sequence[str],
        random_state: int = 0,
        min_observations: int = 30,
        per_view: bool = False,
        **em_params: Any,
    ) -> None:
        self.feature_names = tuple(feature_names)
        #: one dynamic EM per view joined by co-observation (:class:`~coopsim.topo.view_map.ViewMapEM`)
        #: instead of one EM over all dims
        self.per_view = bool(per_view)
        self.random_state = int(random_state)
        self.min_observations = int(min_observations)
        self.em_params = dict(em_params)
        self.em: Any = None
        self.active: tuple[int, ...] = ()
        self.map: TopologicalMap | None = None
        self._refill = False
        self._next_id = 0

    def _estimator(self) -> Any:
        from coopsim.topo.dynamic_em import DynamicEM
        from coopsim.topo.view_map import ViewMapEM

        return ViewMapEM if self.per_view else DynamicEM

    def _new_em(self) -> Any:
        return self._estimator()(random_state=np.random.default_rng(self.random_state), **self.em_params)

    def warm_start(self, topo_map: TopologicalMap, memory: int = 0) -> None:
        """Continue from ``topo_map``. With ``memory`` > 0 (a map file given at start, 5.5, or a server
        restart: the observations behind the map that are not in the refilled buffer) the EM keeps
        c_j * ``memory`` rows' sufficient statistics at each state's Gaussian
        (``DynamicEM.from_map(n_observations=...)``): otherwise the first refit, on the few observations
        of the places the robots are at, would drop every state they have not revisited yet."""
        unknown = [n for n in topo_map.feature_names if n not in self.feature_names]
        if unknown:
            raise ValueError(f"map has feature dims the server does not know: {unknown[:5]}")
        self.active = tuple(self.feature_names.index(n) for n in topo_map.feature_names)
        self.em = self._estimator().from_map(
            topo_map,
            n_observations=max(0, int(memory)),
            random_state=np.random.default_rng(self.random_state),
            **self.em_params,
        )
        self.map = topo_map.copy()
        self._next_id = topo_map.next_id
        self._refill = True

    def update(self, X_new: np.ndarray, X_recent: np.ndarray) -> TopologicalMap | None:
        active = tuple(int(i) for i in np.flatnonzero(~np.isnan(X_recent).all(axis=0)))
        if self.em is not None and set(active) <= set(self.active):
            active = self.active  # a dimension that stops arriving stays in the map (kept statistics)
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


# ---------------------------------------------------------------------------------- state posteriors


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
