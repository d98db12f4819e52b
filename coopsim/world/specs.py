"""The one robot-spec table (DESIGN.md §2, thesis appendix B).

Every number the simulation uses about a robot lives here or in its URDF (``robots/*.urdf``);
``tests/test_world_robots.py`` checks that the two agree (wheel radius, track, masses, mount links).

Conventions (ROS REP 103): body frame x forward, y left, z up; yaw counter-clockwise positive.
Mount frames (sensor links) have their x axis along the sensor's looking direction and z "up" of the
sensor image (a camera looks along +x of its mount, the image top is the mount's +z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G = 9.81
"""Gravity (m/s²) used by the world."""

RHO_AIR = 1.225
"""Air density at sea level, 15 °C (kg/m³)."""

RHO_HELIUM = 0.169
"""Helium density at sea level, 15 °C (kg/m³)."""


@dataclass(frozen=True)
class AtrvJrSpec:
    """iRobot ATRV-Jr, thesis B.1-B.2.

    Kinematics (B.1)-(B.2) with the REP 103 sign convention (counter-clockwise turn positive):
    ``V = r_w/2 (Ω_R + Ω_L)``, ``Ω = r_w/d (Ω_R − Ω_L)``. (B.2) as printed has ``Ω_L − Ω_R`` and counts a
    clockwise turn as positive; we do not use that sign.
    """

    wheel_radius: float = 0.10  # r_w (m), (B.1)
    axle_track: float = 0.40  # d (m), distance between left and right wheel centres, (B.2)
    wheel_base: float = 0.40  # distance between front and rear axles (m)
    wheel_width: float = 0.08  # m
    v_max: float = 1.0  # m/s, B.1
    omega_max: float = math.radians(120.0)  # rad/s, B.1
    chassis_size: tuple[float, float, float] = (0.62, 0.30, 0.22)  # box between the wheels (m)
    chassis_z: float = 0.08  # chassis box centre above the axle plane (m)
    chassis_mass: float = 42.0  # kg; + 4 wheels = 50 kg robot, B.1
    wheel_mass: float = 2.0  # kg each
    sensor_mass: float = 5.0  # kg of external sensors, B.1 (spread over the mount links)
    payload_max: float = 25.0  # kg, B.1
    max_slope_deg: float = 45.0  # B.1 (with enough traction)
    wheel_max_torque: float = 40.0  # N·m per wheel motor (enough for 45° with 55 kg: ≈ 9.5 N·m)
    wheel_friction: float = 1.0  # wheel lateral_friction; contact friction = wheel × terrain
    wheel_lateral_scale: float = 0.05  # anisotropic friction along the axle (skid-steer, see atrv.py)
    wheel_rolling_friction: float = 0.0
    # lateral tyre grip (cornering force) that Coulomb contacts lack, see atrv.py: F_y = -m v_y / tau,
    # |F_y| <= m * accel_max, only while the wheels touch the ground
    lateral_grip_tau: float = 0.05  # s
    lateral_grip_accel_max: float = 3.0  # m/s² (≈ 0.3 g)
    joint_names: tuple[str, str, str, str] = (
        "front_left_wheel_joint",
        "rear_left_wheel_joint",
        "front_right_wheel_joint",
        "rear_right_wheel_joint",
    )
    left_joints: tuple[str, str] = ("front_left_wheel_joint", "rear_left_wheel_joint")
    right_joints: tuple[str, str] = ("front_right_wheel_joint", "rear_right_wheel_joint")
    mounts: tuple[str, ...] = (
        "laser",
        *(f"sonar_{i}" for i in range(17)),
        "camera",
        "gps",
        "compass",
        "imu",
    )

    @property
    def mass(self) -> float:
        """Total mass (kg): chassis + wheels + sensors = 55 kg."""
        return self.chassis_mass + 4 * self.wheel_mass + self.sensor_mass

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """(Ω_R, Ω_L) in rad/s for body velocities (V m/s, Ω rad/s), inverse of (B.1)-(B.2), REP 103."""
        half = 0.5 * self.axle_track * omega
        return (v + half) / self.wheel_radius, (v - half) / self.wheel_radius

    def body_velocity(self, omega_r: float, omega_l: float) -> tuple[float, float]:
        """(V, Ω) from wheel speeds, (B.1)-(B.2) with REP 103 sign."""
        r = self.wheel_radius
        return 0.5 * r * (omega_r + omega_l), r / self.axle_track * (omega_r - omega_l)


@dataclass(frozen=True)
class SonarMount:
    """A sonar transducer: position in the chassis frame (m) and yaw of its axis (rad)."""

    name: str
    xyz: tuple[float, float, float]
    yaw: float


def atrv_sonar_ring(spec: AtrvJrSpec | None = None) -> tuple[SonarMount, ...]:
    """The 17 sonars of B.1: 5 forward, 10 side (5 per side), 2 rear, numbered counter-clockwise.

    sonar_0..4: front face, yaws −30°, −15°, 0°, 15°, 30° (right to left);
    sonar_5..9: left side, yaw +90°, front to back; sonar_10, 11: rear face, yaw 180° (left, right);
    sonar_12..16: right side, yaw −90°, back to front.
    """
    spec = spec or AtrvJrSpec()
    lx, ly, _ = spec.chassis_size
    z = spec.chassis_z
    fx, sx = lx / 2, ly / 2 + spec.wheel_width + 0.01  # side sonars sit outside the wheels
    out: list[SonarMount] = []
    for i, deg in enumerate((-30, -15, 0, 15, 30)):
        out.append(SonarMount(f"sonar_{i}", (fx, 0.06 * (i - 2), z), math.radians(deg)))
    xs = np.linspace(0.24, -0.24, 5)
    for j, x in enumerate(xs):
        out.append(SonarMount(f"sonar_{5 + j}", (float(x), sx, z + 0.05), math.pi / 2))
    out.append(SonarMount("sonar_10", (-fx, 0.08, z), math.pi))
    out.append(SonarMount("sonar_11", (-fx, -0.08, z), math.pi))
    for j, x in enumerate(xs[::-1]):
        out.append(SonarMount(f"sonar_{12 + j}", (float(x), -sx, z + 0.05), -math.pi / 2))
    return tuple(out)


@dataclass(frozen=True)
class BlimpSpec:
    """Aerial blimp (DESIGN.md §2): ellipsoidal envelope, gondola, two side thrusters, one vertical.

    The envelope is a prolate ellipsoid with semi-axes (a, b, b). Buoyancy ``ρ_air·V·g`` acts at the centre
    of buoyancy (envelope centre), above the centre of mass (the gondola hangs below) → righting moment.
    Drag is quadratic per body axis: ``F_i = −½ ρ C_i A_i |u_i| u_i`` with ``u`` the body-frame airspeed
    (velocity minus wind); rotational drag ``τ_i = −k_i |ω_i| ω_i``.
    """

    semi_axes: tuple[float, float, float] = (2.0, 0.6, 0.6)  # a (along x), b, b (m)
    envelope_mass: float = 1.10  # skin + fins (kg)
    gondola_size: tuple[float, float, float] = (0.40, 0.20, 0.15)
    gondola_z: float = -0.72  # gondola centre below envelope centre (m)
    thruster_mass: float = 0.08  # kg each (3 thrusters)
    sensor_mass: float = 0.15  # kg over the sensor mounts
    thruster_y: float = 0.45  # side thrusters at ±y (m), on the gondola's outrigger
    thruster_z: float = -0.72
    vertical_thruster_x: float = 0.0
    side_thrust_max: float = 0.6  # N per side thruster (forward/backward)
    vertical_thrust_max: float = 1.0  # N, up/down
    drag_cd: tuple[float, float, float] = (0.30, 0.80, 0.80)  # along body x, y, z
    rot_drag: tuple[float, float, float] = (1.0, 5.0, 5.0)  # k_roll, k_pitch, k_yaw (N·m·s²)
    rot_damping: float = 0.05  # linear rotational damping (N·m·s) so tiny rates decay
    heaviness: float = 0.005  # fraction of the weight not carried by buoyancy (slightly heavy: sinks)
    mounts: tuple[str, ...] = ("down_camera", "camera", "gps", "compass", "imu", "baro")
    thrusters: tuple[str, str, str] = ("thruster_left", "thruster_right", "thruster_vertical")

    @property
    def volume(self) -> float:
        """Envelope volume (m³), 4/3 π a b c."""
        a, b, c = self.semi_axes
        return 4.0 / 3.0 * math.pi * a * b * c

    @property
    def helium_mass(self) -> float:
        return RHO_HELIUM * self.volume

    @property
    def mass(self) -> float:
        """Total mass (kg) in the URDF, trimmed so that ``buoyancy = (1 − heaviness)·m·g``."""
        return RHO_AIR * self.volume / (1.0 - self.heaviness)

    @property
    def gondola_mass(self) -> float:
        """Gondola mass (kg): electronics, battery and the ballast that trims the blimp (the balance)."""
        return self.mass - self.helium_mass - self.envelope_mass - 3 * self.thruster_mass - self.sensor_mass

    @property
    def buoyancy(self) -> float:
        """Buoyant force ``ρ_air·V·g`` (N), applied at the centre of buoyancy (the envelope centre)."""
        return RHO_AIR * self.volume * G

    @property
    def areas(self) -> tuple[float, float, float]:
        """Reference areas (m²) per body axis: frontal π b c, side π a c, top π a b."""
        a, b, c = self.semi_axes
        return math.pi * b * c, math.pi * a * c, math.pi * a * b

    def drag_k(self) -> np.ndarray:
        """Per-axis quadratic drag factors ½ ρ C A (N·s²/m²)."""
        return 0.5 * RHO_AIR * np.asarray(self.drag_cd) * np.asarray(self.areas)

    def terminal_speed(self) -> float:
        """Forward airspeed (m/s) at full forward thrust of both side thrusters."""
        return math.sqrt(2 * self.side_thrust_max / self.drag_k()[0])


ACTION_LAYOUT: tuple[str, str, str] = ("forward", "turn", "vertical")
"""The one action layout of every robot kind: ``Box(-1, 1, (3,), float32)`` = [forward, turn, vertical].

