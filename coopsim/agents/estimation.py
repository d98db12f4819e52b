"""A robot's own pose estimate from its raw sensors: the pose EKF (B.12)-(B.17) and, for the blimp, the
barometric altitude filter. The mission runs one :class:`PoseTracker` per robot for every policy, so
``RobotView.pose`` is never ground truth.

Inputs per control tick (the env's observation dict of the robot):

* ATRV-Jr: prediction with the odometry velocities (V, Ω) (B.1)-(B.2); compass update (delayed by
  ``compass.delay_s``) when the compass reading is fresh; GPS update when a fresh, valid fix arrives.
* blimp: there is no odometry, and the wind makes the ground speed differ from the airspeed by up to
  the wind speed in any direction (measured on the earthquake site: 1.0 m/s flying into the wind,
  2.4 m/s with it, at the same thrust), so a unicycle prediction from the thrust is biased for tens of
  seconds. The heading comes from the EKF (yaw-rate gyro for Ω, compass updates; V = 0, its position
  part is unused); the position from a constant-velocity Kalman filter per axis on the GPS fixes
  (:class:`ConstantVelocityFilter`, white-acceleration process noise ``accel_sigma``), which
  estimates the drift velocity instead of assuming it.
  Altitude: :class:`~coopsim.control.AltitudeFilter` on the barometer.

The start pose is the robot's configured start (``[[robots]].start``), with an initial uncertainty of
``start_sigma_m`` / ``start_sigma_yaw``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from coopsim.control import AltitudeFilter, AltitudeFilterConfig, PoseEKF, PoseEKFConfig

__all__ = ["PoseTracker", "PoseTrackerConfig"]


@dataclass(frozen=True)
class PoseTrackerConfig:
    """start_sigma_m / start_sigma_yaw: initial uncertainty (m, rad); accel_sigma: white-acceleration
    density of the blimp's constant-velocity position filter (m/s^2 per sqrt(Hz)); compass_every: use
    one compass reading in this many (each delayed reading re-runs the EKF over the delay, and at 8 Hz
    the readings' 3° noise is far below what the behaviours need). gps_channels, gps_weak_factor: each
    fix's σ from the receiver's satellite count, as a receiver's HDOP gives it (docs/env.md: from
    ``gps_channels`` satellites in open sky down to 3 beside tall scenery, σ grows to
    ``gps_weak_factor``·σ): σ_fix = σ·(1 + (factor − 1)·(1 − (sats − 3)/(channels − 3))), clipped to
    [σ, factor·σ]. With the open-sky σ for every fix the filter would gate out most fixes beside a
    building and trust a wrong estimate there."""

    start_sigma_m: float = 1.0
    start_sigma_yaw: float = math.radians(5.0)
    accel_sigma: float = 0.3
    compass_every: int = 4
    gps_channels: int = 12
    gps_weak_factor: float = 3.0


class ConstantVelocityFilter:
    """Kalman filter on [x, y, vx, vy] with white-acceleration process noise, updated by GPS fixes.

    Consistency over a long mission (as :class:`~coopsim.control.PoseEKF`): fixes outside the χ² gate
    are rejected; when ``max_rejects`` of the last ``window`` fixes were rejected the filter is taken as
    diverged and the next gated-out fix re-initialises it (position := the fix, velocity := 0, P := its
    start values; counted in ``n_reinit``; a plain Kalman update with the overconfident P would barely
    move it). The position
    and velocity standard deviations are capped at ``max_sigma_xy`` / ``max_sigma_v`` (rows and columns
    of P scaled), so a long GPS outage leaves a bounded, still positive definite P."""

    def __init__(
        self,
        xy: np.ndarray,
        sigma_xy: float,
        sigma_gps: float,
        accel_sigma: float,
        max_rejects: int = 3,
        window: int = 6,
        max_sigma_xy: float = 100.0,
        max_sigma_v: float = 5.0,
    ) -> None:
        self.x = np.array([xy[0], xy[1], 0.0, 0.0], dtype=float)
        self.P = np.diag([sigma_xy**2, sigma_xy**2, 1.0, 1.0])
        self.r = float(sigma_gps) ** 2
        self.q = float(accel_sigma) ** 2
        self.max_rejects = int(max_rejects)
        self._caps = np.array([max_sigma_xy**2, max_sigma_xy**2, max_sigma_v**2, max_sigma_v**2])
        self._log: deque[bool] = deque(maxlen=int(window))  # True: that fix was gated out
        self.n_rejected = 0
        self.n_reinit = 0

    def predict(self, dt: float) -> None:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q1 = self.q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = q1
        Q[np.ix_([1, 3], [1, 3])] = q1
        self.x = F @ self.x
        P = F @ self.P @ F.T + Q
        d = np.diag(P)
        if np.any(d > self._caps):
            s = np.sqrt(np.minimum(1.0, self._caps / d))
            P = P * np.outer(s, s)
        self.P = P

    def update(self, z: np.ndarray, gate: float = 13.8, sigma: float | None = None) -> bool:
        """A GPS fix (x, y); ``sigma``: its standard deviation per axis (m), default the configured one."""
        r = self.r if sigma is None else float(sigma) ** 2
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        nu = np.asarray(z, dtype=float)[:2] - self.x[:2]
        S = self.P[:2, :2] + r * np.eye(2)
        if float(nu @ np.linalg.solve(S, nu)) > gate:
            if sum(self._log) < self.max_rejects:
                self._log.append(True)
                self.n_rejected += 1
                return False
            self._log.clear()
            self.n_reinit += 1
            self.x = np.array([z[0], z[1], 0.0, 0.0], dtype=float)
            self.P = np.diag([r, r, 1.0, 1.0])
            return True
        self._log.append(False)
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ nu
        IKH = np.eye(4) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ (r * np.eye(2)) @ K.T
        return True


def _fresh(obs: Mapping[str, Any], key: str) -> dict | None:
    d = obs.get(key)
    if not d:
        return None
    return d if bool(np.asarray(d.get("fresh", 1))) else None


class PoseTracker:
    """Pose EKF (+ altitude filter for the blimp) of one robot."""

    def __init__(
        self,
        kind: str,
        sensors: Any,
        start: tuple[float, float, float, float],
        dt: float,
        config: PoseTrackerConfig | None = None,
    ) -> None:
        """``start`` = (x, y, yaw, z) of the robot's configured start; ``dt`` = control tick (s)."""
        self.kind = kind
        self.config = config if config is not None else PoseTrackerConfig()
        self.dt = float(dt)
        c = self.config
        x, y, yaw, z = (float(v) for v in start)
        P0 = np.diag([c.start_sigma_m**2, c.start_sigma_m**2, c.start_sigma_yaw**2])
        self.ekf = PoseEKF(PoseEKFConfig.from_sensors(sensors, kind=kind), x0=[x, y, yaw], P0=P0)
        self.altitude: AltitudeFilter | None = None
        self.position: ConstantVelocityFilter | None = None
        if kind == "blimp":
            self.altitude = AltitudeFilter(AltitudeFilterConfig.from_sensors(sensors), z0=z)
            self.position = ConstantVelocityFilter(
                np.array([x, y]), c.start_sigma_m, self.ekf.config.sigma_gps, c.accel_sigma
            )
        self.rpy = np.zeros(3)
        self.yaw_rate = 0.0
        self.n_gps = 0
        self._n_compass = 0
        self._first = True

    @property
    def pose(self) -> np.ndarray:
        """Estimated (x, y, yaw)."""
        p = self.ekf.state
        if self.position is not None:
            p[:2] = self.position.x[:2]
        return p

    def fix_sigma(self, satellites: Any) -> float:
        """σ (m per axis) of a fix seen with ``satellites`` satellites (None: the open-sky σ)."""
        c, s0 = self.config, self.ekf.config.sigma_gps
        if satellites is None:
            return s0
        open_ = (float(np.asarray(satellites).reshape(-1)[0]) - 3.0) / max(1.0, c.gps_channels - 3.0)
        return s0 * (1.0 + (c.gps_weak_factor - 1.0) * (1.0 - min(1.0, max(0.0, open_))))

    @property
    def n_reinit(self) -> int:
        """Position re-initialisations from GPS after a detected divergence (EKF and blimp filter)."""
        return self.ekf.n_reinit + (self.position.n_reinit if self.position is not None else 0)

    @property
    def z(self) -> float:
        """Estimated altitude (m): the blimp's filter, 0 for a ground robot."""
        return self.altitude.z if self.altitude is not None else 0.0

    @property
    def vz(self) -> float:
        return self.altitude.vz if self.altitude is not None else 0.0

    def update(self, obs: Mapping[str, Any]) -> np.ndarray:
        """Process one tick's observation (the tick's prediction, then the fresh measurements)."""
        imu = obs.get("imu")
        if imu:
            self.rpy = np.asarray(imu["rpy"], dtype=float).reshape(3)
            self.yaw_rate = float(np.asarray(imu["rates"], dtype=float).reshape(3)[2])
        if not self._first:
            if self.position is not None:
                self.ekf.predict(0.0, self.yaw_rate, self.dt)
                self.position.predict(self.dt)
            else:
                odo = obs.get("odometry")
                v, w = (0.0, 0.0) if not odo else (float(a) for a in np.asarray(odo["velocity"]).reshape(2))
                self.ekf.predict(v, w, self.dt)
            if self.altitude is not None:
                self.altitude.predict(self.dt)
        self._first = False
        comp = _fresh(obs, "compass")
        if comp is not None:
            self._n_compass += 1
            if self._n_compass % self.config.compass_every == 1 or self.config.compass_every <= 1:
                self.ekf.update_compass(float(np.asarray(comp["yaw"]).reshape(-1)[0]))
        gps = _fresh(obs, "gps")
        if gps is not None and int(np.asarray(gps["valid"])) == 1:
            fix = np.asarray(gps["position"], dtype=float)[:2]
            sigma = self.fix_sigma(gps.get("satellites"))
            if self.position is not None:
                self.n_gps += int(self.position.update(fix, sigma=sigma))
            elif self.ekf.update_gps(fix, sigma=sigma):
                self.n_gps += 1
        baro = _fresh(obs, "barometer")
        if baro is not None and self.altitude is not None:
            self.altitude.update(float(np.asarray(baro["altitude"]).reshape(-1)[0]))
        return self.pose
