"""Blimp aerodynamics and wind (PyBullet has none; DESIGN.md §2).

Every physics substep :meth:`BlimpAero.apply` computes, from the base pose and velocity:

* buoyancy ``ρ_air·V·g`` straight up at the centre of buoyancy (the envelope centre = the URDF base
  frame; the gondola hangs below, so gravity on the gondola gives a righting moment);
* quadratic drag per body axis on the airspeed ``u = R^T (v − w)`` (``w`` = wind), at the envelope centre;
* rotational drag ``−k_i |ω_i| ω_i − c ω_i`` per body axis;
* thrust of the three thrusters at their mount points (body-frame forces, their moments about the
  envelope centre);

and applies the resultant as ONE world-frame force at the base position plus ONE world-frame torque.
(``applyExternalForce(..., WORLD_FRAME)`` takes the application point in world coordinates; the base
position PyBullet reports is the base inertial frame, which for the blimp is the envelope centre.)
PyBullet's default linear/angular damping is switched off for the blimp: all damping is modelled here.

The wind is the scenario's constant mean plus Ornstein-Uhlenbeck gusts (per horizontal axis,
std ``gust_sigma``, correlation time ``gust_tau``) drawn from the world generator.
"""

from __future__ import annotations

import math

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


def _quat_to_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class BlimpAero:
    """Forces on one blimp body; set the thrust with :meth:`set_action`, call :meth:`apply` every substep."""

    def __init__(self, client: int, body_id: int, spec: BlimpSpec = BLIMP) -> None:
        self.client = client
        self.body_id = body_id
        self.spec = spec
        n = p.getNumJoints(body_id, physicsClientId=client)
        for link in range(-1, n):
            p.changeDynamics(body_id, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
        names = {p.getJointInfo(body_id, j, physicsClientId=client)[12].decode(): j for j in range(n)}
        pos, orn = p.getBasePositionAndOrientation(body_id, physicsClientId=client)
        r0 = _quat_to_matrix(orn)
        self.r_thr = {}  # thruster positions relative to the envelope centre, body frame
        for t in spec.thrusters:
            st = p.getLinkState(body_id, names[t], computeForwardKinematics=True, physicsClientId=client)
            self.r_thr[t] = r0.T @ (np.array(st[4]) - np.array(pos))
        self.drag_k = spec.drag_k()
        self.rot_k = np.asarray(spec.rot_drag, float)
        self.thrust = np.zeros(3)  # N: left, right, vertical (body x, body x, body z)
        self._force_body = np.zeros(3)
        self._moment_body = np.zeros(3)
        self.command = np.zeros(3)
        self.last_force = np.zeros(3)  # world-frame resultant of the last substep (without gravity)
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
                float(np.clip(f - y, -1, 1)) * tmax,
                float(np.clip(f + y, -1, 1)) * tmax,
                v * self.spec.vertical_thrust_max,
            ]
        )
        self._update_thrust_wrench()
        return self.thrust

    def _update_thrust_wrench(self) -> None:
        tl, tr, tv = self.thrust
        forces = {
            "thruster_left": np.array([tl, 0.0, 0.0]),
            "thruster_right": np.array([tr, 0.0, 0.0]),
            "thruster_vertical": np.array([0.0, 0.0, tv]),
        }
        self._force_body = sum(forces.values())
        self._moment_body = sum(np.cross(self.r_thr[k], f) for k, f in forces.items())

    def apply(self, wind: np.ndarray) -> None:
        """Apply buoyancy, drag, thrust for the coming substep (PyBullet clears external forces each step)."""
        cid = self.client
        pos, orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(self.body_id, physicsClientId=cid)
        r = _quat_to_matrix(orn)
        u = r.T @ (np.asarray(lin) - wind)
        w = r.T @ np.asarray(ang)
        f_body = self._force_body - self.drag_k * np.abs(u) * u
        m_body = self._moment_body - self.rot_k * np.abs(w) * w - self.spec.rot_damping * w
        force = r @ f_body
        force[2] += self.spec.buoyancy
        self.last_force = force
        p.applyExternalForce(self.body_id, -1, force.tolist(), pos, p.WORLD_FRAME, physicsClientId=cid)
        p.applyExternalTorque(self.body_id, -1, (r @ m_body).tolist(), p.WORLD_FRAME, physicsClientId=cid)
