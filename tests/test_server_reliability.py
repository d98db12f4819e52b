"""Issue 12: the mapping server survives hostile and unlucky input (cases 1-7 and 10 of the issue,
in-process; the network ones are in test_server_zenoh.py and the soak in benchmarks/soak_server.py)."""

import sqlite3
from collections import OrderedDict

import numpy as np
import pytest

from coopsim.server import InProcessHub, MappingServer, RobotClient, ServerConfig, StoreError
from coopsim.server import messages as M
from coopsim.server.fairness import PeerQueue
from coopsim.server.store import StoreFault
from coopsim.server.transport import Envelope

NAMES = ("laser.free_mean", "laser.free_std", "gps.x", "gps.y", "imu.pitch")
GROUND = ("laser.free_mean", "laser.free_std", "gps.x", "gps.y")
AIR = ("gps.x", "gps.y", "imu.pitch")
CENTRES = np.array([[0.0, 0.0, 0.0, 0.0, 0.0], [6.0, 3.0, 20.0, 0.0, 1.0], [0.0, 6.0, 20.0, 20.0, -1.0]])


def _rows(rng, n, names=GROUND, start=0):
    idx = [NAMES.index(k) for k in names]
    place = ((np.arange(start, start + n) // 40) % 3).astype(int)
    return CENTRES[place][:, idx] + rng.normal(scale=0.3, size=(n, len(idx)))


def _server(db=":memory:", **kw):
    cfg = ServerConfig(**{"min_observations": 60, "map_every": 10_000, "map_period_s": 1e9, **kw})
    return MappingServer(NAMES, cfg, db_path=db)


def _hello(srv, robot="atrvjr_0", kind="atrv_jr", names=GROUND):
    return [M.decode(r) for r in srv.handle(M.encode(M.Hello(robot, kind, names)), robot)]


def _batch(seqs, times, X, robot="atrvjr_0", kind="atrv_jr", names=GROUND, **kw):
    return M.encode(M.make_batch(robot, kind, names, seqs, times, X, **kw))


def _send(srv, data, sender="atrvjr_0"):
    return [M.decode(r) for r in srv.handle(data, sender)]


def _run(srv, endpoint, clients, until, dt=0.25, max_rounds=5000):
    t = 0.0
    for _ in range(max_rounds):
        if until():
            return
        t += dt
        for c in clients:
            c.step(now=t)
        srv.pump(endpoint)
    raise AssertionError("did not converge")


# ---- case 1: values the protocol accepts are values the server can handle -------------------------


def test_case1_extreme_features_are_refused_before_the_ack_and_never_stored(tmp_path):
    srv = _server(tmp_path / "s.db")
    _hello(srv)
    rng = np.random.default_rng(0)
    ok = _send(srv, _batch(range(100), 0.125 * np.arange(100), _rows(rng, 100)))
    assert isinstance(ok[0], M.Ack)
    bomb = np.full((5, 4), 1e300)
    replies = _send(srv, _batch(range(100, 105), 12.5 + 0.125 * np.arange(5), bomb))
    assert [type(r) for r in replies] == [M.Error]
    assert replies[0].code == "bad_value" and replies[0].seqs == tuple(range(100, 105))
    assert srv.store.seqs_of("atrvjr_0") == list(range(100))
    # the map update works, now and after a restart (the bad rows are not in the db)
    assert srv.update_map() is not None
    srv.close()
    srv2 = _server(tmp_path / "s.db")
    assert srv2.store.count_observations() == 100
    srv2.close()


def test_case1_values_at_the_documented_caps_do_not_break_the_map_update():
    srv = _server()
    _hello(srv)
    rng = np.random.default_rng(1)
    X = _rows(rng, 200)
    X[50:60] = M.MAX_FEATURE_ABS * np.sign(rng.normal(size=(10, 4)))  # extreme, but inside the cap
    _send(srv, _batch(range(200), 0.125 * np.arange(200), X))
    data = srv.update_map()
    assert data is not None and srv.stats.map_failures == 0
    m = srv.map
    for key, L in m.links.items():
        assert np.isfinite(L.counts).all() and np.isfinite(L.A).all(), key
    # and again with more rows (links carried over)
    _send(srv, _batch(range(200, 300), 25 + 0.125 * np.arange(100), _rows(rng, 100, start=200)))
    assert srv.update_map() is not None


def test_a_failing_map_update_is_counted_and_the_server_keeps_acking():
    srv = _server()
    _hello(srv)
    rng = np.random.default_rng(2)
    _send(srv, _batch(range(100), 0.125 * np.arange(100), _rows(rng, 100)))

    def boom(*a, **k):
        raise FloatingPointError("overflow in the fit")

    srv.builder.update = boom
    assert srv.update_map() is None  # no exception out of the server
    assert srv.stats.map_failures == 1
    ack = _send(srv, _batch([100], [12.5], _rows(rng, 1)))
    assert isinstance(ack[0], M.Ack)


# ---- case 2: seq bounds ----------------------------------------------------------------------------


def test_case2_huge_seq_is_refused_and_the_db_stays_usable(tmp_path):
    db = tmp_path / "s.db"
    srv = _server(db)
    _hello(srv)
    rng = np.random.default_rng(3)
    for seq in (2**63 - 1, M.MAX_SEQ + 1):
        r = _send(srv, _batch([seq], [0.0], _rows(rng, 1)))
        assert r[0].code == "bad_value" and r[0].seqs == (seq,)
    # within the integer range but far beyond the robot's stream: refused by the window
    r = _send(srv, _batch([10**12], [0.0], _rows(rng, 1)))
    assert r[0].code == "bad_value" and r[0].seqs == (10**12,)
    assert srv.store.count_observations() == 0
    srv.close()
    srv2 = _server(db)  # starts (before: OverflowError on every start)
    r = _send(srv2, _batch(range(5), 0.125 * np.arange(5), _rows(rng, 5)))
    assert isinstance(r[0], M.Ack) and r[0].seqs == tuple(range(5))
    srv2.close()


def test_case2_a_store_holding_the_largest_seq_still_starts(tmp_path):
    """A db written by an older server (which accepted 2**63 - 1) is read back, not a traceback."""
    db = tmp_path / "s.db"
    srv = _server(db)
    _hello(srv)
    srv.close()
    con = sqlite3.connect(db)
    con.execute(
        "INSERT INTO observations (robot_id, seq, time, heading, features) VALUES (?, ?, ?, ?, ?)",
        ("atrvjr_0", 2**63 - 1, 1.0, None, np.zeros(5).tobytes()),
    )
    con.commit()
    con.close()
    srv2 = _server(db)
    assert srv2._last["atrvjr_0"][0] == 2**63 - 1
    srv2.close()


def test_other_numeric_fields_are_bounded():
    rng = np.random.default_rng(4)
    X = _rows(rng, 1)
    cases = [
        (dict(seqs=[0], times=[2e9], X=X), "bad_value"),
        (dict(seqs=[0], times=[0.0], X=X, headings=[1e6]), "bad_value"),
        (dict(seqs=[0], times=[0.0], X=X, positions=np.array([[1e8, 0.0]])), "bad_value"),
    ]
    for kw, code in cases:
        with pytest.raises(M.MessageError) as e:
            M.decode(_batch(**kw))
        assert e.value.code == code
    s = M.VictimSighting(0.0, (1e9, 0.0), "atrvjr_0", 1.0)
    with pytest.raises(M.MessageError, match="position"):
        M.decode(_batch([0], [0.0], X, victim_sightings=[s]))
    req = M.as_mapping(M.MapRequest("atrvjr_0", 0))
    import json

    with pytest.raises(M.MessageError, match="known_version"):
        M.decode(json.dumps({**req, "known_version": 10**30}).encode())


# ---- case 3 (the parts that do not need credentials) -----------------------------------------------


def test_case3_spoofed_hello_cannot_change_a_robots_kind():
    srv = _server()
    _hello(srv)
    r = _hello(srv, kind="blimp", names=AIR)
    assert r[0].code == "conflict"
    assert srv.robots["atrvjr_0"].kind == "atrv_jr"
    assert srv.stats.errors["conflict"] == 1


def test_case3_one_far_seq_does_not_lock_the_robot_out():
    srv = _server()
    _hello(srv)
    rng = np.random.default_rng(5)
    _send(srv, _batch(range(100), 0.125 * np.arange(100), _rows(rng, 100)))
    r = _send(srv, _batch([10**12], [0.0], _rows(rng, 1)))
    assert r[0].code == "bad_value"
    acks = _send(srv, _batch(range(100, 149), 12.5 + 0.125 * np.arange(49), _rows(rng, 49)))
    assert isinstance(acks[0], M.Ack) and acks[0].seqs == tuple(range(100, 149))
    assert srv.store.seqs_of("atrvjr_0") == list(range(149))


def test_case3_fake_ids_beyond_max_robots_are_refused():
    srv = _server(max_robots=8)
    _hello(srv)
    refused = 0
    for k in range(2000):
        r = _hello(srv, robot=f"fake_{k}")
        refused += isinstance(r[0], M.Error) and r[0].code == "limit"
    assert len(srv.robots) == 8 and refused == 2000 - 7


# ---- case 4: sessions across runs ------------------------------------------------------------------


def test_case4_second_mission_against_the_same_server_is_stored(tmp_path):
    srv = _server(tmp_path / "s.db")
    rng = np.random.default_rng(6)
    for mission in range(2):
        hub = InProcessHub()
        ep = hub.server_endpoint()
        c = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND)
        t0 = 1000.0 * mission
        for i, x in enumerate(_rows(rng, 300)):
            c.add_observation(t0 + 0.125 * i, x)
        _run(srv, ep, [c], lambda c=c: c.unacked == 0)
        assert c.stats.acked == 300
    assert srv.store.seqs_of("atrvjr_0") == list(range(600))  # before: 0..299 (run 2 "duplicates")
    assert srv.stats.observations_new == 600 and srv.stats.observations_duplicate == 0
    assert c.stats.resumed_from == 299
    srv.close()


def test_case4_client_accepts_a_server_whose_versions_went_back():
    hub = InProcessHub()
    c = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND)
    big = M.MapUpdate(50, 0.0, {"fake": 1}, {}, 0)
    c.handle(M.encode(M.Welcome("atrvjr_0", c.schema_id, 50, -1)))
    c.handle(M.encode(big))
    assert c.map_version == 50
    c.handle(M.encode(M.MapUpdate(3, 0.0, {"fake": 2}, {}, 0)))
    assert c.map_version == 50  # an older version of the same server: ignored
    c.handle(M.encode(M.Welcome("atrvjr_0", c.schema_id, -1, -1)))  # the server lost its db
    c.handle(M.encode(M.MapUpdate(0, 0.0, {"fake": 3}, {}, 0)))
    assert c.map_version == 0 and c.map_update.map == {"fake": 3}


