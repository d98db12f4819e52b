"""Tests of coopsim.topo.dynamic_em (thesis ch. 5): dynamic EM, missing data, streams, map conversion."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal
from sklearn.base import clone
from sklearn.metrics import adjusted_rand_score
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits

from coopsim.errors import CoopsimError
from coopsim.experiments.table51 import sample_table51
from coopsim.topo.dynamic_em import DynamicEM, NotFittedError
from coopsim.topo.em_core import EMInputError, PatternData, e_step, m_step


@pytest.fixture(autouse=True)
def _single_thread_blas():
    """Small matrices: BLAS threads only spin on the shared 2-core machine."""
    with threadpool_limits(1):
        yield


def six_separated(seed: int, n: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """Six well-separated 2-D Gaussians with new random means and covariances per seed."""
    rng = np.random.default_rng(seed)
    means: list[np.ndarray] = []
    while len(means) < 6:
        m = rng.uniform(-10, 10, 2)
        if all(np.linalg.norm(m - q) > 5 for q in means):
            means.append(m)
    X, y = [], []
    for k, m in enumerate(means):
        A = rng.normal(size=(2, 2)) * 0.5
        X.append(rng.multivariate_normal(m, A @ A.T + 0.1 * np.eye(2), n))
        y += [k] * n
    p = rng.permutation(6 * n)
    return np.vstack(X)[p], np.array(y)[p]


def places(seed: int, K: int = 5, D: int = 6, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """K places in D dims; places differ by >= 8 overall and >= 4 on the shared block (dims 2, 3)."""
    rng = np.random.default_rng(seed)
    mus: list[np.ndarray] = []
    while len(mus) < K:
        m = rng.uniform(-6, 6, D)
        if all(np.linalg.norm(m - q) >= 8 and np.linalg.norm(m[2:4] - q[2:4]) >= 4 for q in mus):
            mus.append(m)
    X, y = [], []
    for k in range(K):
        A = rng.normal(size=(D, D)) * 0.3
        X.append(rng.multivariate_normal(mus[k], A @ A.T + 0.2 * np.eye(D), n))
        y += [k] * n
    p = rng.permutation(K * n)
    return np.vstack(X)[p], np.array(y)[p]


# ---- acceptance: number of states and ARI ----------------------------------------------------------


def test_six_separated_gaussians_found_in_most_seeds():
    good = 0
    for seed in range(5):
        X, y = six_separated(seed)
        em = DynamicEM(random_state=seed).fit(X)
        ari = adjusted_rand_score(y, em.predict(X))
        good += em.n_states_ == 6 and ari >= 0.9
    assert good >= 4


def test_history_grows_from_two_states():
    X, y = six_separated(1)
    em = DynamicEM(n_init_states=2, random_state=1).fit(X)
    hist = list(em.n_states_history_)
    assert hist[0] == 2
    assert max(hist) >= 6
    assert hist[-1] == em.n_states_ == 6
    assert em.converged_


def test_table51_generators_ari_close_to_bic_gaussian_mixture():
    for seed in range(2):
        X, y = sample_table51(200, seed)
        fits = [GaussianMixture(k, random_state=seed).fit(X) for k in range(2, 11)]
        best = min(fits, key=lambda g: g.bic(X))
        ari_bic = adjusted_rand_score(y, best.predict(X))
        em = DynamicEM(random_state=seed).fit(X)
        ari_em = adjusted_rand_score(y, em.predict(X))
        assert ari_em >= ari_bic - 0.05, (seed, ari_em, ari_bic)


def test_heterogeneous_rows_missing_different_blocks():
    for seed in range(2):
        X, y = places(seed)
        Xh = X.copy()
        half = np.arange(len(y)) % 2 == 0
        Xh[half, 4:] = np.nan  # one robot kind lacks dims 4, 5
        Xh[~half, :2] = np.nan  # the other lacks dims 0, 1; dims 2, 3 are shared
        em = DynamicEM(random_state=seed).fit(Xh)
        assert np.all(np.isfinite(em.means_)) and np.all(np.isfinite(em.covariances_))
        assert adjusted_rand_score(y, em.predict(Xh)) >= 0.85


# ---- change: a place appears, a place disappears -----------------------------------------------------


def test_stream_adds_state_for_new_place_and_without_statistics_prunes_it_when_it_leaves_the_buffer():
    rng = np.random.default_rng(0)
    mus = np.vstack([np.zeros(4), 6 * np.eye(4)])  # 5 places in 4-D

    def batch(which: list[int], n: int = 100) -> np.ndarray:
        k = rng.choice(which, n)
        return mus[k] + rng.normal(size=(n, 4)) * 0.7

    em = DynamicEM(random_state=0, buffer_size=1000, keep_statistics=False)
    for _ in range(10):
        em.partial_fit(batch([0, 1, 2, 3]))
    assert em.n_states_ == 4
    ids4 = set(em.state_ids_.tolist())
    for _ in range(10):
        em.partial_fit(batch([0, 1, 2, 3, 4]))
    assert em.n_states_ == 5
    assert ids4 < set(em.state_ids_.tolist())  # old places keep their ids
    new_id = (set(em.state_ids_.tolist()) - ids4).pop()
    assert new_id not in ids4
    k5 = int(np.argmin(np.linalg.norm(em.means_ - mus[4], axis=1)))
    assert em.state_ids_[k5] == new_id
    pruned = False
    for _ in range(20):  # the buffer holds 10 batches: place 5 leaves it
        em.partial_fit(batch([0, 1, 2, 3]))
        if new_id not in em.state_ids_:
            pruned = True
            assert ("remove", new_id, "empty") in em.events_
            break
    assert pruned
    assert set(em.state_ids_.tolist()) == ids4
    assert em._buffer().shape[0] <= 1000
    assert em.n_seen_ == 100 * (20 + _ + 1)


def _three_then_two(keep: bool) -> tuple[DynamicEM, dict[int, np.ndarray], np.ndarray]:
    """600 rows of places 0-2, then 3000 rows (6 buffers) of places 3-4 only; returns the estimator,
    the means of the first three places' states after the first phase (by id) and the true means."""
    rng = np.random.default_rng(4)
    mus = np.array([[0.0, 0, 0], [6, 0, 0], [0, 6, 0], [0, 0, 6], [6, 6, 6]])
    em = DynamicEM(random_state=0, buffer_size=500, keep_statistics=keep)
    for _ in range(6):
        k = rng.choice(3, 100)
        em.partial_fit(mus[k] + rng.normal(size=(100, 3)) * 0.6)
    assert em.n_states_ == 3
    old = {int(i): em.means_[j].copy() for j, i in enumerate(em.state_ids_)}
    for _ in range(30):
        k = rng.choice([3, 4], 100)
        em.partial_fit(mus[k] + rng.normal(size=(100, 3)) * 0.6)
    return em, old, mus


