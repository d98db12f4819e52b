"""One shared map from robots that see differently: a dynamic EM per view, joined by co-observation.

Thesis 7.2: "each robot, using the same map (or the part of the map that it can understand given the
installed sensors)"; appendix A: "the views of the land and aerial robots are different, even when
they refer to the region associated to the same node of the topological graph". A *view* is the set
of feature dims one robot kind observes (:func:`~coopsim.topo.em_core.minimal_patterns`, found from
the missingness patterns, no kinds needed).

:class:`ViewMapEM` learns the states of each view with its own :class:`~coopsim.topo.dynamic_em.DynamicEM`
(chapter 5, on that view's dims only: every row it sees is complete there), and makes one node of the
map from the states of several views that the *co-observation rows* tie together: a row that holds
several views' blocks at once (the blimp's down camera over the ATRV-Jr, docs/mapping.md) adds the
outer product of its per-view posteriors to a pair count C[(v, a), (w, b)]; pairs are merged greedily,
largest count first, when C >= ``merge_min`` and C >= ``merge_share`` x the smaller of the two states'
co-observation mass, a node holding at most ``max_per_view`` states of one view (default 1). A
state that no co-observation ties stays a node of its view alone. Counts accumulate over the whole
stream (keyed by the views' stable state ids), so a merge does not depend on which rows are in the
recency buffer.

Why not one EM over all dims (``DynamicEM``, the default builder)? With two kinds whose blocks share only
the ground-surface colour, a state holding one kind's rows of place A and the other kind's of place B
costs the likelihood almost nothing, and the joint EM pairs the kinds' places in states at random
(docs/mapping.md, "Per-view structure search"); here a cross-kind node needs co-observations.

The node's Gaussian over all dims (what :class:`~coopsim.topo.map.TopologicalMap` stores) is built from
its members (:func:`join_gaussians`): the dims the members share get the count-weighted moment match of
their marginals; each member then adds its own remaining dims by its conditional Gaussian given the
dims already placed (so a member's dims keep their correlations with the shared ones); dims no member
observes get the features' whole variance and mean, uncorrelated, as in ``DynamicEM``'s per-view
addition: such a node explains nothing of another kind's rows. The node's prior c_j is the
members' share of all rows, sum_v n_v c_v(k) / sum_v n_v.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from scipy import linalg
from scipy.special import logsumexp

from coopsim.topo.dynamic_em import DynamicEM, NotFittedError
from coopsim.topo.em_core import EMInputError, minimal_patterns, unique_rows, validate_observations
from coopsim.topo.map import moment_match

log = logging.getLogger(__name__)

__all__ = ["ViewMapEM", "join_gaussians", "view_members"]

#: annotation keys of a node in the map: the member views' indices and every view's dims
VIEWS_KEY = "views"
VIEW_DIMS_KEY = "view_dims"


def view_members(observed: np.ndarray, views: list[np.ndarray]) -> np.ndarray:
    """(n, V) bool: row r belongs to view v when it observes one of v's own dims (dims no other view
    has), or when it observes only dims of v (a row of shared dims only belongs to every such view)."""
    observed = np.asarray(observed, dtype=bool)
    n, D = observed.shape
    V = len(views)
    inside = np.zeros((V, D), dtype=bool)
    for v, dims in enumerate(views):
        inside[v, dims] = True
    own = inside & (inside.sum(axis=0) == 1)[None, :]
    out = np.zeros((n, V), dtype=bool)
    for v in range(V):
        only_v = ~(observed & ~inside[v][None, :]).any(axis=1) & observed.any(axis=1)
        out[:, v] = (observed & own[v][None, :]).any(axis=1) | only_v
    return out


def join_gaussians(
    members: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]],
    D: int,
    mean_all: np.ndarray,
    var_all: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One Gaussian over D dims from members (dims, mean, covariance, count), each over its own dims.

    The dims every member observes get the count-weighted moment match of the members' marginals there;
    each member in turn adds the dims not placed yet by its conditional given the placed dims it
    observes (mu_P + B (m_S - mu_S), B = R_PS R_SS^-1, covariance B V_S B^T + R_P|S, cross-covariance
    B Cov(S, .)); dims no member observes get ``mean_all`` and ``var_all``, uncorrelated. One member:
    its own Gaussian on its dims exactly."""
    mu = np.array(mean_all, dtype=float, copy=True)
    R = np.diag(np.asarray(var_all, dtype=float))
    placed = np.zeros(D, dtype=bool)
    common = set(range(D))
    for dims, _, _, _ in members:
        common &= {int(d) for d in dims}
    S = np.array(sorted(common), dtype=int)
    if S.size:
        w = np.array([c for *_, c in members], dtype=float)
        w = w / w.sum() if w.sum() > 0 else np.full(len(members), 1.0 / len(members))
        ms, Rs = [], []
        for dims, m, C, _ in members:
            k = np.searchsorted(dims, S)
            ms.append(m[k])
            Rs.append(C[np.ix_(k, k)])
        mS, RS = moment_match(w, np.array(ms), np.array(Rs))
        mu[S] = mS
        R[np.ix_(S, S)] = RS
        placed[S] = True
    for dims, m, C, _ in members:
        dims = np.asarray(dims, dtype=int)
        new = dims[~placed[dims]]
        if new.size == 0:
            continue
        given = dims[placed[dims]]
        kP = np.searchsorted(dims, new)
        mP, RPP = m[kP], C[np.ix_(kP, kP)]
        others = np.flatnonzero(placed)
        if given.size:
            kS = np.searchsorted(dims, given)
            RSS, RPS = C[np.ix_(kS, kS)], C[np.ix_(kP, kS)]
            B = linalg.solve(RSS, RPS.T, assume_a="pos").T  # R_PS R_SS^-1
            cond = RPP - B @ RPS.T
            mu_new = mP + B @ (mu[given] - m[kS])
            cross = B @ R[np.ix_(given, others)]  # Cov(P, placed) = B Cov(S, placed)
            cov_new = B @ R[np.ix_(given, given)] @ B.T + 0.5 * (cond + cond.T)
        else:
            mu_new, cross, cov_new = mP, np.zeros((new.size, others.size)), RPP
        mu[new] = mu_new
        R[np.ix_(new, others)] = cross
        R[np.ix_(others, new)] = cross.T
        R[np.ix_(new, new)] = cov_new
        placed[new] = True
    return mu, 0.5 * (R + R.T)


