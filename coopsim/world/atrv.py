"""ATRV-Jr drive: normalised [V, Ω] → wheel angular velocities (B.1)-(B.2) → velocity-controlled wheels.

Skid steer in PyBullet: four wheels with isotropic friction fight each other when turning (the front and
rear wheels must slide sideways), so the robot turns far slower than (B.2) predicts. Each wheel gets an
anisotropic friction with a small scale along its axle (``AtrvJrSpec.wheel_lateral_scale``): the
wheels grip along the rolling direction and slide easily sideways, which makes the 4-wheel robot behave
like the differential drive of (B.1)-(B.4). The world uses pyramid friction (``enableConeFriction=0``):
with the cone model the four wheels turn erratically and asymmetrically.

Coulomb contacts have no cornering stiffness: when the robot turns while driving, the lateral forces of
the sliding wheels can only balance the centripetal force by moving the instantaneous centre of rotation
onto one axle, so the body centre side-slips at ≈ 0.2 m × Ω (24 % of V at V = 0.5 m/s, Ω = 0.6 rad/s). A real
tyre builds lateral force from a small slip angle. :meth:`AtrvDrive.apply_lateral_grip` models that: a
lateral force ``F_y = −m v_y / τ`` on the chassis (body-frame y, at the centre of mass), bounded by
``m · a_max``, applied every physics substep while a wheel touches the ground. It never sets a velocity or
a pose; forward motion and turning come from the wheel motors and contact friction only.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from coopsim.world.specs import ACTION_SPECS, ATRV_JR, AtrvJrSpec


def clip_action(action: np.ndarray, kind: str) -> np.ndarray:
    """Validate and clip a normalised action to the common layout [forward, turn, vertical] (3,).

    A shape in the kind's ``legacy_shapes`` (the ATRV-Jr's ``[V, Ω]``) is zero-padded; any other shape,
    a non-numeric value, NaN or inf → ValueError (nothing reaches PyBullet); values → [-1, 1].
    """
    spec = ACTION_SPECS[kind]
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{kind} action must be numeric ({', '.join(spec.names)}), got {action!r}") from e
    if a.shape != spec.shape:
        if a.shape not in spec.legacy_shapes:
            shapes = " or ".join(str(s) for s in (spec.shape, *spec.legacy_shapes))
            raise ValueError(
                f"{kind} action must have shape {shapes} ({', '.join(spec.names)}), got {a.shape}"
            )
        a = np.concatenate([a, np.zeros(spec.shape[0] - a.shape[0])])
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{kind} action contains NaN or inf: {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


class AtrvDrive:
    """Wheel-level control of one ATRV-Jr body in one PyBullet client."""

    def __init__(self, client: int, body_id: int, spec: AtrvJrSpec = ATRV_JR) -> None:
        self.client = client
        self.body_id = body_id
        self.spec = spec
        names = {
            p.getJointInfo(body_id, j, physicsClientId=client)[1].decode(): j
            for j in range(p.getNumJoints(body_id, physicsClientId=client))
        }
        self.right = [names[n] for n in spec.right_joints]
        self.left = [names[n] for n in spec.left_joints]
        self.joints = self.right + self.left
        for j in self.joints:
            p.changeDynamics(
                body_id,
                j,
                lateralFriction=spec.wheel_friction,
                rollingFriction=spec.wheel_rolling_friction,
                spinningFriction=0.0,
                anisotropicFriction=[1.0, 1.0, spec.wheel_lateral_scale],
                physicsClientId=client,
            )
        p.changeDynamics(body_id, -1, lateralFriction=0.6, physicsClientId=client)
        self.command = np.zeros(3)  # last clipped normalised command (common layout)
        self.mass = sum(
            p.getDynamicsInfo(body_id, j, physicsClientId=client)[0]
            for j in range(-1, p.getNumJoints(body_id, physicsClientId=client))
        )
        self._grip_k = self.mass / spec.lateral_grip_tau
        self._grip_max = self.mass * spec.lateral_grip_accel_max
        self.grounded = True
        self.set_wheels(0.0, 0.0)

    def set_wheels(self, omega_r: float, omega_l: float) -> None:
        """Velocity targets (rad/s) for the right and left wheel pairs."""
        p.setJointMotorControlArray(
            self.body_id,
            self.joints,
            p.VELOCITY_CONTROL,
            targetVelocities=[omega_r, omega_r, omega_l, omega_l],
            forces=[self.spec.wheel_max_torque] * 4,
            physicsClientId=self.client,
        )

    def apply(self, action: np.ndarray) -> tuple[float, float]:
        """Apply a normalised [V, Ω, (unused)] action (validated/clipped, ``[V, Ω]`` accepted); returns the
        wheel targets (Ω_R, Ω_L)."""
        a = clip_action(action, "atrv_jr")
        self.command = a
        v = float(a[0]) * self.spec.v_max
        w = float(a[1]) * self.spec.omega_max
        omega_r, omega_l = self.spec.wheel_speeds(v, w)
        self.set_wheels(omega_r, omega_l)
        return omega_r, omega_l

    def apply_lateral_grip(self) -> None:
        """Lateral tyre force for the coming substep (see the module docstring); no-op when airborne."""
        if not self.grounded:
            return
        cid = self.client
        pos, (qx, qy, qz, qw) = p.getBasePositionAndOrientation(self.body_id, physicsClientId=cid)
        vx, vy, vz = p.getBaseVelocity(self.body_id, physicsClientId=cid)[0]
        # body y axis in the world frame (second column of the rotation matrix); plain floats, per substep
        yx, yy, yz = 2 * (qx * qy - qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qx * qw)
        f = min(self._grip_max, max(-self._grip_max, -self._grip_k * (yx * vx + yy * vy + yz * vz)))
        p.applyExternalForce(
            self.body_id, -1, [f * yx, f * yy, f * yz], pos, p.WORLD_FRAME, physicsClientId=cid
        )

    def update_grounded(self, contacts: list) -> None:
        """Set ``grounded`` from this tick's contact points of the robot (any wheel touching anything)."""
        wheels = set(self.joints)
        self.grounded = any(c[3] in wheels for c in contacts)