def test_stream_keeps_places_whose_rows_left_the_buffer():
    """No forgetting (issue 10.4): 3 places, then 6 buffers' worth of 2 other places; the first three stay
    states with their ids, old means and occupancy, from the sufficient statistics of the rows that left
    the buffer; without them (keep_statistics=False) the three are pruned as empty."""
    em, old, mus = _three_then_two(keep=True)
    assert em.n_states_ == 5
    # memory: the buffer plus at most one block (n, D sums, D x D sums) per state
    assert em._buffer().shape[0] == 500 and em._blocks.s2.shape[0] <= em.n_states_
    for sid, mu in old.items():
        assert sid in em.state_ids_.tolist()
        j = em.state_ids_.tolist().index(sid)
        np.testing.assert_allclose(em.means_[j], mu, atol=1e-6)  # no row of it since: mean unchanged
        assert np.min(np.linalg.norm(mus[:3] - em.means_[j], axis=1)) < 0.2
        assert 150 < em.past_occupancy_[j] < 250 and em.occupancy_[j] == pytest.approx(em.past_occupancy_[j])
    # every row seen is accounted for once: buffer + kept statistics
    assert em.occupancy_.sum() == pytest.approx(em.n_seen_)
    gone, old2, _ = _three_then_two(keep=False)
    assert gone.n_states_ == 2 and not set(old2) & set(gone.state_ids_.tolist())


def test_kept_statistics_stand_for_the_rows_that_left_the_buffer():
    """The sums kept for rows that left the buffer are the M-step's own: 300 rows fitted, then 300 more
    through a buffer of 300 (the first 300 now only statistics) give the parameters of the EM on all
    600 rows on the dims every row observes (well-separated places: the responsibilities frozen at
    absorption are the final ones); on the dims half the rows miss, the completions frozen under the
    first fit's parameters leave a small difference."""
    X, _ = places(5, K=3, n=200)
    Xh = X.copy()
    Xh[::2, 4:] = np.nan
    rng = np.random.default_rng(0)
    Xh = Xh[rng.permutation(len(Xh))]
    full = DynamicEM(random_state=0, buffer_size=600).fit(Xh)
    half = DynamicEM(random_state=0, buffer_size=300).fit(Xh[:300])
    half.partial_fit(Xh[300:])
    assert full.n_states_ == half.n_states_ == 3
    assert half.past_occupancy_.sum() == pytest.approx(300)
    order = [int(np.argmin(np.linalg.norm(half.means_ - m, axis=1))) for m in full.means_]
    obs = slice(0, 4)
    np.testing.assert_allclose(half.means_[order][:, obs], full.means_[:, obs], atol=1e-5)
    # (the diagonals differ by reg_covar x each estimator's own feature scale, ~1e-4)
    np.testing.assert_allclose(
        half.covariances_[order][:, obs, obs], full.covariances_[:, obs, obs], atol=3e-4
    )
    np.testing.assert_allclose(half.weights_[order], full.weights_, atol=1e-6)
    np.testing.assert_allclose(half.means_[order], full.means_, atol=0.1)
    forgetful = DynamicEM(random_state=0, buffer_size=300, keep_statistics=False).fit(Xh[:300])
    forgetful.partial_fit(Xh[300:])
    gap = np.abs(forgetful.means_[order][:, obs] - full.means_[:, obs]).max()
    assert gap > 100 * np.abs(half.means_[order][:, obs] - full.means_[:, obs]).max()


