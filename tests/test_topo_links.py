"""Link learning: expected transition counts vs brute force, (3.4) prior, blocked links per kind, headings."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from coopsim.topo import (
    LinkLearnerConfig,
    TopologicalMap,
    aggregate_links,
    circular_mean,
    expected_transitions,
    initial_transition_matrix,
    learn_links,
)
from coopsim.topo.links import LinkLearningError, LinkSegment, learn_stream_links, remap_links


def test_expected_transitions_match_enumeration() -> None:
    rng = np.random.default_rng(0)
    N, T = 3, 5
    A = rng.random((N, N))
    A[0, 2] = 0
    A /= A.sum(1, keepdims=True)
    pi = np.array([0.5, 0.3, 0.2])
    log_b = rng.normal(size=(T, N)) * 3
    h = rng.uniform(-math.pi, math.pi, T)
    xi, cs, sn = expected_transitions(log_b, A, pi, headings=h)
    ref = np.zeros((N, N))
    rc = np.zeros((N, N))
    rs = np.zeros((N, N))
    Z = 0.0
    for q in itertools.product(range(N), repeat=T):
        p = pi[q[0]] * math.exp(log_b[0, q[0]])
        for t in range(1, T):
            p *= A[q[t - 1], q[t]] * math.exp(log_b[t, q[t]])
        Z += p
        for t in range(T - 1):
            ref[q[t], q[t + 1]] += p
            rc[q[t], q[t + 1]] += p * math.cos(h[t])
            rs[q[t], q[t + 1]] += p * math.sin(h[t])
    assert np.allclose(xi, ref / Z, atol=1e-12)
    assert np.allclose(cs, rc / Z, atol=1e-12) and np.allclose(sn, rs / Z, atol=1e-12)
    assert xi.sum() == pytest.approx(T - 1)
    assert xi[0, 2] == 0.0


def test_circular_mean_wraps() -> None:
    assert abs(circular_mean([math.pi - 0.1, -math.pi + 0.1])) == pytest.approx(math.pi)
    assert circular_mean([0.1, 0.3], [1, 0]) == pytest.approx(0.1)
    assert math.isnan(circular_mean([]))


def corridor_map():
    """Four places on a line; the ground robot cannot pass from 1 to 2 (debris), the blimp can."""
    m = TopologicalMap(["f"])
    for k in range(4):
        m.add_state([3.0 * k], [[0.4]])
    return m


def simulate(m, rng, route, dwell=6):
    xs, hs = [], []
    for a, b in zip(route[:-1], route[1:], strict=True):
        heading = 0.0 if b > a else math.pi
        for _ in range(dwell):
            xs.append(m.state(a).means[0] + rng.normal(size=1) * 0.6)
            hs.append(heading + rng.normal() * 0.05)
    for _ in range(dwell):
        xs.append(m.state(route[-1]).means[0] + rng.normal(size=1) * 0.6)
        hs.append(float("nan"))
    return np.array(xs), np.array(hs)


def test_ground_and_air_links_differ() -> None:
    rng = np.random.default_rng(1)
    m = corridor_map()
    cfg = LinkLearnerConfig(kappa=5.0)
    ground_route = [0, 1, 0, 1, 0, 1, 0, 1, 0] * 3 + [3, 2, 3, 2, 3, 2, 3] * 3
    air_route = [0, 1, 2, 3, 2, 1, 0] * 4
    # ground: the 0/1 side and the 2/3 side are visited separately (no 1->2 crossing)
    Xg1, Hg1 = simulate(m, rng, ground_route[:27])
    Xg2, Hg2 = simulate(m, rng, ground_route[27:])
    learn_links(m, "atrvjr_0", Xg1, Hg1, kind="atrv_jr", config=cfg)
    Lg = learn_links(m, "atrvjr_0", Xg2, Hg2, kind="atrv_jr", config=cfg)
    Xa, Ha = simulate(m, rng, air_route)
    La = learn_links(m, "blimp_0", Xa, Ha, kind="blimp", config=cfg)
    A0 = initial_transition_matrix(m.state_means(), m.init_links.c)
    assert Lg.A[1, 2] < 0.05 and Lg.A[1, 2] < 0.3 * A0[1, 2]
    assert La.A[1, 2] > 0.08
    assert np.allclose(Lg.A.sum(1), 1) and np.allclose(La.A.sum(1), 1)
    # headings: east from 0 to 1, west from 1 to 0, with counts
    assert La.theta[0, 1] == pytest.approx(0.0, abs=0.1)
    assert abs(La.theta[1, 0]) == pytest.approx(math.pi, abs=0.1)
    assert La.theta_count[0, 1] > 2
    assert math.isnan(La.theta[0, 0]) and math.isnan(Lg.theta[0, 3])
    # kind aggregate
    K = aggregate_links(m, ["atrvjr_0"], "atrv_jr", config=cfg)
    assert K.A[1, 2] < 0.05 and m.get_links("atrvjr_5", kind="atrv_jr") is m.links["kind:atrv_jr"]
    assert m.links["atrvjr_0"].counts.sum() == pytest.approx(len(Xg1) - 1 + len(Xg2) - 1)


def test_prior_dominates_without_data() -> None:
    m = corridor_map()
    rng = np.random.default_rng(2)
    X, H = simulate(m, rng, [0, 0], dwell=1)
    L = learn_links(m, "blimp_0", X, None, config=LinkLearnerConfig(kappa=1e6))
    A0 = initial_transition_matrix(m.state_means(), m.init_links.c)
    assert np.allclose(L.A, A0, atol=1e-5)


def two_state_map():
    """Two places that differ only in dim 1: a row observing dim 0 alone fits both equally."""
    m = TopologicalMap(["f.a", "f.b"])
    m.add_state([0.0, 0.0], np.eye(2))
    m.add_state([0.0, 6.0], np.eye(2))
    return m


def test_ambiguous_stretch_keeps_the_robot_where_it_was_with_a_sticky_A() -> None:
    """Static posteriors 1/2 : 1/2 at every step of a stretch bracketed by rows of state 0: the
    product of independent posteriors puts 1/4 of a transition on every pair at every step, the
    forward-backward with a sticky A (learned from an earlier informative stream) almost none on the
    switching pairs."""
    m = two_state_map()
    rng = np.random.default_rng(3)
    informative = np.vstack([[0.0, 6.0 * p] + rng.normal(0, 0.3, 2) for p in [0] * 50 + [1] * 50 + [0] * 50])
    L0 = learn_links(m, "atrvjr_0", informative, config=LinkLearnerConfig(kappa=1.0, n_iter=20, tol=1e-6))
    assert L0.A[0, 0] > 0.97 and L0.A[1, 1] > 0.97
    X = np.column_stack([rng.normal(0, 0.3, 22), np.full(22, np.nan)])
    X[0, 1] = X[-1, 1] = 0.0  # the stretch starts and ends observably at state 0
    lb = m.log_emission(X)
    post = np.exp(lb - lb.max(axis=1, keepdims=True))
    post /= post.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(post[1:-1], 0.5, atol=1e-12)  # exactly ambiguous inside
    product = np.einsum("ti,tj->ij", post[:-1], post[1:])
    assert product[0, 1] + product[1, 0] > 0.25 * 2 * 18  # 1/4 per pair per inner step
    xi, _, _ = expected_transitions(lb, L0.A, np.full(2, 0.5))
    # measured 0.16 (a_01 ~ 0.013 over 21 steps, and the path must come back) against 9 for products
    assert xi[0, 1] + xi[1, 0] < 0.25 and xi.sum() == pytest.approx(21)
    before = m.links["atrvjr_0"].counts.copy()
    L1 = learn_links(m, "atrvjr_0", X, config=LinkLearnerConfig(kappa=1.0))
    added = L1.counts - before
    assert added[0, 1] + added[1, 0] < 0.25 and added[0, 0] > 20.0


def test_count_mask_sums_only_the_chosen_transitions() -> None:
    rng = np.random.default_rng(4)
    N, T = 3, 12
    A = rng.random((N, N))
    A /= A.sum(1, keepdims=True)
    log_b = rng.normal(size=(T, N)) * 2
    pi = np.full(N, 1 / N)
    h = rng.uniform(-math.pi, math.pi, T)
    mask = rng.random(T - 1) < 0.5
    full = [expected_transitions(log_b, A, pi, h, count=np.arange(T - 1) == t) for t in range(T - 1)]
    part = expected_transitions(log_b, A, pi, h, count=mask)
    for k in range(3):
        np.testing.assert_allclose(
            part[k], sum(f[k] for f, m in zip(full, mask, strict=True) if m), atol=1e-12
        )
    assert part[0].sum() == pytest.approx(mask.sum())
    with pytest.raises(LinkLearningError, match="count must have 11"):
        expected_transitions(log_b, A, pi, count=mask[:-1])


def test_stream_segments_add_to_the_robots_own_counts_never_its_kinds() -> None:
    m = corridor_map()
    rng = np.random.default_rng(5)
    X, H = simulate(m, rng, [0, 1, 2, 3])
    learn_links(m, "blimp_0", X, H, kind="blimp")
    aggregate_links(m, ["blimp_0"], "blimp")
    # a second blimp starts from its kind's A but with counts of its own only
    L = learn_stream_links(
        m, "blimp_1", [LinkSegment(X[:10], H[:10]), LinkSegment(X[10:], H[10:])], kind="blimp"
    )
    assert L.counts.sum() == pytest.approx(len(X) - 2)  # two segments: the transition between is not one
    # counting only the second half of a segment adds exactly those transitions
    mask = np.arange(len(X) - 1) >= 12
    before = m.links["blimp_1"].counts.sum()
    learn_stream_links(m, "blimp_1", [LinkSegment(X, H, count=mask)], kind="blimp")
    assert m.links["blimp_1"].counts.sum() - before == pytest.approx(mask.sum())


def test_remap_links_keeps_counts_by_state_id() -> None:
    m = corridor_map()
    rng = np.random.default_rng(6)
    X, H = simulate(m, rng, [0, 1, 2, 3, 2, 1, 0])
    L = learn_links(m, "blimp_0", X, H)
    old_ids = list(m.state_ids)
    m2 = m.copy()
    m2.remove_state(old_ids[1])
    new = m2.add_state([20.0], [[0.4]])
    R = remap_links(L, old_ids, m2, kappa=1.0)
    keep = [old_ids.index(s) for s in m2.state_ids if s != new]
    idx = [m2.state_ids.index(s) for s in m2.state_ids if s != new]
    np.testing.assert_array_equal(R.counts[np.ix_(idx, idx)], L.counts[np.ix_(keep, keep)])
    np.testing.assert_array_equal(R.theta_count[np.ix_(idx, idx)], L.theta_count[np.ix_(keep, keep)])
    k = m2.state_ids.index(new)
    assert R.counts[k].sum() == 0 and R.counts[:, k].sum() == 0 and np.isnan(R.theta[k]).all()
    R.validate(m2.n_states)
