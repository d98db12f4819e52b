"""Plans over experienced transitions (DESIGN 5 "Navigation", issue 11.2): the mask, multi-hop plans,
"unreachable for this robot", the frontier, failed transitions and the plan statistics."""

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
    best_sequence_variable,
    collapse,
    experienced_mask,
    initial_transition_matrix,
    planning_matrix,
)
from coopsim.topo import navigation as navmod
from coopsim.topo.links import transition_matrix

GROUND, AIR = "atrv_jr", "blimp"


def line_map(n: int, spacing: float = 3.0) -> TopologicalMap:
    m = TopologicalMap(["x", "y"])
    for k in range(n):
        m.add_state([k * spacing, 0.0], np.eye(2) * 0.3)
    return m


def learned_links(m: TopologicalMap, counts: np.ndarray, kappa: float = 10.0) -> Links:
    """Links as link learning makes them: (3.4) as a Dirichlet prior of kappa pseudo-counts per row."""
    A0 = initial_transition_matrix(m.state_means(), m.init_links.c)
    A = transition_matrix(counts, A0, kappa)
    mu = m.state_means()
    d = mu[None, :, :] - mu[:, None, :]
    theta = np.where(counts > 0, np.arctan2(d[..., 1], d[..., 0]), np.nan)
    np.fill_diagonal(theta, np.nan)
    tc = np.where(np.isfinite(theta), counts, 0.0)
    return Links(A, theta, tc, counts.copy())


def chain_counts(n: int, pairs, self_count: float = 90.0, hop: float = 5.0) -> np.ndarray:
    c = np.zeros((n, n))
    np.fill_diagonal(c, self_count)
    for a, b in pairs:
        c[a, b] = c[b, a] = hop
    return c


def links_of(m: TopologicalMap, key: str, counts: np.ndarray) -> Links:
    L = learned_links(m, counts)
    m.set_links(key, L)
    return L


def transitions(seq):
    return list(zip(seq[:-1], seq[1:], strict=True))


# ---- (a) multi-hop over the chain of real links -----------------------------------------------------


def test_chain_plan_is_multi_hop_not_a_prior_teleport() -> None:
    m = line_map(5)
    L = links_of(m, f"kind:{GROUND}", chain_counts(5, [(0, 1), (1, 2), (2, 3), (3, 4)]))
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8))
    # the case discriminates: on the raw learned A the (3.4) prior's 0 -> 4 beats the chain
    raw, _ = best_sequence_variable(L.A, m.recognisability(), 0, 4, 8)
    assert raw == [0, 4]
    nav.set_goal(4)
    cmd = nav.step(0)
    assert cmd.sequence == [0, 1, 2, 3, 4]
    assert cmd.next_state == 1 and cmd.n_states == 5 and cmd.unexperienced == 0
    assert not cmd.unreachable and cmd.replanned and cmd.prob > 0
    assert cmd.theta_d == pytest.approx(0.0) and cmd.theta_count == pytest.approx(5.0)  # east
    # following it: truncated, no re-plan; then back toward 0 the same way
    cmd = nav.step(2)
    assert cmd.sequence == [2, 3, 4] and not cmd.replanned and cmd.n_states == 3
    nav.set_goal(0)
    assert nav.step(4).sequence == [4, 3, 2, 1, 0]


def test_unexperienced_statistic_catches_a_planner_on_the_raw_A(monkeypatch) -> None:
    """The plan statistic comes from the counts, not from the mask: a planner that used the raw A
    (the old behaviour) would show the teleport as one unexperienced transition."""
    m = line_map(5)
    links_of(m, f"kind:{GROUND}", chain_counts(5, [(0, 1), (1, 2), (2, 3), (3, 4)]))
    monkeypatch.setattr(navmod, "planning_matrix", lambda A, mask: np.asarray(A, dtype=float))
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8))
    nav.set_goal(4)
    cmd = nav.step(0)
    assert cmd.sequence == [0, 4] and cmd.unexperienced == 1 and cmd.n_states == 2