def test_partial_fit_ids_stable_and_never_reused():
    X, _ = six_separated(2)
    em = DynamicEM(random_state=0, buffer_size=600, keep_statistics=False).fit(X)
    ids0 = em.state_ids_.copy()
    em.partial_fit(X[:300])
    np.testing.assert_array_equal(em.state_ids_, ids0)
    em.state_ids_  # noqa: B018
    seen = set(ids0.tolist())
    # remove two places from the stream: their states go; any new state gets an id never used before
    keep = np.linalg.norm(X - em.means_[0], axis=1) > 3
    for _ in range(6):
        em.partial_fit(X[keep][:300])
    now = set(em.state_ids_.tolist())
    assert ids0[0] not in now
    assert all(i in seen or i > max(seen) for i in now)


# ---- missing-data EM numerics -----------------------------------------------------------------------


def test_missing_data_em_recovers_a_gaussian():
    rng = np.random.default_rng(0)
    C = 2 * np.array([[1, 0.8, 0.5, 0.2], [0.8, 1, 0.6, 0.3], [0.5, 0.6, 1, 0.7], [0.2, 0.3, 0.7, 1.0]])
    mu = np.array([1.0, 2.0, 3.0, 4.0])
    X = rng.multivariate_normal(mu, C, 8000)
    X[::2, 3] = np.nan
    X[1::2, 0] = np.nan
    data = PatternData(X)
    w, m, R = np.ones(1), np.zeros((1, 4)), np.eye(4)[None]
    for _ in range(100):
        es = e_step(data, w, m, R)
        w, m, R, _ = m_step(data, es.resp, m, R, es.cond, np.zeros(4))
    np.testing.assert_allclose(m[0], mu, atol=0.06)
    # pairs observed together are estimated directly; dims 0 and 3 only through the conditional model
    np.testing.assert_allclose(R[0][1:3, 1:3], C[1:3, 1:3], atol=0.1)
    np.testing.assert_allclose(R[0][0, 0], C[0, 0], atol=0.1)
    np.testing.assert_allclose(R[0][3, 3], C[3, 3], atol=0.1)


def test_e_step_matches_scipy_and_marginals():
    rng = np.random.default_rng(1)
    means = rng.normal(size=(3, 3))
    covs = np.stack([(lambda A: A @ A.T + 0.3 * np.eye(3))(rng.normal(size=(3, 3))) for _ in range(3)])
    weights = np.array([0.2, 0.3, 0.5])
    X = rng.normal(size=(50, 3))
    X[:10, 2] = np.nan
    es = e_step(PatternData(X), weights, means, covs)
    for i in (0, 20):
        o = ~np.isnan(X[i])
        ref = np.log(
            sum(
                weights[j] * multivariate_normal(means[j][o], covs[j][np.ix_(o, o)]).pdf(X[i][o])
                for j in range(3)
            )
        )
        assert es.log_norm[i] == pytest.approx(ref, rel=1e-9)
    np.testing.assert_allclose(es.resp.sum(axis=1), 1.0)


def test_matches_sklearn_em_iteration_on_complete_data():
    X, _ = six_separated(3)
    gm = GaussianMixture(3, covariance_type="full", reg_covar=0.0, max_iter=1, random_state=0).fit(X)
    w, m, R = gm.weights_, gm.means_, gm.covariances_
    es = e_step(PatternData(X), w, m, R)
    w2, m2, R2, _ = m_step(PatternData(X), es.resp, m, R, es.cond, np.zeros(2))
    _, log_resp = gm._e_step(X)
    gm._m_step(X, log_resp)
    np.testing.assert_allclose(m2, gm.means_, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(R2, gm.covariances_, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(w2, gm.weights_, rtol=1e-10)


# ---- errors --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        np.array([[0.0, np.inf], [1.0, 2.0]]),
        np.array([[np.nan, np.nan], [1.0, 2.0]]),
        np.array([[0.0, np.nan], [1.0, np.nan]]),
        np.empty((0, 2)),
        np.array([1.0, 2.0, 3.0]),
        [["a", "b"]],
    ],
)
def test_fit_refuses_bad_input(bad):
    with pytest.raises(EMInputError) as exc:
        DynamicEM(random_state=0).fit(bad)
    assert isinstance(exc.value, CoopsimError) and isinstance(exc.value, ValueError)
    assert str(exc.value)


