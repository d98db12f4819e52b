"""forward_filter / forward_backward / viterbi vs hmmlearn, properties, and the online Localizer."""

from __future__ import annotations

import numpy as np
import pytest
from hmmlearn.base import BaseHMM
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsim.topo import (
    LocalizationError,
    Localizer,
    LocalizerConfig,
    TopologicalMap,
    forward_backward,
    forward_filter,
    viterbi,
    window_from_tau,
)


class RawLogHMM(BaseHMM):
    """hmmlearn HMM fed with precomputed log-emissions (rows of X are the log b_t)."""

    def _compute_log_likelihood(self, X):
        return X

    def _init(self, X, lengths=None):  # pragma: no cover - never fitted
        pass

    def _check(self):
        pass


def hmmlearn_ref(log_b, A, pi):
    h = RawLogHMM(n_components=A.shape[0], implementation="log")
    h.startprob_ = pi
    h.transmat_ = A
    ll, post = h.score_samples(log_b)
    vlp, path = h.decode(log_b, algorithm="viterbi")
    return post, ll, path, vlp


def random_model(rng, N, T, block=0.3, extreme=False):
    A = rng.random((N, N)) * (rng.random((N, N)) > block)
    A[np.arange(N), np.arange(N)] += 0.05  # every row can stay: some path always exists
    A /= A.sum(1, keepdims=True)
    pi = rng.random(N)
    pi[rng.random(N) < 0.3] = 0
    pi[0] += 0.1
    pi /= pi.sum()
    scale = 1000.0 if extreme else 5.0
    log_b = rng.normal(size=(T, N)) * scale
    return log_b, A, pi


@pytest.mark.parametrize("seed", range(8))
def test_equal_to_hmmlearn(seed) -> None:
    rng = np.random.default_rng(seed)
    N = int(rng.integers(2, 12))
    T = int(rng.integers(1, 200))
    log_b, A, pi = random_model(rng, N, T, extreme=seed % 2 == 1)
    post_ref, ll_ref, path_ref, vlp_ref = hmmlearn_ref(log_b, A, pi)
    gamma, ll = forward_backward(log_b, A, pi)
    assert np.max(np.abs(gamma - post_ref)) < 1e-8
    assert ll == pytest.approx(ll_ref, rel=1e-10, abs=1e-8)
    path, vlp = viterbi(log_b, A, pi)
    assert vlp == pytest.approx(vlp_ref, rel=1e-10, abs=1e-8)
    # the path achieves its log-prob
    lA = np.log(np.where(A > 0, A, 1e-300))
    score = (
        np.log(pi[path[0]])
        + log_b[0, path[0]]
        + sum(lA[path[t - 1], path[t]] + log_b[t, path[t]] for t in range(1, T))
    )
    assert score == pytest.approx(vlp, rel=1e-10, abs=1e-8)
    # filtered = normalised alpha: last filtered row equals last smoothed row
    alpha = forward_filter(log_b, A, pi)
    assert np.max(np.abs(alpha[-1] - gamma[-1])) < 1e-8


def test_filter_against_hmmlearn_prefixes() -> None:
    rng = np.random.default_rng(42)
    log_b, A, pi = random_model(rng, 6, 30, extreme=True)
    alpha = forward_filter(log_b, A, pi)
    for t in (0, 5, 17, 29):
        post_ref, *_ = hmmlearn_ref(log_b[: t + 1], A, pi)
        assert np.max(np.abs(alpha[t] - post_ref[-1])) < 1e-8