def test_pool_and_own_counts_decide_and_min_count_is_the_floor() -> None:
    m = line_map(4)
    pool = chain_counts(4, [(0, 1), (1, 2)])
    own = chain_counts(4, [(2, 3)], hop=0.7)  # the robot's newest transition, not pooled yet
    links_of(m, f"kind:{GROUND}", pool)
    links_of(m, "atrvjr_0", own)
    mask = experienced_mask(m, "atrvjr_0", GROUND, 0.5)
    want = (np.maximum(pool, own) >= 0.5) | np.eye(4, dtype=bool)
    assert np.array_equal(mask, want)
    assert mask[2, 3] and not experienced_mask(m, "atrvjr_0", GROUND, 1.0)[2, 3]
    # a second ATRV-Jr with no links of its own plans on its kind's pool
    other = Navigator(m, "atrvjr_1", GROUND, NavigatorConfig(L=6))
    other.set_goal(2)
    assert other.step(0).sequence == [0, 1, 2]
    other.set_goal(3)
    assert other.step(0).unreachable  # 2 -> 3 is atrvjr_0's alone, and below the floor in its pool
    with pytest.raises(NavigationError, match="min_count"):
        experienced_mask(m, "atrvjr_0", GROUND, -1.0)


# ---- (b) unreachable for this robot, and the frontier ---------------------------------------------------


def two_components(with_blimp: bool) -> TopologicalMap:
    m = line_map(5)
    links_of(m, f"kind:{GROUND}", chain_counts(5, [(0, 1), (1, 2), (3, 4)]))
    if with_blimp:
        links_of(m, f"kind:{AIR}", chain_counts(5, [(0, 1), (1, 2), (2, 3), (3, 4)]))
    return m


def test_unreachable_then_frontier_toward_the_goal_over_the_blimps_links() -> None:
    m = two_components(with_blimp=True)
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8))
    nav.set_goal(4)
    cmd = nav.step(0)
    assert cmd.unreachable and cmd.next_state is None and cmd.sequence == [] and cmd.prob == 0.0
    assert cmd.n_states == 0 and not cmd.reached
    again = nav.step(0)  # same state, same map: no new DP
    assert again.unreachable and not again.replanned
    f = nav.frontier_detail(0, goal=4)
    assert f.state == 2 and f.sequence == [0, 1, 2] and f.hops == 2
    assert f.toward == 3 and f.source == "other-kind"
    assert f.theta == pytest.approx(m.links[f"kind:{AIR}"].theta[2, 3])
    assert nav.frontier(0, goal=4) == (2, [0, 1, 2])
    assert nav.plan_stats(f.sequence) == (3, 0)
    # the blimp itself reaches the goal over its own links
    air = Navigator(m, "blimp_0", AIR, NavigatorConfig(L=8))
    air.set_goal(4)
    assert air.step(0).sequence == [0, 1, 2, 3, 4]


def test_frontier_from_the_prior_neighbourhood_alone() -> None:
    m = two_components(with_blimp=False)
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8, frontier_k=2))
    nav.set_goal(4)
    assert nav.step(1).unreachable
    # (3.4) neighbourhoods of size 2: 0 -> {1, 2}, 1 -> {0, 2}, 2 -> {1, 3}: only 2 opens out of {0, 1, 2}
    f = nav.frontier_detail(1, goal=4)
    assert f.state == 2 and f.toward == 3 and f.source == "prior" and math.isnan(f.theta)
    assert f.sequence == [1, 2]
    # already at the frontier: the plan is to stay
    assert nav.frontier(2, goal=4) == (2, [2])
    # nothing opens out once every prior neighbour is reachable
    full = line_map(3)
    links_of(full, f"kind:{GROUND}", chain_counts(3, [(0, 1), (1, 2)]))
    assert Navigator(full, "atrvjr_0", GROUND, NavigatorConfig(L=4)).frontier(0) == (None, [])