def test_fitted_model_refuses_wrong_dimensions_and_inf():
    X, _ = six_separated(0)
    em = DynamicEM(random_state=0).fit(X)
    with pytest.raises(EMInputError, match="features"):
        em.predict(np.zeros((3, 3)))
    with pytest.raises(EMInputError, match="features"):
        em.partial_fit(np.zeros((3, 5)))
    with pytest.raises(EMInputError, match="inf"):
        em.score_samples(np.array([[0.0, -np.inf]]))
    with pytest.raises(EMInputError, match="empty"):
        em.partial_fit(np.empty((0, 2)))
    means = em.means_.copy()
    with pytest.raises(EMInputError):
        em.partial_fit(np.array([[np.nan, np.nan]]))
    np.testing.assert_array_equal(em.means_, means)  # a refused batch changes nothing
    assert np.all(np.isfinite(em.score_samples(np.array([[0.0, np.nan]]))))


def test_unfitted_and_bad_params():
    with pytest.raises(NotFittedError):
        DynamicEM().predict(np.zeros((2, 2)))
    with pytest.raises(ValueError):
        DynamicEM(H_min=0.5).fit(np.zeros((5, 2)) + np.arange(5)[:, None])
    with pytest.raises(ValueError):
        DynamicEM(init_methods=("bogus",)).fit(np.random.default_rng(0).normal(size=(20, 2)))


def test_unstandardised_and_constant_features_are_handled():
    X, y = six_separated(4)
    Xs = np.column_stack([X[:, 0] * 1e4, X[:, 1] * 1e-3, np.full(len(X), 7.0)])
    em = DynamicEM(random_state=4).fit(Xs)
    assert np.all(np.isfinite(em.means_)) and np.all(np.isfinite(em.score_samples(Xs)))
    assert adjusted_rand_score(y, em.predict(Xs)) >= 0.9


# ---- scikit-learn conventions, determinism, maps ------------------------------------------------------


def test_sklearn_clone_and_determinism():
    X, _ = six_separated(5)
    em = DynamicEM(random_state=7, max_states=9)
    c = clone(em)
    assert c.get_params() == em.get_params()
    a = em.fit(X)
    b = c.fit(X)
    np.testing.assert_array_equal(a.means_, b.means_)
    np.testing.assert_array_equal(a.predict(X), b.predict(X))
    P = a.predict_proba(X)
    assert P.shape == (len(X), a.n_states_)
    np.testing.assert_allclose(P.sum(axis=1), 1.0)


def test_to_map_and_from_map_round_trip():
    from coopsim.topo.map import TopologicalMap

    X, _ = six_separated(6)
    em = DynamicEM(random_state=0).fit(X)
    m = em.to_map(["f.a", "f.b"])
    assert isinstance(m, TopologicalMap)
    assert m.state_ids == em.state_ids_.tolist()
    np.testing.assert_allclose(
        m.log_emission(X),
        e_step(PatternData(X), np.ones(em.n_states_) / em.n_states_, em.means_, em.covariances_).log_prob
        - np.log(1 / em.n_states_),
        rtol=1e-9,
    )
    sid = m.state_ids[0]
    m.annotate(sid, victim=True)
    em2 = DynamicEM.from_map(m, random_state=1, buffer_size=900)
    np.testing.assert_allclose(em2.means_, em.means_)
    np.testing.assert_array_equal(em2.state_ids_, em.state_ids_)
    em2.partial_fit(X)
    m2 = em2.to_map(["f.a", "f.b"], base_map=m)
    assert m2.state(sid).annotations == {"victim": True}
    assert m2.state_ids == em2.state_ids_.tolist()
    np.testing.assert_allclose(m2.priors(), em2.weights_)
    with pytest.raises(EMInputError):
        em.to_map(["only-one"])


# ---- entropy test (5.16) and the initialisations of 5.2.3 --------------------------------------------


def three_clusters(seed: int = 0, n: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    mus = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0]])
    y = np.repeat(np.arange(3), n)
    return mus[y] + rng.normal(size=(3 * n, 2)), y, mus


def map_with(means: np.ndarray, var: float = 1.0):
    from coopsim.topo.map import TopologicalMap

    m = TopologicalMap(["f.a", "f.b"])
    for mu in means:
        m.add_state(np.asarray(mu, float), (var * np.eye(2))[None])
    return m


