"""MappingServer over the in-process transport: acks, dedup, restart, late joiner, loss, malformed input."""

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from coopsim.errors import CoopsimError
from coopsim.server import (
    InProcessHub,
    LossyClientEndpoint,
    MappingServer,
    RobotClient,
    ServerConfig,
    Store,
    StoreError,
    TransportError,
    connect,
)
from coopsim.server import messages as M

NAMES = ("laser.free_mean", "laser.free_std", "gps.x", "gps.y", "imu.pitch")
GROUND = ("laser.free_mean", "laser.free_std", "gps.x", "gps.y")
AIR = ("gps.x", "gps.y", "imu.pitch")
CENTRES = np.array([[0.0, 0.0, 0.0, 0.0, 0.0], [6.0, 3.0, 20.0, 0.0, 1.0], [0.0, 6.0, 20.0, 20.0, -1.0]])


def _rows(rng, n, names, start=0):
    """n observations walking through three places (blocks of 40), in ``names`` order."""
    idx = [NAMES.index(k) for k in names]
    place = ((np.arange(start, start + n) // 40) % 3).astype(int)
    return CENTRES[place][:, idx] + rng.normal(scale=0.3, size=(n, len(idx)))


def _server(tmp_path=None, **kw):
    cfg = ServerConfig(**{"min_observations": 60, "map_every": 10_000, "map_period_s": 1e9, **kw})
    db = ":memory:" if tmp_path is None else tmp_path / "server.db"
    return MappingServer(NAMES, cfg, db_path=db)


def _run(server, endpoint, clients, until, max_rounds=10_000, dt=0.25):
    """Alternate robot ticks and server pumps (sim time ``t``) until ``until()``; returns rounds."""
    t = 0.0
    for k in range(max_rounds):
        if until():
            return k
        t += dt
        for c in clients:
            c.step(now=t)
        server.pump(endpoint)
    raise AssertionError("did not converge")


def _stored(server, robot):
    return server.store.seqs_of(robot)


def test_hello_batch_ack_and_dedup():
    hub = InProcessHub()
    srv = _server()
    ep = hub.server_endpoint()
    c = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND)
    rng = np.random.default_rng(0)
    for i, x in enumerate(_rows(rng, 50, GROUND)):
        c.add_observation(0.125 * i, x, heading=0.1)
    _run(srv, ep, [c], lambda: c.unacked == 0)
    assert _stored(srv, "atrvjr_0") == list(range(50))
    # replay the same batch: acked again, stored once
    batch = M.make_batch(
        "atrvjr_0", "atrv_jr", GROUND, range(10), 0.125 * np.arange(10), _rows(rng, 10, GROUND)
    )
    replies = [M.decode(r) for r in srv.handle(M.encode(batch), "atrvjr_0")]
    assert isinstance(replies[0], M.Ack) and replies[0].seqs == tuple(range(10))
    assert srv.store.count_observations() == 50
    assert srv.stats.observations_duplicate >= 10
    # stored rows live in the global space: NaN in imu.pitch, the robot's values elsewhere
    rows = srv.store.recent_observations(100)
    assert np.isnan(rows.X[:, NAMES.index("imu.pitch")]).all()
    assert np.isfinite(rows.X[:, [NAMES.index(n) for n in GROUND]]).all()


def test_restart_from_db_keeps_observations_robots_and_map(tmp_path):
    hub = InProcessHub()
    srv = _server(tmp_path)
    ep = hub.server_endpoint()
    c = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND)
    rng = np.random.default_rng(1)
    for i, x in enumerate(_rows(rng, 150, GROUND)):
        c.add_observation(0.125 * i, x)
    _run(srv, ep, [c], lambda: c.unacked == 0)
    assert srv.update_map() is not None
    version, n_states = srv.map_version, srv.map.n_states
    srv.close()

    srv2 = _server(tmp_path)
    assert srv2.store.count_observations() == 150
    assert "atrvjr_0" in srv2.robots and srv2.map_version == version and srv2.map.n_states == n_states
    # the robot was not told about the restart: it keeps numbering and is acked without a new hello
    for i, x in enumerate(_rows(rng, 20, GROUND, start=150)):
        c.add_observation(0.125 * (150 + i), x)
    hub2 = InProcessHub()
    c.endpoint = hub2.client_endpoint("atrvjr_0")
    _run(srv2, hub2.server_endpoint(), [c], lambda: c.unacked == 0)
    assert _stored(srv2, "atrvjr_0") == list(range(170))
    assert c.stats.hellos == 1
    srv2.close()


