"""The ground robot's navigation by the map (coopsim.agents.ground) on a hand-made map, no simulator.

The map is a chain of places 0 -> 1 -> 2 -> 3 the ATRV-Jr has driven (expected counts on the chain
links, headings north then east: the road to a bridge), and the victim is annotated at place 3,
straight *east* of the robot. The plan must steer by the learned link heading θ_ij (north, toward the
bridge), not by the straight bearing to the victim (east, into the river): these tests fail when the
topological heading is replaced by the bearing, and when plans may use a transition the robot's kind
never made.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from coopsim.agents.base import RobotView
from coopsim.agents.ground import PLAN_SOURCES, GroundConfig, GroundNavigation
from coopsim.agents.map_client import MapClient
from coopsim.scenario import load
from coopsim.topo import LocalizerConfig, TopologicalMap
from coopsim.topo.map import Links

NORTH, EAST = math.pi / 2, 0.0


def _chain_map(blimp_shortcut: bool = False) -> TopologicalMap:
    m = TopologicalMap(["f.a", "f.b"])
    for k in range(4):
        m.add_state(np.array([float(k), 0.0]), np.eye(2) * 0.05)
    N = 4
    counts = np.zeros((N, N))
    theta = np.full((N, N), np.nan)
    for i, h in ((0, NORTH), (1, NORTH), (2, EAST)):
        counts[i, i + 1] = counts[i + 1, i] = 4.0
        theta[i, i + 1], theta[i + 1, i] = h, h + math.pi
    for i in range(N):
        counts[i, i] = 20.0
    prior = m.initial_links().A
    A = (counts + prior) / (counts + prior).sum(axis=1, keepdims=True)
    ground = Links(A=A, theta=theta, theta_count=np.where(np.isfinite(theta), 4.0, 0.0), counts=counts)
    m.set_links("atrvjr_0", ground)
    m.set_links("kind:atrv_jr", ground.copy())
    if blimp_shortcut:  # the blimp flies straight over the river 0 -> 3
        c = np.eye(N) * 20.0
        c[0, 3] = c[3, 0] = 6.0
        th = np.full((N, N), np.nan)
        th[0, 3] = EAST
        Ab = (c + prior) / (c + prior).sum(axis=1, keepdims=True)
        m.set_links(
            "kind:blimp", Links(A=Ab, theta=th, theta_count=np.where(np.isfinite(th), 6.0, 0.0), counts=c)
        )
    return m


class _Client(MapClient):
    """A map client without a server: the test sets the map, the localized state and the annotations."""

    def __init__(self, m: TopologicalMap, state: int | None, victims: list[dict]) -> None:
        super().__init__("atrvjr_0", "atrv_jr", None, LocalizerConfig(), lambda: 0.0)
        self.map, self.map_version = m, 1
        self._state = state
        self._update = SimpleNamespace(annotations={"victims": victims})

    def current_state(self) -> int | None:
        return self._state

    @property
    def map_update(self):
        return self._update


def _view(t: float, xy=(10.0, 10.0), yaw: float = EAST) -> RobotView:
    sc = load("earthquake")
    return RobotView("atrvjr_0", "atrv_jr", t, np.array([xy[0], xy[1], yaw]), sc)


def _obs(t: float) -> dict:
    ang = np.linspace(-math.pi / 2, math.pi / 2, 181)
    rng = np.random.default_rng(int(t * 8))
    return {"laser": {"ranges": 30.0 + rng.normal(0, 0.5, 181), "angles": ang}}


def _drive(navigation: str, m: TopologicalMap, ticks: int = 40) -> GroundNavigation:
    sc = load("earthquake")
    nav = GroundNavigation("atrvjr_0", sc, GroundConfig(navigation=navigation), dt=0.125)
    nav.reset(_view(0.0), np.random.default_rng(0))
    victim = {"x": 60.0, "y": 10.0, "robot_id": "blimp_0", "state_id": 3, "time": 1.0, "confidence": 1.0}
    mapc = _Client(m, state=0, victims=[victim])
    for k in range(ticks):
        t = 50.0 + k / 8
        nav.act(_obs(t), _view(t), mapc, learning=False)
    return nav


def test_plan_steers_by_the_learned_link_heading_not_the_bearing() -> None:
    nav = _drive("topological", _chain_map())
    g = nav.goal_ticks
    assert g["link_heading"] > 0.9 * sum(g.values()), dict(g)
    assert g["bearing"] == 0 and g["final_approach"] == 0
    assert nav.plan_log and nav.plan_log[0]["sequence"] == [0, 1, 2, 3]
    assert nav.plan_log[0]["n_states"] == 4 and nav.plan_log[0]["unexperienced"] == 0
    # the behaviour law turns the robot (facing east) toward θ_01 = north: a left turn, Ω > 0
    ang = np.linspace(-math.pi / 2, math.pi / 2, 181)
    act = nav.act({"laser": {"ranges": np.full(181, 30.0), "angles": ang}}, _view(60.0), nav_mapc(nav), False)
    assert act[1] > 0.3


def nav_mapc(nav: GroundNavigation) -> _Client:
    victim = {"x": 60.0, "y": 10.0, "robot_id": "blimp_0", "state_id": 3, "time": 1.0, "confidence": 1.0}
    return _Client(nav.navigator.map, state=0, victims=[victim])


def test_bearing_ablation_never_plans() -> None:
    nav = _drive("bearing", _chain_map())
    assert nav.plan_log == [] and nav.goal_ticks["bearing"] == sum(nav.goal_ticks.values()) > 0
    assert not any(nav.goal_ticks[s] for s in PLAN_SOURCES)


def test_a_transition_only_the_blimp_made_carries_no_ground_plan() -> None:
    """With the chain cut (no ground counts 1 -> 2), only the blimp's 0 -> 3 link joins the goal: the
    ground robot must not plan over it — it explores from its frontier instead."""
    m = _chain_map(blimp_shortcut=True)
    for key in ("atrvjr_0", "kind:atrv_jr"):
        L = m.links[key]
        for i, j in ((1, 2), (2, 1)):
            L.counts[i, j] = 0.0
            L.theta[i, j] = np.nan
            L.theta_count[i, j] = 0.0
    nav = _drive("topological", m)
    assert nav.plan_log and all(p["unreachable"] for p in nav.plan_log)
    assert nav.goal_ticks["link_heading"] == 0
    assert (
        nav.goal_ticks["frontier_heading"] + nav.goal_ticks["frontier_plan"] + nav.goal_ticks["explore"] > 0
    )


@pytest.mark.parametrize("bad", ["straight", ""])
def test_bad_navigation_mode_is_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="navigation"):
        GroundConfig(navigation=bad)


def test_a_stall_on_a_plan_from_an_older_map_does_not_raise() -> None:
    """A stall while the plan still names a state the latest map update removed: the stale link is
    skipped (a batch run once died with 'failed transition's end state 5 is not in the map')."""
    nav = _drive("topological", _chain_map(), ticks=4)
    mapc = nav_mapc(nav)
    nav.navigator.sequence = [0, 99]
    nav._frontier_opening = (0, 98)
    nav._on_stall(_view(70.0), mapc)
    assert "no progress" in nav.events[-1][2] and "marked failed" not in nav.events[-1][2]
    nav.navigator.sequence = [0, 1, 2, 3]
    nav._on_stall(_view(71.0), mapc)
    assert "link 0->1 marked failed" in nav.events[-1][2]


def test_beyond_the_site_edge_the_robot_heads_back_onto_the_site() -> None:
    """An open site (earthquake, 100 x 80 m, no fence): past the edge by its pose estimate the robot
    steers toward the site, whatever its goal; inside, the source never appears."""
    m = _chain_map()
    nav = _drive("topological", m, ticks=8)
    assert nav.steer_counts["keep_inside"] == 0
    mapc = nav_mapc(nav)
    # 6 m east of the east edge, facing east (away): a turn (either way) at full rate, source counted
    act = nav.act(_obs(51.0), _view(51.0, xy=(106.0, 40.0), yaw=EAST), mapc, False)
    assert nav.steer_counts["keep_inside"] == 1 and abs(act[1]) > 0.3
    # north of the site facing south (toward it): straight on, no turn
    act = nav.act(_obs(51.125), _view(51.125, xy=(50.0, 85.0), yaw=-math.pi / 2), mapc, False)
    assert nav.steer_counts["keep_inside"] == 2 and abs(act[1]) < 0.1


def test_link_trail_leads_back_point_by_point_until_the_link_returns() -> None:
    """Campus_loop seed 2 froze the map: the robot drove back to where the last ack came in, the link
    was still down there, and it stopped trying. The trail goes on to the points before."""
    from coopsim.agents.ground import LinkTrail

    trail = LinkTrail(np.array([0.0, 0.0]), spacing_m=5.0, reach_m=2.0)
    for x in np.arange(0.0, 31.0, 1.0):  # acks all along the way out to x = 30
        trail.good(np.array([x, 0.0]))
    assert len(trail.points) == 7 and np.allclose(trail.points[-1], [30.0, 0.0])
    here = np.array([45.0, 0.0])  # out of range
    assert np.allclose(trail.target(here), [30.0, 0.0])
    # at 30 m the link is still down: the next target is the point before, and so on to the start
    assert np.allclose(trail.target(np.array([30.5, 0.0])), [25.0, 0.0])
    assert np.allclose(trail.target(np.array([25.0, 1.0])), [20.0, 0.0])
    for x in (20.0, 15.0, 10.0, 5.0):
        trail.target(np.array([x, 0.0]))
    assert trail.target(np.array([0.5, 0.0])) is None  # on the start, the trail is used up
    assert len(trail.points) == 1  # the start stays
    # a long trail is thinned but keeps its first and latest points
    long = LinkTrail(np.array([0.0, 0.0]), spacing_m=1.0, max_points=16)
    for x in range(1, 200):
        long.good(np.array([float(x), 0.0]))
        assert len(long.points) <= 16
    assert np.allclose(long.points[0], [0.0, 0.0]) and np.allclose(long.points[-1], [199.0, 0.0])


def test_a_stall_drops_the_site_cell_the_robot_explored_toward() -> None:
    """No progress toward the victim while exploring toward a site cell (no experienced path): the
    stall marks that cell visited and the next choice is another cell (before, the cached cell was
    kept until the goal was given up, e.g. one inside a collapsed building's rubble)."""
    from coopsim.agents.ground import Goal

    sc = load("earthquake")
    nav = GroundNavigation("atrvjr_0", sc, GroundConfig(), dt=0.125)
    nav.reset(_view(0.0), np.random.default_rng(0))
    mapc = _Client(_chain_map(), state=0, victims=[])
    view = _view(60.0)
    nav.goal = Goal(np.array([80.0, 10.0]), None, 50.0)
    first = nav._explore_cell(view, nav.goal.xy)
    assert np.array_equal(nav._explore_cell(view, nav.goal.xy), first)  # cached while it is pursued
    nav._on_stall(view, mapc)
    assert nav._cell(first) in nav._visited and nav.goal.cell_target is None
    assert nav._cell(nav._explore_cell(view, nav.goal.xy)) != nav._cell(first)
    assert "explore cell" in nav.events[-1][2]


# ---------------------------------------------------------------------------------- plan continuity


def _victim(state: int | None, t: float = 1.0) -> dict:
    return {"x": 60.0, "y": 10.0, "robot_id": "blimp_0", "state_id": state, "time": t, "confidence": 1.0}


def _tick(nav: GroundNavigation, mapc: _Client, t: float, new_obs: bool = True) -> float:
    """One control tick (a new observation every tick when ``new_obs``); returns the turn rate Ω."""
    if new_obs:
        mapc.n_observations += 1
    act = nav.act(_obs(t), _view(t), mapc, False)  # a scan that changes: no wedge
    return float(act[1])


@pytest.mark.parametrize("hold", [10.0, 0.0])
def test_lost_in_transit_the_robot_keeps_the_planned_link_for_the_hold_then_falls_back(hold: float) -> None:
    """(4.26)-(4.27): on the link 0 -> 1 (θ_01 = north; the victim is straight east) the localizer goes
    flat. For ``transit_hold_s`` after the last localized plan step the robot keeps θ_01 (a left turn
    from facing east, counted ``link_transit``), then it falls back to the straight bearing (east: no
    turn). With the hold at 0 (main's behaviour) it falls back as soon as the held state is dropped."""
    sc = load("earthquake")
    nav = GroundNavigation("atrvjr_0", sc, GroundConfig(transit_hold_s=hold), dt=0.125)
    nav.reset(_view(0.0), np.random.default_rng(0))
    mapc = _Client(_chain_map(), state=0, victims=[_victim(3)])
    t = 50.0
    for _ in range(16):  # localized in 0: plan steps by θ_01
        _tick(nav, mapc, t)
        t += 0.125
    assert nav.goal_ticks["link_heading"] >= 15
    t_last = t - 0.125
    mapc._state = None  # flat posterior: no state named from here on
    seen = []
    while t < t_last + hold + 4.0:
        before = dict(nav.goal_ticks)
        w = _tick(nav, mapc, t)
        src = next(k for k, v in nav.goal_ticks.items() if v != before.get(k, 0))
        seen.append((t - t_last, src, w))
        t += 0.125
    # the first state_hold (3) observations keep the held state: plan steps as before
    assert all(s == "link_heading" for dt, s, _ in seen[:2])
    last_plan = max(dt for dt, s, _ in seen if s == "link_heading")  # the hold runs from here
    seen = [(dt - last_plan, s, w) for dt, s, w in seen]
    if hold > 0:
        transit = [(dt, w) for dt, s, w in seen if s == "link_transit"]
        assert transit and min(dt for dt, _ in transit) < 0.5 and max(dt for dt, _ in transit) <= hold
        assert max(dt for dt, _ in transit) > hold - 0.25  # kept up to the bound
        assert all(w > 0.3 for _, w in transit)  # still turning north, toward θ_01
    else:
        assert nav.goal_ticks["link_transit"] == 0
    after = [(dt, s, w) for dt, s, w in seen if dt > hold + 0.25]
    assert after and all(s == "bearing" for _, s, _ in after), sorted({s for _, s, _ in after})
    assert abs(after[-1][2]) < 0.1  # straight east, toward the victim's reported position
    # localized again: plan steps resume
    mapc._state = 0
    for _ in range(4):
        _tick(nav, mapc, t)
        t += 0.125
    assert nav.goal_ticks["link_heading"] > 16


def test_a_stall_in_transit_marks_the_kept_link_failed() -> None:
    nav = GroundNavigation("atrvjr_0", load("earthquake"), GroundConfig(transit_hold_s=10.0), dt=0.125)
    nav.reset(_view(0.0), np.random.default_rng(0))
    mapc = _Client(_chain_map(), state=0, victims=[_victim(3)])
    for k in range(8):
        _tick(nav, mapc, 50.0 + k / 8)
    mapc._state = None
    for k in range(8):
        _tick(nav, mapc, 51.0 + k / 8)
    assert nav._held is None and nav._transit is not None
    nav._on_stall(_view(52.0), mapc)
    assert "link 0->1 marked failed" in nav.events[-1][2] and nav._transit is None


@pytest.mark.parametrize("refresh", [True, False])
def test_the_goal_state_is_read_again_from_a_new_map_version(refresh: bool) -> None:
    """The EM refit removed the goal victim's state 3; the newer map annotates the victim's sighting
    in state 2. With ``goal_state_refresh`` the robot plans to state 2 ([0, 1, 2]); without it the
    goal keeps the vanished id and no plan is made (it explores)."""
    m = _chain_map()
    nav = GroundNavigation("atrvjr_0", load("earthquake"), GroundConfig(goal_state_refresh=refresh), dt=0.125)
    nav.reset(_view(0.0), np.random.default_rng(0))
    mapc = _Client(m, state=0, victims=[_victim(3)])
    for k in range(8):
        _tick(nav, mapc, 50.0 + k / 8)
    assert nav.goal.state_id == 3 and nav.plan_log[-1]["sequence"] == [0, 1, 2, 3]
    m2 = m.copy()
    m2.remove_state(3)
    mapc.map, mapc.map_version = m2, 2
    mapc._update = SimpleNamespace(annotations={"victims": [_victim(None, 1.0), _victim(2, 5.0)]})
    n_plans = len(nav.plan_log)
    for k in range(8):
        _tick(nav, mapc, 52.0 + k / 8)
    if refresh:
        assert nav.goal.state_id == 2
        assert nav.plan_log[-1]["sequence"] == [0, 1, 2] and len(nav.plan_log) > n_plans
        assert nav.goal_ticks["link_heading"] >= 15
    else:
        assert nav.goal.state_id == 3 and len(nav.plan_log) == n_plans
        assert nav.goal_ticks["link_heading"] <= 8


def test_the_refresh_prefers_a_state_the_robot_can_recognise() -> None:
    """Two sightings of one victim: the later one in a state only the blimp has rows in (no ATRV-Jr
    visits), the earlier one in a state the ATRV-Jr has observed; the goal is the latter."""
    m = _chain_map()
    m.update_state(2, annotations={"visits": {"atrv_jr": 12, "blimp": 3}})
    m.update_state(3, annotations={"visits": {"blimp": 20}})
    nav = GroundNavigation("atrvjr_0", load("earthquake"), GroundConfig(goal_state_refresh=True), dt=0.125)
    nav.reset(_view(0.0), np.random.default_rng(0))
    mapc = _Client(m, state=0, victims=[_victim(3, 9.0), _victim(2, 1.0)])  # adopted with state 3
    for k in range(4):
        _tick(nav, mapc, 50.0 + k / 8)
    assert nav.goal.state_id == 2


@pytest.mark.parametrize(
    "field, bad",
    [
        ("transit_hold_s", -1.0),
        ("transit_hold_s", math.nan),
        ("transit_hold_s", math.inf),
        ("transit_hold_s", "10"),
        ("transit_hold_s", True),
        ("goal_state_refresh", "yes"),
        ("goal_state_refresh", 1),
    ],
)
def test_bad_continuity_options_are_refused(field: str, bad: object) -> None:
    with pytest.raises(ValueError, match=f"ground.{field}"):
        GroundConfig(**{field: bad})


def test_the_continuity_options_are_off_by_default() -> None:
    """Measured without gain (docs/evaluation.md "v8"): the defaults keep the behaviour before."""
    c = GroundConfig()
    assert c.transit_hold_s == 0.0 and c.goal_state_refresh is False
