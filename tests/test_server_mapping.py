"""What the mapping server learns (issue 10): links with the temporal model whose counts cover the whole
mission and survive a restart, and co-observation rows joining a blimp's and the ATRV-Jr's views of one
place. Synthetic streams through the real MappingServer (in-process, no transport)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.server import MappingServer, ServerConfig, Store, StoreError
from coopsim.server import messages as M
from coopsim.server.builder import assign_states


def _feed(srv, robot, kind, names, X, times, positions=None, headings=None, seq0=0, chunk=100):
    srv.handle(M.encode(M.Hello(robot, kind, names)))
    for a in range(0, len(X), chunk):
        sl = slice(a, a + chunk)
        seqs = np.arange(seq0 + a, seq0 + a + len(X[sl]))
        pos = None if positions is None else positions[sl]
        head = None if headings is None else headings[sl]
        batch = M.make_batch(robot, kind, names, seqs, times[sl], X[sl], headings=head, positions=pos)
        replies = [M.decode(r) for r in srv.handle(M.encode(batch))]
        assert any(isinstance(r, M.Ack) and len(r.seqs) == len(seqs) for r in replies), replies


# ------------------------------------------------------------------------ links: the temporal model

TWO = ("laser.free_mean", "laser.free_std")


def _ambiguous_stream(rng, dwell=40, visits=6):
    """Two places that differ only in dim 2; in the middle half of every dwell dim 2 is missing, so the
    static posteriors are ~1/2 : 1/2 there. True place switches: visits - 1."""
    rows, place = [], []
    for v in range(visits):
        p = v % 2
        x = np.column_stack([rng.normal(0.0, 1.0, dwell), rng.normal(6.0 * p, 0.5, dwell)])
        x[dwell // 4 : 3 * dwell // 4, 1] = np.nan
        rows.append(x)
        place += [p] * dwell
    return np.vstack(rows), np.array(place)


def test_server_links_use_the_temporal_model_not_products_of_posteriors():
    """Through ambiguous stretches the forward-backward keeps the robot where the unambiguous rows
    around them put it: off-diagonal expected counts ~ the true number of switches (5), where the
    product of independent posteriors post_t(i) post_{t+1}(j) adds ~1/2 per ambiguous step (~60)."""
    rng = np.random.default_rng(0)
    X, place = _ambiguous_stream(rng)
    srv = MappingServer(TWO, ServerConfig(min_observations=30, map_every=10**6, map_period_s=1e9))
    _feed(srv, "atrvjr_0", "atrv_jr", TWO, X, 0.125 * np.arange(len(X)))
    assert srv.update_map() is not None
    m = srv.map
    assert m.n_states == 2
    post = assign_states(m, X)[0]
    amb = np.isnan(X[:, 1])
    # the static posteriors really are ambiguous there (the two states' dim-1 marginals differ a little)
    dev = np.abs(post[amb, 0] - 0.5)
    assert np.mean(dev) < 0.1 and np.quantile(dev, 0.9) < 0.15
    product = np.einsum("ti,tj->ij", post[:-1], post[1:])
    C = m.links["atrvjr_0"].counts
    switches = int(np.sum(place[1:] != place[:-1]))
    off = C.sum() - np.trace(C)
    assert C.sum() == pytest.approx(len(X) - 1)
    assert switches <= off + 0.5 < 2 * switches, off  # measured: 7.7 (A converged at a_ij ~ 0.04)
    assert product.sum() - np.trace(product) > 10 * switches  # what the old builder counted (~60)
    # and the per-kind links pool the robot's counts
    np.testing.assert_allclose(m.links["kind:atrv_jr"].counts, C)


def test_link_counts_accumulate_over_the_whole_stream_and_survive_a_restart(tmp_path):
    """A stream 4x the buffer, mapped every 150 rows: every transition counted exactly once (counts sum
    to T - 1) although the buffer never holds more than 300 rows; a restarted server keeps the counts
    and counts only what is new."""
    rng = np.random.default_rng(1)
    centres = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    place = (np.arange(1300) // 50) % 3
    X = centres[place] + rng.normal(0.0, 0.4, (1300, 2))
    t = 0.125 * np.arange(1300)
    cfg = ServerConfig(min_observations=60, map_every=150, map_period_s=1e9, buffer_size=300)
    db = tmp_path / "links.db"
    srv = MappingServer(TWO, cfg, db_path=db)
    srv.handle(M.encode(M.Hello("atrvjr_0", "atrv_jr", TWO)))
    for a in range(0, 1200, 50):
        seqs = np.arange(a, a + 50)
        srv.handle(M.encode(M.make_batch("atrvjr_0", "atrv_jr", TWO, seqs, t[seqs], X[seqs])))
        srv.maybe_update_map()
    srv.update_map()
    m = srv.map
    assert m.n_states == 3 and srv.stats.map_updates >= 7
    C = m.links["atrvjr_0"].counts
    assert C.sum() == pytest.approx(1199, abs=1e-6)  # 4x the buffer, each transition once
    switches = int(np.sum(place[1:1200] != place[:1199]))
    assert abs(C.sum() - np.trace(C) - switches) < 1.0
    assert srv.map_update.annotations["link_seqs"] == {"atrvjr_0": 1199}
    srv.close()

    again = MappingServer(TWO, cfg, db_path=db)
    np.testing.assert_allclose(again.map.links["atrvjr_0"].counts, C)
    seqs = np.arange(1200, 1300)
    again.handle(M.encode(M.make_batch("atrvjr_0", "atrv_jr", TWO, seqs, t[seqs], X[seqs])))
    again.update_map()
    C2 = again.map.links["atrvjr_0"].counts
    assert again.map.n_states == 3 and C2.sum() == pytest.approx(1299, abs=1e-6)  # +100, none twice
    again.close()


# --------------------------------------------------------------------------- co-observation rows

GROUND = ("cam.hue.mu1", "cam.sat.mu1")
AIR = ("down_cam.hue.mu1", "down_cam.sat.mu1")
NAMES = GROUND + AIR
#: four places: where they are (m), what the ATRV-Jr's camera sees, what the blimp's down camera sees
XY = np.array([[0.0, 0.0], [40.0, 0.0], [0.0, 40.0], [40.0, 40.0]])
G_MU = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0]])
A_MU = np.array([[4.0, 4.0], [0.0, 4.0], [4.0, 0.0], [0.0, 0.0]])


def _coobs_streams(seed, dwell=30, cycles=4):
    """The ATRV-Jr visits places 0, 1, 2, 3 in turn; the blimp flies over it at places 0 and 1 (same
    instants, within 3 m) and is at the other far place while the ATRV-Jr is at 2 or 3."""
    rng = np.random.default_rng(seed)
    g_place = np.tile(np.repeat(np.arange(4), dwell), cycles)
    a_place = np.array([0, 1, 3, 2])[g_place]
    n = len(g_place)
    Xg = G_MU[g_place] + rng.normal(0.0, 0.4, (n, 2))
    Xa = A_MU[a_place] + rng.normal(0.0, 0.4, (n, 2))
    Pg = XY[g_place] + rng.normal(0.0, 1.0, (n, 2))
    Pa = XY[a_place] + rng.normal(0.0, 1.0, (n, 2))
    return Xg, Xa, Pg, Pa, g_place, a_place


def _coobs_server(seed, radius, per_view=False):
    Xg, Xa, Pg, Pa, g_place, a_place = _coobs_streams(seed)
    t = 0.125 * np.arange(len(Xg))
    # lock-step times: coobs_dt_s = 0.1 keeps the joins to the same tick (with the default 0.3 s, the
    # ATRV-Jr's last rows at place 2 also join the blimp's first rows there as they swap places)
    cfg = ServerConfig(
        min_observations=60,
        map_every=10**6,
        map_period_s=1e9,
        random_state=seed,
        coobs_radius_m=radius,
        coobs_dt_s=0.1,
        em_per_view=per_view,
    )
    srv = MappingServer(NAMES, cfg)
    _feed(srv, "atrvjr_0", "atrv_jr", GROUND, Xg, t, Pg)
    _feed(srv, "blimp_0", "blimp", AIR, Xa, t, Pa)
    assert srv.update_map() is not None
    return srv, Xg, Xa, g_place, a_place


def _shared_places(srv, Xg, Xa, g_place, a_place):
    """Co-observed places (0, 1) where the state most of the ATRV-Jr's rows belong to (by the marginal
    over its dims) is the state most of the blimp's rows belong to."""
    m = srv.map
    full = np.full((len(Xg), 4), np.nan)
    g, a = full.copy(), full.copy()
    g[:, :2], a[:, 2:] = Xg, Xa
    sg, sa = assign_states(m, g)[1], assign_states(m, a)[1]
    out = []
    for p in (0, 1):
        kg = np.bincount(sg[g_place == p]).argmax()
        ka = np.bincount(sa[a_place == p]).argmax()
        if kg == ka:
            out.append((p, m.state_ids[kg]))
    return out


