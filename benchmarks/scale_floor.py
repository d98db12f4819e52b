"""What bounds the per-robot cost of a team (issue 14): TinyRenderer's fill rate and Bullet's step.

    python benchmarks/scale_floor.py [--team 16] [--renders 8]

CPU time of this process (``time.process_time``), best of three where noted:

* **Fill rate.** A bare client with one flat 100 x 100 m quad (2 triangles, the ground visual's
  shape), a camera 12 m above looking down (the quad fills the image) and one at 0.6 m looking along
  it, at 160x120 and 80x60: ms per ``getCameraImage`` and ns per pixel; an empty view (the camera
  looking up) for the fixed cost of a render.
* **Scene parts.** In the ``--team`` earthquake team of benchmarks/bench_scale.py (after reset),
  every camera's render (the env's culling on) with the full scene, with only the ground visual
  (the other static visuals hidden), without the ground visual, and without any static visual: mean
  ms per image by camera kind; then each camera's own measurement (``Camera._measure``: culling, the
  ground fill where its view lies on the ground, pixel noise) with ``sensors.GROUND_FILL`` off and on.
* **Physics.** Raw ``stepSimulation`` of the same site with the team's ATRV-Jrs only, and with the
  first robot only: us per sub-step, and per ATRV-Jr sub-step.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pybullet as p

from coopsim.resources import scenario_path
from coopsim.scenario import from_dict, load
from coopsim.scenario.io import to_dict


def best(fn, repeats: int = 3, n: int = 8) -> float:  # noqa: ANN001
    """Best of ``repeats`` CPU s per call over ``n`` calls."""
    out = float("inf")
    for _ in range(repeats):
        c0 = time.process_time()
        for _ in range(n):
            fn()
        out = min(out, (time.process_time() - c0) / n)
    return out


def fill_rate() -> None:
    cid = p.connect(p.DIRECT)
    try:
        s = 100.0
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=[[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]],
            indices=[0, 1, 2, 0, 2, 3],
            normals=[[0, 0, 1]] * 4,
            rgbaColor=[0.5, 0.45, 0.4, 1.0],
            physicsClientId=cid,
        )
        p.createMultiBody(0, -1, vis, physicsClientId=cid)
        views = {
            "down (quad fills the image)": ([50, 50, 12], [50, 50.001, 0], [0, 1, 0]),
            "forward at 0.6 m": ([50, 50, 0.6], [51, 50, 0.6], [0, 0, 1]),
            "up (empty view)": ([50, 50, 12], [50, 50.001, 24], [0, 1, 0]),
        }
        print("Fill rate: one flat 2-triangle quad, TinyRenderer, CPU ms per image (best of 3 x 8)")
        for label, (eye, tgt, up) in views.items():
            row = f"  {label:<28}"
            for w, h in ((160, 120), (80, 60)):
                view = p.computeViewMatrix(eye, tgt, up)
                proj = p.computeProjectionMatrixFOV(45.0, w / h, 0.05, 80.0)

                def shot(w=w, h=h, view=view, proj=proj) -> None:  # noqa: ANN001
                    p.getCameraImage(
                        w,
                        h,
                        viewMatrix=view,
                        projectionMatrix=proj,
                        shadow=0,
                        renderer=p.ER_TINY_RENDERER,
                        flags=p.ER_NO_SEGMENTATION_MASK,
                        physicsClientId=cid,
                    )

                shot()
                t = best(shot)
                row += f"  {w}x{h}: {t * 1e3:5.2f} ms ({t / (w * h) * 1e9:5.0f} ns/px)"
            print(row)
    finally:
        p.disconnect(cid)


def scene_parts(team: int, renders: int) -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_scale import team_scenario

    from coopsim.env import parallel_env
    from coopsim.world import sensors as S

    env = parallel_env(team_scenario(to_dict(load(scenario_path("earthquake"))), team), seed=0)
    try:
        env.reset()
        cid = env.world.client
        S._CULLERS[cid].show_all()  # the robots and the ground visual as a full render draws them
        vis = env.world.scenery.visual_bodies
        ground = vis[-1:]  # the background meshes go last (scenery._build_visuals); the ground last
        colours = {b: p.getVisualShapeData(b, physicsClientId=cid)[0][7] for b in vis}

        def hide(bodies: list[int], on: bool) -> None:
            for b in bodies:
                rgba = [1.0, 1.0, 1.0, 0.0] if on else colours[b]
                p.changeVisualShape(b, -1, rgbaColor=rgba, physicsClientId=cid)

        cases = {
            "full scene": [],
            "ground only": vis[:-1],
            "without the ground": ground,
            "no static visual": vis,
        }
        cams = [
            (a, c)
            for a in env.agents
            for k, c in env.suites[a].sensors.items()
            if k in ("camera", "down_camera")
        ]
        print(f"\nScene parts: {team}-robot earthquake team, every camera, CPU ms per image ({renders} each)")
        print(f"  {'case':<22}{'ATRV-Jr camera':>16}{'blimp down camera':>19}")
        for label, hidden in cases.items():
            hide(hidden, True)
            per_kind: dict[str, list[float]] = {"camera": [], "down_camera": []}
            for _, cam in cams:
                c = cam.cfg
                eye, fwd, up = cam.view(env.frames)
                view = p.computeViewMatrix(eye.tolist(), (eye + fwd).tolist(), up.tolist())
                S._CULLERS[cid].cull(env.frames, eye, fwd, up, cam._tan_h, cam._tan_v, c.near, c.far)
                c0 = time.process_time()
                for _ in range(renders):
                    S._render(cid, c.width, c.height, view, cam._proj)
                per_kind[cam.key].append((time.process_time() - c0) / renders)
            hide(hidden, False)
            a, b = (np.mean(per_kind[k]) * 1e3 for k in ("camera", "down_camera"))
            print(f"  {label:<22}{a:>16.2f}{b:>19.2f}")
        # the cameras' own measurement (culling, ground fill where the view lies on the ground, noise)
        for fill in (False, True):
            S.GROUND_FILL = fill
            per_kind = {"camera": [], "down_camera": []}
            for _, cam in cams:
                c0 = time.process_time()
                for _ in range(renders):
                    cam._measure(0.0, env.frames)
                per_kind[cam.key].append((time.process_time() - c0) / renders)
            a, b = (np.mean(per_kind[k]) * 1e3 for k in ("camera", "down_camera"))
            print(f"  {'Camera._measure, fill ' + ('on' if fill else 'off'):<22}{a:>16.2f}{b:>19.2f}")
        S.GROUND_FILL = True
    finally:
        env.close()


def physics(team: int) -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_scale import team_scenario

    from coopsim.world import World

    d = to_dict(team_scenario(to_dict(load(scenario_path("earthquake"))), team))
    ground = [r for r in d["robots"] if r["kind"] == "atrv_jr"]
    print("\nPhysics: raw stepSimulation of the site (240 Hz), CPU us per sub-step (best of 3 x 240)")
    res = {}
    for label, robots in (("first ATRV-Jr only", ground[:1]), (f"{len(ground)} ATRV-Jrs", ground)):
        dd = dict(d, robots=robots)
        with World(from_dict(dd), seed=0) as w:
            a = {n: np.array([0.6, 0.1, 0.0]) for n in w.robots}
            w.step(a)
            res[label] = best(lambda w=w: p.stepSimulation(physicsClientId=w.client), n=240)
            print(f"  {label:<22}{res[label] * 1e6:8.1f} us")
    one, many = res.values()
    print(f"  per additional ATRV-Jr: {(many - one) / (len(ground) - 1) * 1e6:.1f} us per sub-step")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--team", type=int, default=16)
    ap.add_argument("--renders", type=int, default=8)
    a = ap.parse_args()
    fill_rate()
    scene_parts(a.team, a.renders)
    physics(a.team)


if __name__ == "__main__":
    main()