def test_map_versions_are_monotone_across_restarts_even_without_a_map_row(tmp_path):
    db = tmp_path / "s.db"
    srv = _server(db)
    _hello(srv)
    rng = np.random.default_rng(7)
    _send(srv, _batch(range(100), 0.125 * np.arange(100), _rows(rng, 100)))
    srv.update_map()
    srv.update_map()
    top = srv.map_version
    srv.close()
    con = sqlite3.connect(db)
    con.execute("DELETE FROM maps")  # e.g. pruned by hand
    con.commit()
    con.close()
    srv2 = _server(db)
    assert srv2.map_version == top
    _send(srv2, _batch(range(100, 110), 20 + 0.125 * np.arange(10), _rows(rng, 10)))
    srv2.update_map()
    assert srv2.map_version == top + 1
    srv2.close()


# ---- case 5: sightings bounded, map update off the ack path ----------------------------------------


def test_case5_sightings_are_deduplicated_per_place_and_capped():
    srv = _server(max_sightings=50, sighting_cell_m=1.0)
    _hello(srv)
    rng = np.random.default_rng(8)
    total = 0
    for b in range(100):  # 100 batches x 1000 sightings = 100 000
        xy = rng.uniform(-500, 500, size=(M.MAX_SIGHTINGS, 2))
        xy[:500] = np.round(xy[:500] / 1.0) * 0 + 3.2  # half of them at one place
        sights = [M.VictimSighting(b * 0.125, (float(x), float(y)), "atrvjr_0", 0.9) for x, y in xy]
        total += len(sights)
        r = _send(srv, _batch([b], [b * 0.125], _rows(rng, 1), victim_sightings=sights))
        assert isinstance(r[0], M.Ack)
    assert len(srv.store.sightings()) == 50
    assert srv.stats.sightings_merged + srv.stats.sightings_dropped == total - 50
    assert srv.stats.sightings_merged >= 100 * 499
    srv.min_observations = 1
    _send(srv, _batch(range(100, 200), 12.5 + 0.125 * np.arange(100), _rows(rng, 100)))
    srv.update_map()
    assert len(srv.map_update.annotations["victims"]) == 50


