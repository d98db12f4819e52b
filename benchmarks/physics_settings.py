"""How the physics settings change the robots' motion, and what they cost (issue 14).

    python benchmarks/physics_settings.py [--settings 240:50,240:20,240:10,120:50,120:10] [--team 16]

Each setting is ``physics_hz:solver_iterations``; the first is the reference. For every setting the
same runs are made and compared with the reference:

* ATRV-Jr on flat ground, a 20-s command sequence ([V, Ω] = (1, 0) 4 s, (0.6, 0.5) 6 s,
  (0.5, -0.8) 6 s, (0, 1) 4 s): top speed and turn rate (second half of the first and last legs),
  end position and heading;
* ATRV-Jr on ``garden_ramp`` at full speed for 110 s (tests/test_world_dynamics.py): the end position,
  the pitch on the ramps (min / max);
* blimp in the earthquake wind (mean + gusts), command (0.6, 0.3, 0.18) for 30 s: end position.

The "chaos floor" row repeats the reference with every start moved by 1 mm: contact dynamics amplify
any perturbation, so a setting's difference means something only where it exceeds that floor.
Last, CPU ms per ``World.step`` of an earthquake team of ``--team`` robots (benchmarks/bench_scale.py's
team) for each setting, in this process (``time.process_time``).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from coopsim.control import wrap_angle
from coopsim.resources import scenario_path
from coopsim.scenario import from_dict, load
from coopsim.scenario.io import to_dict
from coopsim.world import World

FLAT_CMDS = [((1.0, 0.0), 4.0), ((0.6, 0.5), 6.0), ((0.5, -0.8), 6.0), ((0.0, 1.0), 4.0)]


def _flat(dx: float) -> object:
    return from_dict(
        {
            "name": "flat",
            "site": {"size": [60.0, 60.0], "ground_friction": 0.8},
            "robots": [{"kind": "atrv_jr", "start": {"x": 30.0 + dx, "y": 30.0, "yaw_deg": 30.0}}],
            "mission": {"time_limit_s": 100.0},
        }
    )


def run_flat(hz: float, iters: int, dx: float) -> dict[str, float]:
    with World(_flat(dx), seed=0, physics_hz=hz, solver_iterations=iters) as w:
        out: dict[str, float] = {}
        for k, (cmd, secs) in enumerate(FLAT_CMDS):
            n = int(round(secs / w.dt_control))
            vs, turn, prev = [], 0.0, None
            t0 = None
            for i in range(n):
                w.step({"atrvjr_0": np.array(cmd)})
                g = w.ground_truth("atrvjr_0")
                if i >= n // 2:
                    vs.append(g["body_velocity"][0])
                    if prev is not None:
                        turn += wrap_angle(g["rpy"][2] - prev)
                    else:
                        t0 = w.time
                    prev = g["rpy"][2]
            if k == 0:
                out["v_top"] = float(np.mean(vs))
            if k == len(FLAT_CMDS) - 1:
                out["turn"] = math.degrees(turn / (w.time - t0))
        g = w.ground_truth("atrvjr_0")
        out["x"], out["y"], out["yaw"] = float(g["position"][0]), float(g["position"][1]), float(g["rpy"][2])
        return out


def run_ramp(hz: float, iters: int, dx: float) -> dict[str, float]:
    sc = to_dict(load(scenario_path("garden_ramp")))
    sc["robots"][0]["start"]["x"] += dx
    with World(from_dict(sc), seed=0, physics_hz=hz, solver_iterations=iters) as w:
        pitches = []
        while w.time < 110.0:
            w.step({"atrvjr_0": np.array([1.0, 0.0])})
            pitches.append(math.degrees(w.ground_truth("atrvjr_0")["rpy"][1]))
        g = w.ground_truth("atrvjr_0")
        return {
            "x": float(g["position"][0]),
            "y": float(g["position"][1]),
            "pmin": min(pitches),
            "pmax": max(pitches),
        }


def run_blimp(hz: float, iters: int, dx: float) -> dict[str, float]:
    sc = to_dict(load(scenario_path("earthquake")))
    sc["robots"] = [r for r in sc["robots"] if r["kind"] == "blimp"]
    sc["robots"][0]["start"]["x"] += dx
    with World(from_dict(sc), seed=4, physics_hz=hz, solver_iterations=iters) as w:
        while w.time < 30.0:
            w.step({"blimp_0": np.array([0.6, 0.3, 0.18])})
        g = w.ground_truth("blimp_0")
        return {"x": float(g["position"][0]) - dx, "y": float(g["position"][1]), "z": float(g["position"][2])}


def team_cost(n: int, hz: float, iters: int, ticks: int = 24) -> float:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_scale import team_scenario

    sc = team_scenario(to_dict(load(scenario_path("earthquake"))), n)
    acts = {"atrv_jr": np.array([0.6, 0.1, 0.0]), "blimp": np.array([0.3, 0.3, 0.18])}
    with World(sc, seed=0, physics_hz=hz, solver_iterations=iters) as w:
        a = {name: acts[r.kind] for name, r in w.robots.items()}
        w.step(a)
        c0 = time.process_time()
        for _ in range(ticks):
            w.step(a)
        return (time.process_time() - c0) / ticks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--settings", default="240:50,240:20,240:10,120:50,120:10")
    ap.add_argument("--team", type=int, default=16)
    a = ap.parse_args()
    settings = [(float(h), int(i)) for h, i in (s.split(":") for s in a.settings.split(","))]
    rows = [("reference", *settings[0], 0.0), ("chaos floor (+1 mm)", *settings[0], 1e-3)]
    rows += [(f"{h:g} Hz, {i} it.", h, i, 0.0) for h, i in settings[1:]]
    res = {label: (run_flat(h, i, dx), run_ramp(h, i, dx), run_blimp(h, i, dx)) for label, h, i, dx in rows}
    f0, r0, b0 = res["reference"]
    print(
        f"reference {settings[0][0]:g} Hz, {settings[0][1]} iterations: flat v_top {f0['v_top']:.3f} m/s, "
        f"turn {f0['turn']:.1f} deg/s, end ({f0['x']:.2f}, {f0['y']:.2f}); ramp end x {r0['x']:.2f}, "
        f"pitch {r0['pmin']:.2f}..{r0['pmax']:.2f} deg; "
        f"blimp end ({b0['x']:.2f}, {b0['y']:.2f}, {b0['z']:.2f})"
    )
    print(
        f"{'setting':<22}{'v_top':>8}{'turn':>8}{'flat end':>10}{'yaw':>7}{'ramp end':>10}{'pitch':>14}"
        f"{'blimp end':>11}   differences from the reference: m, m, deg / m / m"
    )
    for label, *_ in rows[1:]:
        f, r, b = res[label]
        de = math.hypot(f["x"] - f0["x"], f["y"] - f0["y"])
        dy = math.degrees(abs(wrap_angle(f["yaw"] - f0["yaw"])))
        dr = math.hypot(r["x"] - r0["x"], r["y"] - r0["y"])
        db = math.dist((b["x"], b["y"], b["z"]), (b0["x"], b0["y"], b0["z"]))
        print(
            f"{label:<22}{f['v_top']:>8.3f}{f['turn']:>8.1f}{de:>10.3f}{dy:>7.2f}{dr:>10.3f}"
            f"{r['pmin']:>7.2f}{r['pmax']:>7.2f}{db:>11.3f}"
        )
    print(f"\nCPU ms per World.step, earthquake team of {a.team} robots (this process):")
    base = None
    for h, i in settings:
        c = team_cost(a.team, h, i)
        base = base or c
        print(f"  {h:g} Hz, {i:>2} iterations: {c * 1e3:6.1f} ms  ({c / base:.2f}x the reference)")


if __name__ == "__main__":
    main()