def test_long_and_extreme_stable() -> None:
    rng = np.random.default_rng(0)
    N, T = 4, 100_000
    A = np.full((N, N), 0.1) + np.eye(N) * 0.6
    log_b = rng.normal(size=(T, N)) * 1000.0
    gamma, ll = forward_backward(log_b, A, np.full(N, 0.25))
    assert np.all(np.isfinite(gamma)) and np.isfinite(ll)
    assert np.allclose(gamma.sum(1), 1.0)
    # with emissions this extreme the posterior follows the per-step argmax where it is clear-cut
    top2 = np.sort(log_b, axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 20
    assert clear.mean() > 0.9
    assert np.array_equal(gamma.argmax(1)[clear], log_b.argmax(1)[clear])


def test_blocked_transition_respected() -> None:
    # state 2 strongly preferred by emissions at t=1 but unreachable from state 0
    A = np.array([[0.5, 0.5, 0.0], [0.3, 0.4, 0.3], [0.0, 0.5, 0.5]])
    log_b = np.array([[0.0, -900.0, -900.0], [-50.0, -40.0, 0.0], [0.0, 0.0, 0.0]])
    gamma, _ = forward_backward(log_b, A, np.array([1.0, 0.0, 0.0]))
    assert gamma[1, 2] == 0.0 and gamma[1, 1] == pytest.approx(1.0, abs=1e-4)
    path, _ = viterbi(log_b, A, np.array([1.0, 0.0, 0.0]))
    assert list(path[:2]) == [0, 1]


def test_bad_input_rejected() -> None:
    A = np.eye(2)
    with pytest.raises(LocalizationError):
        forward_backward(np.zeros((3, 3)), A, [0.5, 0.5])
    with pytest.raises(LocalizationError):
        forward_backward(np.zeros((3, 2)), [[0.5, 0.6], [0.5, 0.5]], [0.5, 0.5])
    with pytest.raises(LocalizationError):
        forward_backward(np.full((3, 2), np.nan), A, [0.5, 0.5])
    with pytest.raises(LocalizationError):
        forward_filter(np.zeros((3, 2)), A, [0.7, 0.7])
    with pytest.raises(LocalizationError, match="impossible"):
        forward_backward(np.array([[0.0, -np.inf], [-np.inf, 0.0]]), A, [1.0, 0.0])


@st.composite
def models(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    N = draw(st.integers(1, 7))
    T = draw(st.integers(1, 40))
    rng = np.random.default_rng(seed)
    log_b, A, pi = random_model(rng, N, T, extreme=draw(st.booleans()))
    return rng, log_b, A, pi


@settings(max_examples=40, deadline=None)
@given(models())
def test_properties(model) -> None:
    rng, log_b, A, pi = model
    gamma, ll = forward_backward(log_b, A, pi)
    assert np.allclose(gamma.sum(1), 1.0, atol=1e-12)
    assert np.allclose(forward_filter(log_b, A, pi).sum(1), 1.0, atol=1e-12)
    # a constant added to one row of log_b changes no posterior
    t = int(rng.integers(log_b.shape[0]))
    shifted = log_b.copy()
    shifted[t] += float(rng.normal() * 300)
    g2, ll2 = forward_backward(shifted, A, pi)
    assert np.max(np.abs(g2 - gamma)) < 1e-9
    assert ll2 - ll == pytest.approx(shifted[t, 0] - log_b[t, 0], rel=1e-9, abs=1e-6)
    # permuting the states permutes the result
    perm = rng.permutation(A.shape[0])
    gp, llp = forward_backward(log_b[:, perm], A[np.ix_(perm, perm)], pi[perm])
    assert np.max(np.abs(gp - gamma[:, perm])) < 1e-9
    assert llp == pytest.approx(ll, rel=1e-9, abs=1e-6)
    _, v1 = viterbi(log_b, A, pi)
    _, v2 = viterbi(log_b[:, perm], A[np.ix_(perm, perm)], pi[perm])
    assert v1 == pytest.approx(v2, rel=1e-12, abs=1e-9)


# ---- window length ---------------------------------------------------------------------------------


def test_window_from_tau() -> None:
    A = np.full((3, 3), 1 / 3)
    T, tau = window_from_tau(A, np.array([0.5, 0.5, 0.5]), epsilon=0.01, T_min=1)
    assert tau == pytest.approx(0.5)
    assert T == 7  # 0.5^7 = 0.0078 <= 0.01 < 0.5^6
    T, _ = window_from_tau(A, np.array([0.9, 0.9, 0.9]), epsilon=0.1, T_min=1)
    assert T == 22  # 0.9^22 = 0.098
    assert window_from_tau(A, np.ones(3), T_max=30)[0] == 30


# ---- online localizer --------------------------------------------------------------------------------


def line_map(n=5, sep=2.0):
    m = TopologicalMap(["x", "y"])
    for i in range(n):
        m.add_state([i * sep, 0.0], np.eye(2) * 0.5)
    A = np.zeros((n, n))
    for i in range(n):
        A[i, i] = 0.8
        if i + 1 < n:
            A[i, i + 1] = 0.2
        else:
            A[i, i] = 1.0
    from coopsim.topo import Links

    m.set_links("atrvjr_0", Links.from_A(A))
    return m


def walk(m, rng, steps_per_state=8, noise=1.0):
    xs, truth = [], []
    for k, sid in enumerate(m.state_ids):
        for _ in range(steps_per_state):
            xs.append(m.state(sid).means[0] + rng.normal(size=2) * noise)
            truth.append(k)
    return np.array(xs), np.array(truth)


def test_window_covering_sequence_equals_full_smoother() -> None:
    rng = np.random.default_rng(3)
    m = line_map()
    X, _ = walk(m, rng)
    loc = Localizer(m, "atrvjr_0", config=LocalizerConfig(T=len(X)))
    for x in X:
        loc.update(x)
    lb = m.log_emission(X)
    A = m.get_links("atrvjr_0").A
    pi = np.full(m.n_states, 1 / m.n_states)
    gamma, _ = forward_backward(lb, A, pi)
    assert np.max(np.abs(loc.window_posteriors() - gamma)) < 1e-10
    assert np.max(np.abs(loc.filtered() - forward_filter(lb, A, pi)[-1])) < 1e-10
    path, lp = loc.viterbi()
    ref_path, ref_lp = viterbi(lb, A, pi)
    assert path == [m.state_ids[k] for k in ref_path] and lp == pytest.approx(ref_lp)
    t, post = loc.smoothed(lag=5)
    assert t == len(X) - 6 and np.allclose(post, gamma[t])


def test_normalised_windows_filter_like_full_filter() -> None:
    rng = np.random.default_rng(4)
    m = line_map()
    X, truth = walk(m, rng, noise=1.5)
    lb = m.log_emission(X)
    A = m.get_links("atrvjr_0").A
    alpha = forward_filter(lb, A, np.full(m.n_states, 1 / m.n_states))
    loc = Localizer(m, "atrvjr_0", config=LocalizerConfig(T=7, normalise=True))
    loc_raw = Localizer(m, "atrvjr_0", config=LocalizerConfig(T=7, normalise=False))
    diffs_raw = []
    for t, x in enumerate(X):
        est = loc.update(x)
        loc_raw.update(x)
        assert np.max(np.abs(loc.filtered() - alpha[t])) < 1e-10
        assert abs(sum(est.posterior.values()) - 1) < 1e-12
        diffs_raw.append(np.max(np.abs(loc_raw.filtered() - alpha[t])))
    assert max(diffs_raw) > 1e-3  # restarting windows really loses information
    assert loc.window_start == 35 and loc.T == 7


def test_localizer_survives_map_update() -> None:
    rng = np.random.default_rng(5)
    m = line_map()
    X, truth = walk(m, rng, noise=0.7)
    loc = Localizer(m, "atrvjr_0", config=LocalizerConfig(T=6))
    for x in X[:20]:
        est = loc.update(x)
    before = est.state_id
    # add a far state and remove a state the robot is not in
    new_id = m.add_state([100.0, 100.0], np.eye(2))
    m.remove_state(m.state_ids[-2])
    est = loc.update(X[20])
    assert set(est.posterior) == set(m.state_ids)
    assert new_id in est.posterior and est.posterior[new_id] < 1e-6
    assert est.state_id in (before, m.state_ids[m.state_ids.index(before) + 1])
    assert abs(sum(est.posterior.values()) - 1) < 1e-12
    assert loc.t == 20  # not reset


def test_lost_and_outside_signals() -> None:
    m = line_map(n=4, sep=0.05)  # four indistinguishable states
    loc = Localizer(m, "atrvjr_0", config=LocalizerConfig(T=5))
    est = loc.update([0.07, 0.0])
    assert est.ambiguous and est.lost and not est.outside
    m2 = line_map(n=4, sep=5.0)
    loc2 = Localizer(m2, "atrvjr_0")
    est = loc2.update([5.0, 0.1])
    assert not est.lost and est.state_id == m2.state_ids[1]
    est = loc2.update([5.0, 40.0])
    assert est.outside and est.lost
    est = loc2.update([np.nan, np.nan])  # nothing observed: not outside
    assert not est.outside


def test_unknown_start_is_uniform_and_T_from_tau() -> None:
    m = line_map()
    loc = Localizer(m, "atrvjr_0")
    assert np.allclose(loc.filtered(), 1 / m.n_states)
    assert loc.config.T_min <= loc.T <= loc.config.T_max
    T, _ = window_from_tau(m.get_links("atrvjr_0").A, m.recognisability())
    assert loc.T == T


def test_localizer_adopts_new_map_object_and_survives_losing_its_state() -> None:
    rng = np.random.default_rng(6)
    m = line_map()
    X, _ = walk(m, rng, noise=0.5)
    loc = Localizer(m, "atrvjr_0", config=LocalizerConfig(T=6))
    for x in X[:12]:  # robot in the second state (id 1)
        est = loc.update(x)
    assert est.state_id == 1
    # the server sends a new map object: one state more, same ids otherwise
    m2 = m.copy()
    new_id = m2.add_state([2.0, 3.0], np.eye(2) * 0.5)
    loc.on_map_update(m2)
    assert loc.state_ids == m2.state_ids and new_id in loc.state_ids
    assert np.isclose(loc.filtered().sum(), 1.0)
    assert loc.filtered()[loc.state_ids.index(1)] > 0.5  # the belief carried over by id
    # then the state the robot is in disappears: the belief moves to the states that explain x
    m2.remove_state(1)
    est = loc.update(X[12])
    assert 1 not in est.posterior and abs(sum(est.posterior.values()) - 1) < 1e-12
    assert est.state_id in (0, 2, new_id) and loc.t == 12


def test_tempered_emission_is_the_posterior_to_the_power_beta() -> None:
    """emission_scale β: one filter step from a uniform start gives p_i ∝ b_i^β; β = 1 is the thesis's
    filter; β outside (0, 1] is refused."""
    import numpy as np

    from coopsim.topo import Localizer, LocalizerConfig, TopologicalMap
    from coopsim.topo.localization import LocalizationError

    m = TopologicalMap(["a"])
    m.add_state(np.array([0.0]), np.eye(1) * 0.1)
    m.add_state(np.array([1.0]), np.eye(1) * 0.1)
    x = np.array([0.7])
    b = np.exp(m.log_emission(x[None, :])[0])
    for beta in (1.0, 0.2):
        post = Localizer(m, "r", None, LocalizerConfig(emission_scale=beta)).update(x).posterior
        want = b**beta / (b**beta).sum()
        np.testing.assert_allclose([post[0], post[1]], want, rtol=1e-9)
    for bad in (0.0, 1.5, -1.0):
        with pytest.raises(LocalizationError):
            LocalizerConfig(emission_scale=bad)
