"""World/env speed: coopsim env steps/s and real-time factor vs a raw-PyBullet floor (DESIGN.md §10).

Both loops run in this process on the same scenario (default earthquake.toml, both robots, every sensor at
its scenario rate and size), on two worlds built from it:

* **env**: ``coopsim.env.parallel_env(...).step`` with constant actions: World physics (wheel motors,
  lateral tyre grip, blimp aerodynamics and wind), movers, contacts, every sensor with its noise model,
  victims-seen line of sight, rewards/terminations, infos with ground truth.
* **raw floor**: a loop on a second World's client (same bodies) making the same PyBullet calls at the
  same rates with as little Python around them as possible: the wheel motor command, per sub-step the
  blimp's and the ATRV-Jr's base state queries and external forces, ``stepSimulation`` × n_substeps,
  mover resets, contact queries, one base pose/velocity query per robot, and per sensor the same queries
  (``rayTestBatch`` with the same rays, ``getCameraImage`` with the same sizes and renderer,
  ``getJointStates``), the victims' line-of-sight ``rayTestBatch``. Its results are not used.

The two loops are timed in alternating rounds (other processes share the machine), by wall clock and by
this process's CPU time (less sensitive to a loaded machine; all PyBullet work runs on this thread).
A separate, untimed pass counts the PyBullet calls per control tick of each loop (by wrapping the
``pybullet`` module's functions), so "the same calls" is checked, not assumed. Prints steps/s,
real-time factor, the env/raw ratio, and a per-sensor cost breakdown (ms per step amortised over the
sensor's rate, ms per measurement).

A second part measures the wrappers of :mod:`coopsim.wrappers` (issue 15): the same scenario stepped
raw, through ``rl_env(observation="flat")`` and through ``rl_env(observation="features")`` (both padded,
flat infos), with the same actions, in alternating rounds; it prints each one's steps/s and the ratio
to the raw env (target >= 0.9).

    python benchmarks/bench_world.py [--scenario earthquake] [--steps 400] [--rounds 4] [--camera WxH]
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pybullet as p

from coopsim.env import CoopsimEnv, parallel_env
from coopsim.world import sensors as S
from coopsim.world.world import World
from coopsim.wrappers import rl_env

ACTIONS = {"atrvjr": np.array([0.6, 0.1, 0.0], np.float32), "blimp": np.array([0.3, 0.3, 0.18], np.float32)}
ALTITUDE = 12.0  # the blimp circles here (barometer P-control on top of the heaviness feed-forward)


class EnvLoop:
    """The env driven by constant actions, the blimp's altitude held on its barometer."""

    def __init__(self, env: CoopsimEnv) -> None:
        self.env = env
        self.acts = {a: ACTIONS[a.split("_")[0]].copy() for a in env.possible_agents}
        self.reset()

    def reset(self) -> None:
        self.obs, _ = self.env.reset()

    def run(self, steps: int, record: list | None = None) -> tuple[float, float]:
        """Step ``steps`` ticks; ``record``: append each tick's robot base frames (untimed pass)."""
        env, acts = self.env, self.acts
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            for a in env.agents:
                if "barometer" in self.obs[a]:
                    alt = self.obs[a]["barometer"]["altitude"][0]
                    acts[a][2] = np.clip(0.18 + 0.8 * (ALTITUDE - alt), -1.0, 1.0)
            self.obs, *_ = env.step({a: acts[a] for a in env.agents})
            if len(env.agents) < len(env.possible_agents):
                raise RuntimeError(f"agents done during the benchmark (left: {env.agents}); use fewer steps")
            if record is not None:
                record.append(
                    {r.body_id: env.frames.link_frame(r.body_id, -1) for r in env.world.robots.values()}
                )
        return time.perf_counter() - t0, time.process_time() - c0


