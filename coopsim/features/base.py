"""Feature extractor protocol and the global feature space (thesis 5.4.2, DESIGN.md section 3).

``r_t`` is the raw sensor data of one tick, ``o_t = FE(r_t)`` the feature vector (section 5.4.2). Every
feature dimension has a global dotted name ``<prefix>.<kind>.<dim>`` (e.g. ``cam.hue.mu1.sin``,
``laser.free_area.mean``, ``gps.x``). A robot kind produces a subset of the groups; absent dimensions
are missing (NaN in the global vector, the thesis's ``o_t(v_j) = empty``), never zero.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from coopsim.errors import CoopsimError

logger = logging.getLogger(__name__)

__all__ = ["FeatureError", "FeatureExtractor", "FeatureSpace", "nan_vector", "as_image", "angle_sincos"]


class FeatureError(CoopsimError, ValueError):
    """Input a feature extractor, the selection or the standardiser cannot use (names what is wrong)."""


def nan_vector(n: int) -> np.ndarray:
    """A float64 vector of ``n`` NaNs (the output of an extractor whose input is unavailable)."""
    return np.full(n, np.nan, dtype=np.float64)


def angle_sincos(angle: float) -> tuple[float, float]:
    """(sin, cos) of an angle in radians: angles never enter the feature vector raw (6.2 wrap issue)."""
    return float(np.sin(angle)), float(np.cos(angle))


def as_image(image: Any, what: str = "image") -> np.ndarray | None:
    """Validate an RGB image and return it as float32 in [0, 1], shape (H, W, 3).

    ``None`` means "no image this tick" and is returned as ``None``. Accepted: uint8 (0..255) or float
    (0..1) arrays of shape (H, W, 3) with H, W >= 2 (an RGBA image has its alpha dropped). Anything else
    (wrong shape, empty, NaN/inf, float values outside [0, 1]) raises ``ValueError``.
    """
    if image is None:
        return None
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise FeatureError(f"{what}: expected an RGB array of shape (H, W, 3), got shape {arr.shape}")
    if arr.shape[0] < 2 or arr.shape[1] < 2:
        raise FeatureError(f"{what}: image too small or empty, shape {arr.shape}")
    arr = arr[:, :, :3]
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / 255.0
    if not np.issubdtype(arr.dtype, np.floating):
        raise FeatureError(f"{what}: images must be uint8 (0..255) or float (0..1), got dtype {arr.dtype}")
    arr = arr.astype(np.float32)
    if not np.all(np.isfinite(arr)):
        raise FeatureError(f"{what}: image contains NaN or inf")
    if arr.min() < 0.0 or arr.max() > 1.0:
        raise FeatureError(f"{what}: float images must have values in [0, 1] (got {arr.min()}..{arr.max()})")
    return arr


class FeatureExtractor:
    """Base class of all extractors: one *group* of feature dimensions.

    Subclasses set ``kind`` (local group name, e.g. ``"hue"``), ``default_prefix`` (sensor, e.g.
    ``"cam"``), implement ``_local_dims()`` (fixed-length tuple of dimension suffixes) and
    ``_extract(raw)`` returning a vector of that length. ``__call__`` returns NaNs when ``raw`` is None
    (sensor had no data this tick) and checks the output length.

    Attributes:
        prefix: sensor prefix; the same extractor class serves "cam" and "down_cam", "laser" and "sonar".
        source: key of the raw-data mapping this extractor reads in :meth:`FeatureSpace.extract`
            (defaults to the prefix).
        config: the extractor's config dataclass.
    """

    kind: str = ""
    default_prefix: str = ""
    #: False for groups whose dimensions are present or NaN depending on the scene (the (5.19)
    #: Gaussians, the (5.20) regions): the learning phase does not map with them unless asked
    fixed_length: bool = True

    def __init__(self, config: Any = None, prefix: str | None = None, source: str | None = None) -> None:
        self.config = config
        self.prefix = prefix if prefix is not None else self.default_prefix
        if not self.prefix or "." in self.prefix or " " in self.prefix:
            raise FeatureError(f"invalid feature prefix {self.prefix!r}")
        self.source = source if source is not None else self.prefix

    # -- naming --------------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """Global group name, ``prefix.kind`` (or just ``prefix`` when kind is empty, e.g. ``gps``)."""
        return f"{self.prefix}.{self.kind}" if self.kind else self.prefix

    @property
    def dim_names(self) -> tuple[str, ...]:
        """Global names of the output dimensions, in output order."""
        return tuple(f"{self.name}.{d}" for d in self._local_dims())

    @property
    def dim(self) -> int:
        return len(self._local_dims())

    def with_prefix(self, prefix: str, source: str | None = None) -> FeatureExtractor:
        """A copy of this extractor (same config and learned state) under another sensor prefix."""
        other = copy.deepcopy(self)
        other.prefix = prefix
        other.source = source if source is not None else prefix
        return other

    # -- extraction ----------------------------------------------------------------------------------
    def _local_dims(self) -> tuple[str, ...]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _extract(self, raw: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def read(self, raw: Mapping[str, Any]) -> Any:
        """This group's raw input from one tick's mapping source -> raw data: ``raw[source]`` (None when
        absent). Extractors that combine several sensors (e.g. the panoramic ring) override it."""
        return raw.get(self.source)

    def __call__(self, raw: Any) -> np.ndarray:
        """``o_t^a = FE(r_t)`` for this group. ``raw is None`` -> all-NaN vector (missing)."""
        n = self.dim
        if raw is None:
            return nan_vector(n)
        out = np.asarray(self._extract(raw), dtype=np.float64)
        if out.shape != (n,):
            raise RuntimeError(f"{self.name}: extractor returned shape {out.shape}, expected ({n},)")
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim}, config={self.config!r})"


class FeatureSpace:
    """Concatenation of feature groups into the global feature vector.

    The order of groups (and of dimensions inside a group) is fixed at construction; ``names`` is the
    tuple of global dimension names and ``groups`` maps group name -> its dimension names. Group names
    must be unique.
    """

    def __init__(self, extractors: Iterable[FeatureExtractor]) -> None:
        self.extractors: tuple[FeatureExtractor, ...] = tuple(extractors)
        seen: set[str] = set()
        names: list[str] = []
        slices: dict[str, slice] = {}
        for ext in self.extractors:
            if ext.name in seen:
                raise FeatureError(f"duplicate feature group {ext.name!r}")
            seen.add(ext.name)
            start = len(names)
            names.extend(ext.dim_names)
            slices[ext.name] = slice(start, len(names))
        if len(set(names)) != len(names):
            raise FeatureError("duplicate feature dimension names in the feature space")
        self.names: tuple[str, ...] = tuple(names)
        self._slices = slices
        self._index = {n: i for i, n in enumerate(names)}

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def group_names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.extractors)

    @property
    def groups(self) -> dict[str, tuple[str, ...]]:
        """Group name -> global dimension names of that group."""
        return {e.name: e.dim_names for e in self.extractors}

    def group_slice(self, group: str) -> slice:
        try:
            return self._slices[group]
        except KeyError:
            raise KeyError(f"unknown feature group {group!r}; known: {list(self._slices)}") from None

    def index(self, dim_name: str) -> int:
        try:
            return self._index[dim_name]
        except KeyError:
            raise KeyError(f"unknown feature dimension {dim_name!r}") from None

    def indices(self, dim_names: Sequence[str]) -> np.ndarray:
        return np.array([self.index(n) for n in dim_names], dtype=np.intp)

    def assemble(self, outputs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Global vector from a dict group name -> group output; groups not given are NaN (missing)."""
        vec = nan_vector(self.dim)
        for group, values in outputs.items():
            sl = self.group_slice(group)
            arr = np.asarray(values, dtype=np.float64).reshape(-1)
            if arr.size != sl.stop - sl.start:
                raise FeatureError(f"group {group!r}: expected {sl.stop - sl.start} values, got {arr.size}")
            vec[sl] = arr
        return vec

    def split(self, vector: np.ndarray) -> dict[str, np.ndarray]:
        """Inverse of :meth:`assemble`: group name -> its slice of a global vector."""
        v = np.asarray(vector, dtype=np.float64)
        if v.shape[-1] != self.dim:
            raise FeatureError(f"expected vectors of length {self.dim}, got {v.shape}")
        return {g: v[..., sl] for g, sl in self._slices.items()}

    def extract(self, raw: Mapping[str, Any]) -> np.ndarray:
        """Run every extractor on its input ``extractor.read(raw)`` (by default ``raw[extractor.source]``;
        missing key or None -> NaN group)."""
        return self.assemble({e.name: e(e.read(raw)) for e in self.extractors})

    def presence(self, vector: np.ndarray) -> np.ndarray:
        """Boolean mask of the dimensions present (finite) in a global vector (or rows of a matrix)."""
        return np.isfinite(np.asarray(vector, dtype=np.float64))

    def subspace(self, groups: Sequence[str]) -> FeatureSpace:
        """A feature space with only the named groups, in the given order."""
        by_name = {e.name: e for e in self.extractors}
        missing = [g for g in groups if g not in by_name]
        if missing:
            raise KeyError(f"unknown feature groups {missing}")
        return FeatureSpace(by_name[g] for g in groups)

    def __repr__(self) -> str:
        return f"FeatureSpace(groups={list(self.group_names)}, dim={self.dim})"