def test_store_refuses_foreign_or_mismatched_db(tmp_path):
    srv = _server(tmp_path)
    srv.close()
    with pytest.raises(StoreError, match="feature dims"):
        MappingServer(NAMES[:2], ServerConfig(), db_path=tmp_path / "server.db")
    bad = tmp_path / "junk.db"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="junk.db"):
        MappingServer(NAMES, ServerConfig(), db_path=bad)
    with pytest.raises(StoreError, match="does not exist"):
        MappingServer(NAMES, ServerConfig(), db_path=tmp_path / "no" / "such.db")


def test_late_joiner_gets_the_current_map_at_once():
    hub = InProcessHub()
    srv = _server()
    ep = hub.server_endpoint()
    ep.set_query_handler(srv.answer_query)
    a = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND)
    rng = np.random.default_rng(2)
    for i, x in enumerate(_rows(rng, 240, GROUND)):
        a.add_observation(0.125 * i, x)
    _run(srv, ep, [a], lambda: a.unacked == 0)
    srv.update_map()
    assert srv.map_version >= 0
    # joiner: its hello is answered with Welcome + the current map, no map update needed
    b = RobotClient(hub.client_endpoint("blimp_0"), "blimp_0", "blimp", AIR)
    updates_before = srv.stats.map_updates
    b.flush(now=0.0)  # hello
    srv.pump(ep)
    b.poll()
    assert b.welcomed and b.map_version == srv.map_version
    assert b.map is not None and b.map.n_states == srv.map.n_states
    assert srv.stats.map_updates == updates_before
    # and through the transport's query (queryable over Zenoh)
    c = RobotClient(hub.client_endpoint("blimp_1"), "blimp_1", "blimp", AIR)
    assert c.fetch_map() and c.map_version == srv.map_version
    assert not c.fetch_map()  # nothing newer


@pytest.mark.parametrize("loss", [0.3])
def test_no_observation_lost_under_packet_loss(loss):
    """30 % loss both ways (and 10 % duplicates): every observation is stored exactly once, counted."""
    hub = InProcessHub()
    srv = _server(map_every=300, min_observations=60)
    ep = hub.server_endpoint()
    ep.set_query_handler(srv.answer_query)
    rng = np.random.default_rng(3)
    spec = {"atrvjr_0": ("atrv_jr", GROUND), "blimp_0": ("blimp", AIR)}
    ends = {}
    clients = []
    for k, (rid, (kind, names)) in enumerate(spec.items()):
        lossy = LossyClientEndpoint(hub.client_endpoint(rid), np.random.default_rng(10 + k), loss, 0.1)
        c = RobotClient(lossy, rid, kind, names, resend_after_s=0.5, max_batch=32)
        clients.append(c)
        ends[rid] = lossy
    n = 600
    produced = {rid: 0 for rid in spec}
    t = 0.0
    # produce while running (observations keep arriving during the loss), then drain
    for step in range(n):
        t += 0.125
        for c in clients:
            c.add_observation(t, _rows(rng, 1, c.feature_names, start=step)[0], heading=0.0)
            produced[c.robot_id] += 1
            c.step(now=t)
        srv.pump(ep)
    rounds = 0
    while any(c.unacked for c in clients):
        t += 0.125
        for c in clients:
            c.step(now=t)
        srv.pump(ep)
        rounds += 1
        assert rounds < 2000
    for c in clients:
        seqs = _stored(srv, c.robot_id)
        assert seqs == list(range(produced[c.robot_id])), c.robot_id  # all, once each, none invented
        assert c.stats.acked == produced[c.robot_id] and c.stats.rejected == 0
        st = ends[c.robot_id].stats
        assert st["dropped_out"] > 0.2 * st["sent"] and st["dropped_in"] > 0  # the loss really happened
        assert c.stats.resent > 0
    assert srv.store.count_observations() == 2 * n
    assert srv.stats.observations_duplicate > 0
    assert srv.stats.map_updates >= 1


