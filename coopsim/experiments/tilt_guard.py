"""The ATRV-Jr's random exploration on garden_ramp with and without the tilt guard (issue 11 point 5,
docs/tilt_guard.md).

    python -m coopsim.experiments.tilt_guard [--scenario garden_ramp] [--seeds 0 1 2 3]
        [--time-limit 400] [--out results.json]

The scenario's ATRV-Jr explores alone in :class:`coopsim.env.CoopsimEnv` as in the topological
agent's learning phase: :class:`~coopsim.control.RandomExplorer` with the agent's settings (headings
held 8–25 s, V = 0.8 m/s, Ω_max = 1.2 rad/s, the site as bounds), its laser for obstacles and its own
pose estimate (:class:`~coopsim.agents.estimation.PoseTracker`). Variant ``guard`` passes the IMU's
roll/pitch to the explorer (``step(..., rpy=obs["imu"]["rpy"])``), variant ``none`` does not. A run
ends at the time limit or when the env terminates the robot (tilted more than 70°: flipped).
Printed per run: flipped (and when), the guard's escapes, the highest point reached (m, truth), the
time spent more than 0.5 m up (s, truth: on the ramp or the platform).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from coopsim.agents.base import laser_scan
from coopsim.agents.estimation import PoseTracker
from coopsim.control import BehaviorConfig, ExplorationConfig, RandomExplorer, ground_action
from coopsim.scenario import from_dict, load, to_dict

log = logging.getLogger(__name__)

VARIANTS = ("none", "guard")


@dataclass
class TiltRun:
    scenario: str
    seed: int
    variant: str
    flipped: bool
    t_end_s: float
    escapes: int
    max_height_m: float
    raised_s: float


def explore(scenario: str | Path, seed: int, variant: str, time_limit_s: float = 400.0) -> TiltRun:
    """One exploration run of the scenario's first ATRV-Jr (the other robots removed)."""
    from coopsim.env import parallel_env

    if variant not in VARIANTS:
        raise ValueError(f"--variant: unknown {variant!r}; known: {', '.join(VARIANTS)}")
    sc = load(scenario)
    d = to_dict(sc)
    d["robots"] = [r for r in d["robots"] if r["kind"] == "atrv_jr"][:1]
    if not d["robots"]:
        raise ValueError(f"scenario {sc.name!r}: no atrv_jr in [[robots]]")
    sc = from_dict(d)
    env = parallel_env(sc, seed=seed)
    obs, infos = env.reset(seed=seed)
    a = env.possible_agents[0]
    dt = float(env.world.dt_control)
    rc = sc.robots[0]
    tracker = PoseTracker(
        "atrv_jr", rc.sensors, (rc.start.x, rc.start.y, math.radians(rc.start.yaw_deg), 0.0), dt
    )
    tracker.update(obs[a])
    sx, sy = (float(v) for v in sc.site.size)
    cfg = ExplorationConfig(
        hold_min_s=8.0,
        hold_max_s=25.0,
        bounds=(0.0, 0.0, sx, sy),
        bounds_margin=min(3.0, 0.2 * min(sx, sy)),
        behavior=BehaviorConfig(V=0.8, omega_max=1.2),
    )
    explorer = RandomExplorer(cfg, np.random.default_rng(seed), theta0=math.radians(rc.start.yaw_deg))
    ground0 = float(infos[a]["ground_truth"]["position"][2])
    t, flipped, top, raised = 0.0, False, 0.0, 0.0
    try:
        while t < time_limit_s:
            o = obs[a]
            ranges, angles = laser_scan(o)
            rpy = np.asarray(o["imu"]["rpy"], float) if (variant == "guard" and o.get("imu")) else None
            v, w = explorer.step(tracker.pose, ranges, angles, dt, rpy=rpy)
            obs, _, term, _, infos = env.step({a: ground_action(v, w)})
            t = float(env.world.time)
            if term.get(a) or a not in obs:
                flipped = True
                break
            tracker.update(obs[a])
            h = float(infos[a]["ground_truth"]["position"][2]) - ground0
            top = max(top, h)
            raised += dt if h > 0.5 else 0.0
    finally:
        env.close()
    return TiltRun(
        sc.name, seed, variant, flipped, round(t, 1), explorer.tilt.n_escapes, round(top, 2), round(raised, 1)
    )


def _table(runs: list[TiltRun]) -> str:
    head = "| scenario | variant | seed | flipped | end (s) | escapes | highest (m) | time > 0.5 m up (s) |\n"
    head += "|---|---|---|---|---|---|---|---|"
    rows = [
        f"| {r.scenario} | {r.variant} | {r.seed} | {'**yes**' if r.flipped else 'no'} | {r.t_end_s:.0f} "
        f"| {r.escapes} | {r.max_height_m:.1f} | {r.raised_s:.0f} |"
        for r in runs
    ]
    return "\n".join([head, *rows])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="garden_ramp")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--variant", action="append", choices=VARIANTS, help="repeatable; default both")
    ap.add_argument("--time-limit", type=float, default=400.0)
    ap.add_argument("--out", type=Path, help="write the runs as JSON here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    runs = []
    for var in args.variant or list(VARIANTS):
        for s in args.seeds:
            runs.append(explore(args.scenario, s, var, args.time_limit))
            print(_table(runs[-1:]).splitlines()[-1], flush=True)
    print()
    print(_table(runs))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cmd = "python -m coopsim.experiments.tilt_guard " + " ".join(sys.argv[1:] if argv is None else argv)
        args.out.write_text(json.dumps({"command": cmd, "runs": [asdict(r) for r in runs]}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
