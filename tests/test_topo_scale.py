"""Issue 14: compiled small-map recursions, sparse steps for big maps, pruned recognisability,
incremental add_state - each compared with the dense / numpy / hmmlearn reference."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from hmmlearn import _hmmc
from scipy import sparse

from coopsim.topo import (
    Links,
    Localizer,
    LocalizerConfig,
    Navigator,
    NavigatorConfig,
    TopologicalMap,
    _kernels,
    best_sequence_log,
    best_sequence_variable,
    forward_backward,
    forward_filter,
    initial_transition_matrix,
    viterbi,
)
from coopsim.topo import localization as loc
from coopsim.topo import navigation as nav


def _random_hmm(rng: np.random.Generator, N: int, T: int, spread: float, blocked: float = 0.3):
    A = rng.random((N, N))
    A[rng.random((N, N)) < blocked] = 0.0
    np.fill_diagonal(A, 1.0)
    A /= A.sum(axis=1, keepdims=True)
    pi = rng.random(N)
    pi /= pi.sum()
    return rng.normal(0.0, spread, (T, N)), A, pi


@pytest.fixture
def numpy_path(monkeypatch):
    """Run the block with the pure-numpy recursions (as on a platform without numba)."""

    def use() -> None:
        monkeypatch.setattr(_kernels, "AVAILABLE", False)

    return use


@pytest.mark.parametrize("spread", [1.0, 30.0, 400.0])
def test_kernels_equal_numpy_path(spread, monkeypatch):
    assert _kernels.AVAILABLE
    log_b, A, pi = _random_hmm(np.random.default_rng(1), 10, 300, spread)
    g, ll = forward_backward(log_b, A, pi)
    f = forward_filter(log_b, A, pi)
    path, lp = viterbi(log_b, A, pi)
    monkeypatch.setattr(_kernels, "AVAILABLE", False)
    g0, ll0 = forward_backward(log_b, A, pi)
    f0 = forward_filter(log_b, A, pi)
    path0, lp0 = viterbi(log_b, A, pi)
    assert np.abs(g - g0).max() < 1e-12 and abs(ll - ll0) < 1e-9 * abs(ll0)
    assert np.abs(f - f0).max() < 1e-12
    assert np.array_equal(path, path0) and lp == pytest.approx(lp0, rel=1e-12)


def test_forward_backward_equals_hmmlearn_both_implementations():
    log_b, A, pi = _random_hmm(np.random.default_rng(2), 10, 2000, 3.0)
    g, ll = forward_backward(log_b, A, pi)
    ll_s, fwd, scale = _hmmc.forward_scaling(pi, A, np.exp(log_b))
    bwd = _hmmc.backward_scaling(pi, A, np.exp(log_b), scale)
    post_s = fwd * bwd
    post_s /= post_s.sum(axis=1, keepdims=True)
    ll_l, lf = _hmmc.forward_log(pi, A, log_b)
    lbw = _hmmc.backward_log(pi, A, log_b)
    post_l = np.exp(lf + lbw - (lf + lbw).max(axis=1, keepdims=True))
    post_l /= post_l.sum(axis=1, keepdims=True)
    assert np.abs(g - post_s).max() < 1e-9 and abs(ll - ll_s) < 1e-9 * abs(ll)
    assert np.abs(g - post_l).max() < 1e-9 and abs(ll - ll_l) < 1e-9 * abs(ll)


def test_exact_where_hmmlearn_scaling_returns_nan():
    """Emissions ~1000 apart: hmmlearn's scaling recursion underflows to NaN; ours stays equal to the
    log-space reference (hmmlearn's log implementation), through the exact fall-back."""
    log_b, A, pi = _random_hmm(np.random.default_rng(3), 10, 400, 400.0)
    with np.errstate(all="ignore"):
        _, fwd, _ = _hmmc.forward_scaling(pi, A, np.exp(log_b))
    assert np.isnan(fwd).any()
    assert not _kernels.forward_backward_scaled(log_b, A, pi)[2]  # the linear pass declines
    g, ll = forward_backward(log_b, A, pi)
    ll_l, lf = _hmmc.forward_log(pi, A, log_b)
    lbw = _hmmc.backward_log(pi, A, log_b)
    x = lf + lbw
    post_l = np.exp(x - x.max(axis=1, keepdims=True))
    post_l /= post_l.sum(axis=1, keepdims=True)
    assert np.all(np.isfinite(g)) and np.abs(g - post_l).max() < 1e-9
    assert ll == pytest.approx(ll_l, rel=1e-9)


def test_impossible_sequence_still_rejected():
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    log_b = np.array([[0.0, -np.inf], [-np.inf, 0.0]])
    with pytest.raises(loc.LocalizationError):
        forward_backward(log_b, A, np.array([0.5, 0.5]))
    with pytest.raises(loc.LocalizationError):
        viterbi(log_b, A, np.array([0.5, 0.5]))


def test_pure_numpy_path_without_numba():
    code = (
        "import numpy as np\n"
        "from coopsim.topo import _kernels, forward_backward\n"
        "assert not _kernels.AVAILABLE\n"
        "g, ll = forward_backward(np.zeros((5, 3)), np.full((3, 3), 1 / 3), np.full(3, 1 / 3))\n"
        "assert np.allclose(g, 1 / 3) and abs(ll) < 1e-12\n"
    )
    env = {**os.environ, "COOPSIM_NO_NUMBA": "1"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)


# ------------------------------------------------------------------------------------------- sparse


def _sparse_A(rng: np.random.Generator, N: int, density: float) -> np.ndarray:
    A = rng.random((N, N)) * (rng.random((N, N)) < density)
    np.fill_diagonal(A, 0.3)
    A[7, :] = 0.0
    A[7, 9] = 1e-200  # a nearly blocked row
    return A / A.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("scale", [1.0, 50.0, 3000.0])
def test_sparse_steps_equal_dense(compiled, scale, monkeypatch):
    monkeypatch.setattr(_kernels, "AVAILABLE", compiled)
    rng = np.random.default_rng(4)
    A = _sparse_A(rng, 400, 0.02)
    S = loc.SparseTransitions(A)
    logA = loc._log(A)
    x = rng.normal(0.0, scale, 400)
    x[3] = -np.inf
    for dense, sp in ((loc._predict(x, A, logA), S.predict(x)), (loc._back(x, A, logA), S.back(x))):
        fin = np.isfinite(dense)
        assert np.array_equal(fin, np.isfinite(sp))
        assert np.abs(dense[fin] - sp[fin]).max() <= 1e-12 * max(1.0, np.abs(dense[fin]).max())


def _map_with_links(rng: np.random.Generator, N: int, D: int = 3) -> TopologicalMap:
    m = TopologicalMap([f"f{k}" for k in range(D)])
    for k in range(N):
        m.add_state(np.array([k % 20, k // 20, 0.0])[:D] * 2.0 + rng.normal(0, 0.2, D), 0.5 * np.eye(D))
    counts = np.zeros((N, N))
    for k in range(N):
        for j in (k - 1, k + 1, k - 20, k + 20):
            if 0 <= j < N:
                counts[k, j] = rng.uniform(0.5, 3.0)
        counts[k, k] = 2.0
    A = counts / counts.sum(axis=1, keepdims=True)
    theta = np.where(counts > 0, rng.uniform(-3, 3, (N, N)), np.nan)
    np.fill_diagonal(theta, np.nan)
    links = Links(A=A, theta=theta, theta_count=np.where(np.isfinite(theta), 2.0, 0.0), counts=counts)
    m.set_links("atrvjr_0", links)
    m.set_links("kind:atrv_jr", links)
    return m


def test_localizer_sparse_equals_dense(monkeypatch):
    rng = np.random.default_rng(5)
    m = _map_with_links(rng, 300)
    X = m.state_means()[[0, 1, 2, 22, 42, 43, 44, 64, 65, 66, 86, 87]] + rng.normal(0, 0.3, (12, 3))
    cfg = LocalizerConfig(T=5)
    runs = {}
    for label, min_n in (("sparse", 256), ("dense", 10**9)):
        monkeypatch.setattr(loc, "SPARSE_MIN_N", min_n)
        L = Localizer(m, "atrvjr_0", "atrv_jr", cfg)
        assert (L._sparse is not None) == (label == "sparse")
        rows = [L.update(x).posterior for x in X]
        runs[label] = (rows, L.window_posteriors(), L.viterbi())
    for a, b in zip(runs["sparse"][0], runs["dense"][0], strict=True):
        assert max(abs(a[k] - b[k]) for k in a) < 1e-9
    assert np.abs(runs["sparse"][1] - runs["dense"][1]).max() < 1e-9
    assert runs["sparse"][2][0] == runs["dense"][2][0]


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="the fused step is a numba kernel")
@pytest.mark.parametrize("beta", [1.0, 0.4])
def test_fused_online_step_equals_general_step(beta):
    """The compiled online step (emission + sparse predict + normalisation) gives the general path's
    log alpha rows, emissions, entropy, argmax and outside distance; a NaN dimension (another
    missingness pattern), a far-off observation and window restarts included."""
    rng = np.random.default_rng(11)
    m = _map_with_links(rng, 300)
    X = m.state_means()[[0, 1, 2, 22, 42, 43, 44, 64, 65, 66, 86, 87, 88, 108]] + rng.normal(0, 0.3, (14, 3))
    X[4, 2] = np.nan
    X[9] = [500.0, -300.0, 40.0]  # far from every state: |log b| in the thousands, outside the map
    cfg = LocalizerConfig(T=4, emission_scale=beta)
    runs = {}
    for fused in (True, False):
        L = Localizer(m, "atrvjr_0", "atrv_jr", cfg)
        assert L._fused
        L._fused = fused
        ests = [L.update(x) for x in X]
        runs[fused] = (ests, [r.copy() for r in L._la], [r.copy() for r in L._lb])
    for a, b in zip(runs[True][0], runs[False][0], strict=True):
        assert a.state_id == b.state_id and a.outside == b.outside and a.ambiguous == b.ambiguous
        assert abs(a.entropy - b.entropy) < 1e-12
        pa, pb = a.posterior.array(), b.posterior.array()
        assert np.abs(pa - pb).max() < 1e-14 and abs(pa.sum() - 1) < 1e-12
    assert any(e.outside for e in runs[True][0])
    for ra, rb in zip(runs[True][1] + runs[True][2], runs[False][1] + runs[False][2], strict=True):
        fin = np.isfinite(rb)
        assert np.array_equal(fin, np.isfinite(ra))
        assert np.abs(ra[fin] - rb[fin]).max() <= 1e-12 * max(1.0, np.abs(rb[fin]).max())


def test_posterior_view_reads_like_a_dict():
    rng = np.random.default_rng(2)
    m = _map_with_links(rng, 300)
    est = Localizer(m, "atrvjr_0", "atrv_jr", LocalizerConfig(T=4)).update(m.state_means()[7])
    post = est.posterior
    d = dict(post)
    assert list(post) == m.state_ids and len(post) == 300 and post == d
    assert m.state_ids[7] in post and -1 not in post and post.get(-1) is None
    assert est.state_id == max(d, key=d.get) and abs(sum(post.values()) - 1) < 1e-12
    assert isinstance(post[m.state_ids[3]], float)
    with pytest.raises(KeyError):
        post[10**9]


def test_sparse_dp_equals_dense():
    rng = np.random.default_rng(6)
    for N in (30, 300):
        A = _sparse_A(rng, N, 0.05)
        w = rng.random(N)
        for start, goal in ((0, N - 1), (3, 7)):
            for H in (1, 3, 8):
                for fn in (best_sequence_log, best_sequence_variable):
                    seq, v = fn(A, w, start, goal, H)
                    seq_s, v_s = fn(sparse.csr_matrix(A), w, start, goal, H)
                    assert seq == seq_s
                    assert v == pytest.approx(v_s, rel=1e-12) or v == v_s


def test_navigator_sparse_plans_equal_dense(monkeypatch):
    rng = np.random.default_rng(7)
    m = _map_with_links(rng, 300)
    ids = m.state_ids
    pairs = [(ids[0], ids[45]), (ids[10], ids[133]), (ids[250], ids[5])]
    plans = {}
    for label, min_n in (("sparse", 256), ("dense", 10**9)):
        monkeypatch.setattr(nav, "SPARSE_MIN_N", min_n)
        n = Navigator(m, "atrvjr_0", "atrv_jr", NavigatorConfig(L=12))
        out = [n.plan(a, b) for a, b in pairs]
        n.mark_failed(ids[0], ids[1])
        out.append(n.plan(ids[0], ids[45]))
        assert isinstance(n._planning(n._model()), sparse.csr_matrix) == (label == "sparse")
        plans[label] = out
    for (s, p), (s0, p0) in zip(plans["sparse"], plans["dense"], strict=True):
        assert s == s0 and p == pytest.approx(p0, rel=1e-12)
    assert len(plans["sparse"][0][0]) > 2 and ids[1] not in plans["sparse"][-1][0][:2]


# ---------------------------------------------------------------------------------- recognisability


def test_recognisability_pruned_equals_dense_and_is_cached():
    rng = np.random.default_rng(8)
    D = 4
    m = TopologicalMap([f"f{k}" for k in range(D)])
    for k in range(320):
        Q = rng.normal(size=(D, D)) * 0.4
        R = Q @ Q.T + 0.3 * np.eye(D)
        if k % 9 == 0:
            m.add_state(rng.uniform(-8, 8, (2, D)), np.stack([R, 2 * R]), weights=[0.4, 0.6])
        else:
            m.add_state(rng.uniform(-8, 8, D), R)
    p = rng.random(m.n_states)
    p[5] = 0.0
    m.set_priors(p / p.sum())
    dense = m.recognisability_dense()
    pruned = m._recognisability_pruned()
    assert np.abs(dense - pruned).max() < 1e-12 and dense[5] == 0.0 == pruned[5]
    r = m.recognisability()
    assert np.array_equal(r, pruned)
    r[:] = -1.0  # the caller's copy
    assert np.array_equal(m.recognisability(), pruned)
    m.update_state(m.state_ids[1], means=np.zeros(D))
    assert not np.array_equal(m.recognisability(), pruned)  # a new version recomputes


# ----------------------------------------------------------------------------------------- add_state


def test_add_state_incremental_links_equal_full_prior():
    """Links grown by add_state (running distance sums) equal the previous definition: the new row and
    column of the (3.4) matrix of all states, old rows renormalised - through removals too."""
    rng = np.random.default_rng(9)
    m = TopologicalMap(["a", "b", "c"])
    for _ in range(4):
        m.add_state(rng.normal(size=3), np.eye(3))
    m.set_links("r", Links.from_A(initial_transition_matrix(m.state_means())))
    for k in range(40):
        old = m.links["r"].A.copy()
        m.add_state(rng.normal(size=3) * (1 + k % 4), np.eye(3))
        A0 = initial_transition_matrix(m.state_means(), m.init_links.c)
        n = old.shape[0]
        ref = np.zeros((n + 1, n + 1))
        ref[:n, :n] = old
        ref[:n, n] = A0[:n, n]
        ref[n] = A0[n]
        ref /= ref.sum(axis=1, keepdims=True)
        assert np.abs(m.links["r"].A - ref).max() < 1e-12
        if k in (10, 25):
            m.remove_state(m.state_ids[2])


def test_add_state_after_removal_without_links_then_with_links():
    """Stale running sums (a removal, then adds without links) are rebuilt when links need them."""
    rng = np.random.default_rng(10)
    m = TopologicalMap(["a", "b"])
    for _ in range(6):
        m.add_state(rng.normal(size=2), np.eye(2))
    m.remove_state(m.state_ids[1])
    m.add_state(rng.normal(size=2), np.eye(2))
    m.set_links("r", Links.from_A(initial_transition_matrix(m.state_means())))
    old = m.links["r"].A.copy()
    m.add_state(rng.normal(size=2) * 3, np.eye(2))
    A0 = initial_transition_matrix(m.state_means(), m.init_links.c)
    n = old.shape[0]
    col = np.append(A0[:n, n], 0.0)
    ref = np.vstack([np.hstack([old, col[:n, None]]), A0[n][None]])
    ref /= ref.sum(axis=1, keepdims=True)
    assert np.abs(m.links["r"].A - ref).max() < 1e-12


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("mixture", [False, True])
def test_recognisability_pruned_paths_equal_dense(compiled, mixture, monkeypatch):
    """One-component states take the unordered-pairs search (centres = the tree's points), a map with a
    mixture state the grouped search; compiled and numpy sums; priors with a zero, a few broad states
    (radii over two bands), two states at the same mean (distance 0 between different states)."""
    monkeypatch.setattr(_kernels, "AVAILABLE", compiled)
    rng = np.random.default_rng(11)
    D = 5
    m = TopologicalMap([f"f{k}" for k in range(D)])
    for k in range(300):
        Q = rng.normal(size=(D, D)) * 0.5
        R = Q @ Q.T + (0.2 + 2.0 * (k % 7 == 0)) * np.eye(D)  # a few broad states: radii over 2 bands
        m.add_state(rng.uniform(-10, 10, D), R)
    m.add_state(m.state(m.state_ids[3]).means[0], np.eye(D))  # same mean as state 3
    if mixture:
        m.add_state(rng.uniform(-10, 10, (2, D)), np.stack([np.eye(D), 3 * np.eye(D)]), weights=[0.3, 0.7])
    p = rng.random(m.n_states)
    p[7] = 0.0
    m.set_priors(p / p.sum())
    dense = m.recognisability_dense()
    pruned = m._recognisability_pruned()
    assert np.abs(dense - pruned).max() < 1e-12 and pruned[7] == 0.0
    assert 0.0 < pruned[3] < 0.9  # the twin states share their mean: neither is recognisable alone


def test_lambda_max_bound_is_an_upper_bound_within_its_slack():
    from coopsim.topo.map import lambda_max_bound

    rng = np.random.default_rng(12)
    for d in (1, 2, 8, 30):
        Q = rng.normal(size=(200, d, d))
        R = np.einsum("nij,nkj->nik", Q, Q) + 1e-3 * np.eye(d)
        R[0] = np.eye(d)  # all eigenvalues equal: the worst case of the bound
        lam = np.linalg.eigvalsh(R)[:, -1]
        b = lambda_max_bound(R)
        assert np.all(b >= lam) and np.all(b <= 1.1 * lam * (1 + 1e-8))


def test_recognisability_cache_survives_annotations_and_links_not_state_changes():
    rng = np.random.default_rng(13)
    m = TopologicalMap(["a", "b"])
    for _ in range(300):
        m.add_state(rng.uniform(-20, 20, 2), np.eye(2))
    r0 = m.recognisability()
    hit = m._cache[b"recognisability"]
    v = m.version
    m.annotate(m.state_ids[0], victim=True)
    m.set_links("atrvjr_0", Links.from_A(np.eye(m.n_states)))
    assert m.version == v + 2 and m._cache.get(b"recognisability") is hit  # kept, not recomputed
    m.update_state(m.state_ids[0], means=m.state(m.state_ids[1]).means[0])
    r1 = m.recognisability()
    assert m._cache.get(b"recognisability") is not hit and r1[0] < r0[0]
    m.set_priors(np.r_[0.0, np.ones(m.n_states - 1)])
    assert m.recognisability()[0] == 0.0
