"""Local scan memory: the laser scans of the last metres, registered by dead reckoning, as a 360 deg view.

The ATRV-Jr's laser covers the 180 deg in front; what lies behind the robot it saw a few seconds
earlier, when that was in front.  :class:`LocalScanMemory` keeps those scans in a small occupancy grid
(log-odds, thesis-free standard practice) in a dead-reckoned frame -- translation from the wheel
odometry, rotation from a heading sensor (the IMU yaw: the skid-steer odometry heading drifts tens of
degrees per turn) -- and answers, per tick, the range to the nearest occupied cell in every bearing
of the panoramic ring (:func:`coopsim.features.ring.panoramic_profile` takes it as its ``memory``
layer, below the current laser and sonars).

It is a *local* memory, not a map: the grid is a window of ``window_m`` around the robot that
follows it (cells falling out are forgotten), the dead-reckoned pose never leaves this object, and
the features computed from it are robot-centred range statistics like the laser's own.  Cells are
carved free by every beam that passes through them, so a person who walked by leaves no trail.

Grid rules (per tick, :meth:`LocalScanMemory.update`):

1. the pose is dead-reckoned: the odometry displacement since the last tick, expressed in the body
   frame with the odometry's own heading, is applied along the heading sensor's yaw;
2. every laser beam lowers the log-odds of the cells it crosses by ``free_step`` (once per scan) and,
   if it returned an echo (range below ``laser_max_range``), raises its end cell by ``hit_step``;
   log-odds are clamped to ``[-clamp, clamp]``; the cells under the robot's footprint (radius
   ``footprint_m``) are set free (the robot stands there);
3. the answer marches from the robot's centre along each of ``n_bins`` bearings in steps of half a
   cell: the first occupied cell (log-odds > 0) gives the range, nothing within ``max_range`` gives
   ``max_range``; a ray whose cells (up to that point) were mostly never observed gives NaN
   (unknown: the ring falls back on the sonars there). The beams of one scan leave unobserved
   cells between them far out (1 deg at 6 m is a cell), hence a fraction, not the first cell.

Pure numpy.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coopsim.features.base import FeatureError

logger = logging.getLogger(__name__)

__all__ = ["ScanMemoryConfig", "LocalScanMemory"]


@dataclass(frozen=True)
class ScanMemoryConfig:
    """Parameters of :class:`LocalScanMemory`.

    Attributes:
        cell_m: grid cell size [m].
        window_m: side of the square window kept around the robot [m] (at least 2 max_range + 2 cell).
        max_range: range of the answer [m] (the ring's ``max_range``).
        laser_max_range: the laser's maximum range [m]; a beam reading it (or more) returned no echo.
        laser_origin: laser position in the body frame (x forward, y left) [m].
        n_bins: bearings of the answer (the ring's ``n_bins``; bin 0 on the robot's front).
        hit_step, free_step: log-odds increments of an echo cell and of a crossed cell.
        clamp: log-odds bound (how many contrary scans it takes to flip a cell).
        footprint_m: radius of the robot's footprint, set free at every tick [m].
        min_seen_fraction: a ray counts as known when at least this fraction of its cells (up to its
            first occupied cell, or to max_range) was ever observed; else the answer is NaN.
    """

    cell_m: float = 0.1
    window_m: float = 20.0
    max_range: float = 8.0
    laser_max_range: float = 8.0
    laser_origin: tuple[float, float] = (0.0, 0.0)
    n_bins: int = 72
    hit_step: float = 0.9
    free_step: float = 0.4
    clamp: float = 3.0
    footprint_m: float = 0.35
    min_seen_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name in ("cell_m", "window_m", "max_range", "laser_max_range", "hit_step", "free_step", "clamp"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise FeatureError(f"ScanMemoryConfig.{name} must be a positive number, got {v}")
        if self.window_m < 2 * self.max_range + 2 * self.cell_m:
            raise FeatureError(
                f"ScanMemoryConfig.window_m ({self.window_m}) must be at least 2 max_range + 2 cell_m "
                f"({2 * self.max_range + 2 * self.cell_m})"
            )
        if self.n_bins < 4 or self.n_bins % 2:
            raise FeatureError(f"ScanMemoryConfig.n_bins must be even and >= 4, got {self.n_bins}")
        if not (math.isfinite(self.footprint_m) and self.footprint_m >= 0):
            raise FeatureError(f"ScanMemoryConfig.footprint_m must be >= 0, got {self.footprint_m}")
        if len(self.laser_origin) != 2 or not all(math.isfinite(v) for v in self.laser_origin):
            raise FeatureError(
                f"ScanMemoryConfig.laser_origin must be a finite (x, y), got {self.laser_origin}"
            )


class LocalScanMemory:
    """Occupancy window of the recent laser scans around the robot (see the module docstring).

    Usage, once per control tick and robot: ``ranges, angles = memory.update(laser, odom_pose, yaw)``
    with ``laser`` = (ranges, angles) of the scan (or None on a tick without one), ``odom_pose`` =
    the wheel odometry's [x, y, theta] and ``yaw`` the heading sensor's yaw [rad]; the answer is
    in the body frame, centred on the robot, NaN where the memory knows nothing.
    """

    def __init__(self, config: ScanMemoryConfig | None = None) -> None:
        self.config = config if config is not None else ScanMemoryConfig()
        c = self.config
        self._n = int(math.ceil(c.window_m / c.cell_m))
        self._grid = np.zeros((self._n, self._n))  # log-odds; exactly 0 = never observed
        self._seen = np.zeros((self._n, self._n), dtype=bool)
        self._origin = np.zeros(2)  # world (dead-reckoned) coordinates of cell (0, 0)'s corner
        self.pose: np.ndarray | None = None  # dead-reckoned (x, y, yaw)
        self._odom: np.ndarray | None = None
        k = np.arange(1, int(c.max_range / (0.5 * c.cell_m)) + 1)
        self._steps = k * 0.5 * c.cell_m  # marching distances of the answer
        phi = 2.0 * np.pi * np.arange(c.n_bins) / c.n_bins
        self._bearings = phi

    def reset(self) -> None:
        """Forget everything (a new drive)."""
        self.__init__(self.config)

    # -- grid helpers ---------------------------------------------------------------------------------
    def _recentre(self, xy: np.ndarray) -> None:
        """Shift the window so that the robot is near its centre (cells falling out are forgotten)."""
        c = self.config
        want = np.floor((xy - 0.5 * c.window_m) / c.cell_m) * c.cell_m
        shift = np.round((want - self._origin) / c.cell_m).astype(int)
        if np.all(np.abs(shift) * c.cell_m < 0.25 * c.window_m):
            return
        g = np.zeros_like(self._grid)
        s = np.zeros_like(self._seen)
        dx, dy = int(shift[0]), int(shift[1])
        n = self._n
        xs_src = slice(max(dx, 0), min(n, n + dx))
        xs_dst = slice(max(-dx, 0), min(n, n - dx))
        ys_src = slice(max(dy, 0), min(n, n + dy))
        ys_dst = slice(max(-dy, 0), min(n, n - dy))
        if xs_src.start < xs_src.stop and ys_src.start < ys_src.stop:
            g[xs_dst, ys_dst] = self._grid[xs_src, ys_src]
            s[xs_dst, ys_dst] = self._seen[xs_src, ys_src]
        self._grid, self._seen = g, s
        self._origin = self._origin + shift * c.cell_m

    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.config
        i = np.floor((x - self._origin[0]) / c.cell_m).astype(np.intp)
        j = np.floor((y - self._origin[1]) / c.cell_m).astype(np.intp)
        ok = (i >= 0) & (i < self._n) & (j >= 0) & (j < self._n)
        return i, j, ok

    # -- the tick ---------------------------------------------------------------------------------------
    def update(
        self, laser: tuple[Sequence[float], Sequence[float]] | None, odom_pose: Sequence[float], yaw: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Dead-reckon, fuse the scan, answer the ring (body-frame ranges at the bins, NaN unknown)."""
        c = self.config
        od = np.asarray(odom_pose, dtype=np.float64).reshape(-1)
        if od.size < 3 or not np.all(np.isfinite(od[:3])) or not math.isfinite(yaw):
            raise FeatureError(f"scan memory: odometry pose {od} / yaw {yaw} must be finite [x, y, theta]")
        if self.pose is None:
            self.pose = np.array([0.0, 0.0, float(yaw)])
        else:
            d = od[:2] - self._odom[:2]
            th_o = self._odom[2]
            fwd = math.cos(th_o) * d[0] + math.sin(th_o) * d[1]
            lat = -math.sin(th_o) * d[0] + math.cos(th_o) * d[1]
            th = self.pose[2]
            self.pose = np.array(
                [
                    self.pose[0] + fwd * math.cos(th) - lat * math.sin(th),
                    self.pose[1] + fwd * math.sin(th) + lat * math.cos(th),
                    float(yaw),
                ]
            )
        self._odom = od[:3].copy()
        x, y, th = self.pose
        self._recentre(np.array([x, y]))
        cs, sn = math.cos(th), math.sin(th)
        if laser is not None:
            self._fuse(laser, x, y, cs, sn)
        if c.footprint_m > 0:
            r = np.arange(-c.footprint_m, c.footprint_m + 1e-9, 0.5 * c.cell_m)
            gx, gy = np.meshgrid(r, r)
            inside = gx**2 + gy**2 <= c.footprint_m**2
            i, j, ok = self._cells(x + gx[inside], y + gy[inside])
            self._grid[i[ok], j[ok]] = np.minimum(self._grid[i[ok], j[ok]], -c.free_step)
            self._seen[i[ok], j[ok]] = True
        return self._answer(x, y, th), self._bearings.copy()

    def _fuse(
        self, laser: tuple[Sequence[float], Sequence[float]], x: float, y: float, cs: float, sn: float
    ) -> None:
        c = self.config
        r = np.asarray(laser[0], dtype=np.float64)
        a = np.asarray(laser[1], dtype=np.float64)
        if r.ndim != 1 or a.shape != r.shape:
            raise FeatureError(
                f"scan memory: laser ranges {r.shape} and angles {a.shape} must be equal-length 1-D"
            )
        ok = np.isfinite(r) & np.isfinite(a) & (r >= 0)
        r, a = r[ok], a[ok]
        if r.size == 0:
            return
        hit = r < c.laser_max_range - 1e-6
        reach = np.minimum(r, c.laser_max_range)
        lx, ly = c.laser_origin
        ox, oy = x + cs * lx - sn * ly, y + sn * lx + cs * ly
        ca, sa = np.cos(a + math.atan2(sn, cs)), np.sin(a + math.atan2(sn, cs))
        # free: samples every half cell along each beam, stopping one cell short of its end
        step = 0.5 * c.cell_m
        t = np.arange(step, min(c.laser_max_range, 0.75 * c.window_m), step)  # beyond: outside the window
        along = t[None, :] <= (reach[:, None] - c.cell_m)
        px = ox + ca[:, None] * t[None, :]
        py = oy + sa[:, None] * t[None, :]
        # (a cell listed twice gets one update: the right-hand side is read before the assignment)
        i, j, inside = self._cells(px[along], py[along])
        fi, fj = i[inside], j[inside]
        self._grid[fi, fj] = np.maximum(self._grid[fi, fj] - c.free_step, -c.clamp)
        self._seen[fi, fj] = True
        # echoes
        i, j, inside = self._cells(ox + ca[hit] * r[hit], oy + sa[hit] * r[hit])
        hi, hj = i[inside], j[inside]
        self._grid[hi, hj] = np.minimum(self._grid[hi, hj] + c.hit_step, c.clamp)
        self._seen[hi, hj] = True

    def _answer(self, x: float, y: float, th: float) -> np.ndarray:
        c = self.config
        ang = self._bearings + th
        px = x + np.cos(ang)[:, None] * self._steps[None, :]
        py = y + np.sin(ang)[:, None] * self._steps[None, :]
        i, j, inside = self._cells(px, py)
        i, j = np.clip(i, 0, self._n - 1), np.clip(j, 0, self._n - 1)
        occ = inside & (self._grid[i, j] > 0)
        seen = inside & self._seen[i, j]
        hit = occ.any(axis=1)
        first = occ.argmax(axis=1)
        out = np.where(hit, self._steps[first], c.max_range)
        # a ray with no echo is free only if most of its cells were observed, else unknown
        n_seen = np.cumsum(seen, axis=1)
        upto = np.where(hit, first, self._steps.size - 1)
        frac = n_seen[np.arange(c.n_bins), upto] / (upto + 1)
        out[frac < c.min_seen_fraction] = np.nan
        return out