def test_entropy_test_prunes_empty_and_ambiguous_states_that_raw_h_cannot_tell_apart():
    X, _, mus = three_clusters()
    # states: the three places, a duplicate of place 0 (ambiguous) and one far from every observation
    m = map_with(np.vstack([mus, mus[0] + 0.05, [40.0, -40.0]]))
    em = DynamicEM.from_map(m, random_state=0, partial_max_add_attempts=0, partial_max_iter=3)
    ids = em.state_ids_.copy()
    em.partial_fit(X)
    first = em.tests_[0]
    occ, h = first["occupancy"], first["h"]
    H = h * occ  # the thesis's H_j = sum_i w_ij log w_ij (5.16)
    # raw H_j: ~0 for the empty state AND for the states owning their places; the duplicate is very negative
    assert abs(H[4]) < 1e-6 and np.all(np.abs(H[1:3]) < 0.05 * occ[1:3])
    assert occ[4] < 1e-6 and np.all(occ[1:3] > 250)
    assert first["empty"] == [4]
    assert set(first["ambiguous"]) <= {0, 3} and first["ambiguous"]
    assert h[first["ambiguous"]].max() < em.H_min < h[1:3].min()
    removed = {ev[1]: ev[2] for ev in em.events_ if ev[0] == "remove"}
    assert removed[int(ids[4])] == "empty"
    assert sorted(removed) == sorted([int(ids[4]), int(ids[0]) if int(ids[0]) in removed else int(ids[3])])
    assert em.n_states_ == 3
    assert sorted(np.round(em.means_[np.argsort(em.means_[:, 0] + 2 * em.means_[:, 1])]).tolist()) == sorted(
        np.round(mus).tolist()
    )


def _seed_context(means: np.ndarray, X: np.ndarray, seed: int = 0):
    """An estimator warm-started on ``means`` with its E-step on X, in its internal units."""
    em = DynamicEM.from_map(map_with(means), random_state=seed)
    em._params_to_z()
    data = PatternData(em._z(X))
    es = e_step(data, em.weights_, em.means_, em.covariances_)
    return em, data, es


def test_residual_init_seeds_where_the_map_explains_nothing():
    X, _, mus = three_clusters()
    em, data, es = _seed_context(mus[:2], X)  # place 3 has no state
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(20):
        mu, R = em._new_state("residual", data, es, rng)
        x = mu * em._scale + em._loc
        hits += np.linalg.norm(x - mus[2]) < 4
        assert np.all(np.linalg.eigvalsh(R) > 0)
    assert hits >= 16


def test_combination_init_is_5_17_average_of_states():
    X, _, mus = three_clusters()
    em, data, es = _seed_context(mus, X)
    rng = np.random.default_rng(3)
    for _ in range(10):
        mu, R = em._new_state("combination", data, es, rng)
        # N = 3 -> N_sel = 2: the mean and covariance of two of the states
        pairs = [(a, b) for a in range(3) for b in range(a + 1, 3)]
        ok = [
            np.allclose(mu, em.means_[[a, b]].mean(axis=0))
            and np.allclose(R, em.covariances_[[a, b]].mean(axis=0))
            for a, b in pairs
        ]
        assert any(ok)


def test_uniform_init_inside_observed_range():
    X, _, mus = three_clusters()
    em, data, es = _seed_context(mus, X)
    em.partial_fit(X)  # the observed range now comes from the data
    em._params_to_z()
    rng = np.random.default_rng(0)
    seeds = np.array([em._new_state("uniform", data, es, rng)[0] for _ in range(200)])
    assert np.all(seeds >= em._lo - 1e-12) and np.all(seeds <= em._hi + 1e-12)
    assert np.all(seeds.max(axis=0) - seeds.min(axis=0) > 0.8 * (em._hi - em._lo))


def test_split_init_seeds_on_one_place_of_a_state_spanning_three():
    X, _, mus = three_clusters()
    wide = np.cov(X.T)
    from coopsim.topo.map import TopologicalMap

    m = TopologicalMap(["f.a", "f.b"])
    m.add_state(X.mean(axis=0), wide[None])
    m.add_state(np.array([30.0, 30.0]), np.eye(2)[None])  # a normal, far state: never the one split
    em = DynamicEM.from_map(m, random_state=0)
    em._params_to_z()
    data = PatternData(em._z(X))
    es = e_step(data, em.weights_, em.means_, em.covariances_)
    rng = np.random.default_rng(0)
    for _ in range(5):
        mu, _ = em._new_state("split", data, es, rng)
        x = mu * em._scale + em._loc
        assert np.min(np.linalg.norm(mus - x, axis=1)) < 1.0


