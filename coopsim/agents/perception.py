"""Victim detection from a robot's own camera (appendix A: "reports victims from its own camera").

Pipeline per image (OpenCV, pure arrays, no pybullet):

1. **Colour segmentation** (:func:`find_blobs`): victims wear distinctive saturated orange/red clothing.
   Pixels whose HSV hue lies in the configured bands (OpenCV hue units, 0..180), with saturation and
   value above thresholds, form a mask; connected components above ``min_area_px`` are blobs. A blob
   is kept only when its bright pixels (``value_quantile``) reach ``min_peak_value``: a lit victim is
   bright, while dark-red objects (a red car, shaded rubble) are not. The detector knows colours only,
   never victim positions.
2. **Pixel → ray** (:func:`pixel_ray_body`): pinhole model from the camera's horizontal field of view
   (the env's cameras have square pixels, f = (W/2)/tan(fov_h/2) for both axes), then the camera's
   mounting rotation: the pan-tilt camera looks along the body x axis (pan about z, tilt about y,
   image up = body z); the blimp's down camera looks along −z with image up = body x.
3. **Ray → ground** (:func:`ground_point`): the ray is rotated to the world by roll/pitch from the IMU
   and yaw from the robot's pose EKF, and intersected with the plane z = ``target_z`` from the eye
   height (ATRV-Jr: camera mount height; blimp: barometric altitude). For the ground camera the blob's
   lowest pixel (where the victim touches the ground) is used, for the down camera its centroid.
4. **Dedupe** (:class:`SightingTracker`): sightings within ``merge_radius`` of a track update its
   running mean; a track is *reported* once, when it has ``min_hits`` sightings.

The world positions depend on the estimated pose, so their error is the EKF's plus the ranging error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from coopsim.control.geometry import rot_x, rot_y, rot_z

__all__ = [
    "Blob",
    "CameraGeometry",
    "DetectorConfig",
    "SightingTracker",
    "Track",
    "find_blobs",
    "ground_point",
    "locate_blobs",
    "pixel_ray_body",
    "rotation_rpy",
]


@dataclass(frozen=True)
class DetectorConfig:
    """Colour segmentation of victim clothing (OpenCV HSV: H 0..180, S and V 0..255).

    hue_bands: inclusive hue intervals of victim colours (red wraps: 0..18 and 168..180).
    min_sat, min_val: pixel thresholds of the mask. min_peak_value: the ``value_quantile`` of a blob's V
    must reach this (rejects dark-red objects). min_area_px: smallest blob.
    max_range_m: forward-camera sightings farther than this (ground projection) are dropped: ranging by
    the ground plane from a camera 0.6 m high degrades with the square of the distance.
    """

    hue_bands: tuple[tuple[int, int], ...] = ((0, 18), (168, 180))
    min_sat: int = 150
    min_val: int = 110
    min_peak_value: int = 185
    value_quantile: float = 0.97
    min_area_px: int = 4
    max_range_m: float = 12.0

    def __post_init__(self) -> None:
        for lo, hi in self.hue_bands:
            if not 0 <= lo <= hi <= 180:
                raise ValueError(
                    f"DetectorConfig.hue_bands: bad band ({lo}, {hi}); need 0 <= lo <= hi <= 180"
                )
        if self.min_area_px < 1 or not 0 < self.value_quantile <= 1:
            raise ValueError("DetectorConfig: min_area_px >= 1 and 0 < value_quantile <= 1 required")


@dataclass(frozen=True)
class Blob:
    """A connected region of victim colour: centroid (u, v) in pixels, lowest row, area, peak value."""

    u: float
    v: float
    v_bottom: float
    u_bottom: float
    area: int
    peak_value: float


def find_blobs(image: np.ndarray, config: DetectorConfig | None = None) -> list[Blob]:
    """Victim-coloured blobs of an H×W×3 uint8 RGB image, largest first."""
    c = config if config is not None else DetectorConfig()
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"find_blobs: expected an H×W×3 uint8 RGB image, got {img.shape} {img.dtype}")
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    hue_ok = np.zeros(h.shape, dtype=bool)
    for lo, hi in c.hue_bands:
        hue_ok |= (h >= lo) & (h <= hi)
    mask = (hue_ok & (s >= c.min_sat) & (v >= c.min_val)).astype(np.uint8)
    if not mask.any():
        return []
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for k in range(1, n):
        area = int(stats[k, cv2.CC_STAT_AREA])
        if area < c.min_area_px:
            continue
        rows, cols = np.nonzero(labels == k)
        peak = float(np.quantile(v[rows, cols], c.value_quantile))
        if peak < c.min_peak_value:
            continue
        bottom = rows.max()
        out.append(
            Blob(
                u=float(centroids[k, 0]),
                v=float(centroids[k, 1]),
                v_bottom=float(bottom),
                u_bottom=float(cols[rows == bottom].mean()),
                area=area,
                peak_value=peak,
            )
        )
    out.sort(key=lambda b: -b.area)
    return out


@dataclass(frozen=True)
class CameraGeometry:
    """Intrinsics and mounting of one camera (from the robot's own scenario sensor settings).

    kind: ``"forward"`` (pan-tilt camera along body x) or ``"down"`` (down camera along body −z).
    offset: camera position in the body frame (m). pan, tilt (rad): pan about z (+ left), tilt about
    y (+ up), forward cameras only.
    """

    width: int
    height: int
    fov_h: float
    kind: str = "forward"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pan: float = 0.0
    tilt: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("forward", "down"):
            raise ValueError(f"CameraGeometry.kind must be 'forward' or 'down', got {self.kind!r}")
        if not 0 < self.fov_h < math.pi or self.width < 2 or self.height < 2:
            raise ValueError("CameraGeometry: need 0 < fov_h < pi and an image of at least 2x2 pixels")

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width / math.tan(0.5 * self.fov_h)


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body → world rotation R = Rz(yaw)·Ry(pitch)·Rx(roll) (REP 103 fixed-axis roll, pitch, yaw)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


#: camera frame (forward, left, up) → body frame of the down camera: forward = −z, left = +y, up = +x
_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def pixel_ray_body(cam: CameraGeometry, u: float, v: float) -> np.ndarray:
    """Unit direction, in the body frame, of the ray through pixel (u, v) (u right, v down, pixel
    centres at integer + 0.5 in OpenCV's convention; we use cx = (W−1)/2, cy = (H−1)/2)."""
    f = cam.focal_px
    cx, cy = 0.5 * (cam.width - 1), 0.5 * (cam.height - 1)
    ray = np.array([1.0, (cx - u) / f, (cy - v) / f])  # (forward, left, up) in the camera frame
    if cam.kind == "down":
        d = _DOWN @ ray
    else:
        d = rot_z(cam.pan) @ rot_y(-cam.tilt) @ ray
    return d / np.linalg.norm(d)


def ground_point(
    cam: CameraGeometry,
    u: float,
    v: float,
    pose: Sequence[float],
    body_z: float,
    roll: float = 0.0,
    pitch: float = 0.0,
    target_z: float = 0.0,
) -> tuple[np.ndarray, float] | None:
    """World (x, y) where the ray through pixel (u, v) meets the plane z = ``target_z``, and its
    horizontal distance from the camera; None when the ray does not go down to the plane.

    ``pose`` = (x, y, yaw) of the body (EKF estimate), ``body_z`` = height of the body origin above the
    ground (blimp: barometric altitude; ATRV-Jr: its nominal base height); the camera sits at
    ``cam.offset`` in the body frame."""
    x, y, yaw = (float(a) for a in pose)
    R = rotation_rpy(roll, pitch, yaw)
    d = R @ pixel_ray_body(cam, u, v)
    off = R @ np.asarray(cam.offset, dtype=float)
    eye = np.array([x, y, float(body_z)]) + off
    if d[2] > -1e-6 or eye[2] <= target_z:
        return None
    s = (target_z - eye[2]) / d[2]
    p = eye + s * d
    return p[:2], float(math.hypot(p[0] - eye[0], p[1] - eye[1]))


def locate_blobs(
    blobs: Sequence[Blob],
    cam: CameraGeometry,
    pose: Sequence[float],
    body_z: float,
    roll: float = 0.0,
    pitch: float = 0.0,
    max_range_m: float = math.inf,
) -> list[np.ndarray]:
    """World (x, y) of each blob: for the down camera the blob's centroid on the plane of a lying
    victim's top (``target_z`` 0.15 m); for a forward camera its lowest pixel, where the victim touches
    the ground (z = 0), if within ``max_range_m``."""
    out = []
    for b in blobs:
        if cam.kind == "down":
            hit = ground_point(cam, b.u, b.v, pose, body_z, roll, pitch, target_z=0.15)
        else:
            hit = ground_point(cam, b.u_bottom, b.v_bottom + 0.5, pose, body_z, roll, pitch, target_z=0.0)
        if hit is not None and (cam.kind == "down" or hit[1] <= max_range_m):
            out.append(hit[0])
    return out


@dataclass
class Track:
    """Sightings merged into one victim candidate."""

    position: np.ndarray
    hits: int
    t_first: float
    t_last: float
    reported: bool = False


@dataclass
class SightingTracker:
    """Per-robot dedupe of victim sightings: merge within ``merge_radius`` (m), report a track once it
    has ``min_hits`` sightings."""

    merge_radius: float = 4.0
    min_hits: int = 2
    tracks: list[Track] = field(default_factory=list)

    def add(self, t: float, xy: Sequence[float]) -> Track | None:
        """Add one sighting; return the track if it has just become reportable."""
        p = np.asarray(xy, dtype=float).reshape(2)
        best, best_d = None, self.merge_radius
        for tr in self.tracks:
            d = float(np.linalg.norm(tr.position - p))
            if d <= best_d:
                best, best_d = tr, d
        if best is None:
            best = Track(p.copy(), 0, float(t), float(t))
            self.tracks.append(best)
        best.position = (best.position * best.hits + p) / (best.hits + 1)
        best.hits += 1
        best.t_last = float(t)
        if not best.reported and best.hits >= self.min_hits:
            best.reported = True
            return best
        return None

    def reported(self) -> list[Track]:
        return [t for t in self.tracks if t.reported]
