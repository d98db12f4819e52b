"""Simulated robot sensors on a PyBullet client (DESIGN.md §2, thesis appendix B and 6.1-6.2).

Every sensor is mounted on a frame of a body (:class:`Mount`: a link index, or the base, plus an optional
fixed offset). By the robot-spec convention a mount's x axis is the sensor's looking direction and its z
axis the "up" of the sensor (the top of a camera image).

Rates: the env calls :meth:`Sensor.step` once per control tick with the sim time. A sensor *measures* only
when it is due (first at t = 0, then every ``1 / rate_hz`` seconds on a fixed grid); on the other ticks
it returns its last reading unchanged. Every reading carries ``stamp`` (sim time of the measurement, s,
shape (1,) float64) and ``fresh`` (``np.int64`` 1 on the tick the measurement was taken, else 0;
a ``Discrete(2)`` space). Before the first measurement nothing is returned: the env steps every
sensor at reset (t = 0), when all are due.

Noise models (all draws from the ``numpy.random.Generator`` each sensor is given):

- laser: one ``rayTestBatch`` of 181/361 beams over the 180° in front; Gaussian range noise σ; a beam
  that hits nothing reads ``max_range``; readings clipped to [0, max_range].
- sonar: a cone of rays per transducer (all transducers in one batch); the reading is the nearest echo in
  the cone. A ray whose incidence angle on the hit surface (from the hit normal) exceeds
  ``specular_angle_deg`` is reflected away (specular): no echo. If no ray of the cone returns an echo the
  sonar reads ``max_range``; in addition a reading is lost (reads max) with ``specular_prob``. Crosstalk:
  with ``crosstalk_prob`` a transducer hears a neighbour's (ring index ±1) echo first and reports
  ``min(own, neighbour)``. Gaussian noise σ; clipped to [min_range, max_range].
- camera / down camera: ``getCameraImage`` (TinyRenderer, or EGL on request: :func:`select_renderer`;
  robots outside the camera's frustum are left out, :class:`RenderCuller`; a view that lies wholly on
  the ground is rendered without the ground visual and filled, :class:`GroundFill`: the same image);
  H×W×3 uint8; optional Gaussian
  pixel noise σ (grey levels, rounded, clipped to [0, 255]; :func:`add_pixel_noise`). The ATRV-Jr
  camera has pan/tilt (pan positive to the left, tilt positive up) relative to its mount.
- GPS: antenna position (ENU metres, site frame) + Gaussian σ per horizontal axis (2σ vertical). No fix
  (``valid = 0``, position zeros) when the antenna is within ``dropout_near_m`` of tall scenery
  (a building footprint or a tree crown higher than the antenna), inside a GPS-denied zone (a
  scenario's ``[[gps_denied]]`` polygon: ``satellites = 0``), and with probability ``dropout_prob``
  anywhere; between ``dropout_near_m`` and twice that the noise grows to 3σ (multipath).
  ``satellites`` (0..12) reports how open the sky is. :func:`sky_blockers` builds the blockers and
  zones of a scenario. A robot whose ``sensors.gps.enabled = false`` has no GPS at all.
- compass: yaw (rad, REP 103: counter-clockwise from east, wrapped to (-π, π]) + Gaussian σ, delayed
  by ``delay_s`` (the reading at t is the heading at t − delay_s, to the control-tick resolution).
- IMU (DMU): roll, pitch, yaw (rad; ZYX Euler angles of the body, REP 103: pitch is positive nose
  *down*) with Gaussian σ; the yaw drifts with the integrated z gyro bias; body rates (rad/s, body frame)
  = true rates + constant bias (drawn once per run, σ = ``gyro_bias_deg_s``) + white noise.
- odometry (ATRV-Jr): wheel joint speeds (mean per side) with relative slip noise → (B.1)-(B.2) with the
  REP 103 sign ``Ω = r_w/d (Ω_R − Ω_L)``; the pose [x, y, θ] integrated by (B.5) every control tick,
  starting from 0 at reset (odometry frame = start pose), θ wrapped.
- barometer (blimp): altitude (m) + Gaussian σ + a slow random-walk drift.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import math
import os
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import pybullet as p
from gymnasium import spaces

from coopsim.control.geometry import rot_x, rot_y, rot_z, wrap_angle

log = logging.getLogger(__name__)

STAMP_MAX = 1.0e7
"""Upper bound of the ``stamp`` entries (s)."""
POS_MAX = 1.0e5
"""Bound on positions reported by GPS / odometry (m)."""
RATE_MAX = 50.0
"""Bound on angular rates reported by the IMU (rad/s); readings are clipped to it."""
SPEED_MAX = 20.0
"""Bound on odometry speeds (m/s, rad/s); readings are clipped to it."""


# ------------------------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class Mount:
    """Where a sensor sits: ``link`` of ``body`` (−1 = the base link frame) plus a fixed offset."""

    body: int
    link: int = -1
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) (URDF / REP 103)."""
    return rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])


