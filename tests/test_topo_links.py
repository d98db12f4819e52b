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
