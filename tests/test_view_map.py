"""One dynamic EM per view joined by co-observation (coopsim.topo.view_map, issue 10): the join of the
members' Gaussians, the views found from the missingness patterns, nodes of both kinds only where
co-observation rows tie them, stable ids and a map round trip."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.topo.dynamic_em import DynamicEM
from coopsim.topo.em_core import EMInputError
from coopsim.topo.view_map import ViewMapEM, join_gaussians, view_members


def _spd(rng, d):
    A = rng.normal(size=(d, d))
    return A @ A.T + d * np.eye(d)


def _conditional(mu, R, P, S):
    B = R[np.ix_(P, S)] @ np.linalg.inv(R[np.ix_(S, S)])
    return B, R[np.ix_(P, P)] - B @ R[np.ix_(S, P)], mu[P] - B @ mu[S]


def test_join_of_one_member_is_its_gaussian_and_other_dims_get_the_whole_variance():
    rng = np.random.default_rng(0)
    dims = np.array([0, 2, 3])
    m, C = rng.normal(size=3), _spd(rng, 3)
    mean_all, var_all = rng.normal(size=5), rng.uniform(1, 2, 5)
    mu, R = join_gaussians([(dims, m, C, 7.0)], 5, mean_all, var_all)
    np.testing.assert_allclose(mu[dims], m)
    np.testing.assert_allclose(R[np.ix_(dims, dims)], C, atol=1e-12)
    other = np.array([1, 4])
    np.testing.assert_allclose(mu[other], mean_all[other])
    np.testing.assert_allclose(R[np.ix_(other, other)], np.diag(var_all[other]))
    assert np.all(R[np.ix_(other, dims)] == 0.0)


def test_join_of_two_views_moment_matches_the_shared_dims_and_keeps_each_conditional():
    """Views a = {0, 1, 2} and b = {0, 3, 4} share dim 0: the joint's dim 0 is the count-weighted moment
    match of the two marginals, each view's own dims given dim 0 follow that view's conditional
    (same regression B and residual covariance), and the joint is symmetric positive definite."""
    rng = np.random.default_rng(1)
    a, b = np.array([0, 1, 2]), np.array([0, 3, 4])
    ma, Ca, mb, Cb = rng.normal(size=3), _spd(rng, 3), rng.normal(size=3) + 2.0, _spd(rng, 3)
    mu, R = join_gaussians([(a, ma, Ca, 3.0), (b, mb, Cb, 1.0)], 5, np.zeros(5), np.ones(5))
    w = np.array([0.75, 0.25])
    m0 = w @ [ma[0], mb[0]]
    v0 = w @ [Ca[0, 0], Cb[0, 0]] + w @ (np.array([ma[0], mb[0]]) - m0) ** 2
    assert mu[0] == pytest.approx(m0)
    assert R[0, 0] == pytest.approx(v0)
    for dims, m, C in ((a, ma, Ca), (b, mb, Cb)):
        B_own, cond_own, _ = _conditional(m, C, [1, 2], [0])
        B_joint, cond_joint, _ = _conditional(mu, R, list(dims[1:]), [0])
        np.testing.assert_allclose(B_joint, B_own, atol=1e-10)
        np.testing.assert_allclose(cond_joint, cond_own, atol=1e-10)
        # and the joint's conditional mean of those dims is the member's own at every value of dim 0
        _, _, c_own = _conditional(m, C, [1, 2], [0])
        _, _, c_joint = _conditional(mu, R, list(dims[1:]), [0])
        np.testing.assert_allclose(c_joint, c_own, atol=1e-10)
    np.testing.assert_allclose(R, R.T)
    assert np.linalg.eigvalsh(R).min() > 0
    # the views' own dims are independent given the shared one
    _, cond_all, _ = _conditional(mu, R, [1, 2, 3, 4], [0])
    np.testing.assert_allclose(cond_all[:2, 2:], 0.0, atol=1e-10)


def test_view_members_of_single_coobservation_and_shared_only_rows():
    views = [np.array([0, 1, 2]), np.array([0, 3])]
    obs = np.array(
        [
            [1, 1, 1, 0],  # view 0
            [1, 0, 0, 1],  # view 1
            [1, 1, 1, 1],  # a co-observation row: both
            [1, 0, 0, 0],  # shared dim only: every view that has it
            [0, 1, 0, 0],  # a partial row of view 0
        ],
        dtype=bool,
    )
    np.testing.assert_array_equal(view_members(obs, views), [[1, 0], [0, 1], [1, 1], [1, 1], [1, 0]])


#: four places; kind A's block (dims 0-1) and kind B's (dims 2-3) share no dim
A_MU = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0], [5.0, 5.0]])
B_MU = np.array([[5.0, 5.0], [0.0, 5.0], [5.0, 0.0], [0.0, 0.0]])


def _two_kinds(seed, n=80, joined=(0, 1), n_joined=30):
    """Kind A at places 0 and 1, kind B at all four; ``n_joined`` co-observation rows (both blocks) at
    each place of ``joined``. Returns X, kind (0 A, 1 B, 2 joined), place."""
    rng = np.random.default_rng(seed)
    rows, kind, place = [], [], []
    for p in (0, 1):
        x = np.full((n, 4), np.nan)
        x[:, :2] = A_MU[p] + rng.normal(0, 0.4, (n, 2))
        rows.append(x)
        kind += [0] * n
        place += [p] * n
    for p in range(4):
        x = np.full((n, 4), np.nan)
        x[:, 2:] = B_MU[p] + rng.normal(0, 0.4, (n, 2))
        rows.append(x)
        kind += [1] * n
        place += [p] * n
    for p in joined:
        x = np.column_stack(
            [A_MU[p] + rng.normal(0, 0.4, (n_joined, 2)), B_MU[p] + rng.normal(0, 0.4, (n_joined, 2))]
        )
        rows.append(x)
        kind += [2] * n_joined
        place += [p] * n_joined
    order = rng.permutation(sum(len(r) for r in rows))
    return np.vstack(rows)[order], np.array(kind)[order], np.array(place)[order]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_views_states_join_where_coobserved_and_stay_apart_elsewhere(seed):
    """Each kind's rows go to its own view's EM; at the two co-observed places one node holds both
    kinds' rows (both kinds' single rows there predict it), the blimp-only places 2 and 3 are nodes of
    kind B alone, and without co-observation rows no node holds both kinds."""
    X, kind, place = _two_kinds(seed)
    em = ViewMapEM(random_state=seed).fit(X)
    assert [list(v) for v in em.views_] == [[0, 1], [2, 3]]
    assert [e.n_states_ for e in em.ems_] == [2, 4]
    assert em.n_states_ == 4
    pred = em.predict(X)
    for p in range(4):
        got = {
            int(k): np.bincount(pred[(kind == k) & (place == p)]).argmax()
            for k in (0, 1)
            if np.any((kind == k) & (place == p))
        }
        if p <= 1:
            assert got[0] == got[1], (p, got)
            assert em.members_[got[0]].keys() == {0, 1}
        else:
            assert list(em.members_[got[1]]) == [1]
    np.testing.assert_allclose(em.weights_.sum(), 1.0)
    X0, kind0, place0 = _two_kinds(seed, joined=())
    apart = ViewMapEM(random_state=seed).fit(X0)
    assert apart.n_states_ == 6
    assert all(len(g) == 1 for g in apart.members_)


def test_few_coobservations_still_join_the_right_places():
    """Only 6 co-observation rows tie the kinds at each of places 0 and 1: the per-view map still makes
    one node of each kind's state there, and no node holds most of kind A's rows of one place and most
    of kind B's rows of another (a foreign node may take a stray row: its other view's dims have the
    features' whole variance)."""
    X, kind, place = _two_kinds(3, joined=(0, 1), n_joined=6)
    em = ViewMapEM(random_state=0).fit(X)
    pred = em.predict(X)
    assert sum(len(g) == 2 for g in em.members_) == 2
    for j in range(em.n_states_):
        here = pred == j
        held = {}
        for k in (0, 1):
            c = np.bincount(place[here & (kind == k)], minlength=4)
            if c.sum() >= 5:
                held[k] = int(c.argmax())
        if len(held) == 2:
            assert held[0] == held[1], (j, held)


