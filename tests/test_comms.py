"""Comms channel model: range, line of sight, relay through the blimp, loss statistics, latency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.world.comms import BASE, CommsConfig, CommsModel


def _wall_los(x_wall: float, z_top: float):
    """LOS blocked by an infinite wall at x = x_wall of height z_top (segment crosses below the top)."""

    def los(p: np.ndarray, q: np.ndarray) -> bool:
        if (p[0] - x_wall) * (q[0] - x_wall) >= 0:
            return True
        s = (x_wall - p[0]) / (q[0] - p[0])
        z = p[2] + s * (q[2] - p[2])
        return z > z_top

    return los


CFG = CommsConfig(
    base_station=(0.0, 0.0, 2.0),
    range_ground=50.0,
    range_air=200.0,
    loss=0.0,
    latency_s=0.1,
    line_of_sight=True,
)


def test_out_of_range_is_lost() -> None:
    cm = CommsModel(CFG, np.random.default_rng(0))
    pos = {"atrvjr_0": (60.0, 0.0, 0.5)}
    assert not cm.link_up("atrvjr_0", BASE, pos)
    assert cm.send("atrvjr_0", BASE, "obs", 0.0, pos) is False
    assert cm.deliver(10.0) == []
    assert cm.stats.lost_no_route == 1 and cm.stats.delivered == 0
    pos = {"atrvjr_0": (40.0, 0.0, 0.5)}
    assert cm.send("atrvjr_0", BASE, "obs", 0.0, pos) is True
    assert cm.deliver(1.0) == [(BASE, "obs")]


def test_air_range_applies_to_the_blimp() -> None:
    cm = CommsModel(CFG, np.random.default_rng(0))
    pos = {"blimp_0": (150.0, 0.0, 30.0), "atrvjr_0": (150.0, 0.0, 0.5)}
    assert cm.link_up("blimp_0", BASE, pos)
    assert not cm.link_up("atrvjr_0", BASE, pos)
    assert cm.link_up("atrvjr_0", "blimp_0", pos)


def test_relay_via_blimp_when_direct_los_blocked() -> None:
    cm = CommsModel(CFG, np.random.default_rng(0), los=_wall_los(20.0, z_top=10.0))
    pos = {"atrvjr_0": (30.0, 0.0, 0.5), "blimp_0": (20.0, 0.0, 40.0)}
    assert not cm.link_up("atrvjr_0", BASE, pos)  # the wall cuts the ground link
    assert cm.link_up("atrvjr_0", "blimp_0", pos) and cm.link_up("blimp_0", BASE, pos)
    assert cm.route("atrvjr_0", BASE, pos) == ("atrvjr_0", "blimp_0", BASE)
    assert cm.send("atrvjr_0", BASE, {"seq": 1}, 1.0, pos)
    assert cm.deliver(1.15) == []  # two hops: 2 x 0.1 s
    msgs = cm.deliver_messages(1.2 + 1e-9)
    assert [m.payload for m in msgs] == [{"seq": 1}] and msgs[0].route == ("atrvjr_0", "blimp_0", BASE)
    assert cm.stats.relayed == 1
    # blimp's own link to the base also blocked -> nothing gets through
    pos_low = {"atrvjr_0": (30.0, 0.0, 0.5), "blimp_0": (25.0, 0.0, 5.0)}
    assert cm.route("atrvjr_0", BASE, pos_low) is None
    assert cm.send("atrvjr_0", BASE, "x", 2.0, pos_low) is False
    # without the LOS requirement the wall is ignored
    cm2 = CommsModel(
        CommsConfig(**{**CFG.__dict__, "line_of_sight": False}),
        np.random.default_rng(0),
        los=_wall_los(20.0, 10.0),
    )
    assert cm2.route("atrvjr_0", BASE, pos) == ("atrvjr_0", BASE)


def test_ground_robot_does_not_relay() -> None:
    cm = CommsModel(CFG, np.random.default_rng(0), los=_wall_los(20.0, z_top=10.0))
    pos = {"atrvjr_0": (30.0, 0.0, 0.5), "atrvjr_1": (20.0, 30.0, 0.5)}
    assert cm.route("atrvjr_0", BASE, pos) is None


@pytest.mark.parametrize("p", [0.1, 0.3])
def test_loss_rate_matches_config(p: float) -> None:
    cfg = CommsConfig(base_station=(0.0, 0.0, 2.0), loss=p, latency_s=0.0, line_of_sight=False)
    cm = CommsModel(cfg, np.random.default_rng(42))
    pos = {"atrvjr_0": (10.0, 0.0, 0.5)}
    n = 4000
    ok = sum(cm.send("atrvjr_0", BASE, i, 0.0, pos) for i in range(n))
    rate = 1.0 - ok / n
    assert abs(rate - p) < 4.0 * math.sqrt(p * (1 - p) / n)
    assert cm.stats.lost_random == n - ok and len(cm.deliver(0.0)) == ok
    # relayed: two hops -> 1 - (1 - p)^2
    cm = CommsModel(
        CommsConfig(**{**cfg.__dict__, "line_of_sight": True}),
        np.random.default_rng(7),
        los=_wall_los(5.0, 10.0),
    )
    pos = {"atrvjr_0": (10.0, 0.0, 0.5), "blimp_0": (5.0, 0.0, 30.0)}
    ok = sum(cm.send("atrvjr_0", BASE, i, 0.0, pos) for i in range(n))
    p2 = 1 - (1 - p) ** 2
    assert abs((1.0 - ok / n) - p2) < 4.0 * math.sqrt(p2 * (1 - p2) / n)


def test_link_degrades_near_the_edge() -> None:
    cm = CommsModel(CFG, np.random.default_rng(0))
    q = [cm.link_quality("atrvjr_0", BASE, {"atrvjr_0": (x, 0.0, 2.0)}) for x in (10, 40, 45, 49.9, 50.1)]
    assert q[0] == 1.0 and q[1] == 1.0
    assert 0.0 < q[3] < q[2] < 1.0 and q[4] == 0.0


def test_latency_and_ordering() -> None:
    cm = CommsModel(CFG, np.random.default_rng(0))
    pos = {"atrvjr_0": (10.0, 0.0, 0.5), "blimp_0": (10.0, 0.0, 20.0)}
    cm.send("atrvjr_0", BASE, "a", 0.30, pos)
    cm.send("blimp_0", BASE, "b", 0.25, pos)
    cm.send(BASE, "atrvjr_0", "c", 0.30, pos)
    assert cm.deliver(0.34) == []
    assert cm.deliver(0.35) == [(BASE, "b")]
    assert cm.deliver(0.40) == [(BASE, "a"), ("atrvjr_0", "c")]  # same arrival time: FIFO
    assert cm.in_flight == 0 and cm.stats.delivered == 3


def test_deterministic_per_seed() -> None:
    cfg = CommsConfig(base_station=(0.0, 0.0, 2.0), loss=0.3, latency_s=0.05, line_of_sight=False)

    def run(seed: int) -> list:
        cm = CommsModel(cfg, np.random.default_rng(seed))
        out = []
        for k in range(200):
            pos = {"atrvjr_0": (0.5 * k, 0.0, 0.5)}
            cm.send("atrvjr_0", BASE, k, 0.1 * k, pos)
            out += cm.deliver(0.1 * k)
        return out

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_config_from_scenario_mapping_and_errors() -> None:
    cfg = CommsConfig.from_scenario(
        {
            "base_station": [3, 47, 5],
            "range_ground": 60.0,
            "range_air": 250.0,
            "loss": 0.02,
            "latency_s": 0.05,
            "line_of_sight": True,
        }
    )
    assert cfg.base_station == (3.0, 47.0, 5.0) and cfg.range_ground == 60.0
    with pytest.raises(ValueError, match="loss"):
        CommsConfig(loss=1.5)
    with pytest.raises(ValueError, match="base_station"):
        CommsConfig.from_scenario({"loss": 0.1})
    cm = CommsModel(cfg, np.random.default_rng(0))
    with pytest.raises(KeyError, match="atrvjr_9"):
        cm.link_up("atrvjr_9", BASE, {})
    with pytest.raises(TypeError):
        CommsModel(cfg, 42)  # type: ignore[arg-type]
