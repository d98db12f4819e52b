"""Do the ATRV-Jr and the blimp read the same ground-surface colour at one place? (issue 10, route (b)
of DESIGN.md 3; :mod:`coopsim.features.surface`).

At ``--points`` seeded random points of a scenario's site (not in water), the ATRV-Jr is placed there
with a random heading and the blimp at its cruise height over the ground its camera's bottom band
sees (3 m ahead); after two seconds of simulation (a fresh image from both cameras at their default
rates) the ``surface`` group is extracted from both images with the extractors the learning phase
uses. Printed and written: per point the two L*a*b* triples, their distance in the shared
standardised units (:data:`~coopsim.features.SURFACE_SCALE`), and over all points the share within
0.5 standardised units (the same surface) with the correlation of each dimension between the kinds.
Disagreements are where the blimp's view centre holds a roof or a tree crown (no ground robot is
ever there).

Run: ``python -m coopsim.experiments.surface_agreement --scenarios earthquake river --out
docs/results/surface_agreement.json`` (about a minute per scenario).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p

from coopsim.agents.learning import surface_standardizer
from coopsim.env import CoopsimEnv
from coopsim.features import DOWN_CENTRE, GROUND_BAND, GroundSurface

log = logging.getLogger(__name__)

_AHEAD_M = 3.0
_SETTLE_TICKS = 18  # 2.25 s at 8 Hz: both cameras (2 Hz, 1 Hz) have rendered since the robots were placed


def _place(cid: int, body: int, xyz: Sequence[float], yaw: float) -> None:
    p.resetBasePositionAndOrientation(
        body, list(xyz), p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=cid
    )
    p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)


def agreement(scenario: str, points: int, seed: int, blimp_z: float = 12.0) -> dict[str, Any]:
    """Compare the two kinds' ``surface`` features at ``points`` random points of ``scenario``."""
    env = CoopsimEnv(scenario)
    env.reset(seed=seed)
    w, cid = env.world, env.world.client
    kinds = env.agent_kinds
    ground = next(a for a, k in kinds.items() if k == "atrv_jr")
    air = next(a for a, k in kinds.items() if k == "blimp")
    fe_g, fe_a = GroundSurface(GROUND_BAND, source="cam"), GroundSurface(DOWN_CENTRE, source="down_cam")
    st = surface_standardizer()
    rng = np.random.default_rng(seed)
    sx, sy = (float(v) for v in env.scenario.site.size)
    zero = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
    rows: list[dict[str, Any]] = []
    tries = 0
    while len(rows) < points and tries < 20 * points:
        tries += 1
        x, y, yaw = rng.uniform(2, sx - 2), rng.uniform(2, sy - 2), rng.uniform(-math.pi, math.pi)
        ax, ay = x + _AHEAD_M * math.cos(yaw), y + _AHEAD_M * math.sin(yaw)
        if w.scenery.in_water(x, y) or w.scenery.in_water(ax, ay):
            continue
        _place(cid, w.robots[ground].body_id, (x, y, 0.3), yaw)
        img_g = img_a = None
        for _ in range(_SETTLE_TICKS):
            _place(cid, w.robots[air].body_id, (ax, ay, blimp_z), yaw)  # hold the blimp still over the point
            obs, *_ = env.step(zero)
            if obs[ground].get("camera"):
                img_g = obs[ground]["camera"]["image"]
            if obs[air].get("down_camera"):
                img_a = obs[air]["down_camera"]["image"]
        if img_g is None or img_a is None:
            continue
        lab_g, lab_a = fe_g(img_g), fe_a(img_a)
        z = st.transform(np.stack([lab_g, lab_a]))
        rows.append(
            {
                "x": round(x, 2),
                "y": round(y, 2),
                "ground_lab": [round(float(v), 2) for v in lab_g],
                "air_lab": [round(float(v), 2) for v in lab_a],
                "distance_std": round(float(np.linalg.norm(z[0] - z[1])), 3),
            }
        )
    env.close()
    d = np.array([r["distance_std"] for r in rows])
    g = np.array([r["ground_lab"] for r in rows])
    a = np.array([r["air_lab"] for r in rows])
    corr = [
        float(np.corrcoef(g[:, k], a[:, k])[0, 1]) if g[:, k].std() > 0 and a[:, k].std() > 0 else None
        for k in range(3)
    ]
    return {
        "scenario": scenario,
        "seed": seed,
        "points": len(rows),
        "share_within_0.5": round(float(np.mean(d <= 0.5)), 3) if len(d) else None,
        "median_distance_std": round(float(np.median(d)), 3) if len(d) else None,
        "correlation_L_a_b": [None if c is None else round(c, 3) for c in corr],
        "rows": rows,
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["earthquake", "river"])
    ap.add_argument("--points", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.points < 1:
        ap.error("--points must be >= 1")
    logging.basicConfig(level=logging.WARNING)
    results = [agreement(s, args.points, args.seed) for s in args.scenarios]
    for r in results:
        sys.stdout.write(
            f"{r['scenario']}: {r['points']} points, same surface (<= 0.5 std units) at "
            f"{r['share_within_0.5']:.0%}, median distance {r['median_distance_std']}, "
            f"correlation L/a/b {r['correlation_L_a_b']}\n"
        )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
