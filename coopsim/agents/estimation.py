"""A robot's own pose estimate from its raw sensors: the pose EKF (B.12)-(B.17) and, for the blimp, the
barometric altitude filter. The mission runs one :class:`PoseTracker` per robot for every policy, so
``RobotView.pose`` is never ground truth.

Inputs per control tick (the env's observation dict of the robot):

* ATRV-Jr: prediction with the odometry velocities (V, Ω) (B.1)-(B.2); compass update (delayed by
  ``compass.delay_s``) when the compass reading is fresh; GPS update when a fresh, valid fix arrives.
* blimp: there is no odometry; the prediction uses the yaw-rate gyro for Ω and, for V, the steady
  airspeed of the previous forward action (``airspeed_per_action`` m/s per unit of action; the EKF's
  blimp preset has a large position process noise for the unmodelled wind drift, and GPS corrects it).
  Altitude: :class:`~coopsim.control.AltitudeFilter` on the barometer.

The start pose is the robot's configured start (``[[robots]].start``), with an initial uncertainty of
``start_sigma_m`` / ``start_sigma_yaw``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from coopsim.control import AltitudeFilter, AltitudeFilterConfig, PoseEKF, PoseEKFConfig

__all__ = ["PoseTracker", "PoseTrackerConfig"]


@dataclass(frozen=True)
class PoseTrackerConfig:
    """start_sigma_m / start_sigma_yaw: initial uncertainty (m, rad); airspeed_per_action: blimp steady
    forward speed per unit forward action (m/s), measured on the earthquake site (≈ 2 m/s at 0.6)."""

    start_sigma_m: float = 1.0
    start_sigma_yaw: float = math.radians(5.0)
    airspeed_per_action: float = 3.2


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
        if kind == "blimp":
            self.altitude = AltitudeFilter(AltitudeFilterConfig.from_sensors(sensors), z0=z)
        self.rpy = np.zeros(3)
        self.yaw_rate = 0.0
        self.n_gps = 0
        self._first = True

    @property
    def pose(self) -> np.ndarray:
        """Estimated (x, y, yaw)."""
        return self.ekf.state

    @property
    def z(self) -> float:
        """Estimated altitude (m): the blimp's filter, 0 for a ground robot."""
        return self.altitude.z if self.altitude is not None else 0.0

    @property
    def vz(self) -> float:
        return self.altitude.vz if self.altitude is not None else 0.0

    def update(self, obs: Mapping[str, Any], last_action: np.ndarray | None = None) -> np.ndarray:
        """Process one tick's observation (the tick's prediction, then the fresh measurements)."""
        imu = obs.get("imu")
        if imu:
            self.rpy = np.asarray(imu["rpy"], dtype=float).reshape(3)
            self.yaw_rate = float(np.asarray(imu["rates"], dtype=float).reshape(3)[2])
        if not self._first:
            if self.kind == "blimp":
                fwd = 0.0 if last_action is None else float(np.asarray(last_action).reshape(-1)[0])
                self.ekf.predict(self.config.airspeed_per_action * fwd, self.yaw_rate, self.dt)
            else:
                odo = obs.get("odometry")
                v, w = (0.0, 0.0) if not odo else (float(a) for a in np.asarray(odo["velocity"]).reshape(2))
                self.ekf.predict(v, w, self.dt)
            if self.altitude is not None:
                self.altitude.predict(self.dt)
        self._first = False
        comp = _fresh(obs, "compass")
        if comp is not None:
            self.ekf.update_compass(float(np.asarray(comp["yaw"]).reshape(-1)[0]))
        gps = _fresh(obs, "gps")
        if gps is not None and int(np.asarray(gps["valid"])) == 1:
            if self.ekf.update_gps(np.asarray(gps["position"], dtype=float)[:2]):
                self.n_gps += 1
        baro = _fresh(obs, "barometer")
        if baro is not None and self.altitude is not None:
            self.altitude.update(float(np.asarray(baro["altitude"]).reshape(-1)[0]))
        return self.pose
