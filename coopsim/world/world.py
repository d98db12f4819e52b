"""The PyBullet world of one scenario: scenery + robots, stepped one control tick at a time.

Each :class:`World` opens its own DIRECT client and passes ``physicsClientId`` to every call, so several
worlds can live in one process (tests, batch evaluation). It knows nothing about topological maps.

Physics settings: ``physics_hz`` fixed time step (default the scenario's, 240 Hz), ``n_substeps =
physics_hz / control_hz`` steps per :meth:`World.step` (30 at 8 Hz); :data:`SOLVER_ITERATIONS` (10)
constraint-solver iterations per step; pyramid friction
(``enableConeFriction = 0``, which makes the four-wheel skid steer follow (B.4), see atrv.py) and
deterministic overlapping pairs (same seed → same run).
"""

from __future__ import annotations

import ctypes
import functools
import logging
import math
import os
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pybullet as p

from coopsim.resources import robot_urdf
from coopsim.world import sensors as S
from coopsim.world.atrv import AtrvDrive, clip_action
from coopsim.world.blimp import BlimpAero, WindField
from coopsim.world.scenery import Scenery, Shape
from coopsim.world.sensors import Mount, matrix_rpy, rpy_matrix
from coopsim.world.specs import ACTION_SPECS, AGENT_DESCRIPTORS, ATRV_JR, BLIMP, URDF_NAMES, G

log = logging.getLogger(__name__)

SOLVER_ITERATIONS = 10
"""Constraint-solver iterations per physics step (``numSolverIterations``; PyBullet's default, 50, costs
1.4x the physics of a 16-robot team for differences in the motion of ~1 % or less; docs/world.md
"Physics settings", ``benchmarks/physics_settings.py``)."""


@functools.cache
def urdf_fixed_frames(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every link of a URDF rigidly attached to ``base_link`` (a chain of fixed joints): link name →
    (position (3,), rotation (3, 3)) of its frame in the base_link frame. ``base_link`` itself included."""
    root = ET.parse(path).getroot()
    joints = {}
    for j in root.findall("joint"):
        o = j.find("origin")
        xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
        rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
        joints[j.find("child").get("link")] = (j.get("type"), j.find("parent").get("link"), xyz, rpy)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {"base_link": (np.zeros(3), np.eye(3))}

    def frame(link: str) -> tuple[np.ndarray, np.ndarray] | None:
        if link in out:
            return out[link]
        kind, parent, xyz, rpy = joints[link]
        up = frame(parent) if kind == "fixed" else None
        if up is None:
            return None
        t, R = up
        out[link] = (t + R @ np.asarray(xyz), R @ rpy_matrix(rpy))
        return out[link]

    for link in joints:
        frame(link)
    return out


@contextmanager
def _quiet_c_stdout() -> Iterator[None]:
    """PyBullet prints each merged link ("merge laser into base_link!") on the C stdout: keep it off the
    process's output (a CLI's JSON, a pipe). PyBullet's printf writes to file descriptor 1, whatever
    ``sys.stdout`` is; another thread's output during the load would be lost too."""
    fd = 1
    sys.stdout.flush()
    libc = ctypes.CDLL(None)
    try:
        saved = os.dup(fd)
    except OSError:  # no file descriptor 1 to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, fd)
        os.close(saved)


