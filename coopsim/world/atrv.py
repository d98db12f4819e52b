"""ATRV-Jr drive: normalised [V, Ω] → wheel angular velocities (B.1)-(B.2) → velocity-controlled wheels.

Skid steer in PyBullet: four wheels with isotropic friction fight each other when turning (the front and
rear wheels must slide sideways), so the robot turns far slower than (B.2) predicts. Each wheel gets an
anisotropic friction with a small scale along its axle (``AtrvJrSpec.wheel_lateral_scale``): the
wheels grip along the rolling direction and slide easily sideways, which makes the 4-wheel robot behave
like the differential drive of (B.1)-(B.4). Motion comes only from the wheel motors and contact friction
(no base velocity is ever set).
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from coopsim.world.specs import ACTION_SPECS, ATRV_JR, AtrvJrSpec


def clip_action(action: np.ndarray, kind: str) -> np.ndarray:
    """Validate and clip a normalised action: wrong shape or non-finite → ValueError; values → [-1, 1]."""
    spec = ACTION_SPECS[kind]
    a = np.asarray(action, dtype=np.float64)
    if a.shape != spec.shape:
        raise ValueError(
            f"{kind} action must have shape {spec.shape} ({', '.join(spec.names)}), got {a.shape}"
        )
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
        self.command = np.zeros(2)  # last clipped normalised command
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
        """Apply a normalised [V, Ω] action (validated/clipped); returns the wheel targets (Ω_R, Ω_L)."""
        a = clip_action(action, "atrv_jr")
        self.command = a
        v = float(a[0]) * self.spec.v_max
        w = float(a[1]) * self.spec.omega_max
        omega_r, omega_l = self.spec.wheel_speeds(v, w)
        self.set_wheels(omega_r, omega_l)
        return omega_r, omega_l

    def wheel_velocities(self) -> tuple[float, float]:
        """Measured mean (Ω_R, Ω_L) of the wheel joints (rad/s): what wheel encoders would read."""
        states = p.getJointStates(self.body_id, self.joints, physicsClientId=self.client)
        w = [s[1] for s in states]
        return 0.5 * (w[0] + w[1]), 0.5 * (w[2] + w[3])