def test_frontier_prefers_the_nearer_opening_without_a_goal() -> None:
    # 0-1-2-3 reachable, 4 and 5 beyond; the blimp links 1 -> 4 and 3 -> 5
    m = line_map(6)
    links_of(m, f"kind:{GROUND}", chain_counts(6, [(0, 1), (1, 2), (2, 3)]))
    links_of(m, f"kind:{AIR}", chain_counts(6, [(1, 4), (3, 5)]))
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8, frontier_k=1))
    assert nav.frontier(0) == (1, [0, 1])
    # with the goal at 5 the opening 3 -> 5 leads there directly and wins over the nearer 1 -> 4
    f = nav.frontier_detail(0, goal=5)
    assert f.state == 3 and f.toward == 5 and f.sequence == [0, 1, 2, 3]


# ---- (c) per-kind links --------------------------------------------------------------------------------


def grid(n_side: int = 3) -> tuple[TopologicalMap, list[tuple[int, int]]]:
    m = TopologicalMap(["x", "y"])
    for r in range(n_side):
        for c in range(n_side):
            m.add_state([c * 3.0, r * 3.0], np.eye(2) * 0.3)
    pairs = []
    for i in range(n_side * n_side):
        r, c = divmod(i, n_side)
        if c + 1 < n_side:
            pairs.append((i, i + 1))
        if r + 1 < n_side:
            pairs.append((i, i + n_side))
    return m, pairs


def test_link_experienced_by_the_blimp_only_is_never_used_by_the_atrv_jr() -> None:
    m, pairs = grid()
    N = m.n_states
    air = links_of(m, f"kind:{AIR}", chain_counts(N, pairs))
    ground_pairs = [p for p in pairs if p != (4, 5)]
    ground = learned_links(m, chain_counts(N, ground_pairs))
    # make the ground A as attractive as the blimp's over the debris: only the counts may forbid it
    m.set_links(f"kind:{GROUND}", Links(air.A.copy(), ground.theta, ground.theta_count, ground.counts))
    assert not experienced_mask(m, "atrvjr_0", GROUND)[4, 5]
    assert experienced_mask(m, "blimp_0", AIR)[4, 5]
    g = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=10))
    b = Navigator(m, "blimp_0", AIR, NavigatorConfig(L=10))
    b.set_goal(5)
    assert b.step(4).sequence == [4, 5]
    for start in range(N):
        for goal in range(N):
            if start == goal:
                continue
            seq, p = g.plan(start, goal)
            assert seq and p > 0, (start, goal)
            assert (4, 5) not in transitions(seq) and (5, 4) not in transitions(seq), (start, goal, seq)
            assert g.plan_stats(seq)[1] == 0
    g.set_goal(5)
    cmd = g.step(4)
    assert cmd.sequence[0] == 4 and cmd.sequence[-1] == 5 and cmd.n_states == 4 and cmd.unexperienced == 0
    # a ground robot with no experience of its kind at all: nothing is reachable, only the blimp's links
    del m.links[f"kind:{GROUND}"]
    m.version += 1
    fresh = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=10))
    fresh.set_goal(5)
    assert fresh.step(4).unreachable
    f = fresh.frontier_detail(4, goal=5)
    assert f.state == 4 and f.sequence == [4] and f.toward == 5 and f.source == "other-kind"


# ---- (d) DP == enumeration on the masked matrix ------------------------------------------------------


