"""Free-area features from range scans (thesis eq. 6.1), for the laser scanner and the sonar ring."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from coopsim.features.base import FeatureError, FeatureExtractor, nan_vector

logger = logging.getLogger(__name__)

__all__ = ["FreeAreaConfig", "FreeArea", "scan_area"]


@dataclass(frozen=True)
class FreeAreaConfig:
    """Parameters of :class:`FreeArea`.

    Attributes:
        max_range: ranges above this (and ``inf``, "no return") are clipped to it [m] (LMS-200: 8-80 m).
        wrap: whether the scan closes on itself (a 360 deg ring). ``None``: decided from the beam angles
            (closed when the angular span plus one median step reaches 2 pi).
        min_valid_fraction: below this fraction of finite beams the output is NaN (scan unusable).
    """

    max_range: float = 30.0
    wrap: bool | None = None
    min_valid_fraction: float = 0.5


def scan_area(ranges: np.ndarray, angles: np.ndarray, wrap: bool) -> float:
    """Area [m^2] of the free region swept by a scan: fan of triangles from the sensor origin.

    A = 1/2 sum_i r_i r_{i+1} sin(theta_{i+1} - theta_i) over consecutive beams sorted by angle (the
    shoelace formula of the polygon origin, p_1, ..., p_N); with ``wrap`` the last beam is joined to
    the first. Exact for walls between consecutive beams; corners between two beams are cut by a chord.
    """
    order = np.argsort(angles, kind="stable")
    r = ranges[order]
    a = angles[order]
    if wrap:
        r2 = np.roll(r, -1)
        da = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
    else:
        r2 = r[1:]
        r = r[:-1]
        da = np.diff(a)
    return float(0.5 * np.sum(r * r2 * np.sin(da)))


def parse_scan(raw: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Validated (ranges, angles) float arrays of one range sensor's scan, given as a pair or a mapping
    with ``ranges`` and ``angles`` (NaN readings kept); FeatureError naming ``what`` otherwise."""
    if isinstance(raw, Mapping):
        try:
            ranges, angles = raw["ranges"], raw["angles"]
        except KeyError as exc:
            raise FeatureError(f"{what}: scan mapping needs 'ranges' and 'angles' ({exc})") from None
    else:
        try:
            ranges, angles = raw
        except (TypeError, ValueError):
            raise FeatureError(f"{what}: want (ranges, angles), not {type(raw).__name__}") from None
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    if r.ndim != 1 or a.shape != r.shape:
        raise FeatureError(f"{what}: ranges {r.shape} and angles {a.shape} must be equal-length 1-D")
    if not np.all(np.isfinite(a)):
        raise FeatureError(f"{what}: beam angles must be finite")
    if np.any(r < 0):
        raise FeatureError(f"{what}: negative ranges in scan")
    return r, a


class FreeArea(FeatureExtractor):
    """Free area seen by a range sensor, thesis (6.1) plus the polygon area of the scan.

    Input ``raw``: a tuple ``(ranges, angles)`` of 1-D arrays of equal length N >= 2 [m, rad in the
    sensor frame], or a mapping with keys ``"ranges"`` and ``"angles"``; ``None`` -> NaN.
    ``inf`` or > ``max_range`` -> clipped to ``max_range``; NaN beams (invalid) are dropped; negative
    ranges, mismatched shapes or fewer than 2 beams raise ``ValueError``.

    Dimensions (``<prefix>.free_area.*``; prefix "laser" by default, "sonar" for the ring):
        area  polygon area of the scan [m^2] (fan from the sensor origin, see :func:`scan_area`),
        mean  E[free area] = sample mean of the ranges [m] (6.1, first/second rows),
        var   Var[free area] = sample variance of the ranges [m^2] (6.1, third row).
    """

    kind = "free_area"
    default_prefix = "laser"

    def __init__(
        self, config: FreeAreaConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        super().__init__(config or FreeAreaConfig(), prefix, source)

    def _local_dims(self) -> tuple[str, ...]:
        return ("area", "mean", "var")

    def _extract(self, raw: Any) -> np.ndarray:
        cfg: FreeAreaConfig = self.config
        r, a = parse_scan(raw, self.name)
        if r.size < 2:
            raise FeatureError(f"{self.name}: a scan needs at least 2 beams, got {r.size}")
        valid = ~np.isnan(r)
        if valid.mean() < cfg.min_valid_fraction or valid.sum() < 2:
            logger.debug("%s: only %d/%d valid beams, output NaN", self.name, valid.sum(), r.size)
            return nan_vector(3)
        r = np.minimum(r[valid], cfg.max_range)
        a = a[valid]
        wrap = cfg.wrap
        if wrap is None:
            span = float(a.max() - a.min())
            step = float(np.median(np.diff(np.sort(a)))) if a.size > 1 else 0.0
            wrap = span + step >= 2 * np.pi - 1e-6
        area = scan_area(r, a, wrap)
        return np.array([area, r.mean(), r.var()])