@pytest.mark.parametrize("method", ["residual", "split", "uniform"])
def test_each_init_method_alone_grows_the_map(method):
    X, y = six_separated(1)
    em = DynamicEM(random_state=1, init_methods=(method,), max_add_attempts=8).fit(X)
    assert em.n_states_ >= 5
    assert adjusted_rand_score(y, em.predict(X)) >= 0.8


def test_stream_memory_is_bounded():
    rng = np.random.default_rng(0)
    em = DynamicEM(random_state=0, buffer_size=300, history_size=50, partial_max_iter=3)
    for _ in range(30):
        em.partial_fit(rng.normal(size=(100, 3)) + rng.integers(2, size=(100, 1)) * 6)
    assert em._buffer().shape == (300, 3)
    assert len(em.n_states_history_) == 50
    assert em.n_seen_ == 3000


def test_map_emissions_of_heterogeneous_rows_match_the_estimator():
    X, _ = places(3, K=3, n=100)
    Xh = X.copy()
    Xh[::2, 4:] = np.nan
    Xh[1::2, :2] = np.nan
    em = DynamicEM(random_state=0).fit(Xh)
    m = em.to_map([f"f.{i}" for i in range(6)])
    ours = em.predict_proba(Xh)
    log_b = m.log_emission(Xh) + np.log(em.weights_)
    post = np.exp(log_b - log_b.max(axis=1, keepdims=True))
    np.testing.assert_allclose(post / post.sum(axis=1, keepdims=True), ours, atol=1e-9)
    np.testing.assert_allclose(np.log(np.exp(log_b).sum(axis=1)), em.score_samples(Xh), rtol=1e-9)


def test_coincident_observations_without_regularisation_give_a_finite_map():
    rng = np.random.default_rng(0)
    X = np.vstack([rng.normal(size=(200, 2)), np.full((200, 2), 5.0)])  # one place is a single point
    em = DynamicEM(random_state=0, reg_covar=0.0).fit(X)
    assert em.n_states_ == 2
    assert all(np.linalg.eigvalsh(R).min() > 0 for R in em.covariances_)
    assert np.all(np.isfinite(em.score_samples(X)))
    assert em.to_map(["f.a", "f.b"]).n_states == 2


def test_n_init_keeps_the_lowest_bic_run_and_is_deterministic():
    X, y = places(4, K=5, n=120)
    Xh = X.copy()
    Xh[::2, 4:] = np.nan
    Xh[1::2, :2] = np.nan
    one = DynamicEM(random_state=3).fit(Xh)
    assert one.lower_bound_ == pytest.approx(one.score(Xh), rel=1e-9)
    three = DynamicEM(random_state=3, n_init=3).fit(Xh)
    again = DynamicEM(random_state=3, n_init=3).fit(Xh)
    np.testing.assert_array_equal(three.means_, again.means_)
    assert three._bic(len(Xh)) <= one._bic(len(Xh)) + 1e-6  # the first run is one of the three
    assert three.state_ids_.tolist() == list(range(three.n_states_))  # ids of the kept run, none wasted