def random_masked_map(rng: np.random.Generator, N: int):
    m = TopologicalMap(["x", "y"])
    for _ in range(N):
        m.add_state(rng.normal(size=2) * 4.0, np.eye(2) * rng.uniform(0.5, 3.0))
    counts = rng.random((N, N)) * 2.0 * (rng.random((N, N)) > 0.4)
    L = learned_links(m, counts, kappa=float(rng.uniform(0.5, 20.0)))
    m.set_links(f"kind:{GROUND}", L)
    return m, L


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 5), st.integers(1, 4), st.booleans())
def test_dp_equals_enumeration_on_the_masked_matrix(seed, N, horizon, variable) -> None:
    rng = np.random.default_rng(seed)
    m, L = random_masked_map(rng, N)
    min_count = float(rng.uniform(0.2, 1.5))
    cfg = NavigatorConfig(L=horizon) if variable else NavigatorConfig(Delta=horizon)
    nav = Navigator(m, "atrvjr_0", GROUND, cfg)
    nav.config.min_count = min_count
    mask = experienced_mask(m, "atrvjr_0", GROUND, min_count)
    P = planning_matrix(L.A, mask)
    assert np.array_equal(nav.planning_A(), P)
    assert np.all(P[~mask] == 0) and np.allclose(P.sum(1), 1.0)
    w = np.maximum(m.recognisability(), 1e-12)
    start, goal = int(rng.integers(N)), int(rng.integers(N))
    s_dp, p_dp = best_sequence(P, w, start, goal, horizon)
    s_bf, p_bf = best_sequence_bruteforce(P, w, start, goal, horizon)
    assert p_dp == pytest.approx(p_bf, rel=1e-12, abs=1e-300)
    if start == goal:
        return
    seq, p = nav.plan(start, goal)
    hs = range(1, horizon + 1) if variable else [horizon]
    best = max(best_sequence_bruteforce(P, w, start, goal, d)[1] for d in hs)
    assert p == pytest.approx(best, rel=1e-12, abs=1e-300)
    if best > 0:
        assert seq[0] == start and seq[-1] == goal and len(seq) == len(set(seq)) <= horizon + 1
        assert all(mask[a, b] for a, b in transitions(seq))
        assert nav.plan_stats(seq) == (len(seq), 0)
        # the collapsed plan is at least as probable as the DP's full sequence
        assert math.prod(P[a, b] * w[b] for a, b in transitions(seq)) >= p * (1 - 1e-12)
    else:
        assert seq == []
        f, fseq = nav.frontier(start, goal)
        if f is not None:  # the frontier is in the start's experienced component, planned over it
            assert fseq[0] == start and fseq[-1] == f
            assert all(mask[a, b] for a, b in transitions(fseq))


def test_collapse_removes_waits_and_loops() -> None:
    assert collapse([0, 0, 1, 1, 1, 2]) == [0, 1, 2]
    assert collapse([0, 1, 2, 1, 3]) == [0, 1, 3]
    assert collapse([0, 1, 0, 2, 2, 3]) == [0, 2, 3]
    assert collapse([]) == []
    assert collapse([4]) == [4]


def test_variable_horizon_with_strong_self_loops_counts_distinct_states() -> None:
    m = line_map(4)
    links_of(m, f"kind:{GROUND}", chain_counts(4, [(0, 1), (1, 2), (2, 3)], self_count=400.0, hop=2.0))
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=12))
    assert nav.planning_A()[1, 1] > 0.9
    nav.set_goal(3)
    cmd = nav.step(0)
    assert cmd.sequence == [0, 1, 2, 3] and cmd.n_states == 4
    fixed = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(Delta=9))
    raw, _ = best_sequence(fixed.planning_A(), m.recognisability(), 0, 3, 9)
    assert len(raw) == 10 and len(set(raw)) == 4  # the DP waits in states ...
    fixed.set_goal(3)
    cmd = fixed.step(0)
    assert cmd.sequence == [0, 1, 2, 3] and cmd.n_states == 4  # ... the robot follows the distinct ones
    with pytest.raises(NavigationError):
        Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(Delta=2)).plan(0, 99)


# ---- (e) failed transitions ------------------------------------------------------------------------------


def square() -> TopologicalMap:
    """0 -> {1, 2} -> 3; the route via 1 is the better-experienced one."""
    m = TopologicalMap(["x", "y"])
    for xy in ([0.0, 0.0], [3.0, 3.0], [3.0, -3.0], [6.0, 0.0]):
        m.add_state(xy, np.eye(2) * 0.3)
    c = chain_counts(4, [(0, 2), (2, 3)], hop=3.0)
    c[0, 1] = c[1, 0] = c[1, 3] = c[3, 1] = 8.0
    links_of(m, f"kind:{GROUND}", c)
    return m