class Robot:
    """One robot body in a world. ``config`` is its scenario ``[[robots]]`` entry."""

    def __init__(self, world: World, name: str, config: object) -> None:
        self.world = world
        self.name = name
        self.config = config
        self.kind: str = config.kind
        cid = world.client
        st = config.start
        yaw = math.radians(st.yaw_deg)
        ground = world.scenery.ground_height(st.x, st.y)
        if self.kind == "atrv_jr":
            z = ground + ATRV_JR.wheel_radius + 0.01 + st.z
        else:
            z = ground + max(st.z, 1.0)
        urdf = robot_urdf(URDF_NAMES[self.kind])
        # fixed links (sensor mounts, the blimp's gondola and thrusters) are merged into the base: the
        # multibody keeps only its moving links (the ATRV-Jr's wheels), which makes a physics step ≈ 3×
        # cheaper (DESIGN.md §10); the mount frames are kept from the URDF (`urdf_fixed_frames`)
        with _quiet_c_stdout():
            self.body_id: int = p.loadURDF(
                str(urdf),
                [st.x, st.y, z],
                p.getQuaternionFromEuler([0, 0, yaw]),
                flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_MERGE_FIXED_LINKS,
                physicsClientId=cid,
            )
        self._links: dict[str, int] = {"base_link": -1}
        for j in range(p.getNumJoints(self.body_id, physicsClientId=cid)):
            info = p.getJointInfo(self.body_id, j, physicsClientId=cid)
            self._links[info[12].decode()] = j
        self._fixed = {k: v for k, v in urdf_fixed_frames(urdf).items() if k not in self._links}
        dyn = p.getDynamicsInfo(self.body_id, -1, physicsClientId=cid)
        self._inertial_pos = np.asarray(dyn[3], float)  # base inertial frame in the URDF base frame
        self.mass = float(dyn[0]) + sum(
            p.getDynamicsInfo(self.body_id, j, physicsClientId=cid)[0] for j in range(len(self._links) - 1)
        )
        self.drive: AtrvDrive | None = None
        self.aero: BlimpAero | None = None
        if self.kind == "atrv_jr":
            self.drive = AtrvDrive(cid, self.body_id)
        else:
            thrusters = {t: self._fixed[t][0] for t in BLIMP.thrusters}
            self.aero = BlimpAero(cid, self.body_id, thrusters)
        self.contact_count = 0
        self._prev_vel = np.zeros(3)
        self.acceleration = np.zeros(3)  # world-frame linear acceleration over the last tick (m/s²)

    @property
    def action_spec(self):  # noqa: ANN201 - ActionSpec
        return ACTION_SPECS[self.kind]

    def link(self, name: str) -> int:
        """PyBullet link index of a moving link (the ATRV-Jr's wheels; "base_link" → -1)."""
        try:
            return self._links[name]
        except KeyError:
            raise KeyError(
                f"{self.name} ({self.kind}) has no moving link {name!r}; it has {sorted(self._links)}"
            ) from None

    def mount(self, name: str) -> Mount:
        """Frame of a URDF link ("laser", "sonar_0".."sonar_16", "camera", "down_camera", "gps", "compass",
        "imu", "baro", thrusters, wheels, "base_link") as a sensor :class:`Mount`: a moving link by index,
        a fixed (merged) link as the base frame plus its URDF offset."""
        if name in self._links:
            return Mount(self.body_id, self._links[name])
        if name not in self._fixed:
            known = sorted([*self._links, *self._fixed])
            raise KeyError(f"{self.name} ({self.kind}) has no mount {name!r}; it has {known}")
        t, R = self._fixed[name]
        return Mount(self.body_id, -1, tuple(float(v) for v in t), matrix_rpy(R))

    @property
    def mounts(self) -> tuple[str, ...]:
        return ATRV_JR.mounts if self.kind == "atrv_jr" else BLIMP.mounts

    def apply_action(self, action: np.ndarray) -> None:
        """Validate (shape, finite: ValueError), clip to [-1, 1] and apply a normalised action."""
        if self.drive is not None:
            self.drive.apply(action)
        else:
            self.aero.set_action(action)

    @property
    def command(self) -> np.ndarray:
        """The last applied (clipped) normalised action."""
        return (self.drive.command if self.drive is not None else self.aero.command).copy()


