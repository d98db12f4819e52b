"""Does the ATRV-Jr's panoramic view describe places better than its forward camera? (issue 10;
docs/features.md, "Panoramic view").

At ``--points`` seeded random free points of a scenario (at least 1 m from any obstacle of the oracle's
true grid, every place of the site, not only the roads a mission drives), the ATRV-Jr is placed with a
random heading and both of its cameras render there: the forward pan-tilt camera (one 48.8° view) and
the panoramic camera (its eight 45° sectors, a whole panorama). The H-S histogram projection of
(5.20)-(5.21) (``cam.hspca`` / ``pano.hspca``, its basis learned on the first 150 points) is computed on
each, and scored against the scenario's true places three ways:

- ``nn1``: held-out nearest-neighbour place accuracy (even points label the odd ones) — how well the
  descriptor separates places at all;
- ``purity`` / ``nmi``: a :class:`~coopsim.topo.dynamic_em.DynamicEM` map fitted on the standardised
  rows, its states against the places (the map measures of :mod:`coopsim.eval.map_measures`);
- ``majority``: the share of the largest place (the one-state null).

Run: ``python -m coopsim.experiments.place_views --out docs/results/place_views.json`` (about two
minutes per scenario).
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

from coopsim.agents.learning import candidate_extractors
from coopsim.baselines import occupancy_grid
from coopsim.env import CoopsimEnv
from coopsim.eval.map_measures import partition_scores
from coopsim.eval.metrics import place_labels
from coopsim.features import FeatureExtractor
from coopsim.topo.dynamic_em import DynamicEM
from coopsim.world.sensors import FrameCache

log = logging.getLogger(__name__)

_N_BASIS = 150


def views(scenario: str, points: int, seed: int) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """(xy, forward images, panoramas) of the ATRV-Jr at ``points`` random free points."""
    env = CoopsimEnv(scenario)
    env.reset(seed=seed)
    sc, cid = env.scenario, env.world.client
    ground = next(a for a, k in env.agent_kinds.items() if k == "atrv_jr")
    body = env.world.robots[ground].body_id
    cams = env.suites[ground].sensors
    grid = occupancy_grid(sc)
    rng = np.random.default_rng(seed)
    sx, sy = (float(v) for v in sc.site.size)
    frames = FrameCache(cid)
    xy, fwd, pano = [], [], []
    while len(xy) < points:
        x, y = rng.uniform(1, sx - 1), rng.uniform(1, sy - 1)
        if grid.clearance[grid.cell((x, y))] < 1.0:
            continue
        yaw = rng.uniform(-math.pi, math.pi)
        p.resetBasePositionAndOrientation(
            body, [x, y, 0.3], p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=cid
        )
        frames.invalidate()
        fwd.append(cams["camera"]._measure(1.0, frames)["image"])
        pano.append(cams["pano_camera"]._measure(0.0, frames)["image"])  # t = 0: every sector
        xy.append((x, y))
    env.close()
    return np.array(xy), fwd, pano


def _group(name: str) -> FeatureExtractor:
    return next(e for e in candidate_extractors("atrv_jr") if e.name == name)


def score(x: np.ndarray, y: np.ndarray, random_state: int = 0) -> dict[str, float]:
    """nn1 / purity / NMI / states of descriptor rows ``x`` against places ``y`` (see the module doc)."""
    keep = y >= 0
    x, y = x[keep], y[keep]
    x = (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-9)
    em = DynamicEM(random_state=random_state).fit(x)
    part = partition_scores(em.predict(x), y)
    train = np.arange(len(y)) % 2 == 0
    d2 = ((x[~train][:, None, :] - x[train][None, :, :]) ** 2).sum(axis=-1)
    nn1 = float(np.mean(y[train][d2.argmin(axis=1)] == y[~train]))
    return {
        "rows": int(len(y)),
        "states": int(em.n_states_),
        "purity": round(part["purity"], 3),
        "nmi": round(part["nmi"], 3),
        "nn1": round(nn1, 3),
        "majority": round(float(np.bincount(y).max() / len(y)), 3),
    }


def run(scenario: str, points: int, seed: int) -> dict[str, Any]:
    xy, fwd, pano = views(scenario, points, seed)
    y = place_labels(xy, [pl.polygon for pl in CoopsimEnv(scenario).scenario.places])
    out: dict[str, Any] = {"scenario": scenario, "seed": seed, "points": points, "sets": {}}
    for name, imgs in (("cam.hspca", fwd), ("pano.hspca", pano)):
        ext = _group(name)
        ext.fit(imgs[:_N_BASIS])
        out["sets"][name] = score(np.stack([ext(im) for im in imgs]), y)
        log.info("%s %s: %s", scenario, name, out["sets"][name])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["earthquake", "river"])
    ap.add_argument("--points", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.points <= _N_BASIS:
        ap.error(f"--points must be > {_N_BASIS}")
    logging.basicConfig(level=logging.WARNING)
    results = [run(s, args.points, args.seed) for s in args.scenarios]
    for r in results:
        for name, m in r["sets"].items():
            sys.stdout.write(f"{r['scenario']} {name}: {m}\n")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