def test_partial_max_work_bounds_the_iterations_per_call():
    """partial_max_work caps a partial_fit's EM iterations at work / (buffer rows x states), at least
    L + 1, over all its stages (no addition is tried once it is spent); without it the same call runs
    more. Warm-started, the capped fit goes on at the next calls toward the uncapped one."""
    X, _ = places(4, K=4, n=150)
    n = X.shape[0]
    rng = np.random.default_rng(2)
    shifted = X[: n // 2] + rng.normal(scale=0.6, size=(n // 2, X.shape[1]))  # moves the states
    runs = {}
    for capped in (False, True):
        em = DynamicEM(random_state=0, buffer_size=n).fit(X)
        if capped:
            em.partial_max_work = 5 * n * em.n_states_  # 5 iterations at this size
        em.partial_fit(shifted)
        runs[capped] = em
    free, cap = runs[False], runs[True]
    assert cap.n_iter_ <= max(cap.L + 1, cap.partial_max_work // (n * cap.n_states_)) == 5
    assert free.n_iter_ > 2 * cap.n_iter_
    assert not [e for e in cap.events_ if e[0] == "add"]
    gap0 = abs(cap.lower_bound_ - free.lower_bound_)
    for _ in range(10):
        cap.partial_fit(shifted[:5])
        free.partial_fit(shifted[:5])
    assert abs(cap.lower_bound_ - free.lower_bound_) < max(0.5 * gap0, 1e-3)
    with pytest.raises(ValueError, match="partial_max_work"):
        DynamicEM(partial_max_work=0).fit(X)


# ---- the structure search with missing data (docs/mapping.md, "The BIC price with missing data") -----


def _informed(X: np.ndarray, resp: np.ndarray) -> list[float]:
    from coopsim.topo.em_core import EStepResult

    data = PatternData(X)
    n, N = resp.shape
    es = EStepResult(np.zeros((n, N)), np.zeros(n), resp, [])
    return [DynamicEM()._informed_parameters(es, data, j) for j in range(N)]


def test_bic_price_counts_the_parameters_a_states_rows_inform():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(6, 5))
    assert _informed(X, np.ones((6, 1))) == [5 + 15 + 1]  # complete data: D + D(D+1)/2 + 1
    X[:3, 3:] = np.nan  # kind A observes dims 0, 1, 2
    X[3:, :2] = np.nan  # kind B observes dims 2, 3, 4 (dim 2 is shared)
    resp = np.zeros((6, 3))
    resp[:3, 0] = 1.0  # a state of kind A's rows only
    resp[:, 1] = 0.5  # a state of both kinds' rows (no row observes dims 0 and 3 together)
    resp[:3, 2], resp[3:, 2] = 1.0, 0.01  # kind A's rows and a trace of kind B's (< 5 % of n_j)
    a_only = 3 + 6 + 1
    both = 5 + (6 + 6 - 1) + 1  # the two blocks' pairs, the shared (2, 2) once; no cross pairs
    assert _informed(X, resp) == [a_only, both, a_only]


def test_missing_aware_search_keeps_more_states_on_mission_rows():
    """On the rows a default earthquake mission stored (ATRV-Jr and blimp blocks meet only in the
    ground surface; tests/data/earthquake_seed2_rows.npz, ``coopsim.experiments.map_rows dump``), the
    missing-data-aware structure search keeps more states than the full-price ablation, which charges
    a single-kind state for the other kind's dims, and its partition is no less pure (the figures:
    docs/results/missing_aware_rows.json, docs/mapping.md "The BIC price with missing data")."""
    from pathlib import Path

    from coopsim.experiments.map_rows import fit_scores

    with np.load(Path(__file__).parent / "data" / "earthquake_seed2_rows.npz") as f:
        data = {k: f[k] for k in f.files}
    aware = [fit_scores(data, True, s) for s in (0, 1, 2)]
    full = [fit_scores(data, False, s) for s in (0, 1, 2)]
    assert sum(a["states"] for a in aware) >= sum(f["states"] for f in full) + 6, (aware, full)
    purity = [np.mean([r["purity_pooled"] for r in rs]) for rs in (aware, full)]
    assert purity[0] >= purity[1] - 0.02, (aware, full)


# ---- grouping rows by missingness pattern --------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_unique_rows_is_numpys_unique_axis0(seed):
    """em_core.unique_rows (bit-packed rows) gives np.unique(axis=0)'s rows, order and inverse exactly:
    few patterns over many rows (the EM's case), random masks, widths across byte boundaries, one row."""
    from coopsim.topo.em_core import unique_rows

    rng = np.random.default_rng(seed)
    for d in (1, 7, 8, 9, 16, 17, 60):
        for n in (1, 2, 50, 1500):
            few = (rng.random((5, d)) < 0.5)[rng.integers(0, 5, n)]
            for m in (few, rng.random((n, d)) < 0.3, np.ones((n, d), bool), np.zeros((n, d), bool)):
                want_u, want_i = np.unique(m, axis=0, return_inverse=True)
                got_u, got_i = unique_rows(m)
                assert got_u.dtype == bool and np.array_equal(got_u, want_u)
                assert np.array_equal(got_i, want_i.reshape(-1)) and got_i.shape == (n,)
    with pytest.raises(ValueError, match="2-D"):
        unique_rows(np.zeros(3, bool))


# ---- the per-view structure search (docs/mapping.md, "Per-view structure search") ----------------------


def _two_kinds(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`places` seen by two robot kinds that share dims 2, 3 (kind 0 lacks 4, 5; kind 1 lacks
    0, 1) and co-observation rows with every dim (kind 2)."""
    X, y = places(seed)
    kind = np.arange(len(y)) % 3
    X = X.copy()
    X[kind == 0, 4:] = np.nan
    X[kind == 1, :2] = np.nan
    return X, y, kind


def test_views_are_the_kinds_dims_and_coobservation_rows_belong_to_both():
    """The views come from the missingness patterns: each kind's dims; a co-observation row (both
    blocks) is a row of every view and no view of its own; a rare pattern is no view; complete data
    is one view of all rows."""
    X, _, kind = _two_kinds(0)
    X[:5, 2] = np.nan  # 5 kind-0/1/2 rows that miss a shared dim: a pattern below view_min_share
    em = DynamicEM(view_search=True)
    em.n_features_in_ = X.shape[1]
    views = em._views(PatternData(X))
    assert [v.tolist() for v, _ in views] == [[0, 1, 2, 3], [2, 3, 4, 5]]
    rest = np.arange(5, len(kind))
    assert set(views[0][1].tolist()) == set(rest[kind[rest] != 1].tolist())
    assert set(views[1][1].tolist()) == set(rest[kind[rest] != 0].tolist())
    full = em._views(PatternData(np.nan_to_num(X)))
    assert len(full) == 1 and full[0][0].tolist() == list(range(6)) and len(full[0][1]) == len(X)


def test_view_probabilities_are_5_13_on_each_views_rows():
    """c_j^(v) = (1 - a) sum_{i in v} w_ij / t_v + a c_j on each view's own rows (a pattern of one
    view); the rows of several views (co-observation) and of none use the pooled c_j."""
    X, _, kind = _two_kinds(1)
    data = PatternData(X)
    em = DynamicEM(view_weights=True)
    em.n_features_in_ = X.shape[1]
    em._view_dims = [v for v, _ in em._views(data)]
    rng = np.random.default_rng(0)
    resp = rng.dirichlet(np.ones(4), size=len(X))
    em.weights_ = resp.mean(axis=0)
    vc = em._view_probabilities(data, resp)
    a = em.VIEW_PRIOR_SHARE
    for v, k in ((0, 0), (1, 1)):
        np.testing.assert_allclose(vc[v], (1 - a) * resp[kind == k].mean(axis=0) + a * em.weights_)
    np.testing.assert_allclose(vc[2], em.weights_)
    np.testing.assert_allclose(vc.sum(axis=1), 1.0)
    em._view_c = vc
    pw = em._pattern_weights(data)
    for p, pat in enumerate(data.patterns):
        g = {(0, 1, 2, 3): 0, (2, 3, 4, 5): 1}.get(tuple(pat.obs.tolist()), 2)
        np.testing.assert_allclose(pw[p], vc[g])


def test_view_search_on_complete_and_two_kind_rows():
    """With complete data the per-view search is the usual one (one view): six separated places are
    found; with two kinds sharing two dims (and co-observation rows) the places are found as well."""
    hits = 0
    for seed in range(3):
        X, y = six_separated(seed)
        em = DynamicEM(random_state=seed, view_search=True, view_weights=True).fit(X)
        hits += em.n_states_ == 6 and adjusted_rand_score(y, em.predict(X)) > 0.95
    assert hits >= 2
    X, y, _ = _two_kinds(0)
    em = DynamicEM(random_state=0, view_search=True, view_weights=True).fit(X)
    assert adjusted_rand_score(y, em.predict(X)) >= 0.85


def test_view_options_refuse_bad_values():
    X = np.random.default_rng(0).normal(size=(20, 2))
    with pytest.raises(ValueError, match="view_search"):
        DynamicEM(view_search="yes").fit(X)
    with pytest.raises(ValueError, match="view_weights"):
        DynamicEM(view_weights=1).fit(X)
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="view_min_share"):
            DynamicEM(view_min_share=bad).fit(X)
    from coopsim.server.server import ServerConfig

    for field in ("em_view_search", "em_view_weights"):
        with pytest.raises(CoopsimError, match=field):
            ServerConfig(**{field: 1})


@pytest.mark.slow
def test_view_search_keeps_more_states_and_purer_maps_on_mission_rows():
    """On one earthquake mission's stored rows (tests/data/earthquake_seed2_rows.npz; the ATRV-Jr's and
    the blimp's blocks meet only in the ground surface), the per-view search with per-view state
    probabilities (``view_search`` + ``view_weights``) keeps more states than the default EM, and its
    pooled and blimp partitions are purer, the ATRV-Jr's no less pure (random states 0-2, as the
    missing-aware test; the figures: docs/results/view_search_rows.json, docs/mapping.md "Per-view
    structure search")."""
    from pathlib import Path

    from coopsim.experiments.map_rows import fit_scores

    with np.load(Path(__file__).parent / "data" / "earthquake_seed2_rows.npz") as f:
        data = {k: f[k] for k in f.files}
    view = [fit_scores(data, False, s, view_search=True, view_weights=True) for s in (0, 1, 2)]
    base = [fit_scores(data, False, s) for s in (0, 1, 2)]
    assert sum(a["states"] for a in view) >= sum(b["states"] for b in base) + 15, (view, base)

    def mean(rs: list, key: str) -> float:
        return float(np.mean([r[key] for r in rs]))

    assert mean(view, "purity_pooled") >= mean(base, "purity_pooled") + 0.04, (view, base)
    assert mean(view, "purity_blimp") >= mean(base, "purity_blimp") + 0.08, (view, base)
    assert mean(view, "purity_atrv_jr") >= mean(base, "purity_atrv_jr") - 0.02, (view, base)
