"""The ground fill changes no pixel: camera images with and without it, compared (issue 14).

    python benchmarks/ground_fill_check.py [--scenarios earthquake,river,large_site_16] [--seeds 2]
                                           [--ticks 48] [--team 16]

For each scenario and seed, a ``--team``-robot team (benchmarks/bench_scale.py's ``team_scenario``:
the scenario's robots repeated at seeded start points over the site) is stepped ``--ticks`` ticks
twice, with ``sensors.GROUND_FILL`` on and off, the ATRV-Jr cameras level and then tilted down
(-0.7 rad, pan 0.3), and every camera image (cameras, down cameras, panoramas) of every tick is
compared. Prints the renders the fill served and the pixels that differ (0 expected).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from coopsim.env import parallel_env
from coopsim.resources import scenario_path
from coopsim.scenario import load
from coopsim.scenario.io import to_dict
from coopsim.world import sensors as S


def images(sc, fill: bool, ticks: int, tilt: float) -> tuple[list[dict], int]:  # noqa: ANN001
    S.GROUND_FILL = fill
    env = parallel_env(sc, seed=0)
    try:
        env.reset()
        for a in env.agents:
            cam = env.suites[a].sensors.get("camera")
            if cam is not None and tilt:
                cam.set_pan_tilt(0.3, tilt)
        act = {
            "atrvjr": np.array([0.8, 0.4, 0.0], np.float32),
            "blimp": np.array([0.5, 0.3, 0.0], np.float32),
        }
        out = []
        for _ in range(ticks):
            obs, *_ = env.step({a: act[a.split("_")[0]] for a in env.agents})
            out.append(
                {
                    (a, k): o[k]["image"]
                    for a, o in obs.items()
                    for k in ("camera", "down_camera", "pano_camera")
                    if k in o
                }
            )
        ground = S._CULLERS[env.world.client].ground
        return out, 0 if ground is None else ground.applied
    finally:
        env.close()
        S.GROUND_FILL = True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", default="earthquake,river,large_site_16")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--ticks", type=int, default=48)
    ap.add_argument("--team", type=int, default=16)
    a = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_scale import team_scenario

    total_n = total_bad = 0
    for name in a.scenarios.split(","):
        for seed in range(a.seeds):
            sc = team_scenario(to_dict(load(scenario_path(name))), a.team, seed=seed)
            for tilt in (0.0, -0.7):
                filled, n = images(sc, True, a.ticks, tilt)
                full, _ = images(sc, False, a.ticks, tilt)
                bad = sum(
                    int((x[k] != y[k]).any(axis=2).sum())
                    for x, y in zip(filled, full, strict=True)
                    for k in x
                )
                images_n = sum(len(x) for x in full)
                total_n, total_bad = total_n + n, total_bad + bad
                print(
                    f"{name} seed {seed} tilt {tilt:+.1f}: {images_n} image observations, the fill served "
                    f"{n} renders, {bad} pixels differ",
                    flush=True,
                )
    print(f"total: {total_n} filled renders, {total_bad} differing pixels")


if __name__ == "__main__":
    main()