@functools.lru_cache(maxsize=1024)
def _mount_offset(xyz: tuple[float, ...], rpy: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """A mount's fixed offset as arrays, computed once (read-only: never modify the result)."""
    t, R = np.asarray(xyz, dtype=float), rpy_matrix(rpy)
    t.flags.writeable = False
    R.flags.writeable = False
    return t, R


def quat_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a PyBullet quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_matrix` (ZYX Euler angles roll, pitch, yaw)."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def clip(x: Any, lo: Any, hi: Any) -> Any:
    """``np.clip(x, lo, hi)`` for the small arrays of a reading: the same values and dtype (NaN kept),
    without np.clip's dispatch (~5 us a call, ~300 calls a tick in a 16-robot env)."""
    return np.minimum(np.maximum(x, lo), hi)


class FrameCache:
    """World poses of body frames, cached per control tick (call :meth:`invalidate` after physics)."""

    def __init__(self, client: int) -> None:
        self.client = client
        self._frames: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._inertial_inv: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._base_vel: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.generation = 0
        """bumped by :meth:`invalidate`: a key for what callers derive from this tick's frames"""

    def invalidate(self) -> None:
        self._frames.clear()
        self._base_vel.clear()
        self.generation += 1

    def link_frame(self, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), rotation matrix (3, 3)) of the URDF frame of ``link`` (−1: base link frame)."""
        key = (body, link)
        hit = self._frames.get(key)
        if hit is not None:
            return hit
        if link < 0:
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            R = quat_matrix(orn)
            inv = self._inertial_inv.get(body)
            if inv is None:
                info = p.getDynamicsInfo(body, -1, physicsClientId=self.client)
                Ri = quat_matrix(info[4])
                inv = (-(Ri.T @ np.asarray(info[3], dtype=float)), Ri.T)
                self._inertial_inv[body] = inv
            t = np.asarray(pos, dtype=float) + R @ inv[0]
            frame = (t, R @ inv[1])
        else:
            st = p.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=self.client)
            frame = (np.asarray(st[4], dtype=float), quat_matrix(st[5]))
        self._frames[key] = frame
        return frame

    def mount_frame(self, mount: Mount) -> tuple[np.ndarray, np.ndarray]:
        pos, R = self.link_frame(mount.body, mount.link)
        if mount.xyz == (0.0, 0.0, 0.0) and mount.rpy == (0.0, 0.0, 0.0):
            return pos, R
        xyz, rot = _mount_offset(mount.xyz, mount.rpy)
        return pos + R @ xyz, R @ rot

    def base_velocity(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(linear, angular) world-frame velocity of the base."""
        hit = self._base_vel.get(body)
        if hit is None:
            lin, ang = p.getBaseVelocity(body, physicsClientId=self.client)
            hit = (np.asarray(lin, dtype=float), np.asarray(ang, dtype=float))
            self._base_vel[body] = hit
        return hit


# -------------------------------------------------------------------------------------------- configs


@dataclass
class SensorConfig:
    enabled: bool = True
    rate_hz: float = 8.0

    @classmethod
    def from_settings(cls, settings: Any, **extra: Any) -> SensorConfig:
        """Build from a scenario sensor entry (pydantic model, dict or None); unknown names ignored."""
        if settings is None:
            data: dict[str, Any] = {}
        elif isinstance(settings, dict):
            data = dict(settings)
        else:
            data = settings.model_dump() if hasattr(settings, "model_dump") else dict(vars(settings))
        names = {f.name for f in fields(cls)}
        kwargs = {k: v for k, v in data.items() if k in names}
        kwargs.update({k: v for k, v in extra.items() if k in names})
        return cls(**kwargs)


@dataclass
class LaserConfig(SensorConfig):
    beams: int = 181
    fov_deg: float = 180.0
    max_range: float = 30.0
    min_range: float = 0.05
    sigma: float = 0.015
    num_threads: int = 1
    """``rayTestBatch`` numThreads (0: let Bullet decide; 1, the calling thread, is ≈ 3× faster for one
    scan on a busy 2-core machine: no worker wake-ups)"""


@dataclass
class SonarConfig(SensorConfig):
    rate_hz: float = 4.0
    max_range: float = 5.0
    min_range: float = 0.15
    sigma: float = 0.03
    specular_prob: float = 0.05
    crosstalk_prob: float = 0.02
    cone_half_angle_deg: float = 12.5
    """half beam width (Polaroid transducers: ≈ 25° full width)"""
    rays_per_cone: int = 7
    """rays per cone: one on the axis, the rest on a ring at the cone edge"""
    specular_angle_deg: float = 40.0
    """incidence angle (from the surface normal) beyond which an echo is reflected away"""
    num_threads: int = 1
    """``rayTestBatch`` numThreads (see :class:`LaserConfig`)"""


@dataclass
class CameraConfig(SensorConfig):
    rate_hz: float = 2.0
    width: int = 80
    height: int = 60
    fov_deg: float = 48.8
    """horizontal field of view (deg)"""
    pan_deg: float = 0.0
    tilt_deg: float = 0.0
    near: float = 0.05
    far: float = 80.0
    pixel_sigma: float = 2.0
    """Gaussian pixel noise (grey levels); 0 disables"""


@dataclass
class PanoCameraConfig(SensorConfig):
    """Panoramic camera: ``sectors`` views of ``360 / sectors`` degrees around the mount's z axis, one
    rendered per measurement (``rate_hz`` sectors per second), stitched into one panorama."""

    rate_hz: float = 4.0
    sectors: int = 8
    width: int = 40
    """pixels per sector"""
    height: int = 30
    tilt_deg: float = 0.0
    near: float = 0.05
    far: float = 80.0
    pixel_sigma: float = 2.0


@dataclass
class GpsConfig(SensorConfig):
    rate_hz: float = 1.0
    sigma: float = 2.0
    dropout_near_m: float = 5.0
    dropout_prob: float = 0.01


@dataclass
class CompassConfig(SensorConfig):
    sigma_deg: float = 3.0
    delay_s: float = 0.5


@dataclass
class ImuConfig(SensorConfig):
    sigma_deg: float = 0.5
    gyro_bias_deg_s: float = 0.05
    rate_sigma_deg_s: float = 0.2


@dataclass
class OdometryConfig(SensorConfig):
    slip: float = 0.05
    wheel_radius: float = 0.10
    axle_track: float = 0.40


@dataclass
class BarometerConfig(SensorConfig):
    rate_hz: float = 4.0
    sigma: float = 0.5
    drift_sigma: float = 0.01
    """random-walk drift (m per √s)"""


# -------------------------------------------------------------------------------------------- sensors


def _stamp_space() -> spaces.Box:
    return spaces.Box(0.0, STAMP_MAX, shape=(1,), dtype=np.float64)


class Sensor:
    """Base class: rate scheduling, last reading, stamp/fresh bookkeeping, cost accounting."""

    key = "sensor"

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator) -> None:
        if cfg.rate_hz <= 0:
            raise ValueError(f"{self.key}: rate_hz must be > 0, got {cfg.rate_hz}")
        self.cfg = cfg
        self.rng = rng
        self.period = 1.0 / cfg.rate_hz
        self._k = 0  # index of the next due time on the grid k·period
        self._stamp = np.zeros(1, dtype=np.float64)
        self._fresh = np.int64(0)
        self._data: dict[str, Any] | None = None
        self.cost_s = 0.0
        """cumulated wall time spent measuring (s), for benchmarks"""
        self.n_measurements = 0

    # -- to override
    def _data_space(self) -> dict[str, spaces.Space]:
        raise NotImplementedError

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        raise NotImplementedError

    def tick(self, t: float, dt: float, frames: FrameCache) -> None:
        """Called every control tick before a possible measurement (integrating sensors)."""

    # -- public
    def space(self) -> spaces.Dict:
        d = dict(self._data_space())
        d["stamp"] = _stamp_space()
        d["fresh"] = spaces.Discrete(2)
        return spaces.Dict(d)

    def due(self, t: float) -> bool:
        return t + 1e-9 >= self._k * self.period

    def step(self, t: float, dt: float, frames: FrameCache) -> bool:
        """Advance to sim time ``t``; measure if due. Returns True if a new reading was taken."""
        self.tick(t, dt, frames)
        if not self.due(t):
            self._fresh = np.int64(0)
            return False
        t0 = time.perf_counter()
        self._data = self._measure(t, frames)
        self.cost_s += time.perf_counter() - t0
        self.n_measurements += 1
        self._stamp = np.array([t], dtype=np.float64)
        self._fresh = np.int64(1)
        # next grid point strictly after t (skips missed ones when the rate exceeds the control rate)
        self._k = max(self._k + 1, int(math.floor(t / self.period + 1e-9)) + 1)
        return True

    def observation(self) -> dict[str, Any]:
        if self._data is None:
            raise RuntimeError(f"{self.key}: no measurement yet (step the sensor at t = 0 first)")
        out = dict(self._data)
        out["stamp"] = self._stamp
        out["fresh"] = self._fresh
        return out


class Laser(Sensor):
    """SICK LMS-200: ``beams`` rays over ``fov_deg`` centred on the mount x axis, right to left."""

    key = "laser"

    def __init__(self, cfg: LaserConfig, rng: np.random.Generator, mount: Mount, client: int) -> None:
        super().__init__(cfg, rng)
        self.cfg: LaserConfig = cfg
        self.mount = mount
        self.client = client
        half = math.radians(cfg.fov_deg) / 2
        self.angles = np.linspace(-half, half, cfg.beams)
        self._dirs = np.stack([np.cos(self.angles), np.sin(self.angles), np.zeros(cfg.beams)], axis=1)

    def _data_space(self) -> dict[str, spaces.Space]:
        return {"ranges": spaces.Box(0.0, self.cfg.max_range, shape=(self.cfg.beams,), dtype=np.float32)}

    def rays(self, frames: FrameCache) -> tuple[np.ndarray, np.ndarray]:
        pos, R = frames.mount_frame(self.mount)
        d = self._dirs @ R.T
        return pos + d * self.cfg.min_range, pos + d * self.cfg.max_range

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        c = self.cfg
        a, b = self.rays(frames)
        res = p.rayTestBatch(a.tolist(), b.tolist(), numThreads=c.num_threads, physicsClientId=self.client)
        frac = np.fromiter((r[2] if r[0] >= 0 else 1.0 for r in res), dtype=float, count=len(res))
        r = c.min_range + frac * (c.max_range - c.min_range)
        hit = frac < 1.0
        if c.sigma > 0:
            r = np.where(hit, r + self.rng.normal(0.0, c.sigma, r.shape), r)
        return {"ranges": clip(r, 0.0, c.max_range).astype(np.float32)}


_NO_NORMAL = (0.0, 0.0, 0.0)
"""the hit normal of a ray that hit nothing (SonarRing)"""


class SonarRing(Sensor):
    """A ring of sonar transducers, one per mount, all cast in one ``rayTestBatch``."""

    key = "sonar"

    def __init__(
        self, cfg: SonarConfig, rng: np.random.Generator, mounts: Sequence[Mount], client: int
    ) -> None:
        super().__init__(cfg, rng)
        self.cfg: SonarConfig = cfg
        if not mounts:
            raise ValueError("sonar: at least one mount needed")
        self.mounts = list(mounts)
        self.client = client
        n = max(1, cfg.rays_per_cone)
        half = math.radians(cfg.cone_half_angle_deg)
        dirs = [np.array([1.0, 0.0, 0.0])]
        for k in range(n - 1):
            phi = 2 * math.pi * k / (n - 1)
            dirs.append(
                np.array([math.cos(half), math.sin(half) * math.cos(phi), math.sin(half) * math.sin(phi)])
            )
        self._cone = np.stack(dirs)  # (n, 3) in the mount frame
        self._cos_spec = math.cos(math.radians(cfg.specular_angle_deg))
        # per transducer, its cone and position in the frame of the link it is mounted on
        offsets = [_mount_offset(m.xyz, m.rpy) for m in self.mounts]
        self._cone_link = np.stack([self._cone @ rot.T for _, rot in offsets])  # (count, n, 3)
        self._pos_link = np.stack([xyz for xyz, _ in offsets])  # (count, 3)

    @property
    def count(self) -> int:
        return len(self.mounts)

    def _data_space(self) -> dict[str, spaces.Space]:
        c = self.cfg
        return {"ranges": spaces.Box(0.0, c.max_range, shape=(self.count,), dtype=np.float32)}

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        c = self.cfg
        n = self._cone.shape[0]
        links = [frames.link_frame(m.body, m.link) for m in self.mounts]  # one pose per body, cached
        Rl = np.stack([R for _, R in links])
        pos = np.stack([t for t, _ in links]) + np.einsum("mij,mj->mi", Rl, self._pos_link)
        D = np.einsum("mij,mkj->mki", Rl, self._cone_link).reshape(-1, 3)
        P = np.repeat(pos, n, axis=0)
        a = P + D * c.min_range
        b = P + D * c.max_range
        res = p.rayTestBatch(a.tolist(), b.tolist(), numThreads=c.num_threads, physicsClientId=self.client)
        m = len(res)
        frac = np.fromiter((r[2] if r[0] >= 0 else 1.0 for r in res), dtype=float, count=m)
        normals = np.array([r[4] if r[0] >= 0 else _NO_NORMAL for r in res], dtype=float).reshape(m, 3)
        rng_ = c.min_range + frac * (c.max_range - c.min_range)
        cos_inc = -np.einsum("ij,ij->i", D, normals)
        echo = (frac < 1.0) & (cos_inc >= self._cos_spec)
        rng_ = np.where(echo, rng_, np.inf).reshape(self.count, n)
        r = rng_.min(axis=1)
        lost = ~np.isfinite(r)
        if c.specular_prob > 0:
            lost |= self.rng.random(self.count) < c.specular_prob
        r = np.where(lost, c.max_range, r)
        if c.crosstalk_prob > 0 and self.count > 1:
            ct = self.rng.random(self.count) < c.crosstalk_prob
            side = self.rng.integers(0, 2, self.count) * 2 - 1
            nb = r[(np.arange(self.count) + side) % self.count]
            r = np.where(ct, np.minimum(r, nb), r)
        if c.sigma > 0:
            valid = r < c.max_range
            r = np.where(valid, r + self.rng.normal(0.0, c.sigma, r.shape), r)
        return {"ranges": clip(r, c.min_range, c.max_range).astype(np.float32)}


class Camera(Sensor):
    """Colour camera looking along its mount's x axis (after pan/tilt), image top = mount z."""

    key = "camera"

    def __init__(
        self, cfg: CameraConfig, rng: np.random.Generator, mount: Mount, client: int, key: str = "camera"
    ) -> None:
        super().__init__(cfg, rng)
        self.cfg: CameraConfig = cfg
        self.key = key
        self.mount = mount
        self.client = client
        self.pan = math.radians(cfg.pan_deg)
        self.tilt = math.radians(cfg.tilt_deg)
        aspect = cfg.width / cfg.height
        # PyBullet's fov is vertical; the config gives the horizontal one
        vfov = 2 * math.degrees(math.atan(math.tan(math.radians(cfg.fov_deg) / 2) / aspect))
        self._proj = p.computeProjectionMatrixFOV(vfov, aspect, cfg.near, cfg.far)  # pure math, no client
        self._tan_h = math.tan(math.radians(cfg.fov_deg) / 2)
        self._tan_v = math.tan(math.radians(vfov) / 2)

    def _pixel_tangents(self) -> tuple[np.ndarray, np.ndarray]:
        """(x (W,), y (H,)): the ray of pixel (row i, column j) is fwd + x[j]·right + y[i]·up, at the
        pixel's sample point as TinyRenderer rasterises it (integer coordinates, rows flipped: NDC
        (2j/W - 1, 1 - 2(i+1)/H); measured against its depth buffer to 1e-4 m)."""
        hit = getattr(self, "_tangents", None)
        if hit is None:
            c = self.cfg
            x = (2.0 * np.arange(c.width) / c.width - 1.0) * self._tan_h
            y = (1.0 - 2.0 * np.arange(1, c.height + 1) / c.height) * self._tan_v  # rows flipped
            hit = self._tangents = (x, y)
        return hit

    def set_pan_tilt(self, pan_rad: float, tilt_rad: float) -> None:
        """Point the camera (pan positive to the left, tilt positive up, relative to the mount)."""
        if not (math.isfinite(pan_rad) and math.isfinite(tilt_rad)):
            raise ValueError(f"{self.key}: pan/tilt must be finite, got {pan_rad}, {tilt_rad}")
        self.pan = float(np.clip(pan_rad, -math.pi, math.pi))
        self.tilt = float(np.clip(tilt_rad, -math.pi / 2, math.pi / 2))

    def _data_space(self) -> dict[str, spaces.Space]:
        c = self.cfg
        return {"image": spaces.Box(0, 255, shape=(c.height, c.width, 3), dtype=np.uint8)}

    def view(self, frames: FrameCache) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eye, forward, up) in the world frame."""
        pos, R = frames.mount_frame(self.mount)
        Rc = R @ rot_z(self.pan) @ rot_y(-self.tilt)
        return pos, Rc[:, 0], Rc[:, 2]

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        c = self.cfg
        eye, fwd, up = self.view(frames)
        view = p.computeViewMatrix(
            eye.tolist(), (eye + fwd).tolist(), up.tolist(), physicsClientId=self.client
        )
        culler = _CULLERS.get(self.client)
        fill = None
        if culler is not None:
            if RENDER_CULLING:
                culler.cull(frames, eye, fwd, up, self._tan_h, self._tan_v, c.near, c.far)
                fill = culler.ground_fill(self, eye, fwd, up)
            else:
                culler.show_all()
        if fill is None:
            img = _render(self.client, c.width, c.height, view, self._proj)
        else:
            img, depth = _render_depth(self.client, c.width, c.height, view, self._proj)
            fill.apply(img, depth, self, eye, fwd, up)
        if c.pixel_sigma > 0:
            img = add_pixel_noise(img, c.pixel_sigma, self.rng)
        return {"image": img}


class PanoramaCamera(Camera):
    """Omnidirectional colour camera (the panoramic images of place recognition the thesis cites, [43]
    and [109] of section 2.2), modelled as a rotating head: ``sectors`` views of ``360 / sectors`` degrees
    each tile the full circle around the mount's z axis; each measurement renders the next sector in turn
    (sector k looks at pan ``k · 360 / sectors`` degrees, counter-clockwise from the robot's forward axis)
    into a rolling panorama. At t = 0 every sector is rendered, so the panorama is whole from the first
    observation; afterwards the panorama is refreshed one sector per measurement and spans the last
    ``sectors / rate_hz`` seconds (2 s at the defaults). The image is ``height × (sectors · width)``,
    sector 0 (forward) leftmost; ``sector`` is the index refreshed last. Costs one render per
    measurement, as the pan-tilt camera."""

    key = "pano_camera"

    def __init__(self, cfg: PanoCameraConfig, rng: np.random.Generator, mount: Mount, client: int) -> None:
        if cfg.sectors < 1:
            raise ValueError(f"pano_camera: sectors must be >= 1, got {cfg.sectors}")
        cam = CameraConfig(
            rate_hz=cfg.rate_hz,
            width=cfg.width,
            height=cfg.height,
            fov_deg=360.0 / cfg.sectors,
            tilt_deg=cfg.tilt_deg,
            near=cfg.near,
            far=cfg.far,
            pixel_sigma=cfg.pixel_sigma,
        )
        super().__init__(cam, rng, mount, client, key="pano_camera")
        self.sectors = int(cfg.sectors)
        self._pano = np.zeros((cfg.height, cfg.width * cfg.sectors, 3), dtype=np.uint8)
        self._next = 0

    def _data_space(self) -> dict[str, spaces.Space]:
        c = self.cfg
        return {
            "image": spaces.Box(0, 255, shape=(c.height, c.width * self.sectors, 3), dtype=np.uint8),
            "sector": spaces.Discrete(self.sectors),
        }

    def _sector(self, k: int, t: float, frames: FrameCache) -> None:
        self.pan = float(wrap_angle(2.0 * math.pi * k / self.sectors))
        w = self.cfg.width
        self._pano[:, k * w : (k + 1) * w] = super()._measure(t, frames)["image"]

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        if t <= 0.0:
            for k in range(self.sectors):
                self._sector(k, t, frames)
            k = self.sectors - 1
            self._next = 0
        else:
            k = self._next
            self._sector(k, t, frames)
            self._next = (k + 1) % self.sectors
        return {"image": self._pano.copy(), "sector": np.int64(k)}


@functools.lru_cache(maxsize=16)
def _rounded_normal_table(sigma: float) -> np.ndarray:
    """Inverse CDF of the rounded normal ``rint(N(0, σ²))`` on a 16-bit grid: ``table[u]`` for
    u ∈ [0, 65536) is the noise value k with ``Φ((k − ½)/σ) ≤ (u + ½)/65536 < Φ((k + ½)/σ)``."""
    k_max = max(1, math.ceil(6 * sigma))
    k = np.arange(-k_max, k_max + 1)
    upper = np.array([0.5 * (1 + math.erf((kk + 0.5) / (sigma * math.sqrt(2)))) for kk in k])
    table = k[np.minimum(np.searchsorted(upper, (np.arange(65536) + 0.5) / 65536), len(k) - 1)]
    table = table.astype(np.int16)
    table.flags.writeable = False
    return table


def add_pixel_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``clip(img + rint(N(0, σ²)), 0, 255)`` per channel, uint8. The rounded normal is drawn by inverse-CDF
    lookup from 16-bit uniform integers (5× cheaper than ``rng.normal`` on an image; same distribution up
    to the 2⁻¹⁶ grid of its probabilities)."""
    u = rng.integers(0, 65536, size=img.shape, dtype=np.uint16)
    noisy = img.astype(np.int16)
    noisy += np.take(_rounded_normal_table(float(sigma)), u)  # take: 2.5x cheaper than table[u]
    np.clip(noisy, 0, 255, out=noisy)
    return noisy.astype(np.uint8)


RENDER_CULLING = True
"""Keep registered bodies (the robots, :func:`register_cullable`) outside a camera's frustum out of its
render (benchmarks switch it off for the baseline; the image is the same either way)."""


@dataclass
class _CullBody:
    radius: float  # bounding sphere around the base frame origin (m)
    hide: list[int]  # link indices with visuals (one call hides all shapes of a link)
    shapes: list[tuple[int, int, tuple[float, ...]]]  # (link, shape index, rgba) to restore
    hidden: bool = False


GROUND_FILL = True
"""Let a camera whose whole view lies on the ground plane render without the ground visual and fill
the pixels the ground would show (:class:`GroundFill`; tests switch it off for the reference)."""


def _ground_colour(rgba: Sequence[float], mesh: tuple[np.ndarray, ...]) -> np.ndarray | None:
    """The RGB TinyRenderer shades the ground mesh with (uint8 (3,)), from a render of the mesh alone
    in a client of its own (its shading is the same at every pixel and from every view: a constant
    normal, a light fixed in the world); None if that render is not uniform."""
    v, n, idx = mesh
    cid = p.connect(p.DIRECT)
    try:
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=v.tolist(),
            indices=np.asarray(idx).tolist(),
            normals=n.tolist(),
            rgbaColor=list(rgba),
            physicsClientId=cid,
        )
        p.createMultiBody(0, -1, vis, physicsClientId=cid)
        c = v.mean(axis=0)
        view = p.computeViewMatrix([c[0], c[1], 5.0], [c[0], c[1] + 1e-3, 0.0], [0.0, 1.0, 0.0])
        proj = p.computeProjectionMatrixFOV(20.0, 4 / 3, 0.05, 80.0)
        out = p.getCameraImage(
            8,
            6,
            viewMatrix=view,
            projectionMatrix=proj,
            shadow=0,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=cid,
        )
        rgb = np.asarray(out[2], dtype=np.uint8).reshape(6, 8, 4)[:, :, :3].reshape(-1, 3)
        depth = np.asarray(out[3]).reshape(-1)
    finally:
        p.disconnect(cid)
    if not (depth < 1.0).all() or (rgb != rgb[0]).any():
        return None
    return rgb[0].copy()


@dataclass
class GroundFill:
    """The ground visual (the plane z = 0 over ``[0, size_x] × [0, size_y]``, one body) left out of the
    renders whose whole view it fills.

    When the four corner rays of a camera's frustum all go down and meet the plane inside the site
    (``margin`` from its edges) between the near and the far plane (``margin`` from each), the ground
    covers every pixel of the image (the footprint is convex, inside the convex site); the ground's
    own corners must lie in front of the near plane too (no near-plane clipping of its triangles,
    whose depths TinyRenderer then gets wrong). The camera then
    renders without it and sets to the ground's colour every pixel whose depth is at or behind the
    plane (nothing drawn, or only geometry below the ground: sunk rubble, a wheel's contact): exactly
    the pixels where the full render shows the ground (drawn opaque, nearest there). The ground's
    shading is one colour (:func:`_ground_colour`). A down-looking image skips rasterising its
    biggest surface (≈ half of its cost: benchmarks/scale_floor.py); other views render as before.
    """

    body: int
    rgba: tuple[float, ...]
    colour: np.ndarray
    size: tuple[float, float]
    margin: float = 0.5
    behind_m: float = 1e-3
    """geometry more than this behind the plane (m, along the view axis) is taken as hidden by it"""
    applied: int = 0
    """renders filled so far (benchmarks, tests)"""

    def covers(self, cam: Camera, eye: np.ndarray, fwd: np.ndarray, up: np.ndarray) -> bool:
        c = cam.cfg
        if eye[2] <= 0.0:
            return False
        m = self.margin
        # the ground's corners in front of the near plane: TinyRenderer does not clip its triangles
        # (a near-clipped ground triangle gets depths that can cover nearer geometry: a full render
        # there is not what the fill reproduces)
        sx, sy = self.size
        corners = np.array([[0.0, 0.0, 0.0], [sx, 0.0, 0.0], [sx, sy, 0.0], [0.0, sy, 0.0]])
        if ((corners - eye) @ fwd).min() < c.near + m:
            return False
        right = np.cross(fwd, up)
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                d = fwd + (sx * cam._tan_h) * right + (sy * cam._tan_v) * up
                if d[2] >= -1e-9:
                    return False
                t = -eye[2] / d[2]  # the view-axis depth of the hit (d has a unit component on fwd)
                x, y = eye[0] + t * d[0], eye[1] + t * d[1]
                if not (m <= x <= self.size[0] - m and m <= y <= self.size[1] - m):
                    return False
                if not (c.near + m <= t <= c.far - m):
                    return False
        return True

    def apply(
        self,
        img: np.ndarray,
        depth: np.ndarray,
        cam: Camera,
        eye: np.ndarray,
        fwd: np.ndarray,
        up: np.ndarray,
    ) -> None:
        """Fill ``img`` in place where ``depth`` (the render without the ground) is at or behind it."""
        c = cam.cfg
        xs, ys = cam._pixel_tangents()
        right = np.cross(fwd, up)
        dz = fwd[2] + xs[None, :] * right[2] + ys[:, None] * up[2]  # (H, W) z of each pixel's ray
        t_ground = -eye[2] / dz  # view-axis depth of the plane at each pixel
        # linear depth of what was drawn: PyBullet's depth buffer z_b -> far near / (far - (far - near) z_b)
        t_drawn = c.far * c.near / (c.far - (c.far - c.near) * depth.astype(np.float64))
        # the depth buffer is float32: its resolution in linear depth grows as t^2 (2^-24 of z_b)
        tol = self.behind_m + 4.0 * 2.0**-24 * t_ground * t_ground * (c.far - c.near) / (c.far * c.near)
        hidden = (depth >= 1.0) | (t_drawn > t_ground + tol)
        img[hidden] = self.colour
        self.applied += 1


class RenderCuller:
    """Bodies of one client that a camera need not rasterise when they are outside its frustum.

    TinyRenderer's cost grows with every shape in the scene, visible or not (DESIGN.md §10); a camera
    render hides the registered bodies whose bounding sphere (around the base frame origin, the point
    :meth:`FrameCache.link_frame` gives) lies wholly outside the view frustum (behind the near plane,
    beyond the far plane, or outside a side plane) by setting their visual alpha to 0, which
    TinyRenderer skips. Hidden bodies are shown again, with their own colours, before any render that
    needs them (another camera's, an env frame). Bodies outside the frustum cannot change a pixel (no
    shadows, no reflections), so the image is the same as without culling. The test is vectorised
    over the bodies (their positions gathered once per tick) and only the bodies whose state changes
    are touched: O(N) numpy work and O(changes) PyBullet calls per render.
    """

    def __init__(self, client: int) -> None:
        self.client = client
        self.bodies: dict[int, _CullBody] = {}
        self._ids = np.zeros(0, dtype=np.int64)
        self._radii = np.zeros(0)
        self._pos_key: tuple[int, int] | None = None  # (id of the FrameCache, its generation)
        self._pos = np.zeros((0, 3))
        self._index: dict[int, int] = {}
        self._hidden = np.zeros(0, dtype=bool)  # the bodies' ``hidden``, in ``_ids`` order
        self.ground: GroundFill | None = None
        self.ground_hidden = False

    def add(self, body: int) -> None:
        cid = self.client
        base = FrameCache(cid).link_frame(body, -1)[0]  # the centre cull() uses
        corners = []
        for link in range(-1, p.getNumJoints(body, physicsClientId=cid)):
            lo, hi = p.getAABB(body, link, physicsClientId=cid)
            corners += [lo, hi]
        c = np.asarray(corners)
        # the farthest corner of the AABBs (which contain the body, at any pose) from the centre
        radius = float(np.linalg.norm(np.maximum(np.abs(c.min(0) - base), np.abs(c.max(0) - base))))
        shapes, count = [], {}
        for v in p.getVisualShapeData(body, physicsClientId=cid):
            link = int(v[1])
            k = count.get(link, 0)
            count[link] = k + 1
            shapes.append((link, k, tuple(float(x) for x in v[7])))
        self.bodies[body] = _CullBody(radius, sorted(count), shapes)
        self._ids = np.fromiter(self.bodies, dtype=np.int64, count=len(self.bodies))
        self._radii = np.array([b.radius for b in self.bodies.values()])
        self._index = {int(b): k for k, b in enumerate(self._ids)}
        self._hidden = np.array([b.hidden for b in self.bodies.values()], dtype=bool)
        self._pos_key = None

    def _set(self, body: int, b: _CullBody, hidden: bool) -> None:
        cid = self.client
        if hidden:
            for link in b.hide:
                p.changeVisualShape(body, link, rgbaColor=[1.0, 1.0, 1.0, 0.0], physicsClientId=cid)
        else:
            for link, k, rgba in b.shapes:
                p.changeVisualShape(body, link, shapeIndex=k, rgbaColor=rgba, physicsClientId=cid)
        b.hidden = hidden
        self._hidden[self._index[body]] = hidden

    def show_all(self) -> None:
        for k in np.flatnonzero(self._hidden).tolist():
            body = int(self._ids[k])
            self._set(body, self.bodies[body], False)
        self._show_ground(True)

    def _show_ground(self, on: bool) -> None:
        g = self.ground
        if g is not None and self.ground_hidden == on:
            rgba = list(g.rgba) if on else [1.0, 1.0, 1.0, 0.0]
            p.changeVisualShape(g.body, -1, rgbaColor=rgba, physicsClientId=self.client)
            self.ground_hidden = not on

    def ground_fill(self, cam: Camera, eye: np.ndarray, fwd: np.ndarray, up: np.ndarray) -> GroundFill | None:
        """The :class:`GroundFill` to apply after this camera's render (the ground visual hidden), or
        None (the ground visual shown): :data:`GROUND_FILL` on, TinyRenderer, the view on the ground."""
        g = self.ground
        use = (
            g is not None
            and GROUND_FILL
            and renderer_for(self.client) == p.ER_TINY_RENDERER
            and g.covers(cam, eye, fwd, up)
        )
        self._show_ground(not use)
        return g if use else None

    def _positions(self, frames: FrameCache) -> np.ndarray:
        key = (id(frames), frames.generation)
        if key != self._pos_key:
            self._pos = np.array([frames.link_frame(int(b), -1)[0] for b in self._ids]).reshape(-1, 3)
            self._pos_key = key
        return self._pos

    def cull(
        self,
        frames: FrameCache,
        eye: np.ndarray,
        fwd: np.ndarray,
        up: np.ndarray,
        tan_h: float,
        tan_v: float,
        near: float,
        far: float,
    ) -> None:
        """Hide the bodies wholly outside the frustum (tangents of the half fields of view), show the rest."""
        if not self.bodies:
            return
        r = self._radii
        v = self._positions(frames) - eye
        z = v @ fwd
        sec_h, sec_v = math.sqrt(1 + tan_h * tan_h), math.sqrt(1 + tan_v * tan_v)
        outside = (
            (z < near - r)
            | (z > far + r)
            | (np.abs(v @ np.cross(fwd, up)) > z * tan_h + r * sec_h)
            | (np.abs(v @ up) > z * tan_v + r * sec_v)
        )
        for k in np.flatnonzero(outside != self._hidden).tolist():
            body = int(self._ids[k])
            self._set(body, self.bodies[body], bool(outside[k]))


_CULLERS: dict[int, RenderCuller] = {}


def register_cullable(client: int, bodies: Sequence[int]) -> None:
    """Let cameras on ``client`` keep these bodies (robots) out of renders that cannot see them."""
    culler = _CULLERS.setdefault(client, RenderCuller(client))
    for b in bodies:
        culler.add(b)


def register_ground(
    client: int, body: int, rgba: Sequence[float], mesh: tuple[np.ndarray, ...], size: Sequence[float]
) -> bool:
    """Let cameras on ``client`` leave the ground visual ``body`` (the plane z = 0 over
    ``[0, size[0]] × [0, size[1]]``, drawn with ``rgba`` from ``mesh`` = (vertices, normals, indices))
    out of the renders it fills (:class:`GroundFill`). False (nothing registered) if its shading
    cannot be taken as one colour."""
    colour = _ground_colour(rgba, mesh)
    if colour is None:
        log.info("ground fill off on client %d: the ground's shading is not uniform", client)
        return False
    culler = _CULLERS.setdefault(client, RenderCuller(client))
    culler.ground = GroundFill(body, tuple(float(x) for x in rgba), colour, (float(size[0]), float(size[1])))
    return True


def unregister_client(client: int) -> None:
    """Forget a client's cullable bodies and renderer (the world is closed)."""
    _CULLERS.pop(client, None)
    _RENDERERS.pop(client, None)


_RENDERERS: dict[int, int] = {}
RENDERER_ENV = "COOPSIM_RENDERER"
"""Environment variable choosing the renderer: ``tiny`` (default, TinyRenderer on the CPU), ``auto``
(EGL when a GPU is present, else TinyRenderer) or ``egl`` (EGL, falling back to TinyRenderer if the
plugin cannot start). EGL is opt-in: PyBullet 3.2.7's EGL plugin draws URDF primitives but not
in-memory meshes ("issue extracting mesh"), i.e. not the merged scenery; see docs/world.md."""
GPU_DEVICES = ("/dev/nvidia0", "/dev/dri/renderD128")


def gpu_present(devices: Sequence[str] = GPU_DEVICES) -> bool:
    """True if a GPU render device node exists."""
    return any(os.path.exists(d) for d in devices)


def _load_egl(client: int) -> bool:
    """Start PyBullet's EGL renderer plugin on ``client``; False if it is missing or fails."""
    spec = importlib.util.find_spec("eglRenderer")
    if spec is None or spec.origin is None:
        return False
    return p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=client) >= 0


def select_renderer(client: int, mode: str | None = None) -> int:
    """Choose and remember the renderer of ``client``'s cameras; returns the PyBullet renderer flag.

    ``mode`` (default ``$COOPSIM_RENDERER`` or ``tiny``): see :data:`RENDERER_ENV`. EGL renders
    H×W×3 uint8 images on the GPU (headless, no display needed); TinyRenderer is the CPU fallback.
    Call it before any body is created (the EGL plugin only draws bodies created after it loads).
    """
    mode = (mode if mode is not None else os.environ.get(RENDERER_ENV, "tiny")).strip().lower()
    if mode not in ("auto", "egl", "tiny"):
        raise ValueError(f"{RENDERER_ENV} must be auto, egl or tiny, got {mode!r}")
    renderer = p.ER_TINY_RENDERER
    if mode == "egl" or (mode == "auto" and gpu_present()):
        if _load_egl(client):
            renderer = p.ER_BULLET_HARDWARE_OPENGL
        else:
            log.warning("EGL renderer unavailable on client %d: using TinyRenderer", client)
    _RENDERERS[client] = renderer
    return renderer


def renderer_for(client: int) -> int:
    """The renderer :func:`select_renderer` chose for ``client`` (TinyRenderer if none was chosen)."""
    return _RENDERERS.get(client, p.ER_TINY_RENDERER)


def render(client: int, width: int, height: int, view: Sequence[float], proj: Sequence[float]) -> np.ndarray:
    """Image of the client's scene, H×W×3 uint8, every registered body shown (for a camera's culled
    render see :meth:`Camera._measure`). Renderer: :func:`renderer_for` the client."""
    culler = _CULLERS.get(client)
    if culler is not None:
        culler.show_all()
    return _render(client, width, height, view, proj)


def _render(client: int, width: int, height: int, view: Sequence[float], proj: Sequence[float]) -> np.ndarray:
    return _render_depth(client, width, height, view, proj)[0]


def _render_depth(
    client: int, width: int, height: int, view: Sequence[float], proj: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """(H×W×3 uint8 image, H×W depth buffer in [0, 1], 1 where nothing was drawn)."""
    out = p.getCameraImage(
        width,
        height,
        viewMatrix=view,
        projectionMatrix=proj,
        shadow=0,
        renderer=renderer_for(client),
        flags=p.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client,
    )
    rgba = np.asarray(out[2], dtype=np.uint8).reshape(height, width, 4)
    return np.ascontiguousarray(rgba[:, :, :3]), np.asarray(out[3]).reshape(height, width)


@dataclass(frozen=True)
class SkyBlocker:
    """What hides the sky from a GPS antenna. Tall scenery: a rotated rectangle or (size = None) a disc,
    ``height`` high — no fix within ``dropout_near_m`` of it, multipath up to twice that. A GPS-denied
    zone (``polygon`` set; center, height and size unused): no fix inside the polygon, no effect
    outside."""

    center: tuple[float, float] = (0.0, 0.0)
    height: float = math.inf
    size: tuple[float, float] | None = None
    yaw: float = 0.0
    radius: float = 0.0
    polygon: tuple[tuple[float, float], ...] | None = None
    name: str = ""

    @property
    def is_zone(self) -> bool:
        return self.polygon is not None

    def contains(self, x: float, y: float) -> bool:
        """Zone only: True if (x, y) is inside the polygon (even-odd rule)."""
        from coopsim.scenario.checks import point_in_polygon

        return self.polygon is not None and point_in_polygon((x, y), self.polygon)

    def distance(self, x: float, y: float) -> float:
        dx, dy = x - self.center[0], y - self.center[1]
        if self.size is None:
            return max(0.0, math.hypot(dx, dy) - self.radius)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        ex = max(abs(lx) - self.size[0] / 2, 0.0)
        ey = max(abs(ly) - self.size[1] / 2, 0.0)
        return math.hypot(ex, ey)


def sky_blockers(sc: Any) -> list[SkyBlocker]:
    """The GPS sky blockers of a scenario: buildings (footprint, roof height), trees (crown disc, total
    height), walls (footprint, height), then the ``[[gps_denied]]`` zones. Low scenery (quay walls,
    the site fence, debris, cars, covers) does not block the sky."""
    out = []
    for b in sc.buildings:
        out.append(
            SkyBlocker(
                center=tuple(b.center), height=b.height, size=tuple(b.size), yaw=math.radians(b.yaw_deg)
            )
        )
    for t in sc.trees:
        out.append(SkyBlocker(center=tuple(t.position), height=t.height, radius=t.crown_radius))
    for wl in sc.walls:
        (x0, y0), (x1, y1) = wl.start, wl.end
        length = math.hypot(x1 - x0, y1 - y0)
        out.append(
            SkyBlocker(
                center=((x0 + x1) / 2, (y0 + y1) / 2),
                height=wl.height,
                size=(max(length, 1e-3), wl.thickness),
                yaw=math.atan2(y1 - y0, x1 - x0),
            )
        )
    for z in getattr(sc, "gps_denied", ()):
        out.append(SkyBlocker(polygon=tuple(tuple(map(float, q)) for q in z.polygon), name=z.name))
    return out


class Gps(Sensor):
    """12-channel GPS (Garmin GPS-35): metres of noise, no fix near tall scenery or in GPS-denied zones."""

    key = "gps"
    CHANNELS = 12

    def __init__(
        self,
        cfg: GpsConfig,
        rng: np.random.Generator,
        mount: Mount,
        blockers: Sequence[SkyBlocker] = (),
        bounds: float = POS_MAX,
    ) -> None:
        super().__init__(cfg, rng)
        self.cfg: GpsConfig = cfg
        self.mount = mount
        self.blockers = [b for b in blockers if not b.is_zone]
        self.zones = [b for b in blockers if b.is_zone]
        self.bounds = float(bounds)

    def _data_space(self) -> dict[str, spaces.Space]:
        b = self.bounds
        return {
            "position": spaces.Box(-b, b, shape=(3,), dtype=np.float64),
            "valid": spaces.Discrete(2),
            "satellites": spaces.Discrete(self.CHANNELS + 1),
        }

    def sky_distance(self, pos: np.ndarray) -> float:
        """Distance (m) to the nearest blocker taller than the antenna (inf if none)."""
        best = math.inf
        for b in self.blockers:
            if b.height > pos[2]:
                best = min(best, b.distance(float(pos[0]), float(pos[1])))
        return best

    def denied_at(self, pos: np.ndarray) -> bool:
        """True if the antenna at ``pos`` is inside a GPS-denied zone."""
        return any(z.contains(float(pos[0]), float(pos[1])) for z in self.zones)

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        c = self.cfg
        pos, _ = frames.mount_frame(self.mount)
        if self.zones and self.denied_at(pos):
            return {"position": np.zeros(3), "valid": np.int64(0), "satellites": np.int64(0)}
        d = self.sky_distance(pos)
        near = c.dropout_near_m
        if near > 0 and d < near:
            openness = 0.0
        elif near > 0 and d < 2 * near:
            openness = (d - near) / near
        else:
            openness = 1.0
        sats = (
            int(round(3 + (self.CHANNELS - 3) * openness)) if openness > 0 else int(self.rng.integers(0, 4))
        )
        dropped = self.rng.random() < c.dropout_prob
        if openness == 0.0 or dropped or sats < 4:
            return {"position": np.zeros(3), "valid": np.int64(0), "satellites": np.int64(min(sats, 3))}
        sigma = c.sigma * (1.0 + 2.0 * (1.0 - openness))
        noise = self.rng.normal(0.0, 1.0, 3) * np.array([sigma, sigma, 2 * sigma])
        out = clip(pos + noise, -self.bounds, self.bounds)
        return {"position": out, "valid": np.int64(1), "satellites": np.int64(sats)}


class Compass(Sensor):
    """Heading (yaw of the mount x axis, rad, REP 103) with noise and a transport delay."""

    key = "compass"

    def __init__(self, cfg: CompassConfig, rng: np.random.Generator, mount: Mount) -> None:
        super().__init__(cfg, rng)
        self.cfg: CompassConfig = cfg
        self.mount = mount
        self._hist: deque[tuple[float, float]] = deque()

    def _data_space(self) -> dict[str, spaces.Space]:
        return {"yaw": spaces.Box(-math.pi, math.pi, shape=(1,), dtype=np.float32)}

    def tick(self, t: float, dt: float, frames: FrameCache) -> None:
        _, R = frames.mount_frame(self.mount)
        self._hist.append((t, math.atan2(R[1, 0], R[0, 0])))
        # keep one sample older than the delay
        while len(self._hist) > 1 and self._hist[1][0] <= t - self.cfg.delay_s + 1e-9:
            self._hist.popleft()

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        yaw = self._hist[0][1]
        if self.cfg.sigma_deg > 0:
            yaw += self.rng.normal(0.0, math.radians(self.cfg.sigma_deg))
        y = float(wrap_angle(yaw))
        return {"yaw": np.array([clip(y, -math.pi, math.pi)], dtype=np.float32)}


class Imu(Sensor):
    """DMU: roll, pitch, yaw (rad) and body rates (rad/s) with a constant gyro bias."""

    key = "imu"

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator, mount: Mount) -> None:
        super().__init__(cfg, rng)
        self.cfg: ImuConfig = cfg
        self.mount = mount
        self.bias = rng.normal(0.0, math.radians(cfg.gyro_bias_deg_s), 3)
        self._yaw_drift = 0.0

    def _data_space(self) -> dict[str, spaces.Space]:
        return {
            "rpy": spaces.Box(-math.pi, math.pi, shape=(3,), dtype=np.float32),
            "rates": spaces.Box(-RATE_MAX, RATE_MAX, shape=(3,), dtype=np.float32),
        }

    def tick(self, t: float, dt: float, frames: FrameCache) -> None:
        self._yaw_drift += self.bias[2] * dt

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        c = self.cfg
        _, R = frames.mount_frame(self.mount)
        rpy = np.array(matrix_rpy(R))
        rpy[2] += self._yaw_drift
        if c.sigma_deg > 0:
            rpy = rpy + self.rng.normal(0.0, math.radians(c.sigma_deg), 3)
        rpy[1] = clip(rpy[1], -math.pi / 2, math.pi / 2)
        rpy[0] = wrap_angle(rpy[0])
        rpy[2] = wrap_angle(rpy[2])
        _, w = frames.base_velocity(self.mount.body)
        rates = R.T @ w + self.bias
        if c.rate_sigma_deg_s > 0:
            rates = rates + self.rng.normal(0.0, math.radians(c.rate_sigma_deg_s), 3)
        return {
            "rpy": clip(rpy, -math.pi, math.pi).astype(np.float32),
            "rates": clip(rates, -RATE_MAX, RATE_MAX).astype(np.float32),
        }


class Odometry(Sensor):
    """Wheel odometry of a skid-steer robot: (V, Ω) from wheel joint speeds, pose by (B.5)."""

    key = "odometry"

    def __init__(
        self,
        cfg: OdometryConfig,
        rng: np.random.Generator,
        client: int,
        body: int,
        left_joints: Sequence[int],
        right_joints: Sequence[int],
    ) -> None:
        super().__init__(cfg, rng)
        self.cfg: OdometryConfig = cfg
        self.client = client
        self.body = body
        self.left = list(left_joints)
        self.right = list(right_joints)
        if not self.left or not self.right:
            raise ValueError("odometry: left and right wheel joints needed")
        self._joints = self.left + self.right
        self.pose = np.zeros(3)
        self.v = 0.0
        self.omega = 0.0
        self.wheels = np.zeros(2)  # (Ω_L, Ω_R) measured

    def _data_space(self) -> dict[str, spaces.Space]:
        return {
            "pose": spaces.Box(
                np.array([-POS_MAX, -POS_MAX, -math.pi], dtype=np.float64),
                np.array([POS_MAX, POS_MAX, math.pi], dtype=np.float64),
                dtype=np.float64,
            ),
            "velocity": spaces.Box(-SPEED_MAX, SPEED_MAX, shape=(2,), dtype=np.float32),
            "wheel_speeds": spaces.Box(
                -SPEED_MAX / self.cfg.wheel_radius,
                SPEED_MAX / self.cfg.wheel_radius,
                shape=(2,),
                dtype=np.float32,
            ),
        }

    def tick(self, t: float, dt: float, frames: FrameCache) -> None:
        c = self.cfg
        states = p.getJointStates(self.body, self._joints, physicsClientId=self.client)
        w = np.array([s[1] for s in states])
        if c.slip > 0:
            w = w * (1.0 + self.rng.normal(0.0, c.slip, w.shape))
        nl = len(self.left)
        wl, wr = float(w[:nl].mean()), float(w[nl:].mean())
        self.wheels = np.array([wl, wr])
        self.v = c.wheel_radius / 2 * (wl + wr)
        self.omega = c.wheel_radius / c.axle_track * (wr - wl)
        if dt > 0:
            x, y, th = self.pose
            self.pose = np.array(
                [
                    x + dt * self.v * math.cos(th),
                    y + dt * self.v * math.sin(th),
                    float(wrap_angle(th + dt * self.omega)),
                ]
            )

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        ws = SPEED_MAX / self.cfg.wheel_radius
        pose = clip(self.pose, [-POS_MAX, -POS_MAX, -math.pi], [POS_MAX, POS_MAX, math.pi])
        return {
            "pose": pose.astype(np.float64),
            "velocity": clip([self.v, self.omega], -SPEED_MAX, SPEED_MAX).astype(np.float32),
            "wheel_speeds": clip(self.wheels, -ws, ws).astype(np.float32),
        }


class Barometer(Sensor):
    """Barometric altitude (m above the site's zero level) with noise and a random-walk drift."""

    key = "barometer"
    ALT_MIN, ALT_MAX = -100.0, 1000.0

    def __init__(self, cfg: BarometerConfig, rng: np.random.Generator, mount: Mount) -> None:
        super().__init__(cfg, rng)
        self.cfg: BarometerConfig = cfg
        self.mount = mount
        self.drift = 0.0
        self._t_last = 0.0

    def _data_space(self) -> dict[str, spaces.Space]:
        return {"altitude": spaces.Box(self.ALT_MIN, self.ALT_MAX, shape=(1,), dtype=np.float32)}

    def _measure(self, t: float, frames: FrameCache) -> dict[str, Any]:
        c = self.cfg
        dt = max(0.0, t - self._t_last)
        self._t_last = t
        if c.drift_sigma > 0 and dt > 0:
            self.drift += self.rng.normal(0.0, c.drift_sigma * math.sqrt(dt))
        pos, _ = frames.mount_frame(self.mount)
        alt = pos[2] + self.drift + (self.rng.normal(0.0, c.sigma) if c.sigma > 0 else 0.0)
        return {"altitude": np.array([clip(alt, self.ALT_MIN, self.ALT_MAX)], dtype=np.float32)}


# ---------------------------------------------------------------------------------------------- suite


@dataclass
class SensorSuite:
    """The sensors of one robot, stepped together; :meth:`observation` is the robot's observation dict."""

    sensors: dict[str, Sensor] = field(default_factory=dict)

    def add(self, sensor: Sensor) -> None:
        if sensor.key in self.sensors:
            raise ValueError(f"duplicate sensor {sensor.key!r}")
        self.sensors[sensor.key] = sensor

    def space(self) -> spaces.Dict:
        return spaces.Dict({k: s.space() for k, s in self.sensors.items()})

    def step(self, t: float, dt: float, frames: FrameCache) -> None:
        for s in self.sensors.values():
            s.step(t, dt, frames)

    def observation(self) -> dict[str, dict[str, Any]]:
        return {k: s.observation() for k, s in self.sensors.items()}

    def costs(self) -> dict[str, tuple[float, int]]:
        """Per sensor: (cumulated measuring wall time s, number of measurements)."""
        return {k: (s.cost_s, s.n_measurements) for k, s in self.sensors.items()}


def sensor_rng(seed: int, robot_index: int, sensor_index: int) -> np.random.Generator:
    """Independent stream per (run seed, robot, sensor): adding a sensor leaves the others unchanged."""
    return np.random.Generator(
        np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(robot_index, sensor_index)))
    )


SENSOR_ORDER = (
    "laser",
    "sonar",
    "camera",
    "down_camera",
    "gps",
    "compass",
    "imu",
    "odometry",
    "barometer",
    "pano_camera",
)
"""Sensor build order; a sensor's noise stream is drawn from its index here (new sensors go last, so
adding one never changes another's stream)."""
"""Observation keys in a robot's dict, in this order (absent / disabled sensors are left out)."""