def _components(
    per_view: list[list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]],
    D: int,
    mean_all: np.ndarray,
    var_all: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A node's sum of Gaussians (3.6) from its member states, grouped by view: one component per
    choice of one member state in every member view (:func:`join_gaussians`), weighted by the product
    of each choice's share of its view's rows in the node, so that every view's marginal is the
    mixture of its member states with their row shares. Components in ``itertools.product`` order."""
    import itertools

    shares = []
    for rows in per_view:
        r = np.array([x[3] for x in rows], dtype=float)
        shares.append(r / r.sum() if r.sum() > 0 else np.full(len(r), 1.0 / len(r)))
    ks, mus, Rs = [], [], []
    for pick in itertools.product(*(range(len(rows)) for rows in per_view)):
        chosen = [per_view[v][i] for v, i in enumerate(pick)]
        mu, R = join_gaussians(chosen, D, mean_all, var_all)
        ks.append(float(np.prod([shares[v][i] for v, i in enumerate(pick)])))
        mus.append(mu)
        Rs.append(R)
    k = np.array(ks)
    return k / k.sum(), np.array(mus), np.array(Rs)


def _members(state: Any, n_views: int, prior: float) -> dict[int, list[float]]:
    """A map node's member views and the rows behind each of its member states there (its ``views``
    annotation); a node without it (a joint EM's map, one view) is one member state of every view,
    with its prior as the rows."""
    ann = state.annotations.get(VIEWS_KEY) if isinstance(state.annotations, dict) else None
    if ann is None:
        return {v: [float(prior)] for v in range(n_views)}
    bad = EMInputError(f"state {state.id}: bad {VIEWS_KEY} annotation {ann!r} (view -> rows of each member)")
    if not isinstance(ann, dict) or not ann:
        raise bad
    try:
        out = {int(v): [float(r) for r in rows] for v, rows in ann.items()}
    except (TypeError, ValueError):
        raise bad from None
    if any(
        v < 0 or v >= n_views or not rows or not all(np.isfinite(r) and r >= 0 for r in rows)
        for v, rows in out.items()
    ):
        raise bad
    G = int(np.prod([len(r) for r in out.values()]))
    if G != state.n_components:
        raise EMInputError(
            f"state {state.id}: {VIEWS_KEY} implies {G} components, the state has {state.n_components}"
        )
    return out


class ViewMapEM:
    """Dynamic EM per view, the views' states joined into nodes by co-observation (module docstring).

    Parameters: ``view_min_share`` (a missingness pattern held by at least this share of the rows, and
    by at least ``min_view_rows``, is a view candidate), ``merge_min`` (soft co-observations a pair of
    states needs to be one node), ``merge_share`` (and this share of the smaller state's
    co-observation mass), ``max_per_view`` (states of one view a node may hold; with more than one the
    node is a sum of Gaussians), ``random_state``; the other keyword parameters go to every view's
    :class:`~coopsim.topo.dynamic_em.DynamicEM`.

    Learned attributes (scikit-learn style): ``views_`` (list of dim index arrays), ``ems_`` (one
    DynamicEM per view), ``n_states_``, ``state_ids_`` (node ids, stable), ``members_`` (per node a
    dict view -> that view's member state ids), ``member_rows_`` (the rows behind each member),
    ``components_`` (per node its sum of Gaussians), ``means_`` and ``covariances_`` (each node's
    moment match), ``weights_`` (c_j), ``n_features_in_``, ``n_seen_``, ``pair_counts_`` (dict
    (v, a, w, b) -> soft co-observations).
    """

    def __init__(
        self,
        view_min_share: float = 0.1,
        min_view_rows: int = 10,
        merge_min: float = 5.0,
        merge_share: float = 0.25,
        max_per_view: int = 1,
        random_state: int | np.random.Generator | None = None,
        **em_params: Any,
    ) -> None:
        self.max_per_view = max_per_view
        self.view_min_share = view_min_share
        self.min_view_rows = min_view_rows
        self.merge_min = merge_min
        self.merge_share = merge_share
        self.random_state = random_state
        self.em_params = dict(em_params)
        self._next_id = 0

    # ---- parameters ---------------------------------------------------------------------------------

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        return {
            "view_min_share": self.view_min_share,
            "min_view_rows": self.min_view_rows,
            "merge_min": self.merge_min,
            "merge_share": self.merge_share,
            "max_per_view": self.max_per_view,
            "random_state": self.random_state,
            **self.em_params,
        }

    def _check_params(self) -> None:
        for k in ("view_min_share", "min_view_rows", "merge_min", "merge_share"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise EMInputError(f"{k} must be a number, got {v!r}")
        if not 0.0 < float(self.view_min_share) <= 1.0:
            raise EMInputError(f"view_min_share must be in (0, 1], got {self.view_min_share!r}")
        if int(self.min_view_rows) < 1:
            raise EMInputError(f"min_view_rows must be >= 1, got {self.min_view_rows!r}")
        if not float(self.merge_min) > 0.0:
            raise EMInputError(f"merge_min must be > 0, got {self.merge_min!r}")
        if not 0.0 <= float(self.merge_share) <= 1.0:
            raise EMInputError(f"merge_share must be in [0, 1], got {self.merge_share!r}")
        if type(self.max_per_view) is not int or self.max_per_view < 1:
            raise EMInputError(f"max_per_view must be an int >= 1, got {self.max_per_view!r}")
        for k in ("view_search", "view_weights"):
            if self.em_params.get(k):
                raise EMInputError(f"{k}: the per-view map fits each view alone; it takes no {k}")

    def _rng(self) -> np.random.Generator:
        if not hasattr(self, "_gen"):
            self._gen = np.random.default_rng(self.random_state)  # a Generator is returned as it is
        return self._gen

    @property
    def _fitted(self) -> bool:
        return hasattr(self, "ems_")

    def _check_fitted(self) -> None:
        if not self._fitted:
            raise NotFittedError("ViewMapEM is not fitted yet: call fit or partial_fit first")

    # ---- fitting ------------------------------------------------------------------------------------

    def _find_views(self, X: np.ndarray) -> list[np.ndarray]:
        obs = ~np.isnan(X)
        uniq, inverse = unique_rows(~obs)
        counts = np.bincount(inverse, minlength=len(uniq))
        patterns = [
            (frozenset(np.flatnonzero(~m).tolist()), int(c)) for m, c in zip(uniq, counts, strict=True)
        ]
        thr = max(float(self.view_min_share) * len(X), float(self.min_view_rows))
        return [np.array(sorted(v), dtype=int) for v in minimal_patterns(patterns, thr) if v]

    def fit(self, X: Any, y: Any = None) -> ViewMapEM:
        """Cold start: find the views in X (n, D; NaN = missing), fit each view's DynamicEM on its
        member rows' view dims, count the co-observations (X's rows that hold several views' blocks)
        and build the nodes."""
        self._check_params()
        X = validate_observations(X)
        n, D = X.shape
        views = self._find_views(X)
        if not views:
            raise EMInputError("X: no observed dims")
        self.n_features_in_ = D
        self.views_ = views
        self._mean_all = np.nanmean(X, axis=0)
        var = np.nanvar(X, axis=0)
        self._var_all = np.where(np.isfinite(var) & (var > 0), var, 1.0)
        self._mean_all = np.where(np.isfinite(self._mean_all), self._mean_all, 0.0)
        rng = self._rng()
        mem = view_members(~np.isnan(X), views)
        self.ems_ = []
        for v, dims in enumerate(views):
            rows = X[mem[:, v]][:, dims]
            em = DynamicEM(random_state=np.random.default_rng(rng.integers(2**63)), **self.em_params)
            self.ems_.append(em.fit(rows))
        self.pair_counts_: dict[tuple[int, int, int, int], float] = {}
        self._node_of: dict[tuple[int, int], int] = {}
        self._prior_n = np.zeros(len(views))
        self.n_seen_ = n
        self._count(X, mem)
        self._build()
        return self

    def partial_fit(self, X: Any, y: Any = None) -> ViewMapEM:
        """Add rows: each view's DynamicEM takes its member rows (``DynamicEM.partial_fit``: bounded
        buffer, kept statistics, stable ids), the co-observation counts grow, the nodes are rebuilt
        with stable ids. The first call on an unfitted estimator is a :meth:`fit`; the views stay those
        of the first fit (a row of a new pattern joins the views whose dims it touches)."""
        self._check_params()
        if not self._fitted:
            return self.fit(X)
        X = validate_observations(X, self.n_features_in_)
        mem = view_members(~np.isnan(X), self.views_)
        for v, dims in enumerate(self.views_):
            rows = X[mem[:, v]][:, dims]
            rows = rows[~np.isnan(rows).all(axis=1)]
            if rows.shape[0]:
                self.ems_[v].partial_fit(rows)
        self.n_seen_ += X.shape[0]
        alive = {(v, int(s)) for v, em in enumerate(self.ems_) for s in em.state_ids_}
        self.pair_counts_ = {
            k: c for k, c in self.pair_counts_.items() if (k[0], k[1]) in alive and (k[2], k[3]) in alive
        }
        self._count(X, mem)
        self._build()
        return self

    def _count(self, X: np.ndarray, mem: np.ndarray) -> None:
        """Co-observations: a row in several views adds the outer product of its views' posteriors."""
        multi = mem.sum(axis=1) >= 2
        if not multi.any():
            return
        V = len(self.views_)
        for v in range(V):
            for w in range(v + 1, V):
                both = multi & mem[:, v] & mem[:, w]
                if not both.any():
                    continue
                Pv = self.ems_[v].predict_proba(X[both][:, self.views_[v]])
                Pw = self.ems_[w].predict_proba(X[both][:, self.views_[w]])
                M = Pv.T @ Pw
                ia, ib = np.nonzero(M > 1e-9)
                for a, b in zip(ia.tolist(), ib.tolist(), strict=True):
                    key = (v, int(self.ems_[v].state_ids_[a]), w, int(self.ems_[w].state_ids_[b]))
                    self.pair_counts_[key] = self.pair_counts_.get(key, 0.0) + float(M[a, b])

    def _merges(self) -> list[dict[int, list[int]]]:
        """Nodes as dicts view -> member state ids: greedy merges of the pair counts (module docstring),
        a node holding at most ``max_per_view`` states of one view."""
        mass: dict[tuple[int, int], float] = {}
        for (v, a, w, b), c in self.pair_counts_.items():
            mass[(v, a)] = mass.get((v, a), 0.0) + c
            mass[(w, b)] = mass.get((w, b), 0.0) + c
        cand = sorted(
            (
                (c, k)
                for k, c in self.pair_counts_.items()
                if c >= self.merge_min and c >= self.merge_share * min(mass[(k[0], k[1])], mass[(k[2], k[3])])
            ),
            key=lambda ck: (-ck[0], ck[1]),
        )
        node: dict[tuple[int, int], int] = {}
        groups: list[dict[int, list[int]]] = []
        for v, em in enumerate(self.ems_):
            for s in em.state_ids_:
                node[(v, int(s))] = len(groups)
                groups.append({v: [int(s)]})
        cap = int(self.max_per_view)
        for _, (v, a, w, b) in cand:
            ga, gb = node[(v, a)], node[(w, b)]
            if ga == gb:
                continue
            A, B = groups[ga], groups[gb]
            if any(len(A.get(u, [])) + len(B.get(u, [])) > cap for u in set(A) | set(B)):
                continue
            for u, ss in B.items():
                A[u] = sorted(A.get(u, []) + ss)
                for x in ss:
                    node[(u, x)] = ga
            groups[gb] = {}
        return [g for g in groups if g]

    def _build(self) -> None:
        groups = self._merges()
        # stable node ids: a node keeps the (lowest free) id of an old node it shares a member with
        taken: set[int] = set()
        ids = []
        for g in groups:
            here = {(v, x) for v, ss in g.items() for x in ss}
            old = sorted({self._node_of[m] for m in here if m in self._node_of} - taken)
            if old:
                nid = old[0]
            else:
                nid = self._next_id
                self._next_id += 1
            taken.add(nid)
            ids.append(nid)
        order = np.argsort(ids)
        groups = [groups[k] for k in order]
        ids = [ids[k] for k in order]
        self._node_of = {
            (v, x): nid for g, nid in zip(groups, ids, strict=True) for v, ss in g.items() for x in ss
        }
        D = self.n_features_in_
        # rows behind each view: those it saw, plus those a warm-start map stood for
        n_v = np.array([max(float(em.n_seen_), 0.0) for em in self.ems_]) + self._prior_n
        comps, ws, masses = [], [], []
        for g in groups:
            per_view = []  # per member view: [(dims, mean, cov, rows)] of its member states
            mass: dict[int, list[float]] = {}
            for v in sorted(g):
                em = self.ems_[v]
                rows = []
                for x in g[v]:
                    k = int(np.flatnonzero(em.state_ids_ == x)[0])
                    rows.append(
                        (self.views_[v], em.means_[k], em.covariances_[k], float(n_v[v] * em.weights_[k]))
                    )
                per_view.append(rows)
                mass[v] = [r[3] for r in rows]
            comps.append(_components(per_view, D, self._mean_all, self._var_all))
            ws.append(sum(sum(m) for m in mass.values()))
            masses.append(mass)
        self.members_ = groups
        #: per node and member view, the rows behind each member state (n_v c_v(k)), as annotated
        self.member_rows_ = masses
        #: per node its sum of Gaussians (3.6): (k (G,), mu (G, D), R (G, D, D))
        self.components_ = comps
        self.state_ids_ = np.array(ids, dtype=int)
        self.means_ = np.array([k @ mu for k, mu, _ in comps]) if comps else np.zeros((0, D))
        self.covariances_ = (
            np.array([moment_match(k, mu, R)[1] for k, mu, R in comps]) if comps else np.zeros((0, D, D))
        )
        w = np.array(ws)
        self.weights_ = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / max(len(w), 1))
        self._map_cache = None

    # ---- prediction ---------------------------------------------------------------------------------

    @property
    def n_states_(self) -> int:
        self._check_fitted()
        return int(self.means_.shape[0])

    def _map(self) -> Any:
        if self._map_cache is None:
            self._map_cache = self.to_map([f"f{k}" for k in range(self.n_features_in_)])
        return self._map_cache

    def predict_proba(self, X: Any) -> np.ndarray:
        """Posterior over the nodes (n, N), columns in ``state_ids_`` order, marginal over each row's
        observed dims, with the priors c_j."""
        self._check_fitted()
        X = validate_observations(X, self.n_features_in_)
        lj = self._map().log_emission(X) + np.log(np.maximum(self.weights_, 1e-300))[None, :]
        return np.exp(lj - logsumexp(lj, axis=1, keepdims=True))

    def predict(self, X: Any) -> np.ndarray:
        """Index (column of ``state_ids_``) of the most probable node of every row."""
        return np.argmax(self.predict_proba(X), axis=1)

    # ---- map conversion -----------------------------------------------------------------------------

    def to_map(self, feature_names: Any, base_map: Any = None) -> Any:
        """The nodes as a :class:`~coopsim.topo.map.TopologicalMap` (ids = node ids), each node annotated
        with its member views (``views``) and every view's dims (``view_dims``, indices into
        ``feature_names``) so that :meth:`from_map` can split it again. ``base_map`` as in
        ``DynamicEM.to_map``: surviving nodes keep their annotations and links."""
        from coopsim.topo.map import MapError, TopologicalMap

        self._check_fitted()
        names = list(feature_names)
        if len(names) != self.n_features_in_:
            raise EMInputError(f"{len(names)} feature names for a model with {self.n_features_in_} features")
        ids = [int(i) for i in self.state_ids_]
        view_dims = [[int(d) for d in dims] for dims in self.views_]
        if base_map is None:
            m = TopologicalMap(names)
        else:
            if list(base_map.feature_names) != names:
                raise MapError("base_map has different feature names than the ones given")
            m = base_map.copy()
            for sid in list(m.state_ids):
                if sid not in ids:
                    m.remove_state(sid)
        for k, sid in enumerate(ids):
            ann = {
                VIEWS_KEY: {
                    str(v): [round(r, 6) for r in rows] for v, rows in sorted(self.member_rows_[k].items())
                },
                VIEW_DIMS_KEY: view_dims,
            }
            kk, mu, R = self.components_[k]
            if sid in m:
                m.update_state(sid, means=mu, covariances=R, weights=kk)
                m.annotate(sid, **ann)
            else:
                m.add_state(mu, R, weights=kk, id=sid, annotations=ann)
        prior = {sid: float(self.weights_[k]) for k, sid in enumerate(ids)}
        m.set_priors(np.array([prior[sid] for sid in m.state_ids]))
        return m

    @classmethod
    def from_map(cls, topo_map: Any, n_observations: float = 0, **params: Any) -> ViewMapEM:
        """A fitted estimator warm-started from a map this class wrote (nodes annotated with ``views`` and
        ``view_dims``): each view's DynamicEM starts from its member nodes' marginals over the view's dims
        (``DynamicEM.from_map``, ids = node ids), the nodes keep their members and ids. A map without
        the annotations (one joint EM's) is read as one view of all dims."""
        from coopsim.topo.map import TopologicalMap

        est = cls(**params)
        est._check_params()
        if topo_map.n_states == 0:
            raise EMInputError("the map has no state to warm-start from")
        D = topo_map.n_features
        states = topo_map.states()
        ann = states[0].annotations if isinstance(states[0].annotations, dict) else {}
        views = [np.array(sorted(v), dtype=int) for v in ann.get(VIEW_DIMS_KEY, [list(range(D))])]
        if any(v.size == 0 or v.min() < 0 or v.max() >= D for v in views):
            raise EMInputError("the map's view_dims annotation names dims outside the map")
        est.n_features_in_ = D
        est.views_ = views
        pri = np.asarray(topo_map.priors(), dtype=float)
        pri = pri / pri.sum() if pri.sum() > 0 else np.full(len(pri), 1.0 / len(pri))
        # the features' whole mean and variance: read back where a node's member views miss a dim (that
        # is where to_map wrote them); elsewhere the map as a mixture
        mix_mean = pri @ topo_map.state_means()
        mix_var = np.zeros(D)
        for p, s in zip(pri, states, strict=True):
            mix_var += p * (np.diag(s.covariance) + (s.mean - mix_mean) ** 2)
        est._mean_all, est._var_all = mix_mean, np.maximum(mix_var, 1e-12)
        members_of = [_members(s, len(views), p) for s, p in zip(states, pri, strict=True)]
        found = np.zeros(D, dtype=bool)
        for s, members in zip(states, members_of, strict=True):
            if len(members) == len(views):
                continue
            covered = np.zeros(D, dtype=bool)
            for v in members:
                covered[views[v]] = True
            new_d = ~covered & ~found
            est._mean_all[new_d] = s.means[0][new_d]
            est._var_all[new_d] = np.diag(s.covariances[0])[new_d]
            found |= new_d
        own = ("view_min_share", "min_view_rows", "merge_min", "merge_share", "max_per_view", "random_state")
        em_params = {k: v for k, v in params.items() if k not in own}
        rng = est._rng()
        est.ems_ = []
        est._node_of = {}
        est._prior_n = np.zeros(len(views))
        view_ids: dict[tuple[int, int, int], int] = {}  # (view, node, member) -> the view's state id
        for v, dims in enumerate(views):
            sub = TopologicalMap([topo_map.feature_names[d] for d in dims])
            share = 0.0
            for s, p, members in zip(states, pri, members_of, strict=True):
                if v not in members:
                    continue
                order = sorted(members)
                sizes = [len(members[u]) for u in order]
                annotated = isinstance(s.annotations, dict) and VIEWS_KEY in s.annotations
                for i, rows in enumerate(members[v]):
                    if annotated:  # the first component holding member i of view v: its marginal
                        pick = [0] * len(order)
                        pick[order.index(v)] = i
                        g = int(np.ravel_multi_index(pick, sizes))
                        mu, R = s.means[g], s.covariances[g]
                    else:  # another estimator's state (maybe a sum of Gaussians): its moment match
                        mu, R = s.mean, s.covariance
                    sid = sub.add_state(mu[dims], R[np.ix_(dims, dims)][None], prior=rows)
                    view_ids[(v, int(s.id), i)] = int(sid)
                    est._node_of[(v, int(sid))] = int(s.id)
                    est._prior_n[v] += rows
                share += float(p)
            if sub.n_states == 0:
                raise EMInputError(f"the map's view {v} has no member state")
            em = DynamicEM.from_map(
                sub,
                n_observations=max(0.0, float(n_observations)) * share,
                random_state=np.random.default_rng(rng.integers(2**63)),
                **em_params,
            )
            est.ems_.append(em)
        est.pair_counts_ = {}
        for s, members in zip(states, members_of, strict=True):
            vs = sorted(members)
            for i, v in enumerate(vs):
                for w in vs[i + 1 :]:
                    for a in range(len(members[v])):
                        for b in range(len(members[w])):
                            key = (v, view_ids[(v, int(s.id), a)], w, view_ids[(w, int(s.id), b)])
                            est.pair_counts_[key] = float("inf")
        est._next_id = int(topo_map.next_id)
        est.n_seen_ = 0
        est._build()
        return est
