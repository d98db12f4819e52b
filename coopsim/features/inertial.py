"""Angle features (inertial roll/pitch/yaw, compass heading) and position/scalar features (GPS, altitude).

Angles enter as (sin, cos), never raw: the thesis's inertial map (6.2) hit the +-180 deg wrap of the yaw.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from coopsim.features.base import FeatureError, FeatureExtractor, nan_vector

__all__ = [
    "AngleConfig",
    "AngleFeature",
    "inertial_extractors",
    "heading_extractor",
    "GPSConfig",
    "GPSPosition",
    "ScalarFeature",
]


def _pick(raw: Any, index: int | None, what: str) -> float:
    arr = np.asarray(raw, dtype=np.float64)
    if index is None:
        if arr.ndim != 0 and arr.size != 1:
            raise FeatureError(f"{what}: expected a scalar, got shape {arr.shape}")
        return float(arr.reshape(()))
    if arr.ndim != 1 or arr.size <= index:
        raise FeatureError(f"{what}: expected a 1-D array longer than {index}, got shape {arr.shape}")
    return float(arr[index])


@dataclass(frozen=True)
class AngleConfig:
    """Parameters of :class:`AngleFeature`.

    Attributes:
        index: element of the raw vector holding the angle (e.g. 0/1/2 for roll/pitch/yaw of an IMU
            reading [roll, pitch, yaw]); ``None``: the raw value is the angle itself.
        degrees: the raw angle is in degrees (default radians).
    """

    index: int | None = None
    degrees: bool = False


class AngleFeature(FeatureExtractor):
    """One angle as (sin, cos). Dimensions ``<prefix>.<kind>.sin``, ``<prefix>.<kind>.cos`` (unitless).

    ``raw`` is the angle (or a vector indexed by ``config.index``); NaN (or None) -> NaN (missing);
    +-inf raises ``ValueError``.
    """

    default_prefix = "imu"

    def __init__(
        self,
        kind: str,
        config: AngleConfig | None = None,
        prefix: str | None = None,
        source: str | None = None,
    ) -> None:
        if not kind or " " in kind:
            raise FeatureError(f"invalid angle kind {kind!r}")
        super().__init__(config or AngleConfig(), prefix, source)
        self.kind = kind

    def _local_dims(self) -> tuple[str, ...]:
        return ("sin", "cos")

    def _extract(self, raw: Any) -> np.ndarray:
        a = _pick(raw, self.config.index, self.name)
        if np.isnan(a):
            return nan_vector(2)
        if not np.isfinite(a):
            raise FeatureError(f"{self.name}: infinite angle")
        if self.config.degrees:
            a = np.deg2rad(a)
        return np.array([np.sin(a), np.cos(a)])


def inertial_extractors(
    prefix: str = "imu", source: str | None = None, degrees: bool = False
) -> tuple[AngleFeature, AngleFeature, AngleFeature]:
    """Roll, pitch, yaw groups (``imu.roll``, ``imu.pitch``, ``imu.yaw``) reading [roll, pitch, yaw]."""
    return tuple(
        AngleFeature(k, AngleConfig(index=i, degrees=degrees), prefix, source)  # type: ignore[return-value]
        for i, k in enumerate(("roll", "pitch", "yaw"))
    )


def heading_extractor(
    prefix: str = "compass", source: str | None = None, degrees: bool = False
) -> AngleFeature:
    """Heading group ``compass.heading`` (sin, cos) from a scalar heading (ENU yaw, rad by default)."""
    return AngleFeature("heading", AngleConfig(degrees=degrees), prefix, source)


@dataclass(frozen=True)
class GPSConfig:
    """Parameters of :class:`GPSPosition`.

    Attributes:
        origin: (x0, y0) subtracted from the fix [m] (local ENU origin of the site).
    """

    origin: tuple[float, float] = (0.0, 0.0)


class GPSPosition(FeatureExtractor):
    """GPS position. Dimensions ``gps.x``, ``gps.y`` [m, local east/north].

    ``raw``: array [x, y] or [x, y, z] (z ignored); any NaN (drop-out) or None -> NaN; inf or a wrong
    shape raise ``ValueError``.
    """

    kind = ""
    default_prefix = "gps"

    def __init__(
        self, config: GPSConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        super().__init__(config or GPSConfig(), prefix, source)

    def _local_dims(self) -> tuple[str, ...]:
        return ("x", "y")

    def _extract(self, raw: Any) -> np.ndarray:
        arr = np.asarray(raw, dtype=np.float64)
        if arr.ndim != 1 or arr.size not in (2, 3):
            raise FeatureError(f"{self.name}: expected [x, y] or [x, y, z], got shape {arr.shape}")
        xy = arr[:2]
        if np.any(np.isnan(xy)):
            return nan_vector(2)
        if not np.all(np.isfinite(xy)):
            raise FeatureError(f"{self.name}: infinite coordinates")
        return xy - np.asarray(self.config.origin, dtype=np.float64)


class ScalarFeature(FeatureExtractor):
    """A scalar reading as a one-dimension group named ``<prefix>.<kind>`` (e.g. ``baro.altitude`` [m]).

    The group and its single dimension share the name. NaN/None -> NaN; inf raises ``ValueError``.
    """

    def __init__(self, prefix: str, kind: str, index: int | None = None, source: str | None = None) -> None:
        if not kind or "." in kind:
            raise FeatureError(f"invalid scalar kind {kind!r}")
        super().__init__(None, prefix, source)
        self.kind = kind
        self.index = index

    @property
    def dim_names(self) -> tuple[str, ...]:
        return (self.name,)

    def _local_dims(self) -> tuple[str, ...]:
        return ("value",)

    def _extract(self, raw: Any) -> np.ndarray:
        v = _pick(raw, self.index, self.name)
        if np.isinf(v):
            raise FeatureError(f"{self.name}: infinite value")
        return np.array([v])
