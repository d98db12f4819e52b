"""The env gives no GPS fix inside a scenario's ``[[gps_denied]]`` zone (the zones reach the world's
GPS through ``sensors.sky_blockers``), and a fix outside it."""

from __future__ import annotations

import numpy as np

from coopsim.env import parallel_env
from coopsim.scenario import load, override


def _gps_valid(sc, steps: int = 24) -> list[float]:
    env = parallel_env(sc, seed=0)
    try:
        obs, _ = env.reset(seed=0)
        out = []
        for _ in range(steps):
            obs, *_ = env.step({a: np.zeros(3, np.float32) for a in env.agents})
            g = obs["atrvjr_0"].get("gps")
            if g is not None:
                out.append(float(np.asarray(g["valid"]).reshape(-1)[0]))
        return out
    finally:
        env.close()


def test_gps_has_no_fix_inside_a_denied_zone() -> None:
    base = load("earthquake")
    r = next(r for r in base.robots if r.kind == "atrv_jr")
    x, y = r.start.x, r.start.y
    zone = {"name": "test_zone", "polygon": [[x - 5, y - 5], [x + 5, y - 5], [x + 5, y + 5], [x - 5, y + 5]]}
    denied = _gps_valid(override(base, {"gps_denied": [zone], "robots": [base.robots[0].model_dump()]}))
    free = _gps_valid(override(base, {"robots": [base.robots[0].model_dump()]}))
    assert denied and max(denied) == 0.0
    assert free and max(free) == 1.0