def test_case5_the_map_update_reads_no_store_and_runs_in_the_worker(monkeypatch):
    srv = _server(background_mapping=True)
    _hello(srv)
    rng = np.random.default_rng(9)
    s = [M.VictimSighting(1.0, (3.0, 4.0), "atrvjr_0", 0.8)]
    _send(srv, _batch(range(100), 0.125 * np.arange(100), _rows(rng, 100), victim_sightings=s))

    def no_store(*a, **k):
        raise AssertionError("the map update touched the store")

    for name in ("sightings", "nearest_observation", "observations_by_ids"):
        monkeypatch.setattr(srv.store, name, no_store)
    import threading

    seen = []
    work = srv._map_work

    def spy(*a):
        seen.append(threading.current_thread().name)
        return work(*a)

    srv._map_work = spy
    srv.maybe_update_map()  # starts the job
    srv._job[0].result()
    assert srv.maybe_update_map() is not None
    assert seen and seen[0].startswith("coopsim-mapping")
    v = srv.map_update.annotations["victims"]
    assert len(v) == 1 and v[0]["state_id"] in srv.map
    srv.close()


# ---- case 6: per-peer fairness ---------------------------------------------------------------------


class _Flood:
    """A server endpoint whose inbox holds a flood from one peer and one legitimate batch."""

    def __init__(self, envs):
        self.envs, self.sent = list(envs), []

    def receive(self, timeout=0.0, max_messages=None):
        out, self.envs = self.envs, []
        return out

    def send(self, robot_id, data):
        self.sent.append((robot_id, M.decode(data)))

    def publish(self, data):
        pass

    def set_query_handler(self, fn):
        pass


