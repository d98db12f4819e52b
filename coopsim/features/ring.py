"""Orientation-invariant free area: a panoramic range ring of the laser and the sonars (thesis 6.1, 7.2).

The free area of (6.1) on the front laser depends on where the robot looks: facing west from the
entrance of the 6.1 lab the 180 deg laser looks through the door into the lab, facing east down the
corridor, and a map learned driving one way fails on the way back (figure 6.8; 7.2 proposes an
omnidirectional sensor).  A robot with a 360 deg view of its ranges sees the same place from either
direction, so statistics of that panoramic profile that ignore *where* a range lies -- its bearing --
do not depend on the robot's heading.

The ATRV-Jr has a 180 deg laser in front and a ring of 17 sonars (5 forward, 10 side, 2 rear, B.1).
:func:`panoramic_profile` puts them on one grid of ``n_bins`` equal bearing bins around the robot's
centre, in layers, each written over the one before:

0. the ``memory`` layer (optional): the range the robot's local scan memory
   (:class:`coopsim.features.scan_memory.LocalScanMemory`, the laser scans of the last metres
   registered by dead reckoning) gives in each bearing -- this is what fills the back half;
1. the sonars: each bin takes the median of the sonar readings pointing into it;
2. the laser: each bin it covers takes the median of its beams (the laser is the accurate sensor);
3. bins still empty are filled by linear interpolation of the range over bearing between the nearest
   filled bins on either side, around the circle (without a memory: the back quadrants between the
   side and the rear sonars).

Every range is clipped to one common ``max_range`` (at most the shorter sensor's range, 5 m for the
ATRV-Jr's sonars), so that "nothing within range" reads the same whichever sensor covers a bearing.
With ``laser_origin`` / ``sonar_origins`` each reading's end point is re-expressed from the robot's
centre (the laser sits 0.33 m ahead of it, the rear sonars 0.31 m behind): without that correction
the front half of the ring is seen from further forward than the back half, and every place boundary
moves with the direction of travel.

The grid has a bin centred on bearing 0, so turning the robot by a multiple of the bin width rolls
the profile by whole bins, and every statistic below is unchanged by a roll.  What is not exactly
invariant: the layers (in front the laser, behind the memory or the sonars) and the interpolation.
tests/test_features_ring.py measures the invariance on rotated synthetic rooms; docs/features.md
and docs/experiments.md give the numbers.

Groups (one profile, two extractors, so that feature selection can weigh them apart):

- ``ring.free_area`` (:class:`RingFreeArea`): ``area``, ``mean``, ``var`` -- (6.1) on the ring: the
  polygon area of the closed profile (fan from the centre, :func:`coopsim.features.laser.scan_area`),
  the mean and the variance of the ranges over bearing.
- ``ring.shape`` (:class:`RingShape`): sorted-range quantiles ``q10`` ... (the distribution of the
  ranges whatever their order) and the magnitudes ``h1``, ``h2`` ... of the harmonics of the profile
  over bearing, h_k = (2/n) |sum_j r_j exp(-i k phi_j)| [m] (h1: how far off-centre the robot stands
  in its free space; h2: how elongated that space is, large in a corridor).  A roll multiplies the
  k-th Fourier coefficient by a phase, so |.| is unchanged.

Both read the raw sources ``laser_source`` and ``sonar_source`` (each ``(ranges, angles)`` as for
:class:`coopsim.features.laser.FreeArea`) and ``memory_source`` (``(ranges, angles)`` in the centre
frame, NaN = unknown); any may be missing.  Pure numpy.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from coopsim.features.base import FeatureError, FeatureExtractor, nan_vector
from coopsim.features.laser import parse_scan, scan_area

logger = logging.getLogger(__name__)

__all__ = ["RingConfig", "RingFreeArea", "RingShape", "panoramic_profile", "ring_bearings"]


@dataclass(frozen=True)
class RingConfig:
    """Parameters of the panoramic ring: :func:`panoramic_profile`, :class:`RingFreeArea`, :class:`RingShape`.

    Attributes:
        max_range: common clip of every range [m]; keep it at most the shorter sensor's maximum range
            (ATRV-Jr sonars: 5 m), else a bearing seen by the laser reads farther than the same free
            space seen by a sonar.
        n_bins: bearing bins around the robot (even; bin 0 centred on the robot's front).
        min_filled: at least this many bins must hold a reading before interpolation, else NaN.
        quantiles: the sorted-range quantiles of ``ring.shape`` (distinct, in (0, 1); dims ``q<percent>``).
        harmonics: the harmonic orders of ``ring.shape`` (distinct, 1 <= k < n_bins / 2; dims ``h<k>``).
        laser_origin: laser position (x forward, y left) in the body frame [m].
        sonar_origins: one (x, y) per sonar, in the order of the sonar readings [m]; empty = all at
            the centre.
        laser_source, sonar_source, memory_source: raw-data keys of the laser scan, the sonar ring and
            the local scan memory (``memory_source=None``: no memory layer, the ring of one tick's scans).
    """

    max_range: float = 5.0
    n_bins: int = 72
    min_filled: int = 3
    quantiles: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 0.9)
    harmonics: tuple[int, ...] = (1, 2)
    laser_origin: tuple[float, float] = (0.0, 0.0)
    sonar_origins: tuple[tuple[float, float], ...] = ()
    laser_source: str = "laser"
    sonar_source: str = "sonar"
    memory_source: str | None = "ring_memory"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_range) and self.max_range > 0):
            raise FeatureError(
                f"RingConfig.max_range must be a positive number of metres, got {self.max_range}"
            )
        if self.n_bins < 4 or self.n_bins % 2:
            raise FeatureError(f"RingConfig.n_bins must be even and >= 4, got {self.n_bins}")
        if not 1 <= self.min_filled <= self.n_bins:
            raise FeatureError(f"RingConfig.min_filled must be in 1..n_bins, got {self.min_filled}")
        if any(not 0.0 < q < 1.0 for q in self.quantiles) or len(set(self.quantiles)) != len(self.quantiles):
            raise FeatureError(
                f"RingConfig.quantiles must be distinct values in (0, 1), got {self.quantiles}"
            )
        names = [f"q{round(100 * q)}" for q in self.quantiles]
        if len(set(names)) != len(names):
            raise FeatureError(f"RingConfig.quantiles {self.quantiles} round to the same percent names")
        ks = self.harmonics
        if any(not 1 <= k < self.n_bins // 2 for k in ks) or len(set(ks)) != len(ks):
            raise FeatureError(
                f"RingConfig.harmonics must be distinct orders in 1..{self.n_bins // 2 - 1}, got {ks}"
            )
        if len(self.laser_origin) != 2 or not all(math.isfinite(v) for v in self.laser_origin):
            raise FeatureError(
                f"RingConfig.laser_origin must be a finite (x, y) [m], got {self.laser_origin}"
            )
        if any(len(o) != 2 or not all(math.isfinite(v) for v in o) for o in self.sonar_origins):
            raise FeatureError("RingConfig.sonar_origins must be finite (x, y) pairs [m], one per sonar")
        keys = [self.laser_source, self.sonar_source] + (
            [self.memory_source] if self.memory_source is not None else []
        )
        if not all(keys) or len(set(keys)) != len(keys):
            raise FeatureError(
                f"RingConfig: laser_source, sonar_source, memory_source must be distinct keys: {keys}"
            )


def ring_bearings(n_bins: int) -> np.ndarray:
    """Bin centres phi_j = 2 pi j / n_bins [rad], j = 0..n_bins-1 (bin 0 centred on the robot's front)."""
    return 2.0 * np.pi * np.arange(n_bins) / n_bins


def _scan(raw: Any, what: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Validated (ranges, angles) of one sensor, NaN readings kept; None for no data."""
    return None if raw is None else parse_scan(raw, what)


def _bin_medians(r: np.ndarray, a: np.ndarray, n_bins: int) -> np.ndarray:
    """Median of the ranges falling in each bearing bin (bin j spans phi_j +- pi / n_bins); NaN if none.

    The median, not the mean: one lost sonar echo (reads max_range) or one crosstalk echo among the
    readings of a bin must not move it."""
    out = np.full(n_bins, np.nan)
    if r.size == 0:
        return out
    j = np.floor(np.mod(a, 2.0 * np.pi) * n_bins / (2.0 * np.pi) + 0.5).astype(np.intp) % n_bins
    order = np.lexsort((r, j))
    js, rs = j[order], r[order]
    bins, first, count = np.unique(js, return_index=True, return_counts=True)
    out[bins] = 0.5 * (rs[first + (count - 1) // 2] + rs[first + count // 2])
    return out


def _from_centre(r: np.ndarray, a: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(range, bearing) from the robot's centre of the end points of readings taken at ``origin`` (N, 2)."""
    px = origin[:, 0] + r * np.cos(a)
    py = origin[:, 1] + r * np.sin(a)
    return np.hypot(px, py), np.arctan2(py, px)


def panoramic_profile(
    laser: Any, sonar: Any, config: RingConfig | None = None, memory: Any = None, what: str = "ring"
) -> np.ndarray | None:
    """The 360 deg range profile r_j on :func:`ring_bearings` (the rules are in the module docstring).

    Args:
        laser, sonar: ``(ranges, angles)`` (or ``{"ranges", "angles"}``) of each sensor in its own
            frame, axes parallel to the body's [m, rad], or None.  ``inf`` and ranges above
            ``max_range`` read ``max_range``; NaN readings are dropped; negative ranges, non-finite
            angles or mismatched shapes raise :class:`FeatureError` naming ``what``; a sonar ring
            whose length differs from ``sonar_origins`` too.
        config: the ring's parameters.
        memory: ``(ranges, angles)`` from the robot's centre (NaN = unknown), the lowest layer.

    Returns:
        ``n_bins`` ranges [m], or None when fewer than ``min_filled`` bins hold a reading.
    """
    cfg = config if config is not None else RingConfig()
    n = cfg.n_bins
    value = np.full(n, np.nan)
    sonar_xy = np.asarray(cfg.sonar_origins, dtype=np.float64).reshape(-1, 2)
    layers = (
        ("memory", memory, None),
        ("sonar", sonar, sonar_xy),
        ("laser", laser, np.array([cfg.laser_origin])),
    )
    for name, raw, origin in layers:
        scan = _scan(raw, f"{what} ({name})")
        if scan is None:
            continue
        r, a = scan
        if name == "sonar" and origin.shape[0] and origin.shape[0] != r.size:
            raise FeatureError(
                f"{what}: {r.size} sonar readings but RingConfig.sonar_origins has {origin.shape[0]}"
            )
        ok = ~np.isnan(r)
        r, a = np.minimum(r[ok], cfg.max_range), a[ok]
        if origin is not None and origin.shape[0] and np.any(origin):
            o = np.broadcast_to(origin, (ok.size, 2))[ok]
            r, a = _from_centre(r, a, o)
            r = np.minimum(r, cfg.max_range)
        med = _bin_medians(r, a, n)
        hit = np.isfinite(med)
        value[hit] = med[hit]
    filled = np.flatnonzero(np.isfinite(value))
    if filled.size < cfg.min_filled:
        logger.debug("%s: %d/%d bins hold a reading, output NaN", what, filled.size, n)
        return None
    if filled.size < n:  # linear in bearing between the filled neighbours, around the circle
        gaps = np.flatnonzero(~np.isfinite(value))
        value[gaps] = np.interp(gaps, filled, value[filled], period=n)
    return value


class _Ring(FeatureExtractor):
    """Shared part of the ring groups: three raw sources, one profile."""

    default_prefix = "ring"

    def __init__(
        self, config: RingConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        cfg = config if config is not None else RingConfig()
        if not isinstance(cfg, RingConfig):
            raise FeatureError(
                f"{type(self).__name__}: config must be a RingConfig, got {type(cfg).__name__}"
            )
        super().__init__(cfg, prefix, source)
        self.source = f"{cfg.laser_source}+{cfg.sonar_source}"  # informative: read() takes the config's keys

    def with_prefix(self, prefix: str, source: str | None = None) -> FeatureExtractor:
        other = super().with_prefix(prefix, source)
        other.source = self.source
        return other

    def read(self, raw: Mapping[str, Any]) -> Any:
        cfg: RingConfig = self.config
        laser, sonar = raw.get(cfg.laser_source), raw.get(cfg.sonar_source)
        if laser is None and sonar is None:
            return None
        memory = raw.get(cfg.memory_source) if cfg.memory_source is not None else None
        return {"laser": laser, "sonar": sonar, "memory": memory}

    def _profile(self, raw: Any) -> np.ndarray | None:
        if not isinstance(raw, Mapping) or set(raw) - {"laser", "sonar", "memory"}:
            raise FeatureError(
                f"{self.name}: want a mapping with keys 'laser', 'sonar' and optionally 'memory'"
            )
        return panoramic_profile(
            raw.get("laser"), raw.get("sonar"), self.config, raw.get("memory"), self.name
        )


class RingFreeArea(_Ring):
    """Free area (6.1) of the panoramic ring: group ``ring.free_area``, dims ``area`` [m^2], ``mean`` [m],
    ``var`` [m^2] over the ``n_bins`` bearings of :func:`panoramic_profile` (closed polygon area)."""

    kind = "free_area"

    def _local_dims(self) -> tuple[str, ...]:
        return ("area", "mean", "var")

    def _extract(self, raw: Any) -> np.ndarray:
        r = self._profile(raw)
        if r is None:
            return nan_vector(3)
        return np.array([scan_area(r, ring_bearings(r.size), wrap=True), r.mean(), r.var()])


class RingShape(_Ring):
    """Rotation-invariant shape of the panoramic ring: group ``ring.shape``, dims ``q<p>`` (sorted-range
    quantiles [m]) and ``h<k>`` (harmonic magnitudes (2/n)|sum_j r_j e^{-i k phi_j}| [m])."""

    kind = "shape"

    def _local_dims(self) -> tuple[str, ...]:
        cfg: RingConfig = self.config
        return tuple(f"q{round(100 * q)}" for q in cfg.quantiles) + tuple(f"h{k}" for k in cfg.harmonics)

    def _extract(self, raw: Any) -> np.ndarray:
        cfg: RingConfig = self.config
        r = self._profile(raw)
        if r is None:
            return nan_vector(self.dim)
        h = 2.0 / r.size * np.abs(np.fft.rfft(r)[list(cfg.harmonics)])
        return np.concatenate([np.quantile(r, cfg.quantiles), h])