class World:
    """Scenario → PyBullet world. See docs/world.md for robots and docs/env.md for actions."""

    def __init__(
        self,
        scenario: object,
        seed: int | None = None,
        *,
        physics_hz: float | None = None,
        control_hz: float | None = None,
        solver_iterations: int | None = None,
    ) -> None:
        self.scenario = scenario
        self.seed = int(scenario.seed if seed is None else seed)
        self.rng = np.random.default_rng(self.seed)
        self.physics_hz = float(physics_hz or scenario.mission.physics_hz)
        self.control_hz = float(control_hz or scenario.mission.control_hz)
        ratio = self.physics_hz / self.control_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"physics_hz ({self.physics_hz:g}) must be an integer multiple of "
                f"control_hz ({self.control_hz:g})"
            )
        self.n_substeps = int(round(ratio))
        self.dt_physics = 1.0 / self.physics_hz
        self.dt_control = self.n_substeps * self.dt_physics
        self.time = 0.0
        self.tick = 0
        self.client: int = p.connect(p.DIRECT)
        self._closed = False
        cid = self.client
        p.resetSimulation(physicsClientId=cid)
        with _quiet_c_stdout():  # the EGL plugin prints its OpenGL version; it must load before any body
            S.select_renderer(cid)
        p.setGravity(0, 0, -G, physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt_physics,
            numSubSteps=0,
            numSolverIterations=int(solver_iterations or SOLVER_ITERATIONS),
            enableConeFriction=0,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        self.scenery = Scenery(cid, scenario)
        w = scenario.site.wind
        self.wind = WindField(tuple(w.mean), w.gust_sigma, w.gust_tau, self.rng)
        self.robots: dict[str, Robot] = {}
        counts: dict[str, int] = {}
        for cfg in scenario.robots:
            n = counts.get(cfg.kind, 0)
            counts[cfg.kind] = n + 1
            name = f"{AGENT_DESCRIPTORS[cfg.kind]}_{n}"
            self.robots[name] = Robot(self, name, cfg)
        self._robot_bodies = {r.body_id for r in self.robots.values()}
        self._aeros = [r.aero for r in self.robots.values() if r.aero is not None]
        self._drives = [r.drive for r in self.robots.values() if r.drive is not None]
        S.register_cullable(cid, [r.body_id for r in self.robots.values()])
        if self.scenery.ground_visual is not None:
            body, rgba, mesh = self.scenery.ground_visual
            S.register_ground(cid, body, rgba, mesh, scenario.site.size)
        self._terrain = set([self.scenery.ground_body, *self.scenery.terrain_bodies])
        # let the robots settle on the ground (ATRV-Jr) before t = 0; blimps are held still meanwhile
        for _ in range(int(0.25 * self.physics_hz)):
            for r in self.robots.values():
                if r.aero is not None:
                    p.resetBaseVelocity(r.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
                    r.aero.apply((0.0, 0.0, 0.0))
            p.stepSimulation(physicsClientId=cid)
        for r in self.robots.values():
            if r.aero is not None:
                st = r.config.start
                ground = self.scenery.ground_height(st.x, st.y)
                p.resetBasePositionAndOrientation(
                    r.body_id,
                    self._base_com(r, [st.x, st.y, ground + max(st.z, 1.0)], math.radians(st.yaw_deg)),
                    p.getQuaternionFromEuler([0, 0, math.radians(st.yaw_deg)]),
                    physicsClientId=cid,
                )
                p.resetBaseVelocity(r.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        log.info(
            "world %s: %d robots, %d Hz physics, %d substeps",
            scenario.name,
            len(self.robots),
            self.physics_hz,
            self.n_substeps,
        )

    # -- properties ----------------------------------------------------------------------------------

    @property
    def static_bodies(self) -> list[int]:
        """Merged static collision bodies (ground plane, terrain per friction, obstacles)."""
        return self.scenery.static_bodies

    @property
    def static_geometry(self) -> list[Shape]:
        return self.scenery.static_geometry

    @property
    def victim_bodies(self) -> dict[str, int]:
        return self.scenery.victim_bodies

    @property
    def mover_bodies(self) -> dict[str, int]:
        return {m.name: m.body_id for m in self.scenery.movers}

    def wind_velocity(self) -> np.ndarray:
        """Current wind (3,) in the world frame (m/s)."""
        return self.wind.velocity.copy()

    # -- stepping ------------------------------------------------------------------------------------

    def step(self, actions: Mapping[str, np.ndarray]) -> None:
        """One control tick. ``actions`` maps agent names to normalised actions (see ``ACTION_SPECS``);
        a robot left out gets a zero action. Every action is validated before anything is applied:
        wrong shape / NaN / inf → ValueError and the world is unchanged; values are clipped to [-1, 1]."""
        self._check_open()
        unknown = set(actions) - set(self.robots)
        if unknown:
            raise ValueError(f"unknown agents {sorted(unknown)}; the world has {list(self.robots)}")
        clipped = {}
        for name, r in self.robots.items():
            a = actions.get(name)
            clipped[name] = np.zeros(r.action_spec.shape) if a is None else clip_action(a, r.kind)
        for name, r in self.robots.items():
            r.apply_action(clipped[name])
        self.wind.step(self.dt_control)
        wind = tuple(float(v) for v in self.wind.velocity)
        self.scenery.update_movers(self.time + self.dt_control)
        cid = self.client
        aeros, drives = self._aeros, self._drives
        for _ in range(self.n_substeps):
            for a in aeros:
                a.apply(wind)
            for d in drives:
                d.apply_lateral_grip()
            p.stepSimulation(physicsClientId=cid)
        self.tick += 1
        self.time = self.tick * self.dt_control
        for r in self.robots.values():
            r.contact_count = self._count_contacts(r)
            v = np.asarray(p.getBaseVelocity(r.body_id, physicsClientId=cid)[0])
            r.acceleration = (v - r._prev_vel) / self.dt_control
            r._prev_vel = v

    def _count_contacts(self, r: Robot) -> int:
        n = 0
        points = p.getContactPoints(bodyA=r.body_id, physicsClientId=self.client)
        if r.drive is not None:
            r.drive.update_grounded(points)
        for c in points:
            other = c[2]
            if other == r.body_id:
                continue
            if other in self._terrain:
                # wheels on the ground are not collisions; for the ATRV-Jr the chassis touching terrain is
                if r.kind == "atrv_jr" and c[3] != -1:
                    continue
                if r.kind == "atrv_jr" and c[3] == -1:
                    n += 1
                    continue
            n += 1
        return n

    def contacts(self, name: str) -> int:
        """Contact points between the robot and anything but its supporting ground at the end of the last
        tick: obstacles, movers, victims, other robots; for the ATRV-Jr also its chassis touching terrain
        (wheels on terrain do not count); for the blimp any touch of the ground counts."""
        return self.robots[name].contact_count

    # -- state ---------------------------------------------------------------------------------------

    def _base_com(self, r: Robot, frame_pos: list[float], yaw: float) -> list[float]:
        rot = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler([0, 0, yaw]))).reshape(3, 3)
        return (np.asarray(frame_pos) + rot @ r._inertial_pos).tolist()

    def ground_truth(self, name: str) -> dict[str, np.ndarray | float]:
        """True state of a robot's URDF base frame (ATRV-Jr: centre of the wheel axles; blimp: envelope
        centre), world frame ENU.

        Keys: ``position`` (3,), ``orientation`` quaternion xyzw (4,), ``rpy`` (roll, pitch, yaw) (3,),
        ``pose`` (x, y, z, roll, pitch, yaw) (6,), ``linear_velocity`` / ``angular_velocity`` world (3,),
        ``body_velocity`` / ``body_angular_velocity`` in the robot frame (3,), ``acceleration`` world (3,)
        (finite difference over the last tick), ``time``.
        """
        self._check_open()
        r = self.robots[name]
        cid = self.client
        pos, orn = p.getBasePositionAndOrientation(r.body_id, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(r.body_id, physicsClientId=cid)
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        c = rot @ r._inertial_pos  # base frame origin → centre of mass, world
        position = np.asarray(pos) - c
        w = ang
        lin = np.array(  # v_origin = v_com − ω × c
            [
                lin[0] - (w[1] * c[2] - w[2] * c[1]),
                lin[1] - (w[2] * c[0] - w[0] * c[2]),
                lin[2] - (w[0] * c[1] - w[1] * c[0]),
            ]
        )
        rpy = np.asarray(p.getEulerFromQuaternion(orn))
        return {
            "position": position,
            "orientation": np.asarray(orn),
            "rpy": rpy,
            "pose": np.concatenate([position, rpy]),
            "linear_velocity": lin,
            "angular_velocity": np.asarray(ang),
            "body_velocity": rot.T @ lin,
            "body_angular_velocity": rot.T @ np.asarray(ang),
            "acceleration": r.acceleration.copy(),
            "time": self.time,
        }

    # -- lifecycle -----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("world is closed")

    def close(self) -> None:
        if not self._closed:
            S.unregister_client(self.client)
            with _quiet_c_stdout():
                p.disconnect(physicsClientId=self.client)
            self._closed = True

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