def test_case6_a_flooding_peer_is_rate_limited_and_queued_fairly():
    srv = _server(peer_rate=100.0, peer_burst=50, peer_queue=64)
    _hello(srv)
    _hello(srv, robot="hostile_0")
    rng = np.random.default_rng(10)
    flood = [
        Envelope("hostile_0", _batch([k], [k * 0.01], _rows(rng, 1), robot="hostile_0")) for k in range(5000)
    ]
    legit = Envelope("atrvjr_0", _batch([0], [0.0], _rows(rng, 1)))
    ep = _Flood(flood[:2500] + [legit] + flood[2500:])
    srv.pump(ep)
    order = [rid for rid, _ in ep.sent]
    # the legitimate robot's ack comes second (one hostile message ahead of it), not after 2500
    assert order.index("atrvjr_0") <= 1
    assert isinstance(ep.sent[order.index("atrvjr_0")][1], M.Ack)
    assert srv.stats.dropped["hostile_0"] >= 5000 - 64
    assert srv.stats.dropped["atrvjr_0"] == 0
    assert srv.store.count_observations("hostile_0") <= 64


class _FloodThenRobot(_Flood):
    """A flood queued first; the legitimate batch arrives while the server works through it (at the
    sixth look at the inbox: the server has handled five flood messages)."""

    def __init__(self, envs, late):
        super().__init__(envs)
        self.late, self.looks = late, 0

    def receive(self, timeout=0.0, max_messages=None):
        out = super().receive(timeout, max_messages)
        self.looks += 1
        if self.late is not None and self.looks > 5:
            out, self.late = [*out, self.late], None
        return out