class RawLoop:
    """The env's PyBullet calls with minimal Python: the floor."""

    def __init__(self, env: CoopsimEnv, seed: int, trajectory: list[dict]) -> None:
        sc = env.scenario
        self.world = World(sc, seed=seed, physics_hz=sc.mission.physics_hz, control_hz=sc.mission.control_hz)
        self.cid = self.world.client
        self.n_sub = self.world.n_substeps
        self.dt = self.world.dt_control
        self.cost: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.robots = [
            (name, r, list(env.suites[name].sensors.items())) for name, r in self.world.robots.items()
        ]
        self.movers = [m.body_id for m in self.world.scenery.movers]
        self.victims = np.array([[v.position[0], v.position[1], 0.2] for v in sc.victims]).reshape(-1, 3)
        cfg = env.config
        self.detect = [
            (r.body_id, cfg.detect_range_air if r.aero is not None else cfg.detect_range_ground)
            for r in self.world.robots.values()
        ]
        # mount offsets (position, rotation) in the base frame, per sensor, computed once
        self.offsets = {}
        for name, r, sensors in self.robots:
            for key, s in sensors:
                links = [f"sonar_{i}" for i in range(s.count)] if key == "sonar" else [key]
                ms = [r.mount(link) for link in links if key in ("laser", "sonar", "camera", "down_camera")]
                self.offsets[name, key] = [(np.asarray(m.xyz), S.rpy_matrix(m.rpy)) for m in ms]
        # the sensors look from the env's robot poses of the same tick (same views, same ray hits), so the
        # comparison does not depend on where the raw loop's own robots drift to
        self.trajectory = trajectory
        self.k = 0
        w0, wr = ACTIONS["atrvjr"][0] * 1.0 / 0.1, ACTIONS["atrvjr"][1] * math.radians(120) * 0.2 / 0.1
        self.wheels = [w0 + wr, w0 + wr, w0 - wr, w0 - wr]

    def _sensor(self, name: str, key: str, s: S.Sensor, pos: np.ndarray, R: np.ndarray) -> None:
        cid = self.cid
        if key in ("laser", "sonar"):
            cone = s._dirs if key == "laser" else s._cone
            a, b = [], []
            for xyz, Rm in self.offsets[name, key]:
                d = cone @ (R @ Rm).T
                o = pos + R @ xyz
                a.append(o + d * s.cfg.min_range)
                b.append(o + d * s.cfg.max_range)
            p.rayTestBatch(
                np.concatenate(a).tolist(),
                np.concatenate(b).tolist(),
                numThreads=s.cfg.num_threads,
                physicsClientId=cid,
            )
        elif key in ("camera", "down_camera"):
            xyz, Rm = self.offsets[name, key][0]
            Rc = R @ Rm
            eye = pos + R @ xyz
            view = p.computeViewMatrix(eye.tolist(), (eye + Rc[:, 0]).tolist(), Rc[:, 2].tolist())
            p.getCameraImage(
                s.cfg.width,
                s.cfg.height,
                viewMatrix=view,
                projectionMatrix=s._proj,
                shadow=0,
                renderer=p.ER_TINY_RENDERER,
                flags=p.ER_NO_SEGMENTATION_MASK,
                physicsClientId=cid,
            )
        # gps, compass, imu, barometer: the base pose/velocity queried once per tick; odometry: per tick

    def step(self) -> None:
        cid = self.cid
        t0 = time.perf_counter()
        bodies = [r.body_id for _, r, _ in self.robots]
        for _name, r, _ in self.robots:
            if r.drive is not None:
                p.setJointMotorControlArray(
                    r.body_id,
                    r.drive.joints,
                    p.VELOCITY_CONTROL,
                    targetVelocities=self.wheels,
                    forces=[40.0] * 4,
                    physicsClientId=cid,
                )
        for m in self.movers:
            p.resetBasePositionAndOrientation(
                m, (10.0 + 0.1 * self.k, 34.0, 0.9), (0, 0, 0, 1), physicsClientId=cid
            )
        t1 = time.perf_counter()
        blimps = [(r.body_id, r.aero.spec.buoyancy) for _, r, _ in self.robots if r.aero is not None]
        atrvs = [r.body_id for _, r, _ in self.robots if r.drive is not None]
        for _ in range(self.n_sub):
            for b, lift in blimps:
                pos, _orn = p.getBasePositionAndOrientation(b, physicsClientId=cid)
                lin, ang = p.getBaseVelocity(b, physicsClientId=cid)
                f = [-0.5 * lin[0] + 0.3, -0.5 * lin[1], lift - 0.5 * lin[2]]
                p.applyExternalForce(b, -1, f, pos, p.WORLD_FRAME, physicsClientId=cid)
                p.applyExternalTorque(b, -1, [0.0, 0.0, -0.1 * ang[2]], p.WORLD_FRAME, physicsClientId=cid)
            for b in atrvs:
                pos, _orn = p.getBasePositionAndOrientation(b, physicsClientId=cid)
                lin, _ = p.getBaseVelocity(b, physicsClientId=cid)
                p.applyExternalForce(b, -1, [-lin[1], lin[0], 0.0], pos, p.WORLD_FRAME, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
        t2 = time.perf_counter()
        for b in bodies:
            p.getContactPoints(bodyA=b, physicsClientId=cid)
            p.getBaseVelocity(b, physicsClientId=cid)
            p.getBasePositionAndOrientation(b, physicsClientId=cid)
        poses = self.trajectory[self.k % len(self.trajectory)]
        a, b = [], []  # victims' line of sight from every robot within its detection range
        for body, reach in self.detect:
            eye = poses[body][0]
            near = self.victims[np.linalg.norm(self.victims - eye, axis=1) <= reach]
            a += [eye] * len(near)
            b += list(near)
        if a:
            p.rayTestBatch(np.array(a).tolist(), np.array(b).tolist(), physicsClientId=cid)
        self.k += 1
        t3 = time.perf_counter()
        self.cost["physics (sub-steps + forces)"] += t2 - t1
        self.cost["commands, movers, contacts, rules"] += (t1 - t0) + (t3 - t2)
        for name, r, sensors in self.robots:
            pos, R = poses[r.body_id]
            for key, s in sensors:
                ts = time.perf_counter()
                if key == "odometry":
                    p.getJointStates(r.body_id, s._joints, physicsClientId=cid)
                elif (self.k % max(1, round(s.period / self.dt))) == 0:
                    self._sensor(name, key, s, pos, R)
                    self.calls[f"{name}.{key}"] += 1
                self.cost[f"{name}.{key}"] += time.perf_counter() - ts

    def run(self, steps: int) -> tuple[float, float]:
        """(wall s, CPU s of this process) for ``steps`` ticks."""
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            self.step()
        return time.perf_counter() - t0, time.process_time() - c0


@contextmanager
def count_pybullet_calls() -> Iterator[Counter]:
    """Count calls of every pybullet function while inside (wraps the module's attributes, restores them)."""
    counts: Counter = Counter()
    originals: dict[str, Callable] = {}
    for name in dir(p):
        fn = getattr(p, name)
        if callable(fn) and not name.startswith("_") and type(fn).__name__ == "builtin_function_or_method":
            originals[name] = fn

            def wrapper(*a, _fn=fn, _name=name, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
                counts[_name] += 1
                return _fn(*a, **k)

            setattr(p, name, wrapper)
    try:
        yield counts
    finally:
        for name, fn in originals.items():
            setattr(p, name, fn)


def wrapper_ratios(scenario: str, seed: int, steps: int, rounds: int, kw: dict) -> None:
    """Steps/s of the env raw and under the wrappers (same actions, alternating rounds), and the ratios."""
    envs = {
        "raw": parallel_env(scenario, seed=seed, **kw),
        "flat": rl_env(scenario, observation="flat", seed=seed, **kw),
        "features": rl_env(scenario, observation="features", seed=seed, **kw),
    }
    acts = {a: ACTIONS[a.split("_")[0]] for a in envs["raw"].possible_agents}
    wall = dict.fromkeys(envs, 0.0)
    cpu = dict.fromkeys(envs, 0.0)
    for e in envs.values():
        e.reset()
    per = max(1, steps // rounds)
    for _ in range(rounds):
        for label, e in envs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(per):
                e.step({a: acts[a] for a in e.agents})
                if not e.agents:
                    e.reset()
            wall[label] += time.perf_counter() - t0
            cpu[label] += time.process_time() - c0
    n = per * rounds
    print(f"\nwrappers (coopsim.wrappers.rl_env, padded, flat infos), {n} steps each")
    for label in envs:
        sp = envs[label].observation_space(envs[label].possible_agents[0])
        size = sp.shape[0] if sp.shape else "Dict"
        print(
            f"  {label:8s} {n / wall[label]:8.1f} steps/s wall  {n / cpu[label]:8.1f} steps/s CPU   "
            f"obs size {size}   throughput ratio vs raw: {wall['raw'] / wall[label]:.3f} wall, "
            f"{cpu['raw'] / cpu[label]:.3f} CPU (target >= 0.9)"
        )
    for e in envs.values():
        e.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="earthquake")
    ap.add_argument("--steps", type=int, default=400, help="timed control ticks per loop (all rounds)")
    ap.add_argument("--rounds", type=int, default=4, help="alternating env/raw rounds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--camera", default=None, help="override every camera size, e.g. 80x60")
    ap.add_argument("--wrappers-only", action="store_true", help="only the wrapper throughput ratios")
    args = ap.parse_args()
    kw = {}
    if args.camera:
        w, h = (int(v) for v in args.camera.lower().split("x"))
        kw["camera_size"] = (w, h)
    if args.wrappers_only:
        wrapper_ratios(args.scenario, args.seed, args.steps, args.rounds, kw)
        return
    env = parallel_env(args.scenario, seed=args.seed, **kw)
    loop = EnvLoop(env)
    dt = env.world.dt_control
    per = 8 * max(1, args.steps // (8 * args.rounds))  # whole seconds of sim time per round
    trajectory: list[dict] = []
    loop.run(per * args.rounds, record=trajectory)  # untimed: the env's trajectory (deterministic)
    raw = RawLoop(env, args.seed, trajectory)
    # untimed: the PyBullet calls per tick of each loop (over one second of sim time, all rates aligned)
    loop.reset()
    with count_pybullet_calls() as c_env:
        loop.run(8)
    with count_pybullet_calls() as c_raw:
        raw.run(8)
    loop.reset()
    raw.k = 0
    raw.cost.clear()
    raw.calls.clear()
    t_env = t_raw = c_env_s = c_raw_s = 0.0
    for _ in range(args.rounds):
        w, c = loop.run(per)
        t_env, c_env_s = t_env + w, c_env_s + c
        w, c = raw.run(per)
        t_raw, c_raw_s = t_raw + w, c_raw_s + c
    n = per * args.rounds
    sim = n * dt
    print(
        f"scenario {args.scenario}: {n} control ticks = {sim:.1f} s sim per loop, "
        f"{env.world.n_substeps} substeps/tick"
    )
    for a, s in env.suites.items():
        rates = ", ".join(
            f"{k} {v.cfg.rate_hz:g}Hz" + (f" {v.cfg.width}x{v.cfg.height}" if hasattr(v.cfg, "width") else "")
            for k, v in s.sensors.items()
        )
        print(f"  {a}: {rates}")
    load = os.getloadavg()[0]
    print(
        f"machine: {os.cpu_count()} cores, load average {load:.1f} "
        "(other processes slow the wall-clock figures)"
    )
    for label, t, c in (("env", t_env, c_env_s), ("raw", t_raw, c_raw_s)):
        print(
            f"{label} : {n / t:8.1f} steps/s   real-time factor {sim / t:6.1f}x   {1e3 * t / n:6.2f} ms/step"
            f"   | CPU time: {1e3 * c / n:6.2f} ms/step, real-time factor {sim / c:6.1f}x"
        )
    print(
        f"env overhead: {t_env / t_raw:.2f}x the raw-PyBullet floor wall, {c_env_s / c_raw_s:.2f}x CPU "
        f"(target <= 1.3x); env real time {sim / t_env:.1f}x wall, {sim / c_env_s:.1f}x CPU (target >= 10x)"
    )
    print("\npybullet calls per control tick (mean over 8 ticks)   env | raw")
    for name in sorted(set(c_env) | set(c_raw), key=lambda k: -c_env.get(k, 0)):
        print(f"  {name:32s} {c_env.get(name, 0) / 8:7.2f} | {c_raw.get(name, 0) / 8:7.2f}")
    print("\nper-sensor cost, ms per step (amortised) | ms per measurement    [raw floor the same]")
    costs = env.sensor_costs()
    for a, cs in costs.items():
        for k, (c, m) in cs.items():
            rk = f"{a}.{k}"
            rc, rm = raw.cost.get(rk, 0.0), raw.calls.get(rk, 0) or n
            print(
                f"  {rk:26s} {1e3 * c / n:6.2f} | {1e3 * c / max(m, 1):6.2f}   "
                f"[raw {1e3 * rc / n:6.2f} | {1e3 * rc / max(rm, 1):6.2f}]  ({m} measurements)"
            )
    sens_env = sum(c for cs in costs.values() for c, _ in cs.values())
    sens_raw = sum(v for k, v in raw.cost.items() if "." in k)
    print(
        f"  {'all sensors (measuring)':26s} {1e3 * sens_env / n:6.2f}"
        f"            [raw {1e3 * sens_raw / n:6.2f}]"
    )
    for k, v in raw.cost.items():
        if "." not in k:
            print(f"  {'raw ' + k:40s} {1e3 * v / n:6.2f} ms/step")
    print(f"  {'env rest (world, rules, infos, ticks)':40s} {1e3 * (t_env - sens_env) / n:6.2f} ms/step")
    env.close()
    raw.world.close()
    wrapper_ratios(args.scenario, args.seed, args.steps, args.rounds, kw)


if __name__ == "__main__":
    main()
