"""best_sequence (DP) vs the enumeration oracle, variable horizon, and the per-robot Navigator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsim.topo import (
    Links,
    NavigationError,
    Navigator,
    NavigatorConfig,
    TopologicalMap,
    best_sequence,
    best_sequence_bruteforce,
    best_sequence_log,
    best_sequence_variable,
)


def score(A, w, states):
    return math.prod(A[a, b] * w[b] for a, b in zip(states[:-1], states[1:], strict=True))


def random_case(rng, N, block=0.4):
    A = rng.random((N, N)) * (rng.random((N, N)) > block)
    A[np.arange(N), np.arange(N)] += 0.01
    A /= A.sum(1, keepdims=True)
    w = rng.random(N)
    return A, w


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 6), st.integers(1, 5))
def test_dp_equals_enumeration(seed, N, horizon) -> None:
    rng = np.random.default_rng(seed)
    A, w = random_case(rng, N)
    start, goal = int(rng.integers(N)), int(rng.integers(N))
    s_dp, p_dp = best_sequence(A, w, start, goal, horizon)
    s_bf, p_bf = best_sequence_bruteforce(A, w, start, goal, horizon)
    assert p_dp == pytest.approx(p_bf, rel=1e-12, abs=1e-300)
    if p_bf > 0:
        assert len(s_dp) == horizon + 1 and s_dp[0] == start and s_dp[-1] == goal
        assert score(A, w, s_dp) == pytest.approx(p_dp, rel=1e-12)
        assert score(A, w, s_bf) == pytest.approx(p_bf, rel=1e-12)
    else:
        assert s_dp == [] and s_bf == []
    _, lp = best_sequence_log(A, w, start, goal, horizon)
    assert (lp == -math.inf) if p_bf == 0 else lp == pytest.approx(math.log(p_bf), abs=1e-9)


def test_dp_equals_enumeration_n8_delta6() -> None:
    rng = np.random.default_rng(7)
    A, w = random_case(rng, 8)
    s_dp, p_dp = best_sequence(A, w, 0, 5, 6)
    s_bf, p_bf = best_sequence_bruteforce(A, w, 0, 5, 6)
    assert p_dp == pytest.approx(p_bf, rel=1e-12) and p_dp > 0
    assert score(A, w, s_dp) == pytest.approx(p_bf, rel=1e-12)


def test_variable_horizon_is_best_over_horizons() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        A, w = random_case(rng, 5)
        s, p = best_sequence_variable(A, w, 0, 4, 4)
        best = max(best_sequence_bruteforce(A, w, 0, 4, d)[1] for d in range(1, 5))
        assert p == pytest.approx(best, rel=1e-12)
        if p > 0:
            assert s[0] == 0 and s[-1] == 4 and len(s) <= 5
            assert score(A, w, s) == pytest.approx(p, rel=1e-12)


def test_weights_steer_away_from_ambiguous_states() -> None:
    # 0 -> {1, 2} -> 3 with equal transitions; state 1 is poorly recognisable
    A = np.array([[0.2, 0.4, 0.4, 0.0], [0.0, 0.5, 0.0, 0.5], [0.0, 0.0, 0.5, 0.5], [0, 0, 0, 1.0]])
    s, _ = best_sequence(A, [1.0, 0.3, 0.9, 1.0], 0, 3, 2)
    assert s == [0, 2, 3]
    s, _ = best_sequence(A, [1.0, 0.9, 0.3, 1.0], 0, 3, 2)
    assert s == [0, 1, 3]


def test_bad_input() -> None:
    A = np.eye(3)
    with pytest.raises(NavigationError):
        best_sequence(A, np.ones(3), 0, 3, 2)
    with pytest.raises(NavigationError):
        best_sequence(A, np.ones(3), 0, 1, 0)
    with pytest.raises(NavigationError):
        best_sequence(A, np.ones(2), 0, 1, 2)


def grid_map():
    """3x3 grid of places; ground robot blocked between the centre (4) and its right neighbour (5)."""
    m = TopologicalMap(["x", "y"])
    for r in range(3):
        for c in range(3):
            m.add_state([c * 3.0, r * 3.0], np.eye(2) * 0.3)
    N = 9
    A = np.zeros((N, N))
    theta = np.full((N, N), np.nan)
    for i in range(N):
        r, c = divmod(i, 3)
        for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < 3 and 0 <= cc < 3:
                j = rr * 3 + cc
                A[i, j] = 1.0
                theta[i, j] = math.atan2(dr, dc)
        A[i, i] = 2.0
    air = A / A.sum(1, keepdims=True)
    ground = A.copy()
    ground[4, 5] = ground[5, 4] = 0.0
    ground /= ground.sum(1, keepdims=True)
    # expected counts: the transitions each robot made (the navigator plans over these only)
    air_counts = np.where(A > 0, 5.0, 0.0)
    ground_counts = np.where(ground > 0, 5.0, 0.0)
    m.set_links("blimp_0", Links(air, theta, np.ones((N, N)), air_counts))
    m.set_links("kind:atrv_jr", Links(ground, theta, np.ones((N, N)), ground_counts))
    return m


def test_navigator_per_robot_links_and_replanning() -> None:
    m = grid_map()
    air = Navigator(m, "blimp_0", config=NavigatorConfig(Delta=2))
    ground = Navigator(m, "atrvjr_0", kind="atrv_jr", config=NavigatorConfig(Delta=4))
    air.set_goal(5)
    ground.set_goal(5)
    cmd = air.step(3)
    assert cmd.sequence == [3, 4, 5] and cmd.next_state == 4 and cmd.replanned
    assert cmd.theta_d == pytest.approx(0.0)  # east
    gcmd = ground.step(3)
    assert (4, 5) not in set(zip(gcmd.sequence[:-1], gcmd.sequence[1:], strict=True))  # blocked for ground
    assert gcmd.sequence[0] == 3 and gcmd.sequence[-1] == 5
    # stays on the sequence: truncated, no re-plan
    cmd = air.step(4)
    assert not cmd.replanned and cmd.sequence == [4, 5] and cmd.next_state == 5
    # leaves the sequence: re-plan from the new state
    cmd = air.step(7)
    assert cmd.replanned and cmd.sequence[0] == 7 and cmd.sequence[-1] == 5
    assert air.step(5).reached


def test_navigator_variable_delta_prefers_short() -> None:
    m = grid_map()
    nav = Navigator(m, "blimp_0", config=NavigatorConfig(L=6))
    nav.set_goal(2)
    cmd = nav.step(0)
    assert cmd.sequence == [0, 1, 2]
    assert cmd.n_states == 3 and cmd.unexperienced == 0
    # a fixed Delta = 6 fills the 2-hop plan with waits (a_ii) or a detour; the robot follows the
    # collapsed sequence, every state once
    fixed = Navigator(m, "blimp_0", config=NavigatorConfig(Delta=6))
    fixed.set_goal(2)
    raw, _ = best_sequence(fixed.planning_A(), m.recognisability(), 0, 2, 6)
    assert len(raw) == 7
    seq = fixed.step(0).sequence
    assert seq[0] == 0 and seq[-1] == 2 and len(seq) == len(set(seq)) <= 7
    with pytest.raises(NavigationError):
        nav.set_goal(99)


def test_navigator_replans_on_map_update() -> None:
    m = grid_map()
    nav = Navigator(m, "blimp_0", config=NavigatorConfig(Delta=2))
    nav.set_goal(5)
    nav.step(3)
    m.annotate(0, victim=True)
    assert nav.step(4).replanned