def test_case6_a_robot_arriving_during_a_flood_waits_for_one_message_not_the_backlog():
    """The fair queue only helps if what arrives while the server works joins it: the server takes new
    arrivals after every message (it used to drain the whole queue first: the robot waited for the
    flood's backlog of peer_queue messages)."""
    srv = _server(peer_rate=0.0, peer_queue=256, min_observations=10_000)
    _hello(srv)
    _hello(srv, robot="hostile_0")
    rng = np.random.default_rng(23)
    flood = [
        Envelope("hostile_0", _batch([k], [k * 0.01], _rows(rng, 1), robot="hostile_0")) for k in range(200)
    ]
    ep = _FloodThenRobot(flood, Envelope("atrvjr_0", _batch([0], [0.0], _rows(rng, 1))))
    srv.pump(ep)
    order = [rid for rid, m in ep.sent if isinstance(m, M.Ack)]
    assert len(order) == 201
    assert order.index("atrvjr_0") <= 6, order.index("atrvjr_0")  # 5 handled, at most 1 more


def test_peer_queue_token_bucket_refills_with_time():
    now = [0.0]
    q = PeerQueue(rate=10.0, burst=5, queue=100, clock=lambda: now[0])
    env = Envelope("a", b"x")
    assert sum(q.put(env) for _ in range(20)) == 5
    now[0] = 1.0
    assert sum(q.put(env) for _ in range(20)) == 5  # refilled to the burst, not beyond
    assert q.dropped["a"] == 30 and len(q) == 10


def test_fair_queue_serves_the_sender_that_used_the_least_first():
    """Start-time fair queuing over measured cost: a robot whose messages are cheap is served before
    a peer with an expensive backlog, even when the robot has sent more messages than the peer."""
    q = PeerQueue(queue=1000)
    for k in range(50):
        q.put(Envelope("hog", b"h%d" % k))
    hog_before = []  # per robot message: hog messages handled between its arrival and its turn
    robot_sent = hog_served = 0
    waiting: list[int] = []
    while True:
        if robot_sent < 100:
            q.put(Envelope("robot", b"r"))
            robot_sent += 1
            waiting.append(hog_served)
        env = q.pop()
        if env is None:
            break
        if env.sender == "robot":
            hog_before.append(hog_served - waiting.pop(0))
        else:
            hog_served += 1
        q.charge(env.sender, 0.05 if env.sender == "hog" else 0.001)  # 50 ms against 1 ms
    assert len(hog_before) == 100 and max(hog_before) <= 1  # never behind the hog's backlog
    assert hog_served == 50  # and the hog is not starved


def test_fair_queue_is_round_robin_with_unit_costs():
    q = PeerQueue(queue=1000)
    for _ in range(5):
        q.put(Envelope("a", b"a"))
        q.put(Envelope("b", b"b"))
    order = []
    while (env := q.pop()) is not None:
        order.append(env.sender)
        q.charge(env.sender, 1.0)
    assert order == ["a", "b"] * 5


def test_affordable_spends_nothing_so_a_spoofer_cannot_drain_a_robots_tokens():
    now = [0.0]
    q = PeerQueue(rate=10.0, burst=5, queue=100, clock=lambda: now[0])
    assert all(q.affordable("atrvjr_0", 100) for _ in range(100))  # asked 100 times, nothing spent
    assert sum(q.admit("atrvjr_0", 100) for _ in range(10)) == 5 and q.dropped["atrvjr_0"] == 5
    assert not q.affordable("atrvjr_0", 100) and q.dropped["atrvjr_0"] == 5  # asking is not counted