All kinds share it so that a heterogeneous team has identical action spaces (parameter sharing, one
policy network; PettingZoo's api_test warns on differing ones). A component a kind has no actuator for
is accepted (finite, clipped) and ignored: the ATRV-Jr has no vertical actuator. See docs/env.md.
"""


@dataclass(frozen=True)
class ActionSpec:
    """Action layout of one robot kind: :data:`ACTION_LAYOUT`, every component normalised to [-1, 1].

    ``names``/``scale``/``units``: the physical meaning of each component at +1 (scale 0: ignored).
    ``legacy_shapes``: other shapes also accepted, zero-padded to the common one (the ATRV-Jr's
    two-component ``[V, Ω]`` of earlier versions).
    """

    names: tuple[str, ...]
    scale: tuple[float, ...]  # physical value at +1
    units: tuple[str, ...]
    legacy_shapes: tuple[tuple[int, ...], ...] = ()
    low: np.ndarray = field(init=False, repr=False, compare=False)
    high: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(ACTION_LAYOUT)
        if not len(self.names) == len(self.scale) == len(self.units) == n:
            raise ValueError(f"an action spec needs {n} names, scales and units ({ACTION_LAYOUT})")
        object.__setattr__(self, "low", -np.ones(n, dtype=np.float32))
        object.__setattr__(self, "high", np.ones(n, dtype=np.float32))

    @property
    def shape(self) -> tuple[int]:
        return (len(self.names),)

    @property
    def used(self) -> tuple[bool, ...]:
        """Per component: does this kind have an actuator for it."""
        return tuple(s != 0 for s in self.scale)


ATRV_JR = AtrvJrSpec()
BLIMP = BlimpSpec()

ACTION_SPECS: dict[str, ActionSpec] = {
    "atrv_jr": ActionSpec(
        names=("V", "Omega", "unused"),
        scale=(ATRV_JR.v_max, ATRV_JR.omega_max, 0.0),
        units=("m/s", "rad/s", "-"),
        legacy_shapes=((2,),),
    ),
    "blimp": ActionSpec(
        names=("forward", "yaw", "vertical"),
        scale=(
            2 * BLIMP.side_thrust_max,
            2 * BLIMP.side_thrust_max * BLIMP.thruster_y,
            BLIMP.vertical_thrust_max,
        ),
        units=("N", "N*m", "N"),
    ),
}
"""Per robot kind, the meaning of the common action layout :data:`ACTION_LAYOUT`; see docs/env.md."""

AGENT_DESCRIPTORS: dict[str, str] = {"atrv_jr": "atrvjr", "blimp": "blimp"}
"""Robot kind → PettingZoo agent-name descriptor (no underscore): ``atrvjr_0``, ``blimp_0``."""

URDF_NAMES: dict[str, str] = {"atrv_jr": "atrv_jr", "blimp": "blimp"}