@pytest.mark.parametrize("per_view", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_coobservation_rows_put_ground_and_air_views_of_a_place_in_one_state(seed, per_view):
    """The two kinds' feature blocks share no dimension: only the joined rows (blimp over the ATRV-Jr)
    tell the EM that they see the same place. With them, at both co-observed places the ATRV-Jr's rows
    and the blimp's rows belong to one state, whose visits count both kinds; without them
    (coobs_radius_m = 0) they do not. Both with one EM over all dims and with one EM per view
    (``em_per_view``), where the joined rows are what merges the views' states."""
    srv, Xg, Xa, g_place, a_place = _coobs_server(seed, radius=8.0, per_view=per_view)
    rows = srv.em_rows(list(srv._recent))
    joined = [e for e in rows if len(e.members) == 2]
    # one joined row per instant the blimp was over the ATRV-Jr (places 0 and 1), replacing both singles
    assert len(joined) == int(np.sum(g_place <= 1))
    assert len(rows) == 2 * len(Xg) - len(joined)
    assert all(
        np.isfinite(e.row).all() and {r.kind for r in e.members} == {"atrv_jr", "blimp"} for e in joined
    )
    shared = _shared_places(srv, Xg, Xa, g_place, a_place)
    assert [p for p, _ in shared] == [0, 1]
    visits = srv.map_update.annotations["visits"]
    for _, sid in shared:
        assert visits[str(sid)]["atrv_jr"] > 0 and visits[str(sid)]["blimp"] > 0
        mu = srv.map.state(sid).means[0]
        p = [p for p, s in shared if s == sid][0]
        np.testing.assert_allclose(mu, np.concatenate([G_MU[p], A_MU[p]]), atol=0.3)
    off, Xg, Xa, g_place, a_place = _coobs_server(seed, radius=0.0, per_view=per_view)
    assert not any(len(e.members) == 2 for e in off.em_rows(list(off._recent)))
    assert len(_shared_places(off, Xg, Xa, g_place, a_place)) < 2


@pytest.mark.parametrize("per_view", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_views_of_one_place_taken_at_different_times_join_by_default(seed, per_view):
    """The blimp flies over every place, but never while the ATRV-Jr is there (it runs two places
    ahead). With the default ``coobs_dt_s`` (any time) the two views of each place join, and at all
    four places the ATRV-Jr's rows and the blimp's rows belong to one state; with the same-instant
    rule (0.3 s) nothing joins and the kinds' states are unrelated."""
    rng = np.random.default_rng(seed)
    dwell, cycles = 30, 4
    g_place = np.tile(np.repeat(np.arange(4), dwell), cycles)
    a_place = (g_place + 2) % 4
    n = len(g_place)
    Xg = G_MU[g_place] + rng.normal(0.0, 0.4, (n, 2))
    Xa = A_MU[a_place] + rng.normal(0.0, 0.4, (n, 2))
    Pg = XY[g_place] + rng.normal(0.0, 1.0, (n, 2))
    Pa = XY[a_place] + rng.normal(0.0, 1.0, (n, 2))
    t = 0.125 * np.arange(n)
    shared = {}
    for dt in (ServerConfig().coobs_dt_s, 0.3):
        cfg = ServerConfig(
            min_observations=60,
            map_every=10**6,
            map_period_s=1e9,
            random_state=seed,
            coobs_dt_s=dt,
            em_per_view=per_view,
        )
        srv = MappingServer(NAMES, cfg)
        _feed(srv, "atrvjr_0", "atrv_jr", GROUND, Xg, t, Pg)
        _feed(srv, "blimp_0", "blimp", AIR, Xa, t, Pa)
        assert srv.update_map() is not None
        joined = [e for e in srv.em_rows(list(srv._recent)) if len(e.members) == 2]
        m = srv.map
        g, a = np.full((n, 4), np.nan), np.full((n, 4), np.nan)
        g[:, :2], a[:, 2:] = Xg, Xa
        sg, sa = assign_states(m, g)[1], assign_states(m, a)[1]
        same = [
            p
            for p in range(4)
            if np.bincount(sg[g_place == p]).argmax() == np.bincount(sa[a_place == p]).argmax()
        ]
        shared[dt] = (len(joined), same)
    assert ServerConfig().coobs_dt_s == math.inf
    n_any, places_any = shared[math.inf]
    n_now, places_now = shared[0.3]
    assert n_any == n and places_any == [0, 1, 2, 3]  # every row has a partner of the other kind there
    assert n_now == 0 and len(places_now) < 4


def test_coobservation_needs_the_same_instant_and_place():
    srv = MappingServer(NAMES, ServerConfig(coobs_dt_s=0.3, coobs_radius_m=8.0))
    x = np.zeros((1, 2))
    for robot, kind, names, t, pos in (
        ("atrvjr_0", "atrv_jr", GROUND, [0.0, 1.0, 2.0, 3.0], [[0, 0], [0, 0], [0, 0], [np.nan, np.nan]]),
        ("blimp_0", "blimp", AIR, [0.2, 1.5, 2.0, 3.0], [[5, 5], [0, 0], [9, 0], [0, 0]]),
        ("blimp_1", "blimp", AIR, [2.1], [[7.0, 0.0]]),
    ):
        _feed(srv, robot, kind, names, np.repeat(x, len(t), axis=0), np.array(t), np.array(pos, float))
    pairs = sorted(
        tuple(sorted((r.robot_id, r.time) for r in e.members))
        for e in srv.em_rows(list(srv._recent))
        if len(e.members) == 2
    )
    # t=0: 0.2 s and 7.1 m apart -> joined; t=1: 0.5 s apart -> no; t=2: blimp_0 is 9 m away, blimp_1
    # 7 m and 0.1 s -> joined with blimp_1; t=3: the ATRV-Jr has no position -> no
    assert pairs == [(("atrvjr_0", 0.0), ("blimp_0", 0.2)), (("atrvjr_0", 2.0), ("blimp_1", 2.1))]


def _coobs_partners_loop(ta, xa, tb, xb, dt_s, r2):
    """The join as em_rows wrote it before the k-d tree version: every observation of A, in time order,
    against the untaken ones of B in its time window (the oracle of the next test)."""
    taken = np.zeros(len(tb), dtype=bool)
    out = []
    for t, pos in zip(ta, xa, strict=True):
        lo = int(np.searchsorted(tb, t - dt_s, side="left"))
        hi = int(np.searchsorted(tb, t + dt_s, side="right"))
        cand = np.arange(lo, hi)[~taken[lo:hi]]
        d2 = ((xb[cand] - tuple(pos)) ** 2).sum(axis=1)
        cand, d2 = cand[d2 <= r2], d2[d2 <= r2]
        if cand.size == 0:
            out.append(-1)
            continue
        k = int(cand[np.lexsort((d2, np.abs(tb[cand] - t)))[0]])
        taken[k] = True
        out.append(k)
    return out


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("dt_s", [math.inf, 0.3, 0.0])
@pytest.mark.parametrize("impl", ["walk", "walk_python", "kdtree"])
def test_coobservation_join_equals_the_loop(seed, dt_s, impl):
    """The co-observation join (server.coobs: the compiled outward walk in time, the same walk in
    plain Python, the k-d tree) gives the loop's partners exactly, ties included: times on a 0.125-s
    grid with repeats, positions on a 1-m grid (equal distances, pairs exactly at the radius), one
    empty side."""
    from coopsim.server import coobs

    if impl == "walk_python":
        fn = coobs.coobs_partners_walk
        jit, coobs._walk_jit = coobs._walk_jit, None
    else:
        fn = coobs.coobs_partners_walk if impl == "walk" else coobs.coobs_partners_kdtree
        jit = coobs._walk_jit
    try:
        rng = np.random.default_rng(seed)
        n_a, n_b = rng.integers(1, 300, size=2)
        ta = np.sort(0.125 * rng.integers(0, 200, n_a))
        tb = np.sort(0.125 * rng.integers(0, 200, n_b))
        noise = 0.0 if seed % 2 else rng.normal(0, 0.3, (n_a, 2))
        xa = rng.integers(0, 12, (n_a, 2)).astype(float) + noise
        xb = rng.integers(0, 12, (n_b, 2)).astype(float)
        r2 = 8.0**2 if seed < 3 else 2.0**2
        want = _coobs_partners_loop(ta, xa, tb, xb, dt_s, r2)
        assert fn(ta, xa, tb, xb, dt_s, r2) == want
        assert sum(k >= 0 for k in want) > 0 or dt_s == 0.0
        assert fn(ta, xa, tb[:0], xb[:0], dt_s, r2) == [-1] * n_a
        assert fn(ta[:0], xa[:0], tb, xb, dt_s, r2) == []
    finally:
        coobs._walk_jit = jit


def test_coobservation_join_of_two_robots_that_stay_together():
    """Two robots that stay within the radius of each other for the whole buffer (the blimp following
    the ATRV-Jr): every pair is a candidate, and the walk still gives the loop's answer — each row of
    A the untaken row of B nearest in time, all rows joined when B has as many."""
    from coopsim.server.coobs import coobs_partners, coobs_partners_kdtree

    rng = np.random.default_rng(7)
    ta = np.sort(rng.uniform(0, 400, 400))
    tb = np.sort(rng.uniform(0, 400, 500))
    xa, xb = rng.normal(0, 1.5, (400, 2)), rng.normal(0, 1.5, (500, 2))
    want = _coobs_partners_loop(ta, xa, tb, xb, math.inf, 64.0)
    assert coobs_partners(ta, xa, tb, xb, math.inf, 64.0) == want
    assert coobs_partners_kdtree(ta, xa, tb, xb, math.inf, 64.0) == want
    assert min(want) >= 0 and len(set(want)) == 400


# ------------------------------------------------------------------------------ positions in the store


def test_positions_are_stored_and_reloaded_and_an_old_store_is_refused(tmp_path):
    db = tmp_path / "p.db"
    srv = MappingServer(NAMES, ServerConfig(), db_path=db)
    pos = np.array([[1.0, 2.0], [np.nan, np.nan], [3.5, -4.0]])
    _feed(srv, "atrvjr_0", "atrv_jr", GROUND, np.zeros((3, 2)), np.arange(3.0), pos)
    srv.close()
    again = MappingServer(NAMES, ServerConfig(), db_path=db)
    got = [r.position for r in again._recent]
    assert got == [(1.0, 2.0), None, (3.5, -4.0)]
    rows = again.store.recent_observations(10)
    np.testing.assert_array_equal(rows.positions, pos)
    assert np.isnan(rows.X[:, 2:]).all()  # positions are not features
    again.store.db.execute("UPDATE meta SET value='1' WHERE key='schema_version'")
    again.close()
    with pytest.raises(StoreError, match=r"schema version 1 .*no migration.*new --db"):
        Store(db, NAMES)


def test_client_sends_positions_and_refuses_bad_ones():
    from coopsim.server import InProcessHub, RobotClient

    hub = InProcessHub()
    srv = MappingServer(NAMES, ServerConfig())
    ep = hub.server_endpoint()
    c = RobotClient(hub.client_endpoint("atrvjr_0"), "atrvjr_0", "atrv_jr", GROUND)
    c.add_observation(0.0, np.zeros(2), heading=0.1, position=(3.0, 4.0))
    c.add_observation(0.125, np.zeros(2), position=None)
    c.add_observation(0.25, np.zeros(2), position=np.array([-1.0, 2.5]))
    for bad in ((1.0,), (1.0, float("nan")), (1.0, float("inf")), "ab", (1, 2, 3)):
        with pytest.raises(M.MessageError, match="position"):
            c.add_observation(0.5, np.zeros(2), position=bad)
    for t in (0.0, 0.25, 0.5):
        c.step(now=t)
        srv.pump(ep)
    c.poll()
    assert c.unacked == 0
    rows = srv.store.recent_observations(10)
    np.testing.assert_array_equal(rows.positions, [[3.0, 4.0], [np.nan, np.nan], [-1.0, 2.5]])


def test_warm_start_and_long_stretch_keep_every_place():
    """A map of 6 places given at start (5.5 warm start), then 6 buffers' worth of observations of 2 of
    them: the server's map keeps all 6 states with their ids (the map stands for buffer_size / 2 past
    rows, kept as sufficient statistics; the rows that leave the buffer join them)."""
    rng = np.random.default_rng(2)
    centres = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0], [5.0, 5.0], [10.0, 0.0], [0.0, 10.0]])
    place = np.repeat(np.arange(6), 60)
    X = centres[place] + rng.normal(0.0, 0.4, (len(place), 2))
    src = MappingServer(TWO, ServerConfig(min_observations=60, map_every=10**6, map_period_s=1e9))
    _feed(src, "atrvjr_0", "atrv_jr", TWO, X, 0.125 * np.arange(len(X)))
    src.update_map()
    warm = src.map
    assert warm.n_states == 6
    cfg = ServerConfig(min_observations=60, map_every=100, map_period_s=1e9, buffer_size=300)
    srv = MappingServer(TWO, cfg, initial_map=warm)
    near = np.repeat([0, 3], 50)
    Y = centres[np.tile(near, 18)] + rng.normal(0.0, 0.4, (1800, 2))
    srv.handle(M.encode(M.Hello("atrvjr_1", "atrv_jr", TWO)))
    for a in range(0, 1800, 100):
        seqs = np.arange(a, a + 100)
        srv.handle(M.encode(M.make_batch("atrvjr_1", "atrv_jr", TWO, seqs, 0.125 * seqs, Y[seqs])))
        srv.maybe_update_map()
        assert srv.map.state_ids == warm.state_ids, srv.map_version
    assert srv.map_version >= 15
    for sid in warm.state_ids:
        np.testing.assert_allclose(srv.map.state(sid).means[0], warm.state(sid).means[0], atol=0.15)
    # the robot's links: its own transitions only, between the two places it drove
    C = srv.map.links["atrvjr_1"].counts
    assert C.sum() == pytest.approx(1799, abs=1e-6)
    assert int((C.sum(axis=1) > 1).sum()) == 2