def test_group_commit_acks_only_after_the_commit():
    """pump handles a queue of batches in one transaction (one commit) and sends their acks after it;
    when the commit fails nothing of the group is acked (the senders get `unavailable`)."""
    srv = _server(min_observations=10_000)  # no map update: its save would be a commit of its own
    _hello(srv)
    _hello(srv, robot="blimp_0", kind="blimp", names=AIR)
    rng = np.random.default_rng(21)
    envs = [Envelope("atrvjr_0", _batch([k], [k * 0.1], _rows(rng, 1))) for k in range(30)]
    envs += [
        Envelope(
            "blimp_0", _batch([k], [k * 0.1], _rows(rng, 1, AIR), robot="blimp_0", kind="blimp", names=AIR)
        )
        for k in range(30)
    ]
    commits = []
    srv.store.db.set_trace_callback(lambda sql: commits.append(sql) if sql == "COMMIT" else None)
    ep = _Flood(envs)
    assert srv.pump(ep) == 60
    assert len(commits) == 1  # one fsync for 60 batches
    assert sorted(s for r, m in ep.sent if isinstance(m, M.Ack) for s in m.seqs) == sorted(
        list(range(30)) * 2
    )
    assert srv.store.count_observations() == 60

    # a group whose commit fails: none of its batches is acked, all stay unstored, the server faults
    class _FailingCommit:
        def __init__(self, db):
            self.db = db

        def __getattr__(self, name):
            return getattr(self.db, name)

        def execute(self, sql, *a):
            if sql == "COMMIT":
                raise sqlite3.OperationalError("disk I/O error")
            return self.db.execute(sql, *a)

    srv.store.db = _FailingCommit(srv.store.db)
    ep = _Flood([Envelope("atrvjr_0", _batch([k], [k * 0.1], _rows(rng, 1))) for k in range(30, 40)])
    srv.pump(ep)
    assert not [m for _, m in ep.sent if isinstance(m, M.Ack)]
    assert [(r, m.code) for r, m in ep.sent] == [("atrvjr_0", "unavailable")]
    assert (
        srv.fault is not None
        and srv.store.db.db.execute("SELECT COUNT(*) FROM observations").fetchone()[0] == 60
    )
    srv.close()


# ---- case 7: storage faults ------------------------------------------------------------------------


def test_case7_disk_full_is_refused_retryable_and_nothing_unstored_is_acked(tmp_path):
    db = tmp_path / "s.db"
    srv = _server(db)
    _hello(srv)
    rng = np.random.default_rng(11)
    pages = srv.store.db.execute("PRAGMA page_count").fetchone()[0]
    srv.store.db.execute(f"PRAGMA max_page_count={pages + 8}")  # a disk with 8 pages left
    acked = set()
    codes = []
    for b in range(40):
        for r in _send(srv, _batch(range(10 * b, 10 * b + 10), b + 0.01 * np.arange(10), _rows(rng, 10))):
            if isinstance(r, M.Ack):
                acked |= set(r.seqs)
            else:
                codes.append((r.code, r.retry))
    assert codes and set(codes) == {("unavailable", True)}
    assert srv.fault is not None and "full" in srv.fault
    assert set(srv.store.seqs_of("atrvjr_0")) == acked  # every ack is stored, nothing else
    with pytest.raises(StoreFault):
        srv.serve(_Flood([]), lambda: False)
    srv.close()
    srv2 = _server(db)  # the db is intact
    assert set(srv2.store.seqs_of("atrvjr_0")) == acked
    assert srv2.store.db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    srv2.close()


def test_case7_failing_map_save_does_not_kill_the_server(tmp_path):
    srv = _server(tmp_path / "s.db")
    _hello(srv)
    rng = np.random.default_rng(12)
    _send(srv, _batch(range(200), 0.125 * np.arange(200), _rows(rng, 200)))
    con = srv.store.db
    con.execute("CREATE TABLE filler (b BLOB)")
    con.execute("INSERT INTO maps VALUES (-5, 0.0, zeroblob(4000))")  # the maps table's page is used
    con.execute(f"PRAGMA max_page_count={con.execute('PRAGMA page_count').fetchone()[0] + 2}")
    with pytest.raises(sqlite3.OperationalError, match="full"):
        for _ in range(100):
            con.execute("INSERT INTO filler VALUES (?)", (bytes(3000),))  # the disk fills up
    assert srv.update_map() is None  # no traceback out of the server
    assert srv.fault is not None and srv.map_version == -1
    srv.close()


def test_case7_vanished_db_is_detected_and_nothing_more_is_acked(tmp_path):
    db = tmp_path / "s.db"
    srv = _server(db)
    _hello(srv)
    rng = np.random.default_rng(13)
    assert isinstance(_send(srv, _batch(range(10), 0.1 * np.arange(10), _rows(rng, 10)))[0], M.Ack)
    db.unlink()
    r = _send(srv, _batch(range(10, 20), 1 + 0.1 * np.arange(10), _rows(rng, 10)))
    assert [(x.code, x.retry) for x in r] == [("unavailable", True)]
    assert "vanished" in srv.fault
    r = _send(srv, _batch(range(20, 30), 2 + 0.1 * np.arange(10), _rows(rng, 10)))
    assert r[0].code == "unavailable"  # latched: never an ack again
    srv.close()


