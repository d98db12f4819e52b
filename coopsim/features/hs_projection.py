"""Whole-image Hue-Saturation histogram projected on a basis learned in the learning phase.

The 2-D H-S histogram of (5.20) — every pixel counted in a fixed ``hue_bins`` x ``sat_bins`` grid, the
dark pixels (V < ``min_val``, whose hue and saturation are noise) in one extra bin — normalised to a
distribution, then projected on its first ``k_comp`` principal components learned from the
learning-phase images, as the thesis projects sub-images on a PCA basis (5.21).

Why this group exists beside (5.19) and (5.20): the Gaussian parameterisation of (5.19) and the
most-populated regions of (5.20) change *length* with the scene (a third hue component exists in
1.8 % of the earthquake images, so its dims are missing elsewhere), which the mapping EM sees as
a different missingness pattern per image. The projected histogram has a fixed length, keeps the
whole colour distribution, and is invariant to the image's rotation and to where in the image a
colour lies — the blimp's down camera sees the same roofs whatever its yaw. Measured on 600 s of
earthquake seed-0 data (``docs/features.md``), a 40-state mixture of the blimp's down-camera rows
reaches place purity 0.80 / NMI 0.46 with this group against 0.66 / 0.34 with (5.19) hue+sat.

Dimensions (``<prefix>.hspca.c{i}``, i = 1..k_comp): projections of the normalised histogram on
component i (units: histogram mass). Pure numpy/OpenCV/scikit-learn.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
from sklearn.decomposition import PCA

from coopsim.features.base import FeatureError, FeatureExtractor, as_image

logger = logging.getLogger(__name__)

__all__ = ["HSProjectionConfig", "HSHistogramProjection"]


@dataclass(frozen=True)
class HSProjectionConfig:
    """Parameters of :class:`HSHistogramProjection`.

    Attributes:
        hue_bins, sat_bins: bins of the 2-D histogram (hue over [0, 360), saturation over [0, 1]).
        min_val: pixels darker than this (V in [0, 1]) go to one "dark" bin.
        k_comp: number of principal components kept.
        random_state: seed of the PCA solver.
    """

    hue_bins: int = 12
    sat_bins: int = 4
    min_val: float = 0.1
    k_comp: int = 6
    random_state: int = 0

    def __post_init__(self) -> None:
        if self.hue_bins < 1 or self.sat_bins < 1 or self.k_comp < 1:
            raise FeatureError("hue_bins, sat_bins and k_comp must be >= 1")
        if not 0.0 <= self.min_val < 1.0:
            raise FeatureError(f"min_val must be in [0, 1), got {self.min_val}")
        if self.k_comp > self.hue_bins * self.sat_bins + 1:
            raise FeatureError("k_comp must not exceed the number of histogram bins")


class HSHistogramProjection(FeatureExtractor):
    """Normalised 2-D H-S histogram (5.20) projected on a learned PCA basis (5.21); see the module
    docstring. Call :meth:`fit` on learning-phase images first."""

    kind = "hspca"
    default_prefix = "cam"

    def __init__(
        self, config: HSProjectionConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        super().__init__(config or HSProjectionConfig(), prefix, source)
        self.mean_: np.ndarray | None = None
        self.components_: np.ndarray | None = None

    @property
    def fitted(self) -> bool:
        return self.components_ is not None

    def _local_dims(self) -> tuple[str, ...]:
        return tuple(f"c{i}" for i in range(1, self.config.k_comp + 1))

    def histogram(self, image: Any) -> np.ndarray:
        """The normalised histogram (hue_bins * sat_bins + 1,) of one image; the last bin is dark."""
        cfg: HSProjectionConfig = self.config
        img = as_image(image, self.name)
        if img is None:
            raise FeatureError(f"{self.name}: no image")
        u8 = img if img.dtype == np.uint8 else np.clip(np.asarray(img) * 255.0, 0, 255).astype(np.uint8)
        hsv = cv2.cvtColor(np.ascontiguousarray(u8[..., :3]), cv2.COLOR_RGB2HSV)  # H 0..180, S, V 0..255
        dark = hsv[..., 2] < cfg.min_val * 255.0
        hb = np.minimum((hsv[..., 0].astype(np.int64) * cfg.hue_bins) // 180, cfg.hue_bins - 1)
        sb = np.minimum((hsv[..., 1].astype(np.int64) * cfg.sat_bins) // 256, cfg.sat_bins - 1)
        label = np.where(dark, cfg.hue_bins * cfg.sat_bins, hb * cfg.sat_bins + sb)
        counts = np.bincount(label.ravel(), minlength=cfg.hue_bins * cfg.sat_bins + 1).astype(np.float64)
        return counts / max(counts.sum(), 1.0)

    def fit(self, images: Iterable[Any]) -> HSHistogramProjection:
        """Learn the basis from learning-phase images. Returns self."""
        cfg: HSProjectionConfig = self.config
        H = [self.histogram(im) for im in images if im is not None]
        if len(H) < cfg.k_comp:
            raise FeatureError(f"{self.name}: {len(H)} training images < k_comp={cfg.k_comp}")
        model = PCA(n_components=cfg.k_comp, random_state=cfg.random_state).fit(np.stack(H))
        self.mean_, self.components_ = model.mean_.copy(), model.components_.copy()
        logger.info("%s: learned %d components from %d images", self.name, cfg.k_comp, len(H))
        return self

    def _extract(self, raw: Any) -> np.ndarray:
        if not self.fitted:
            raise RuntimeError(f"{self.name}: basis not learned; call fit(training_images) first")
        return (self.histogram(raw) - self.mean_) @ self.components_.T

    # -- serialisation ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict: prefix, source, config and the learned basis."""
        if not self.fitted:
            raise RuntimeError(f"{self.name}: nothing to serialise before fit")
        return {
            "version": 1,
            "prefix": self.prefix,
            "source": self.source,
            "config": asdict(self.config),
            "mean": self.mean_.tolist(),
            "components": self.components_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> HSHistogramProjection:
        if d.get("version") != 1:
            raise FeatureError(f"unsupported H-S projection version {d.get('version')!r}")
        try:
            ext = cls(HSProjectionConfig(**dict(d["config"])), prefix=d["prefix"], source=d["source"])
        except TypeError as exc:
            raise FeatureError(f"HSHistogramProjection: bad config: {exc}") from None
        mean = np.asarray(d["mean"], dtype=np.float64)
        comp = np.asarray(d["components"], dtype=np.float64)
        n_bins = ext.config.hue_bins * ext.config.sat_bins + 1
        if mean.shape != (n_bins,) or comp.shape != (ext.config.k_comp, n_bins):
            raise FeatureError(f"basis shape {comp.shape} / mean {mean.shape} do not match the config")
        ext.mean_, ext.components_ = mean, comp
        return ext