def test_partial_fit_keeps_node_ids_and_the_map_round_trip_predicts_the_same():
    X, kind, place = _two_kinds(4)
    order = np.argsort(place, kind="stable")  # places arrive in turn: later nodes are new
    em = ViewMapEM(random_state=0)
    first = X[order[: len(X) // 2]]
    em.partial_fit(first)
    ids_before = dict(zip(map(int, em.state_ids_), (dict(g) for g in em.members_), strict=True))
    em.partial_fit(X[order[len(X) // 2 :]])
    for sid, members in ids_before.items():
        if sid in em.state_ids_:
            k = int(np.flatnonzero(em.state_ids_ == sid)[0])
            flat = {(v, x) for v, xs in members.items() for x in xs}
            assert flat & {(v, x) for v, xs in em.members_[k].items() for x in xs}
    assert len(set(em.state_ids_.tolist())) == em.n_states_
    names = ["a0", "a1", "b0", "b1"]
    m = em.to_map(names)
    assert m.state_ids == [int(s) for s in em.state_ids_]
    back = ViewMapEM.from_map(m, random_state=0)
    assert [list(v) for v in back.views_] == [list(v) for v in em.views_]
    assert back.state_ids_.tolist() == em.state_ids_.tolist()
    assert [sorted(g) for g in back.members_] == [sorted(g) for g in em.members_]
    assert [[len(x) for x in g.values()] for g in back.members_] == [
        [len(x) for x in g.values()] for g in em.members_
    ]
    np.testing.assert_array_equal(back.predict(X), em.predict(X))
    np.testing.assert_allclose(back.means_, em.means_, atol=1e-9)


def test_a_joint_em_map_warm_starts_as_one_view_and_bad_parameters_are_refused():
    X, _, _ = _two_kinds(5)
    joint = DynamicEM(random_state=0).fit(X).to_map(["a0", "a1", "b0", "b1"])
    em = ViewMapEM.from_map(joint, random_state=0)
    assert [list(v) for v in em.views_] == [[0, 1, 2, 3]]
    assert em.n_states_ == joint.n_states
    # a state that is a sum of two Gaussians is read as their moment match
    from coopsim.topo.map import TopologicalMap

    mix = TopologicalMap(["a", "b"])
    mix.add_state(np.array([[0.0, 0.0], [2.0, 0.0]]), np.array([np.eye(2), np.eye(2)]), weights=[0.5, 0.5])
    mix.add_state(np.array([5.0, 5.0]), np.eye(2)[None])
    em2 = ViewMapEM.from_map(mix, random_state=0)
    np.testing.assert_allclose(em2.means_[0], [1.0, 0.0])
    np.testing.assert_allclose(em2.covariances_[0], [[2.0, 0.0], [0.0, 1.0]])
    for kw, field in (
        ({"merge_min": 0.0}, "merge_min"),
        ({"merge_share": 1.5}, "merge_share"),
        ({"view_min_share": 0.0}, "view_min_share"),
        ({"min_view_rows": 0}, "min_view_rows"),
        ({"view_search": True}, "view_search"),
    ):
        with pytest.raises(EMInputError, match=field):
            ViewMapEM(**kw).fit(X)
    with pytest.raises(EMInputError, match="not fitted"):
        ViewMapEM().predict(X)


def test_a_node_may_hold_several_states_of_one_view_as_a_sum_of_gaussians():
    """Kind B sees place 0 as two look-alikes (two states 3 apart), both co-observed with kind A's one
    state there. With ``max_per_view`` = 1 one of them joins A's state; with 2 both do, the node is a
    sum of two Gaussians (3.6) whose B marginal is the mixture of the two B states with their row
    shares, and the map round trip keeps it."""
    rng = np.random.default_rng(6)
    n = 90
    a_rows = np.full((n, 4), np.nan)
    a_rows[:, :2] = A_MU[0] + rng.normal(0, 0.4, (n, 2))
    b_mu = np.array([[0.0, 0.0], [3.0, 0.0]])
    b_rows = np.full((2 * n, 4), np.nan)
    b_rows[:, 2:] = b_mu[np.repeat([0, 1], n)] + rng.normal(0, 0.4, (2 * n, 2))
    j = np.column_stack(
        [A_MU[0] + rng.normal(0, 0.4, (40, 2)), b_mu[np.repeat([0, 1], 20)] + rng.normal(0, 0.4, (40, 2))]
    )
    far = np.full((n, 4), np.nan)
    far[:, :2] = A_MU[3] + rng.normal(0, 0.4, (n, 2))
    X = np.vstack([a_rows, b_rows, j, far])[rng.permutation(4 * n + 40)]
    one = ViewMapEM(random_state=0).fit(X)
    two = ViewMapEM(random_state=0, max_per_view=2).fit(X)
    assert [e.n_states_ for e in two.ems_] == [2, 2]
    assert sorted(len(g.get(1, [])) for g in one.members_ if 0 in g) == [0, 1]
    both = [k for k, g in enumerate(two.members_) if len(g.get(1, [])) == 2]
    assert len(both) == 1 and two.n_states_ == 2
    k, mu, _ = two.components_[both[0]]
    assert len(k) == 2
    np.testing.assert_allclose(np.sort(mu[:, 2]), [0.0, 3.0], atol=0.2)
    np.testing.assert_allclose(k, [0.5, 0.5], atol=0.1)
    back = ViewMapEM.from_map(two.to_map(["a0", "a1", "b0", "b1"]), random_state=0, max_per_view=2)
    assert [dict((v, len(x)) for v, x in g.items()) for g in back.members_] == [
        dict((v, len(x)) for v, x in g.items()) for g in two.members_
    ]
    np.testing.assert_array_equal(back.predict(X), two.predict(X))