# ------------------------------------------------------------------------------------ malformed input


def _wire(msg):
    return json.loads(M.encode(msg))


def _enc(obj):
    return json.dumps(obj).encode()


def _good_batch(seq0=0, n=4, robot="atrvjr_0", t0=0.0):
    rng = np.random.default_rng(seq0)
    return M.make_batch(
        robot,
        "atrv_jr",
        GROUND,
        np.arange(seq0, seq0 + n),
        t0 + 0.125 * np.arange(n),
        rng.normal(size=(n, 4)),
    )


def _malformed_cases():
    """(name, bytes, sender, expected error code): at least ten kinds of bad message."""
    b = _wire(_good_batch(100))
    cases = []
    raw = M.encode(_good_batch(100))
    cases.append(("truncated", raw[: len(raw) // 2], "atrvjr_0", "malformed"))
    cases.append(("empty", b"", "atrvjr_0", "malformed"))
    cases.append(("foreign_bytes", bytes(range(256)) * 4, "atrvjr_0", "malformed"))
    cases.append(("not_an_object", b"[1,2,3]", "atrvjr_0", "malformed"))
    cases.append(("wrong_version", _enc({**b, "v": 99}), "atrvjr_0", "version"))
    cases.append(("unknown_type", _enc({**b, "type": "teleport"}), "atrvjr_0", "unknown_type"))
    cases.append(("wrong_type_seqs", _enc({**b, "seqs": "0,1,2,3"}), "atrvjr_0", "bad_type"))
    cases.append(("wrong_type_robot", _enc({**b, "robot_id": 7}), "atrvjr_0", "bad_type"))
    nan = _good_batch(100)
    feats = nan.features.copy()
    feats[1, 2] = np.nan
    nanb = M.make_batch("atrvjr_0", "atrv_jr", GROUND, nan.seqs, nan.times, feats, np.ones_like(nan.present))
    cases.append(("nan_in_present_dim", M.encode(nanb), "atrvjr_0", "non_finite"))
    cases.append(
        (
            "inf_time",
            _enc({**b, "times": M.encode_array(np.array([0, np.inf, 1, 2.0]))}),
            "atrvjr_0",
            "non_finite",
        )
    )
    cases.append(
        (
            "duplicate_seq",
            _enc({**b, "seqs": M.encode_array(np.array([100, 101, 101, 102]))}),
            "atrvjr_0",
            "duplicate",
        )
    )
    cases.append(
        (
            "out_of_order_seq",
            _enc({**b, "seqs": M.encode_array(np.array([100, 102, 101, 103]))}),
            "atrvjr_0",
            "out_of_order",
        )
    )
    cases.append(
        (
            "time_backwards",
            _enc({**b, "times": M.encode_array(np.array([3.0, 2.0, 1.0, 0.0]))}),
            "atrvjr_0",
            "out_of_order",
        )
    )
    big = {**b, "features": {"__nd__": ["<f8", [10**6, 10**3], ""]}}
    cases.append(("oversized_array", _enc(big), "atrvjr_0", "too_large"))
    cases.append(
        ("oversized_batch", M.encode(_good_batch(0, n=M.MAX_BATCH_ROWS + 1)), "atrvjr_0", "too_large")
    )
    cases.append(
        (
            "bad_base64",
            _enc({**b, "headings": {"__nd__": ["<f8", [4], "@@@@" * 8]}}),
            "atrvjr_0",
            "bad_base64",
        )
    )
    cases.append(
        ("shape_mismatch", _enc({**b, "present": M.encode_array(np.ones((4, 3), bool))}), "atrvjr_0", "shape")
    )
    cases.append(("unknown_robot", M.encode(_good_batch(0, robot="ghost_0")), "ghost_0", "unknown_robot"))
    cases.append(("robot_mismatch", M.encode(_good_batch(100)), "blimp_0", "robot_mismatch"))
    cases.append(("schema_mismatch", _enc({**b, "schema_id": "0123456789abcdef"}), "atrvjr_0", "schema"))
    hello = _wire(M.Hello("atrvjr_0", "atrv_jr", GROUND))
    cases.append(
        (
            "unknown_feature",
            _enc({**hello, "feature_names": ["laser.free_mean", "sonar.7"]}),
            "atrvjr_0",
            "unknown_feature",
        )
    )
    cases.append(("bad_name", _enc({**hello, "robot_id": "a/b/**"}), "atrvjr_0", "bad_value"))
    cases.append(("server_message_to_server", M.encode(M.Ack("atrvjr_0", (1,))), "atrvjr_0", "unexpected"))
    cases.append(("extra_field", _enc({**b, "teleport": True}), "atrvjr_0", "malformed"))
    cases.append(("deep_nesting", b"[" * 50_000 + b"]" * 50_000, "atrvjr_0", "malformed"))
    # a new seq after the stored stream (last stored: t = 10) claiming an earlier time
    stale = M.make_batch("atrvjr_0", "atrv_jr", GROUND, [1000], [0.0], np.zeros((1, 4)))
    cases.append(("stale_time_after_stored", M.encode(stale), "atrvjr_0", "out_of_order"))
    return cases


def test_malformed_messages_get_errors_and_the_server_keeps_serving():
    srv = _server()
    for data in (M.encode(M.Hello("atrvjr_0", "atrv_jr", GROUND)), M.encode(_good_batch(0, n=10, t0=0.0))):
        srv.handle(data, "atrvjr_0")
    # stored stream: seqs 0..9 at t=0..1.125; any new seq must keep time order against it
    gap = M.make_batch("atrvjr_0", "atrv_jr", GROUND, [20], [10.0], np.zeros((1, 4)))
    srv.handle(M.encode(gap), "atrvjr_0")
    cases = _malformed_cases()
    kinds = set()
    for name, data, sender, code in cases:
        replies = srv.handle(data, sender)
        assert len(replies) == 1, name
        err = M.decode(replies[0])
        assert isinstance(err, M.Error), name
        assert err.code == code, (name, err)
        kinds.add(code)
        # still serving: a valid batch right after is acked
        ok = [M.decode(r) for r in srv.handle(M.encode(_good_batch(21, n=1, t0=10.0)), "atrvjr_0")]
        assert isinstance(ok[0], M.Ack), name
    assert len(cases) >= 20 and len(kinds) >= 12
    assert sum(srv.stats.errors.values()) == len(cases)
    assert set(srv.store.seqs_of("atrvjr_0")) == set(range(10)) | {20, 21}  # nothing bad stored


def test_random_mutations_never_break_the_server():
    rng = np.random.default_rng(5)
    srv = _server()
    srv.handle(M.encode(M.Hello("atrvjr_0", "atrv_jr", GROUND)), "atrvjr_0")
    valid = [M.encode(_good_batch(10 * k, n=3, t0=float(k))) for k in range(30)]
    for k in range(300):
        raw = bytearray(valid[k % 30])
        for _ in range(int(rng.integers(1, 6))):
            raw[int(rng.integers(len(raw)))] = int(rng.integers(256))
        for reply in srv.handle(bytes(raw), "atrvjr_0"):
            assert isinstance(M.decode(reply), M.Ack | M.Error)
    ok = M.decode(srv.handle(M.encode(_good_batch(10_000, n=2, t0=1e6)), "atrvjr_0")[0])
    assert isinstance(ok, M.Ack) and ok.seqs == (10_000, 10_001)
    assert srv.stats.errors.get("internal", 0) == 0


def test_client_rejects_bad_ids_and_connect_rejects_bad_addresses():
    with pytest.raises(CoopsimError):
        RobotClient(InProcessHub().client_endpoint("x"), "bad/id", "atrv_jr", GROUND)
    for address in ("inproc", "", "localhost", "tcp/127.0.0.1:99999", "tcp/127.0.0.1:7447,bogus"):
        with pytest.raises(TransportError):
            connect(address, "atrvjr_0")
    with pytest.raises(TransportError):
        connect("tcp/127.0.0.1:7447", "bad/robot")
    with pytest.raises(CoopsimError):
        ServerConfig(map_every=0)
    with pytest.raises(StoreError):
        Store(":memory:", NAMES, synchronous="OFF")


def test_background_mapping_acks_during_the_fit_and_publishes_the_same_map():
    rng = np.random.default_rng(6)
    X = _rows(rng, 200, GROUND)
    hello = M.encode(M.Hello("atrvjr_0", "atrv_jr", GROUND))
    first = M.encode(M.make_batch("atrvjr_0", "atrv_jr", GROUND, range(100), 0.125 * np.arange(100), X[:100]))
    more = M.encode(
        M.make_batch("atrvjr_0", "atrv_jr", GROUND, range(100, 200), 0.125 * np.arange(100, 200), X[100:])
    )
    sync, bg = _server(map_every=100), _server(map_every=100, background_mapping=True)
    for srv in (sync, bg):
        srv.handle(hello, "atrvjr_0")
        srv.handle(first, "atrvjr_0")
    ref = sync.maybe_update_map()
    assert ref is not None and bg.maybe_update_map() is None  # fit started in the worker
    assert bg._job is not None
    # ingest and acks go on while the fit runs
    ack = M.decode(bg.handle(more, "atrvjr_0")[0])
    assert isinstance(ack, M.Ack) and len(ack.seqs) == 100
    for _ in range(2000):
        data = bg.maybe_update_map()
        if data is not None:
            break
        time.sleep(0.005)
    got = M.decode(data)
    assert got.map_version == 0 and got.map == M.decode(ref).map
    # the 100 observations that arrived during the fit still count towards the next update
    assert bg.map_due()
    bg.close()
    sync.close()


def test_warm_start_map_is_served_at_once_and_continued(tmp_path):
    """A map file given at start (5.5 warm start) is version 0 before any observation; ids continue."""
    src = _server()
    hub = InProcessHub()
    ep = hub.server_endpoint()
    c = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND)
    rng = np.random.default_rng(7)
    for i, x in enumerate(_rows(rng, 240, GROUND)):
        c.add_observation(0.125 * i, x)
    _run(src, ep, [c], lambda: c.unacked == 0)
    src.update_map()
    path = tmp_path / "warm.json"
    src.map.save(path)
    from coopsim.topo.map import TopologicalMap

    warm = TopologicalMap.load(path)
    cfg = ServerConfig(min_observations=60, map_every=100)
    srv = MappingServer(NAMES, cfg, db_path=tmp_path / "w.db", initial_map=warm)
    assert srv.map_version == 0 and srv.map.state_ids == warm.state_ids
    replies = [M.decode(r) for r in srv.handle(M.encode(M.Hello("blimp_0", "blimp", AIR)), "blimp_0")]
    assert isinstance(replies[1], M.MapUpdate) and replies[1].map_version == 0
    # new observations refine it; ids of kept states stay, new ids are never reused ones
    b = RobotClient(hub.client_endpoint("blimp_0"), "blimp_0", "blimp", AIR)
    for i, x in enumerate(_rows(rng, 120, AIR)):
        b.add_observation(0.125 * i, x)
    _run(srv, ep, [b], lambda: b.unacked == 0 and srv.map_version >= 1)
    assert min(srv.map.state_ids) >= 0 and srv.map.next_id >= warm.next_id
    # the db holds the maps: a restart without an initial map resumes the stored one
    srv.close()
    again = MappingServer(NAMES, ServerConfig(), db_path=tmp_path / "w.db")
    assert again.map_version >= 1 and again.map.state_ids == srv.map.state_ids
    again.close()


def test_serve_feature_names_from_file_flag_or_db(tmp_path):
    import argparse

    from coopsim.commands.serve import _feature_names

    def ns(**kw):
        base = {"features": None, "feature_names": None, "scenario": None, "db": str(tmp_path / "f.db")}
        return argparse.Namespace(**{**base, **kw})

    (tmp_path / "f.json").write_text(json.dumps(list(NAMES)))
    (tmp_path / "f.txt").write_text("# global dims\n" + "\n".join(NAMES) + "\n")
    assert _feature_names(ns(features=str(tmp_path / "f.json")), None) == NAMES
    assert _feature_names(ns(features=str(tmp_path / "f.txt")), None) == NAMES
    assert _feature_names(ns(feature_names=",".join(NAMES)), None) == NAMES
    MappingServer(NAMES, ServerConfig(), db_path=tmp_path / "f.db").close()
    assert _feature_names(ns(), None) == NAMES  # from the existing db
    from coopsim.agents.topological import global_feature_names
    from coopsim.scenario import load

    quake = Path(__file__).parents[1] / "scenarios" / "earthquake.toml"
    got = _feature_names(ns(scenario=str(quake), db=str(tmp_path / "q.db")), None)
    assert got == global_feature_names(load(quake)) and "gps.x" in got
    (tmp_path / "bad.json").write_text('["a", 3]')
    for kw, msg in [
        ({"features": str(tmp_path / "bad.json")}, "list of strings"),
        ({"features": str(tmp_path / "missing.txt")}, "cannot read"),
        ({"feature_names": "a,a"}, "unique"),
        ({"features": str(tmp_path / "f.txt"), "feature_names": "a"}, "not both"),
        ({"db": str(tmp_path / "new.db")}, "no feature names"),
        ({"scenario": str(tmp_path / "nope.toml")}, "nope.toml"),
        ({"scenario": "scenarios/earthquake.toml", "feature_names": "a"}, "not both"),
    ]:
        with pytest.raises(CoopsimError, match=msg):
            _feature_names(ns(**kw), None)


def test_backlog_goes_out_in_a_window_oldest_first():
    hub = InProcessHub()
    srv = _server()
    ep = hub.server_endpoint()
    c = RobotClient(
        hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND, max_batch=50, max_in_flight=100
    )
    rng = np.random.default_rng(8)
    for i, x in enumerate(_rows(rng, 1000, GROUND)):
        c.add_observation(0.125 * i, x)
    c.flush(now=0.0)
    srv.pump(ep)
    c.poll()
    assert c.welcomed
    assert c.flush(now=0.1) == 2 and hub.pending_to_server == 2  # 100 observations, not 1000
    assert c.flush(now=0.2) == 0  # window full until acks come back
    srv.pump(ep)
    c.poll()
    assert srv.store.seqs_of("atrvjr_0") == list(range(100)) and c.unacked == 900
    _run(srv, ep, [c], lambda: c.unacked == 0)
    assert srv.store.seqs_of("atrvjr_0") == list(range(1000)) and srv.stats.observations_duplicate == 0


def test_serve_limits_blas_threads_before_numpy_loads(monkeypatch):
    from coopsim.commands.serve import _BLAS_ENV, _limit_blas_threads

    for var in _BLAS_ENV:
        monkeypatch.delenv(var, raising=False)
    _limit_blas_threads(None)
    assert all(os.environ[v] == "1" for v in _BLAS_ENV)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
    monkeypatch.delenv("OMP_NUM_THREADS")
    _limit_blas_threads(None)  # an explicit environment wins over the default
    assert os.environ["OPENBLAS_NUM_THREADS"] == "3" and os.environ["OMP_NUM_THREADS"] == "3"
    _limit_blas_threads(2)  # and the flag over the environment
    assert all(os.environ[v] == "2" for v in _BLAS_ENV)
    with pytest.raises(CoopsimError, match="blas-threads"):
        _limit_blas_threads(0)


def test_store_feature_iterator_reads_what_iter_observations_reads(tmp_path):
    """Store.iter_observation_features (the report's map measures) yields the robot ids, times and
    features of iter_observations, in arrival order, across chunk boundaries and with NaN kept."""
    rng = np.random.default_rng(3)
    store = Store(tmp_path / "s.db", NAMES, synchronous="NORMAL")
    for k, rid in enumerate(("atrvjr_0", "blimp_0", "atrvjr_0", "blimp_0")):
        n = 9 + k
        X = rng.normal(size=(n, len(NAMES)))
        X[rng.random(X.shape) < 0.3] = np.nan
        seqs = np.arange(n) + 100 * k
        store.add_observations(rid, seqs, 0.5 * seqs, np.zeros(n), X)
    ref = list(store.iter_observations(chunk=8))
    got = list(store.iter_observation_features(chunk=8))
    assert len(got) == len(ref) == 6  # 42 rows: five chunks of 8 and one of 2
    for r, (robots, t, X) in zip(ref, got, strict=True):
        assert robots == r.robot_ids and all(isinstance(x, str) for x in robots)
        assert np.array_equal(t, r.times)
        assert np.array_equal(X, r.X, equal_nan=True) and X.flags.writeable
    store.close()