def test_mark_failed_diverts_to_the_other_route_then_expires() -> None:
    m = square()
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=6, failed_ttl_steps=5))
    nav.set_goal(3)
    assert nav.step(0).sequence == [0, 1, 3]
    nav.mark_failed(0, 1)
    cmd = nav.step(0)
    assert cmd.replanned and cmd.sequence == [0, 2, 3] and cmd.unexperienced == 0
    assert (0, 1) in nav.failed
    for _ in range(3):
        assert nav.step(0).sequence == [0, 2, 3]
    cmd = nav.step(0)  # 5 steps after the failure: lifted, re-planned on the better route
    assert (0, 1) not in nav.failed and cmd.replanned and cmd.sequence == [0, 1, 3]
    nav.mark_failed(0, 1)
    nav.mark_failed(0, 2)
    assert nav.step(0).unreachable  # no route left
    nav.clear_failed()
    assert nav.step(0).sequence == [0, 1, 3]
    with pytest.raises(NavigationError):
        nav.mark_failed(1, 1)
    with pytest.raises(NavigationError):
        nav.mark_failed(0, 42)


def test_failure_lifted_when_the_kind_makes_the_transition_after_all() -> None:
    m = square()
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=6, failed_ttl_steps=None))
    nav.set_goal(3)
    nav.mark_failed(0, 1)
    assert nav.step(0).sequence == [0, 2, 3]
    L = m.links[f"kind:{GROUND}"].copy()
    L.counts[0, 1] += 1.0  # the server's next update: the kind made 0 -> 1
    m.set_links(f"kind:{GROUND}", L)
    cmd = nav.step(0)
    assert cmd.replanned and cmd.sequence == [0, 1, 3] and not nav.failed


def test_max_steps_on_link_marks_the_stuck_transition_failed() -> None:
    m = square()
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=6, max_steps_on_link=3))
    nav.set_goal(3)
    for _ in range(3):
        cmd = nav.step(0)
        assert cmd.sequence == [0, 1, 3]
    cmd = nav.step(0)  # the 4th step still in 0 heading for 1
    assert cmd.replanned and cmd.sequence == [0, 2, 3] and (0, 1) in nav.failed
    # progress resets the counter
    assert nav.step(2).sequence == [2, 3] and nav.steps_on_link == 1


def test_config_errors_name_the_field() -> None:
    with pytest.raises(NavigationError, match="min_count"):
        NavigatorConfig(min_count=-0.1)
    with pytest.raises(NavigationError, match="max_steps_on_link"):
        NavigatorConfig(max_steps_on_link=0)
    with pytest.raises(NavigationError, match="frontier_gamma"):
        NavigatorConfig(frontier_gamma=0.0)
    with pytest.raises(NavigationError, match="L="):
        NavigatorConfig(L=0)


def test_symmetric_opens_the_way_back_and_reports_it_as_unexperienced() -> None:
    m = line_map(3)
    c = np.diag([50.0, 50.0, 50.0])
    c[0, 1] = c[1, 2] = 4.0  # driven 0 -> 1 -> 2 only
    links_of(m, f"kind:{GROUND}", c)
    one_way = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=4))
    assert one_way.plan(2, 0) == ([], 0.0) and one_way.plan(0, 2)[0] == [0, 1, 2]
    both = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=4, symmetric=True))
    both.set_goal(0)
    cmd = both.step(2)
    assert cmd.sequence == [2, 1, 0] and cmd.unexperienced == 2 and cmd.n_states == 3
    assert np.array_equal(
        experienced_mask(m, "atrvjr_0", GROUND, symmetric=True),
        experienced_mask(m, "atrvjr_0", GROUND) | experienced_mask(m, "atrvjr_0", GROUND).T,
    )


