"""Per-robot links across the debris (issue 6): on the earthquake site's main road, the ATRV-Jr drives up
to the road block from both sides (detouring far to the south between them) while the blimp flies
straight over it; the server's A^(atrv_jr) then has near-zero links between the states on the two
sides, where A^(blimp) has them. Synthetic observation streams through the real MappingServer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.agents.topological import gps_standardization
from coopsim.mission_report import debris_links
from coopsim.scenario import load
from coopsim.server import MappingServer, ServerConfig
from coopsim.server import messages as M

NAMES = ("gps.x", "gps.y")


def _track(waypoints: list[tuple[float, float]], speed: float, hz: float = 2.0) -> np.ndarray:
    pts = [np.asarray(waypoints[0], float)]
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=True):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(1, int(np.linalg.norm(b - a) / (speed / hz)))
        pts += [a + (b - a) * k / n for k in range(1, n + 1)]
    return np.array(pts)


def _feed(server: MappingServer, robot: str, kind: str, xy: np.ndarray, rng: np.random.Generator) -> None:
    centre, scale = gps_standardization(load("earthquake"))
    z = (xy + rng.normal(0.0, 1.0, xy.shape) - centre) / scale
    server.handle(M.encode(M.Hello(robot, kind, NAMES)))
    d = np.diff(xy, axis=0, prepend=xy[:1])
    heads = np.arctan2(d[:, 1], d[:, 0])
    for k in range(0, len(z), 200):
        sl = slice(k, k + 200)
        seqs = np.arange(len(z))[sl]
        batch = M.make_batch(robot, kind, NAMES, seqs, seqs * 0.5, z[sl], headings=heads[sl])
        replies = [M.decode(r) for r in server.handle(M.encode(batch))]
        assert any(isinstance(r, M.Ack) and len(r.seqs) == len(seqs) for r in replies)


@pytest.fixture(scope="module")
def links_map():
    sc = load("earthquake")
    rng = np.random.default_rng(3)
    west, east = (50.0, 40.0), (84.0, 40.0)
    # the road block spans x 64.5..67.5 on the main road (y 36..44)
    ground = []
    for _ in range(3):
        ground += [west, (62.0, 40.0), west]
    ground += [(50.0, 10.0), (84.0, 10.0), east]  # the long detour to the east side
    for _ in range(3):
        ground += [(70.0, 40.0), east]
    air = []
    for _ in range(4):
        air += [west, east]
    server = MappingServer(NAMES, ServerConfig(min_observations=50, random_state=0), db_path=":memory:")
    _feed(server, "atrvjr_0", "atrv_jr", _track(ground, 0.8), rng)
    _feed(server, "blimp_0", "blimp", _track(air, 2.0), rng)
    assert server.update_map() is not None
    return server.map, sc


def test_map_has_states_on_both_sides_of_the_block(links_map) -> None:
    m, sc = links_map
    dl = debris_links(m, sc)
    assert m.n_states >= 4
    assert dl["n_pairs"] >= 2


def test_ground_links_across_debris_near_zero_where_blimp_has_them(links_map) -> None:
    m, sc = links_map
    dl = debris_links(m, sc)
    g, a = dl["atrv_jr"], dl["blimp"]
    # the ATRV-Jr never made those transitions: its expected counts there are soft-assignment residue
    assert a["counts"] > 5.0 and g["counts"] < 0.2 * a["counts"]
    assert g["max"] < 0.02
    # (the temporal model keeps the blimp's a_ij at its real crossing rate: ~4 crossings per pair
    # against ~90 steps in each state, a ~ 0.04)
    assert a["max"] > 0.02 and a["max"] > 10 * g["max"]
    assert math.isfinite(g["mean"]) and a["mean"] > 5 * g["mean"]
    # where the blimp's A opens a link across the block, the ATRV-Jr's is near zero
    assert dl["air_open"] >= 2 and dl["air_open_ground_near_zero"] == dl["air_open"]


def test_lossy_radio_loses_no_observation() -> None:
    """30 % loss per hop on the scenario's radio: every observation a robot produced is either stored by
    the server or still in the robot's resend buffer; after the links get a few seconds without new
    data, all are stored."""
    from coopsim.agents.topological import TopologicalConfig
    from coopsim.mission import MissionOptions, _Mission
    from coopsim.scenario import override

    sc = override(load("earthquake"), {"mission.time_limit_s": 25.0, "comms.loss": 0.3})
    run = _Mission(sc, MissionOptions(seed=1, policy_kwargs={"config": TopologicalConfig(learn_s=5.0)}))
    try:
        run.loop()
        clients = {a: r.policy.client for a, r in run.robots.items()}
        produced = sum(c.stats.observations for c in clients.values())
        pending = sum(c.unacked for c in clients.values())
        assert run.radio.comms.stats.lost_random > 0 and sum(c.stats.resent for c in clients.values()) > 0
        assert run.server.store.count_observations() + pending >= produced
        # drain: keep the radio and the server going (robots parked) until every ack is back
        t = run.t
        parked = {a: np.asarray(run.infos[a]["ground_truth"]["position"]) + [0, 0, 0.8] for a in clients}
        for _ in range(400):
            t += 0.125
            run.radio.set_state(t, parked)
            for c in clients.values():
                c.step(t)
            run.radio.pump()
            run._pump_server()
            run.radio.pump()
            if all(c.unacked == 0 for c in clients.values()):
                break
        assert all(c.unacked == 0 for c in clients.values())
        assert run.server.store.count_observations() == produced
    finally:
        run.close()
