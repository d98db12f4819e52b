"""Per-dimension standardisation of feature vectors, fixed at feature-selection time (DESIGN.md 3).

The scale is learned once from learning-phase data and shipped with the map, so that every robot and
every later refit sees the same units.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsim.features.base import FeatureError

logger = logging.getLogger(__name__)

__all__ = ["Standardizer"]

_VERSION = 1


@dataclass
class Standardizer:
    """z = (x - mean) / scale per dimension, NaN-aware (NaN = missing stays NaN).

    Fit with :meth:`fit` on an (n, D) matrix of learning-phase feature vectors (NaN = missing). Per
    dimension: ``mean`` = nanmean, ``scale`` = nanstd (ddof 0). Dimensions whose spread is below
    ``min_scale`` (constant) or that were never observed are flagged in ``zero_spread`` / ``unobserved``
    and get ``scale`` 1 (and ``mean`` 0 if unobserved), so transform never divides by zero; feature
    selection drops them.

    Attributes:
        names: global dimension names (length D).
        mean, scale: (D,) arrays.
        zero_spread: (D,) bool, spread below ``min_scale`` (includes unobserved dims).
        unobserved: (D,) bool, no finite value in the fit data.
        n_obs: (D,) number of finite values each dimension was fitted on.
    """

    names: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    zero_spread: np.ndarray
    unobserved: np.ndarray
    n_obs: np.ndarray
    min_scale: float = 1e-9
    meta: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def fit(cls, x: np.ndarray, names: Sequence[str], min_scale: float = 1e-9) -> Standardizer:
        """Fit on (n, D) learning-phase data. ``inf`` values raise ``ValueError``; NaN is missing."""
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != len(names):
            raise FeatureError(f"expected data of shape (n, {len(names)}), got {arr.shape}")
        if np.isinf(arr).any():
            raise FeatureError("feature data contains inf (use NaN for missing values)")
        finite = np.isfinite(arr)
        n_obs = finite.sum(axis=0)
        unobserved = n_obs == 0
        safe = np.where(finite, arr, 0.0)
        cnt = np.maximum(n_obs, 1)
        mean = safe.sum(axis=0) / cnt
        var = (np.where(finite, arr - mean, 0.0) ** 2).sum(axis=0) / cnt
        scale = np.sqrt(var)
        zero = unobserved | (scale < min_scale)
        mean = np.where(unobserved, 0.0, mean)
        scale = np.where(zero, 1.0, scale)
        if zero.any():
            logger.info(
                "standardizer: %d zero-spread/unobserved dims: %s",
                int(zero.sum()),
                [n for n, z in zip(names, zero, strict=True) if z][:10],
            )
        return cls(tuple(names), mean, scale, zero, unobserved, n_obs.astype(np.int64), min_scale)

    @property
    def dim(self) -> int:
        return len(self.names)

    def _check(self, x: np.ndarray) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape[-1] != self.dim:
            raise FeatureError(f"expected feature vectors of length {self.dim}, got shape {arr.shape}")
        return arr

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Standardise a vector (D,) or matrix (n, D); NaN stays NaN."""
        return (self._check(x) - self.mean) / self.scale

    def inverse_transform(self, z: np.ndarray) -> np.ndarray:
        """Back to feature units."""
        return self._check(z) * self.scale + self.mean

    def scale_covariance(self, cov: np.ndarray) -> np.ndarray:
        """A covariance in standardised units back to feature units: S cov S, S = diag(scale)."""
        c = np.asarray(cov, dtype=np.float64)
        if c.shape != (self.dim, self.dim):
            raise FeatureError(f"expected a ({self.dim}, {self.dim}) covariance, got {c.shape}")
        return c * np.outer(self.scale, self.scale)

    def subset(self, names: Sequence[str]) -> Standardizer:
        """The standardiser restricted to (and reordered as) ``names``."""
        idx = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in idx]
        if missing:
            raise KeyError(f"standardizer has no dimensions {missing}")
        ii = np.array([idx[n] for n in names], dtype=np.intp)
        return Standardizer(
            tuple(names),
            self.mean[ii],
            self.scale[ii],
            self.zero_spread[ii],
            self.unobserved[ii],
            self.n_obs[ii],
            self.min_scale,
            dict(self.meta),
        )

    # -- serialisation -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (floats are written with repr precision, so a round trip is exact)."""
        return {
            "version": _VERSION,
            "names": list(self.names),
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "zero_spread": self.zero_spread.tolist(),
            "unobserved": self.unobserved.tolist(),
            "n_obs": self.n_obs.tolist(),
            "min_scale": self.min_scale,
            "meta": dict(self.meta),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Standardizer:
        """Inverse of :meth:`to_dict`; a foreign or inconsistent dict raises ``ValueError``."""
        if not isinstance(d, Mapping) or d.get("version") != _VERSION:
            raise FeatureError(
                f"not a standardizer dict of version {_VERSION}: "
                f"version={d.get('version') if isinstance(d, Mapping) else None!r}"
            )
        try:
            names = tuple(str(n) for n in d["names"])
            mean = np.asarray(d["mean"], dtype=np.float64)
            scale = np.asarray(d["scale"], dtype=np.float64)
            zero = np.asarray(d["zero_spread"], dtype=bool)
            unobs = np.asarray(d["unobserved"], dtype=bool)
            n_obs = np.asarray(d["n_obs"], dtype=np.int64)
        except KeyError as exc:
            raise FeatureError(f"standardizer dict lacks field {exc}") from None
        for field_name, arr in (
            ("mean", mean),
            ("scale", scale),
            ("zero_spread", zero),
            ("unobserved", unobs),
            ("n_obs", n_obs),
        ):
            if arr.shape != (len(names),):
                raise FeatureError(
                    f"standardizer field {field_name!r} has shape {arr.shape}, expected ({len(names)},)"
                )
        if not np.all(np.isfinite(mean)) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise FeatureError("standardizer field 'mean'/'scale' has non-finite or non-positive values")
        return cls(
            names, mean, scale, zero, unobs, n_obs, float(d.get("min_scale", 1e-9)), dict(d.get("meta", {}))
        )
