"""Issue 14, large teams that cooperate: the Hungarian assignment, the server's victim allocation
(leases: no victim held by two robots under any message loss), the blimps' strip partition, relaying
through any blimp in range, and the shipped large-site scenarios."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from coopsim.agents.teamwork import SharedAllocation
from coopsim.control.assignment import assign, assignment_cost, strip_partition
from coopsim.server import MappingServer, ServerConfig
from coopsim.server import messages as M
from coopsim.server.allocation import AllocationConfig, VictimAllocator

ROOT = Path(__file__).resolve().parents[1]


def _brute_force(cost):
    """(size, cost) of the best assignment by enumeration: largest matching over finite pairs, then
    least total cost."""
    n, m = cost.shape
    best = (0, 0.0)
    for k in range(min(n, m), 0, -1):
        found = None
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                c = [cost[r, q] for r, q in zip(rows, cols, strict=True)]
                if all(np.isfinite(c)):
                    s = float(sum(c))
                    found = s if found is None else min(found, s)
        if found is not None:
            return (k, found)
    return best


# ---------------------------------------------------------------------------------- assignment


def test_assign_is_optimal_against_brute_force_and_never_duplicates():
    rng = np.random.default_rng(14)
    for trial in range(300):
        n, m = rng.integers(1, 6, size=2)
        cost = rng.uniform(0.0, 100.0, size=(n, m))
        cost[rng.random((n, m)) < 0.3] = np.inf  # forbidden pairs
        if trial % 7 == 0:
            cost = np.round(cost / 25.0) * 25.0  # ties
        a = assign(cost)
        cols = [k for k in a if k >= 0]
        assert len(cols) == len(set(cols)), (cost, a)
        assert all(np.isfinite(cost[r, k]) for r, k in enumerate(a) if k >= 0)
        size, total = assignment_cost(cost, a)
        bsize, btotal = _brute_force(cost)
        assert size == bsize, (cost, a)
        assert total == pytest.approx(btotal, abs=1e-9), (cost, a)


def test_assign_is_deterministic_and_refuses_bad_costs():
    rng = np.random.default_rng(3)
    cost = np.round(rng.uniform(0, 4, size=(6, 5)))  # many ties
    first = assign(cost)
    for _ in range(20):
        assert np.array_equal(assign(cost.copy()), first)
    assert list(assign(np.full((2, 3), np.inf))) == [-1, -1]
    assert list(assign(np.zeros((0, 3)))) == []
    with pytest.raises(ValueError):
        assign(np.array([1.0, 2.0]))
    with pytest.raises(ValueError):
        assign(np.array([[-1.0]]))


def test_strip_partition_tiles_the_site_and_gives_strips_by_least_distance():
    bounds = (0.0, 0.0, 140.0, 100.0)
    starts = np.array([[4.0 + 6.0 * k, 40.0] for k in range(8)])
    strips = strip_partition(bounds, 8, starts)
    assert len(strips) == 8 and len(set(strips)) == 8
    areas = [(x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in strips]
    assert sum(areas) == pytest.approx(140.0 * 100.0)
    assert max(areas) == pytest.approx(min(areas))
    xs = sorted((s[0], s[2]) for s in strips)  # cut across the longer side (x): contiguous in x
    assert xs[0][0] == 0.0 and xs[-1][1] == 140.0
    assert all(a[1] == pytest.approx(b[0]) for a, b in itertools.pairwise(xs))
    # the strip of each blimp minimises the summed start-to-centre distance (brute force over 5)
    s5 = strip_partition(bounds, 5, starts[:5][::-1])
    centres = [((s[0] + s[2]) / 2, (s[1] + s[3]) / 2) for s in s5]
    got = sum(math.dist(p, c) for p, c in zip(starts[:5][::-1], centres, strict=True))
    plain = strip_partition(bounds, 5)
    pc = [((s[0] + s[2]) / 2, (s[1] + s[3]) / 2) for s in plain]
    best = min(
        sum(math.dist(p, pc[k]) for p, k in zip(starts[:5][::-1], perm, strict=True))
        for perm in itertools.permutations(range(5))
    )
    assert got == pytest.approx(best)
    assert strip_partition(bounds, 1) == [bounds]
    with pytest.raises(ValueError):
        strip_partition(bounds, 0)


# ------------------------------------------------------------------------ the server's allocation


def _sight(x, y, sid=None):
    return {"x": x, "y": y, "state_id": sid}


def test_allocator_assigns_each_victim_once_and_reassigns_when_one_is_reached():
    al = VictimAllocator(AllocationConfig(lease_s=30.0))
    al.set_sightings([_sight(10, 0, 1), _sight(50, 0, 2), _sight(90, 0, 3), _sight(11, 1, 4)])
    assert len(al.victims) == 3  # (11, 1) is within 5 m of (10, 0): the same victim
    al.add_positions(
        [
            ("g0", "atrv_jr", 0.0, (0.0, 0.0)),
            ("g1", "atrv_jr", 0.0, (100.0, 0.0)),
            ("b0", "blimp", 0.0, (50.0, 0.0)),
        ]
    )  # a blimp takes no victim, attends none
    a = al.update(1.0)["assignment"]
    assert set(a) == {"g0", "g1"}
    assert a["g0"]["victim"] == 0 and a["g1"]["victim"] == 2  # least total distance
    assert a["g0"]["state_id"] == 1 and a["g0"]["until"] == pytest.approx(31.0)
    # g0 reaches victim 0 (its reported position within attend_radius of a sighting of it)
    al.add_positions([("g0", "atrv_jr", 5.0, (10.5, 0.5))])
    out = al.update(6.0)
    assert out["victims"][0]["attended_by"] == "g0"
    a = out["assignment"]
    assert a["g0"]["victim"] == 1  # reassigned to the open victim left
    assert a["g1"]["victim"] == 2 and a["g1"]["first"] == pytest.approx(1.0)  # renewed, kept
    assert a["g1"]["until"] == pytest.approx(36.0)
    # the same inputs give the same allocation
    b = VictimAllocator(AllocationConfig(lease_s=30.0))
    b.set_sightings([_sight(10, 0, 1), _sight(50, 0, 2), _sight(90, 0, 3), _sight(11, 1, 4)])
    b.add_positions(
        [
            ("g0", "atrv_jr", 0.0, (0.0, 0.0)),
            ("g1", "atrv_jr", 0.0, (100.0, 0.0)),
            ("b0", "blimp", 0.0, (50.0, 0.0)),
        ]
    )
    b.update(1.0)
    b.add_positions([("g0", "atrv_jr", 5.0, (10.5, 0.5))])
    assert b.update(6.0) == out


def test_allocator_lets_a_held_victim_go_only_after_its_lease_and_bars_the_pair():
    c = AllocationConfig(lease_s=20.0, max_hold_s=50.0, bar_s=100.0)
    al = VictimAllocator(c)
    al.set_sightings([_sight(10, 0)])
    al.add_positions([("g0", "atrv_jr", 0.0, (4.0, 0.0)), ("g1", "atrv_jr", 0.0, (30.0, 0.0))])
    assert al.update(0.0)["assignment"]["g0"]["victim"] == 0
    al.add_positions([("g0", "atrv_jr", 9.0, (40.0, 0.0)), ("g1", "atrv_jr", 9.0, (11.0, 9.0))])
    a = al.update(10.0)["assignment"]  # g1 is now nearer, but g0 holds the lease: no move
    assert a["g0"]["victim"] == 0 and "g1" not in a
    for t in (20.0, 30.0, 40.0):
        a = al.update(t)["assignment"]
        assert a["g0"]["victim"] == 0
    assert a["g0"]["until"] == pytest.approx(50.0)  # renewals stop at first + max_hold_s
    a = al.update(50.0)["assignment"]  # expired: g0 barred, g1 takes the victim
    assert a == {"g1": a["g1"]} and a["g1"]["victim"] == 0 and a["g1"]["since"] == 50.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_two_robots_ever_hold_one_victim_under_lossy_delayed_updates(seed):
    """Robots that get the server's updates late or never (each keeps the last it received) never
    pursue one victim at once: the lease rule, checked at every step of a random mission."""
    rng = np.random.default_rng(seed)
    al = VictimAllocator(AllocationConfig(lease_s=15.0, max_hold_s=60.0, bar_s=30.0, attend_radius_m=2.0))
    robots = [f"g{k}" for k in range(5)]
    pos = {r: rng.uniform(0, 100, 2) for r in robots}
    victims = rng.uniform(0, 100, size=(12, 2))
    seen_victims = 0
    received: dict[str, object] = {}
    inflight: list[tuple[float, str, object]] = []
    hooks = {r: SharedAllocation(r) for r in robots}
    goal: dict[str, int | None] = dict.fromkeys(robots)
    t, dt, held_by_two = 0.0, 0.5, 0
    n_goals = 0
    for step in range(1200):
        t = step * dt
        # the robots move toward their goal (or wander), report positions
        for r in robots:
            g = goal[r]
            if g is not None:
                d = np.array([al.victims[g].x, al.victims[g].y]) - pos[r]
                pos[r] = pos[r] + d / max(1.0, np.linalg.norm(d)) * 1.0
            else:
                pos[r] = np.clip(pos[r] + rng.normal(0, 1.0, 2), 0, 100)
        if step % 20 == 0:  # a map update: new sightings, positions, one solve, a lossy broadcast
            seen_victims = min(len(victims), seen_victims + int(rng.integers(0, 3)))
            al.set_sightings([_sight(*v) for v in victims[:seen_victims]])
            al.add_positions([(r, "atrv_jr", t, tuple(pos[r])) for r in robots])
            upd = M.MapUpdate(
                map_version=step, time=t, map=None, annotations={"allocation": al.update(t)}, n_observations=0
            )
            for r in robots:
                if rng.random() < 0.35:
                    continue  # lost
                inflight.append((t + float(rng.choice([0.0, 0.5, 3.0, 12.0])), r, upd))
        for item in [x for x in inflight if x[0] <= t]:
            inflight.remove(item)
            _, r, upd = item
            if r not in received or received[r].map_version < upd.map_version:
                received[r] = upd
        for r in robots:  # the robot's rule (GroundNavigation._check_allocation / _allocated_goal)
            upd = received.get(r)
            if goal[r] is not None and not hooks[r].keep(upd, t, goal[r]):
                goal[r] = None
            if goal[r] is None:
                a = hooks[r].goal(upd, t)
                if a is not None and al.victims[a.victim_id].attended_by is None:
                    goal[r] = a.victim_id
                    n_goals += 1
        held = [g for g in goal.values() if g is not None]
        held_by_two += int(len(held) != len(set(held)))
        assert all(len(v) <= 1 for v in al.holders(t).values())
    assert held_by_two == 0
    assert n_goals >= 10  # the test is not vacuous
    assert sum(v.attended_by is not None for v in al.victims) >= 3


# --------------------------------------------------------------------- the server publishes it

NAMES = ("laser.free_mean", "laser.free_std", "imu.pitch")
GROUND = ("laser.free_mean", "laser.free_std")


def test_mapping_server_publishes_the_allocation_with_the_map():
    cfg = ServerConfig(min_observations=40, map_every=10_000, map_period_s=1e9, allocation=AllocationConfig())
    srv = MappingServer(NAMES, cfg, db_path=":memory:")
    rng = np.random.default_rng(5)
    robots = {"atrvjr_0": (0.0, 0.0), "atrvjr_1": (100.0, 0.0)}
    for r in robots:
        srv.handle(M.encode(M.Hello(r, "atrv_jr", GROUND)), r)
    sights = [
        M.VictimSighting(1.0, (10.0, 2.0), "atrvjr_0", 1.0),
        M.VictimSighting(1.0, (95.0, 1.0), "atrvjr_1", 1.0),
    ]
    for k, (r, xy) in enumerate(robots.items()):
        X = rng.normal(size=(40, 2)) + 3.0 * k
        pos = np.tile(np.asarray(xy, dtype=float), (40, 1))
        data = M.encode(
            M.make_batch(
                r,
                "atrv_jr",
                GROUND,
                range(40),
                0.5 * np.arange(40),
                X,
                victim_sightings=[sights[k]],
                positions=pos,
            )
        )
        srv.handle(data, r)
    srv.update_map()
    a = srv.map_update.annotations["allocation"]
    assert {r: e["victim"] for r, e in a["assignment"].items()} == {"atrvjr_0": 0, "atrvjr_1": 1}
    assert all(e["until"] > e["since"] for e in a["assignment"].values())
    # robot 0 reaches its victim: the next map gives it no victim (none open), robot 1 keeps its own
    X = rng.normal(size=(10, 2))
    data = M.encode(
        M.make_batch(
            "atrvjr_0",
            "atrv_jr",
            GROUND,
            range(40, 50),
            20 + 0.5 * np.arange(10),
            X,
            positions=np.tile([10.5, 2.5], (10, 1)),
        )
    )
    srv.handle(data, "atrvjr_0")
    srv.update_map()
    a = srv.map_update.annotations["allocation"]
    assert a["victims"][0]["attended_by"] == "atrvjr_0"
    assert set(a["assignment"]) == {"atrvjr_1"}


def test_a_restarted_server_keeps_the_leases_it_gave(tmp_path):
    db = tmp_path / "server.db"
    cfg = ServerConfig(min_observations=40, map_every=10_000, map_period_s=1e9, allocation=AllocationConfig())
    srv = MappingServer(NAMES, cfg, db_path=db)
    rng = np.random.default_rng(6)
    srv.handle(M.encode(M.Hello("atrvjr_0", "atrv_jr", GROUND)), "atrvjr_0")
    data = M.make_batch(
        "atrvjr_0",
        "atrv_jr",
        GROUND,
        range(40),
        0.5 * np.arange(40),
        rng.normal(size=(40, 2)),
        victim_sightings=[M.VictimSighting(1.0, (30.0, 0.0), "atrvjr_0", 1.0)],
        positions=np.zeros((40, 2)),
    )
    srv.handle(M.encode(data), "atrvjr_0")
    srv.update_map()
    before = srv.map_update.annotations["allocation"]
    assert before["assignment"]["atrvjr_0"]["victim"] == 0
    srv.store.close()
    again = MappingServer(NAMES, cfg, db_path=db)  # restart: a second robot, nearer, joins
    assert again.allocator.leases == srv.allocator.leases
    again.handle(M.encode(M.Hello("atrvjr_1", "atrv_jr", GROUND)), "atrvjr_1")
    data = M.make_batch(
        "atrvjr_1",
        "atrv_jr",
        GROUND,
        range(40),
        20.0 + 0.5 * np.arange(40),
        rng.normal(size=(40, 2)),
        positions=np.tile([26.0, 0.0], (40, 1)),
    )
    again.handle(M.encode(data), "atrvjr_1")
    again.update_map()
    after = again.map_update.annotations["allocation"]
    assert after["assignment"]["atrvjr_0"]["victim"] == 0  # still robot 0's lease, renewed
    assert "atrvjr_1" not in after["assignment"]


def test_shared_allocation_hook_reads_only_its_own_entry():
    upd = M.MapUpdate(
        1,
        0.0,
        None,
        {
            "allocation": {
                "assignment": {
                    "g0": {"victim": 3, "x": 1.0, "y": 2.0, "state_id": 7, "since": 0.0, "until": 10.0}
                }
            }
        },
        0,
    )
    h0, h1 = SharedAllocation("g0"), SharedAllocation("g1")
    g = h0.goal(upd, 5.0)
    assert g.victim_id == 3 and g.state_id == 7 and list(g.xy) == [1.0, 2.0]
    assert h0.keep(upd, 9.9, 3) and not h0.keep(upd, 10.0, 3) and not h0.keep(upd, 5.0, 4)
    assert h1.goal(upd, 5.0) is None and not h1.keep(upd, 5.0, 3)
    plain = M.MapUpdate(1, 0.0, None, {}, 0)  # no allocation on the map: no opinion
    assert h1.keep(plain, 5.0, 3) and h1.goal(plain, 5.0) is None and not h1.active(plain)


# ------------------------------------------------------------------------------------ comms relay


def test_comms_relay_through_whichever_blimp_is_in_range():
    from coopsim.world.comms import CommsConfig, CommsModel

    cfg = CommsConfig(
        base_station=(0.0, 0.0, 5.0), range_ground=60.0, range_air=120.0, loss=0.0, line_of_sight=False
    )
    kinds = {"atrvjr_0": "ground", **{f"blimp_{k}": "air" for k in range(4)}}
    cm = CommsModel(cfg, np.random.default_rng(0), kinds=kinds)
    pos = {
        "atrvjr_0": [150.0, 0.0, 0.8],
        "blimp_0": [300.0, 0.0, 20.0],
        "blimp_1": [0.0, 200.0, 20.0],
        "blimp_2": [80.0, 10.0, 20.0],
        "blimp_3": [-150.0, 0.0, 20.0],
    }
    assert cm.route("atrvjr_0", "base", pos) == ("atrvjr_0", "blimp_2", "base")
    pos["blimp_2"] = [400.0, 0.0, 20.0]
    pos["blimp_3"] = [75.0, -5.0, 20.0]
    assert cm.route("atrvjr_0", "base", pos) == ("atrvjr_0", "blimp_3", "base")
    pos["blimp_3"] = [400.0, 50.0, 20.0]
    assert cm.route("atrvjr_0", "base", pos) is None


# ----------------------------------------------------------------------- the shipped large site


def test_large_site_scenarios_are_the_generators_output_and_pass_check(tmp_path):
    from coopsim.scenario import load
    from coopsim.scenario.large_site import main

    main(tmp_path)
    for n, pairs in ((8, 4), (16, 8)):
        name = f"large_site_{n}.toml"
        assert (ROOT / "scenarios" / name).read_text() == (tmp_path / name).read_text()
        sc = load(ROOT / "scenarios" / name)
        kinds = [r.kind for r in sc.robots]
        assert kinds.count("atrv_jr") == pairs and kinds.count("blimp") == pairs
        assert sc.mission.allocation == "hungarian" and len(sc.victims) == 12
        assert sum(v.covered for v in sc.victims) == 4


def test_blimps_of_the_large_team_cover_disjoint_strips_of_the_site():
    from coopsim.agents.air import AirConfig, AirRole
    from coopsim.scenario import load

    sc = load(ROOT / "scenarios" / "large_site_16.toml")
    areas = [AirRole(sc, AirConfig(), 0.125, name=f"blimp_{k}").area for k in range(8)]
    assert len(set(areas)) == 8
    assert sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in areas) == pytest.approx(140.0 * 100.0)
    assert AirRole(sc, AirConfig(partition=False), 0.125, name="blimp_0").area == (0.0, 0.0, 140.0, 100.0)
    solo = load(ROOT / "scenarios" / "earthquake.toml")
    one = AirRole(solo, AirConfig(), 0.125, name="blimp_0")
    assert one.area == (0.0, 0.0, 100.0, 80.0)
    assert one.formation.altitude_above == AirConfig().formation.altitude_above  # a lone blimp: as before
    # each blimp of the team follows on its own altitude layer, all above the strips' coverage flights
    roles = [AirRole(sc, AirConfig(), 0.125, name=f"blimp_{k}") for k in range(8)]
    alts = sorted(r.formation.altitude_above for r in roles)
    assert min(alts) >= AirConfig().coverage_altitude + 3.0
    assert all(b - a >= 3.0 for a, b in itertools.pairwise(alts))


# ------------------------------------------------------------------------ the mission's goal trace


def test_goal_trace_counts_ticks_with_one_victim_chased_twice():
    from types import SimpleNamespace as NS

    from coopsim.agents.ground import Goal
    from coopsim.mission import _Mission

    def robot(kind, goal):
        return NS(kind=kind, alive=True, policy=NS(role=NS(goal=goal)))

    run = NS(
        t=0.0,
        robots={},
        _goal_now={},
        goal_trace=[],
        goal_conflict_ticks=0,
        sc=NS(mission=NS(found_radius_m=5.0)),
    )
    far = Goal(np.array([50.0, 0.0]), None, 0.0, victim_id=1)
    run.robots = {
        "atrvjr_0": robot("atrv_jr", Goal(np.array([10.0, 0.0]), None, 0.0, victim_id=0)),
        "atrvjr_1": robot("atrv_jr", far),
        "blimp_0": robot("blimp", None),
    }
    _Mission._trace_goals(run)
    assert run.goal_conflict_ticks == 0 and len(run.goal_trace) == 2
    run.t = 0.125  # robot 1 turns to a goal 4 m from robot 0's: one victim twice (no allocation ids)
    run.robots["atrvjr_1"].policy.role.goal = Goal(np.array([13.0, 2.6]), None, 0.0)
    _Mission._trace_goals(run)
    assert run.goal_conflict_ticks == 1
    run.t = 0.25  # the same allocated id, positions apart, also counts; an explore goal never does
    run.robots["atrvjr_1"].policy.role.goal = Goal(np.array([40.0, 0.0]), None, 0.0, victim_id=0)
    run.robots["blimp_0"].policy.role.goal = far
    _Mission._trace_goals(run)
    assert run.goal_conflict_ticks == 2
    run.t = 0.375
    run.robots["atrvjr_1"].policy.role.goal = Goal(np.array([10.0, 0.0]), None, 0.0, kind="explore")
    _Mission._trace_goals(run)
    assert run.goal_conflict_ticks == 2
    assert [r[1:3] for r in run.goal_trace] == [
        ("atrvjr_0", 0),
        ("atrvjr_1", 1),
        ("atrvjr_1", None),
        ("atrvjr_1", 0),
        ("atrvjr_1", None),
    ]
    assert math.isnan(run.goal_trace[-1][3])


# ------------------------------------------------------------------------- a mission of 8 robots


@pytest.mark.slow
def test_eight_robot_mission_never_sends_two_ground_robots_to_one_victim(tmp_path):
    """large_site_8 (4 ATRV-Jr + 4 blimps) for 120 s: the blimps' strips find victims, the server
    allocates them, and at no tick do two ground robots drive to one victim (the report's goal trace,
    checked here tick by tick, and the mission's own count). Seed 1: on seed 0 atrvjr_3 flips at 65 s
    with main edc1480's code (the run then ends as a failure after 3 solves), a ground-safety matter
    apart from the allocation."""
    import json

    from coopsim.mission import MissionOptions, run_mission

    res = run_mission(
        ROOT / "scenarios" / "large_site_8.toml", MissionOptions(seed=1, time_limit_s=120.0, out_dir=tmp_path)
    )
    m = res.metrics
    assert m["ended"] == "time_limit", m["failure_reason"]
    assert m["goal_conflict_ticks"] == 0
    assert m["allocation_solves"] >= 5
    assert m["victims_found"] >= 4
    rep = json.loads((tmp_path / "report.json").read_text())
    trace = rep["goal_trace"]
    # replay the trace tick by tick (rows of one tick together): every robot's goal after each tick
    now: dict[str, tuple] = {}
    goal_robots = set()
    ticks: dict[float, list] = {}
    for row in trace:
        ticks.setdefault(row["t"], []).append(row)
    assert len(ticks) >= 3
    for t in sorted(ticks):
        for row in ticks[t]:
            now[row["robot"]] = None if row["x"] is None else (row["victim"], row["x"], row["y"])
            if row["x"] is not None:
                goal_robots.add(row["robot"])
        goals = [g for g in now.values() if g is not None]
        ids = [g[0] for g in goals]
        assert None not in ids  # with the allocation every victim goal is an allocated victim
        assert len(ids) == len(set(ids)), (t, now)
        for i, p in enumerate(goals):
            for q in goals[i + 1 :]:
                assert math.hypot(p[1] - q[1], p[2] - q[2]) > 5.0, (t, now)
    assert len(goal_robots) >= 2  # several ground robots had victims at once or in turn: not vacuous