def test_case7_replaced_and_read_only_db_are_detected(tmp_path, monkeypatch):
    db = tmp_path / "s.db"
    srv = _server(db)
    _hello(srv)
    rng = np.random.default_rng(14)
    db.rename(tmp_path / "old.db")
    db.write_bytes(b"")
    r = _send(srv, _batch(range(3), 0.1 * np.arange(3), _rows(rng, 3)))
    assert r[0].code == "unavailable" and "replaced" in srv.fault
    srv.close()

    db2 = tmp_path / "t.db"
    srv = _server(db2)
    _hello(srv)
    srv.store.db.execute("PRAGMA query_only=ON")  # SQLite refuses writes: "readonly database"
    r = _send(srv, _batch(range(3), 0.1 * np.arange(3), _rows(rng, 3)))
    assert r[0].code == "unavailable" and srv.store.count_observations() == 0
    srv.close()


def test_store_fault_is_a_store_error():
    assert issubclass(StoreFault, StoreError)


# ---- case 10: the documented map request answer ----------------------------------------------------


def test_case10_map_request_with_the_current_version_gets_version_minus_one():
    srv = _server()
    _hello(srv)
    rng = np.random.default_rng(15)
    _send(srv, _batch(range(100), 0.125 * np.arange(100), _rows(rng, 100)))
    srv.update_map()
    v = srv.map_version
    for known, expect in ((-1, v), (v - 1, v), (v, -1), (v + 5, -1)):
        r = _send(srv, M.encode(M.MapRequest("atrvjr_0", known)))
        assert isinstance(r[0], M.MapUpdate) and r[0].map_version == expect, known
        assert (r[0].map is None) == (expect == -1)
    assert M.decode(srv.answer_query(M.encode(M.MapRequest("atrvjr_0", v)))).map_version == -1


# ---- issue 14: bounded resend queue, O(1) per tick ---------------------------------------------------


def test_resend_queue_is_bounded_oldest_dropped_and_counted():
    hub = InProcessHub()
    c = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND, max_pending=100)
    rng = np.random.default_rng(16)
    for i, x in enumerate(_rows(rng, 250)):
        c.add_observation(0.1 * i, x)
    assert c.unacked == 100 and c.stats.dropped == 150
    assert list(c.pending) == list(range(150, 250))


class _SlowServer:
    """A client endpoint whose server acks every batch ``delay`` s (sim time) after it was sent."""

    def __init__(self, srv, robot_id, delay):
        self.srv, self.robot_id, self.delay = srv, robot_id, delay
        self.now, self.inflight, self.batches = 0.0, [], 0

    def send(self, data):
        self.batches += 1
        self.inflight.append((self.now + self.delay, data))

    def receive(self, timeout=0.0):
        due = [d for t, d in self.inflight if t <= self.now]
        self.inflight = [(t, d) for t, d in self.inflight if t > self.now]
        return [r for d in due for r in self.srv.handle(d, self.robot_id)]

    def query(self, data, timeout=1.0):
        return None


def _slow_run(delay, ticks=400):
    srv = _server()
    ep = _SlowServer(srv, "atrvjr_0", delay)
    c = RobotClient(ep, "atrvjr_0", "atrv_jr", GROUND, resend_after_s=0.3, max_resend_s=5.0)
    rng = np.random.default_rng(22)
    for i, x in enumerate(_rows(rng, ticks)):
        ep.now = 0.125 * i
        c.add_observation(ep.now, x)
        c.step(now=ep.now)
    for k in range(200):  # drain
        ep.now = 0.125 * (ticks + k)
        c.step(now=ep.now)
    assert c.unacked == 0 and srv.store.seqs_of("atrvjr_0") == list(range(ticks))
    srv.close()
    return c


def test_resend_timeout_follows_the_ack_round_trip():
    """A server that acks 1 s after each batch (a loaded server): with the fixed 0.3 s timeout every
    observation would be resent about three times; the timeout that follows the measured round trip
    resends a few at the start and then none (and stays at resend_after_s on a fast link)."""
    slow = _slow_run(1.0)
    assert slow.resend_timeout >= 1.0
    assert slow.stats.resent < 0.1 * 400, slow.stats
    fast = _slow_run(0.0)
    assert fast.resend_timeout == 0.3 and fast.stats.resent == 0