def test_a_failed_opening_moves_the_frontier_and_link_heading_matches_step() -> None:
    m = two_components(with_blimp=True)
    nav = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8))
    first = nav.frontier_detail(0, goal=4)
    assert (first.state, first.toward) == (2, 3)
    assert nav.frontier_detail(0, goal=4) == first  # cached, same answer
    nav.mark_failed(2, 3)  # the ground robot tried the blimp's link across and could not
    f = nav.frontier_detail(0, goal=4)
    assert f.state is not None and (f.state, f.toward) != (2, 3) and f.source == "prior"
    assert f.sequence[0] == 0 and f.sequence[-1] == f.state
    nav.set_goal(2)
    cmd = nav.step(0)
    assert nav.link_heading(0, 1) == (cmd.theta_d, cmd.theta_count)


# ---- the blimp's links where the ground is drivable (aerial_links, appendix A) ------------------------


def surface_line_map(surfaces) -> TopologicalMap:
    """States in a row 3 m apart whose 'surface.L' is given; dim x is the place."""
    m = TopologicalMap(["x", "surface.L"])
    for k, L in enumerate(surfaces):
        m.add_state([k * 3.0, L], np.diag([0.3, 0.2]))
    return m


def test_drivable_states_are_the_visited_ones_and_those_with_their_ground_colour() -> None:
    from coopsim.topo import drivable_states

    m = surface_line_map([50.0, 50.3, 49.8, 20.0, 50.1])  # state 3: water (a different ground colour)
    for s in (0, 1):
        m.annotate(s, visits={GROUND: 40, AIR: 10})
    m.annotate(3, visits={AIR: 30})
    assert drivable_states(m, GROUND) == {0, 1, 2, 4}
    assert drivable_states(m, GROUND, max_d2=0.01) == {0, 1}  # the colour must match closely
    assert drivable_states(m, AIR, min_rows=20) == {3}
    bare = TopologicalMap(["x"])
    for k in range(3):
        bare.add_state([k * 3.0], np.eye(1))
    bare.annotate(1, visits={GROUND: 5})
    assert drivable_states(bare, GROUND) == {1}  # no surface dims: the visited states only


def test_aerial_links_plan_over_the_blimps_transitions_between_drivable_states_only() -> None:
    """The ATRV-Jr drove 0 -> 1; the blimp flew 1 -> 2 -> 3 -> 4 and 1 -> 4 over water (state 3).
    With ``aerial_links`` and 0, 1, 2, 4 drivable the plan to 4 runs 0, 1, 4 on the blimp's link
    (its theta_ij steers, the transition counts as unexperienced); without the option, or with only
    the visited states drivable, 4 is unreachable; the water state is never planned through."""
    m = surface_line_map([50.0, 50.3, 49.8, 20.0, 50.1])
    links_of(m, f"kind:{GROUND}", chain_counts(5, [(0, 1)]))
    air = links_of(m, f"kind:{AIR}", chain_counts(5, [(1, 2), (2, 3), (3, 4), (1, 4)]))
    off = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8))
    off.set_drivable({0, 1, 2, 4})  # ignored without the option
    off.set_goal(4)
    assert off.step(0).unreachable
    on = Navigator(m, "atrvjr_0", GROUND, NavigatorConfig(L=8, aerial_links=True))
    on.set_goal(4)
    assert on.step(0).unreachable  # nothing drivable set yet
    on.set_drivable({0, 1})
    assert on.step(0).unreachable
    on.set_drivable({0, 1, 2, 4})
    cmd = on.step(0)
    assert not cmd.unreachable and cmd.sequence == [0, 1, 4]
    assert 3 not in cmd.sequence
    assert on.plan_stats(cmd.sequence) == (3, 1)
    theta, count = on.link_heading(1, 4)
    assert theta == pytest.approx(air.theta[1, 4]) and count == pytest.approx(air.theta_count[1, 4])
    with pytest.raises(NavigationError, match="aerial_links"):
        NavigatorConfig(aerial_links=1)
