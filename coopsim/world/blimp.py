"""Blimp aerodynamics and wind (PyBullet has none; DESIGN.md §2).

Every physics substep :meth:`BlimpAero.apply` computes, from the base pose and velocity:

* buoyancy ``ρ_air·V·g`` straight up at the centre of buoyancy (the envelope centre = the URDF base
  frame; the gondola hangs below, so gravity on the gondola gives a righting moment);
* quadratic drag per body axis on the airspeed ``u = R^T (v − w)`` (``w`` = wind), at the envelope centre;
* rotational drag ``−k_i |ω_i| ω_i − c ω_i`` per body axis;
* thrust of the three thrusters at their mount points (body-frame forces, their moments about the
  envelope centre);

and applies the resultant as ONE world-frame force at the envelope centre plus ONE world-frame torque
(the thrusters' moments about that centre). ``applyExternalForce(..., WORLD_FRAME)`` takes the
application point in world coordinates; the base position PyBullet reports is the centre of mass of the
(merged) body, below the envelope centre, so gravity there and buoyancy at the centre give the righting
moment.
PyBullet's default linear/angular damping is switched off for the blimp: all damping is modelled here.

The wind is the scenario's constant mean plus Ornstein-Uhlenbeck gusts (per horizontal axis,
std ``gust_sigma``, correlation time ``gust_tau``) drawn from the world generator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import pybullet as p

from coopsim.world.atrv import clip_action
from coopsim.world.specs import BLIMP, BlimpSpec


class WindField:
    """Horizontal wind: constant mean + OU gusts (exact discretisation), updated once per control tick."""

    def __init__(
        self, mean: tuple[float, float], gust_sigma: float, gust_tau: float, rng: np.random.Generator
    ):
        self.mean = np.array([mean[0], mean[1], 0.0], dtype=float)
        self.sigma = float(gust_sigma)
        self.tau = float(gust_tau)
        self.rng = rng
        self.gust = np.zeros(3)
        if self.sigma > 0:
            self.gust[:2] = self.sigma * rng.standard_normal(2)  # start in the stationary distribution

    def step(self, dt: float) -> None:
        if self.sigma <= 0:
            return
        a = math.exp(-dt / self.tau)
        self.gust[:2] = a * self.gust[:2] + self.sigma * math.sqrt(1 - a * a) * self.rng.standard_normal(2)

    @property
    def velocity(self) -> np.ndarray:
        """Current wind velocity (3,) in the world frame (m/s)."""
        return self.mean + self.gust


class BlimpAero:
    """Forces on one blimp body; set the thrust with :meth:`set_action`, call :meth:`apply` every substep.

    ``thrusters``: thruster name → mount position (3,) in the URDF base frame (the envelope centre, the
    centre of buoyancy). The body is one rigid base (fixed links merged), whose centre of mass lies below
    the envelope centre (the gondola): PyBullet reports the pose and velocity of that centre of mass, so
    the envelope centre is ``c = R·(−p_com)`` away from it and moves at ``v + ω × c``.
    """

    def __init__(
        self,
        client: int,
        body_id: int,
        thrusters: Mapping[str, Sequence[float]],
        spec: BlimpSpec = BLIMP,
    ) -> None:
        self.client = client
        self.body_id = body_id
        self.spec = spec
        n = p.getNumJoints(body_id, physicsClientId=client)
        for link in range(-1, n):
            p.changeDynamics(body_id, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
        missing = set(spec.thrusters) - set(thrusters)
        if missing:
            raise ValueError(f"blimp: thruster mounts {sorted(missing)} not given")
        self.r_thr = {t: np.asarray(thrusters[t], dtype=float) for t in spec.thrusters}
        dyn = p.getDynamicsInfo(body_id, -1, physicsClientId=client)
        self._to_centre = tuple(-float(v) for v in dyn[3])  # COM → envelope centre, body frame
        self.drag_k = tuple(float(v) for v in spec.drag_k())
        self.rot_k = tuple(float(v) for v in spec.rot_drag)
        self._buoyancy = spec.buoyancy
        self.thrust = np.zeros(3)  # N: left, right, vertical (body x, body x, body z)
        self._force_body = (0.0, 0.0, 0.0)
        self._moment_body = (0.0, 0.0, 0.0)
        self.command = np.zeros(3)
        self.last_force = np.zeros(3)  # world-frame resultant of the last substep (without gravity)
        self.last_torque = np.zeros(3)  # world-frame torque about the envelope centre, last substep
        self._update_thrust_wrench()

    def set_action(self, action: np.ndarray) -> np.ndarray:
        """Normalised [forward, yaw, vertical] → thruster forces (N). Side thrusters: ``clip(f ∓ y)·T_max``
        (left = f − y, right = f + y, so +yaw turns counter-clockwise); vertical: ``v·T_v`` along body +z."""
        a = clip_action(action, "blimp")
        self.command = a
        f, y, v = (float(x) for x in a)
        tmax = self.spec.side_thrust_max
        self.thrust = np.array(
            [
                min(1.0, max(-1.0, f - y)) * tmax,
                min(1.0, max(-1.0, f + y)) * tmax,
                v * self.spec.vertical_thrust_max,
            ]
        )
        self._update_thrust_wrench()
        return self.thrust

    def _update_thrust_wrench(self) -> None:
        """Body-frame resultant force of the thrusters and its moment about the envelope centre."""
        tl, tr, tv = (float(v) for v in self.thrust)
        (_, ly, lz), (_, ry, rz), (vx, vy, _) = (self.r_thr[t] for t in self.spec.thrusters)
        # side thrusters push along body x, the vertical one along body z: r × f written out
        self._force_body = (tl + tr, 0.0, tv)
        self._moment_body = (vy * tv, lz * tl + rz * tr - vx * tv, -ly * tl - ry * tr)

    def apply(self, wind: Sequence[float]) -> None:
        """Apply buoyancy, drag, thrust for the coming substep (PyBullet clears external forces each step).

        Plain-float arithmetic (no numpy): this runs 30 times per control tick."""
        cid = self.client
        pos, (qx, qy, qz, qw) = p.getBasePositionAndOrientation(self.body_id, physicsClientId=cid)
        (vx, vy, vz), (wx, wy, wz) = p.getBaseVelocity(self.body_id, physicsClientId=cid)
        # rotation matrix body → world (rows r0, r1, r2)
        r00, r01, r02 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)
        r10, r11, r12 = 2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)
        r20, r21, r22 = 2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)
        bx, by, bz = self._to_centre
        cx, cy, cz = (
            r00 * bx + r01 * by + r02 * bz,
            r10 * bx + r11 * by + r12 * bz,
            r20 * bx + r21 * by + r22 * bz,
        )
        # airspeed of the envelope centre, v + ω × c − wind, in the body frame
        ax = vx + wy * cz - wz * cy - wind[0]
        ay = vy + wz * cx - wx * cz - wind[1]
        az = vz + wx * cy - wy * cx - wind[2]
        ux, uy, uz = (
            r00 * ax + r10 * ay + r20 * az,
            r01 * ax + r11 * ay + r21 * az,
            r02 * ax + r12 * ay + r22 * az,
        )
        ox, oy, oz = (
            r00 * wx + r10 * wy + r20 * wz,
            r01 * wx + r11 * wy + r21 * wz,
            r02 * wx + r12 * wy + r22 * wz,
        )
        kx, ky, kz = self.drag_k
        fx, fy, fz = self._force_body
        fx, fy, fz = fx - kx * abs(ux) * ux, fy - ky * abs(uy) * uy, fz - kz * abs(uz) * uz
        jx, jy, jz = self.rot_k
        d = self.spec.rot_damping
        mx, my, mz = self._moment_body
        mx, my, mz = mx - (jx * abs(ox) + d) * ox, my - (jy * abs(oy) + d) * oy, mz - (jz * abs(oz) + d) * oz
        force = [
            r00 * fx + r01 * fy + r02 * fz,
            r10 * fx + r11 * fy + r12 * fz,
            r20 * fx + r21 * fy + r22 * fz + self._buoyancy,
        ]
        torque = [
            r00 * mx + r01 * my + r02 * mz,
            r10 * mx + r11 * my + r12 * mz,
            r20 * mx + r21 * my + r22 * mz,
        ]
        self.last_force = force
        self.last_torque = torque
        centre = [pos[0] + cx, pos[1] + cy, pos[2] + cz]
        p.applyExternalForce(self.body_id, -1, force, centre, p.WORLD_FRAME, physicsClientId=cid)
        p.applyExternalTorque(self.body_id, -1, torque, p.WORLD_FRAME, physicsClientId=cid)