class _CountingDict(OrderedDict):
    """The client's pending dict, counting the entries a flush looks at (items() counts them all)."""

    looked = 0

    def get(self, key, default=None):
        _CountingDict.looked += 1
        return super().get(key, default)

    def __contains__(self, key):
        _CountingDict.looked += 1
        return super().__contains__(key)

    def items(self):
        _CountingDict.looked += len(self)
        return super().items()

    def values(self):
        _CountingDict.looked += len(self)
        return super().values()


def test_flush_cost_does_not_grow_with_the_backlog():
    """A server that never answers (the link is down): the entries a tick looks at stay bounded by
    what it sends, however long the backlog grows (before: every pending entry, every tick)."""
    hub = InProcessHub()
    hub.server_endpoint()
    c = RobotClient(
        hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND, max_in_flight=64, resend_after_s=1.0
    )
    c.handle(M.encode(M.Welcome("atrvjr_0", c.schema_id, -1, -1)))
    c.pending = _CountingDict(c.pending)
    x = np.zeros(4)
    looked = []
    for tick in range(4000):
        c.add_observation(0.125 * tick, x)
        _CountingDict.looked = 0
        c.flush(now=0.125 * tick)
        looked.append(_CountingDict.looked)
    assert c.unacked == 4000
    assert max(looked[-1000:]) <= 2 * 64 + 8  # the window's resends, not the 4000-long backlog
    # the window holds: never more than max_in_flight sent and unacked at once
    batches = [M.decode(data.data).seqs for data in hub._server_q.items]  # each one decodes: increasing
    sent = [int(s) for seqs in batches for s in seqs]
    assert sent[8:10] == [0, 8]  # the oldest unacked first, then the new one
    assert all(list(b) == sorted(b) for b in batches)
    assert set(sent) == set(range(64))


@pytest.mark.slow
def test_case7_serve_exits_2_when_its_db_vanishes(tmp_path):
    """`coopsim serve` as a process: the db deleted while serving -> the next batch is refused
    `unavailable` (not acked) and the server exits 2 with a message naming the db."""
    pytest.importorskip("zenoh")
    from test_server_zenoh import _free_port, _ready, _serve, _wait

    from coopsim.server import connect

    address = f"tcp/127.0.0.1:{_free_port()}"
    db = tmp_path / "s.db"
    proc = _serve(address, db, tmp_path / "serve.log")
    try:
        ep = connect(address, "atrvjr_0")
        _ready(ep)
        c = RobotClient(ep, "atrvjr_0", "atrv_jr", GROUND, resend_after_s=0.3)
        rng = np.random.default_rng(17)
        for i, x in enumerate(_rows(rng, 10)):
            c.add_observation(0.125 * i, x)
        assert _wait(lambda: c.unacked == 0, 20, c.step)
        db.unlink()
        for i, x in enumerate(_rows(rng, 5)):
            c.add_observation(2 + 0.125 * i, x)
        assert _wait(lambda: proc.poll() is not None, 20, c.step)
        assert proc.returncode == 2
        log = (tmp_path / "serve.log").read_text()
        assert "vanished" in log and str(db) in log and "Traceback" not in log
        assert c.unacked == 5 and c.stats.errors.get("unavailable", 0) >= 1
        c.close()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_peer_time_budget_drops_a_sender_in_debt_until_it_has_paid():
    now = [0.0]
    q = PeerQueue(rate=0.0, queue=1000, clock=lambda: now[0], time_share=0.2, time_burst=0.5)
    env, other = Envelope("hog", b"x"), Envelope("robot", b"y")
    assert q.put(env) and q.put(other)
    q.charge("hog", 1.0)  # one message took a second of the server's time
    assert not q.put(env) and q.put(other)  # the hog is in debt, the others are not
    now[0] = 2.0  # 0.4 s paid back of 0.5 owed
    assert not q.put(env)
    now[0] = 3.0
    assert q.put(env)
    assert q.dropped == {"hog": 2}
