"""PCA and ICA projections of sub-images on a basis learned from training images, thesis (5.21).

Each image is resized to ``size`` (``cv2.resize``, INTER_AREA), converted to the chosen channels and
divided into a ``grid`` of sub-images (5.4.2, figure 5.19); one basis B = {B_1..B_kcomp} is learned from
all sub-images of the training set (``sklearn.decomposition.PCA`` / ``FastICA`` with a fixed
``random_state``), and the features of an image are the projections <r_t - mean, B_i> of each of its
sub-images (5.21). The learned basis serialises with :meth:`SubImageProjection.to_dict` (it ships with
the map, like the standardiser).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Literal

import cv2
import numpy as np
from sklearn.decomposition import PCA, FastICA
from sklearn.exceptions import ConvergenceWarning

from coopsim.features.base import FeatureError, FeatureExtractor, as_image
from coopsim.features.vision import to_hsv

logger = logging.getLogger(__name__)

__all__ = ["SubImageConfig", "SubImageProjection", "PCAProjection", "ICAProjection"]


@dataclass(frozen=True)
class SubImageConfig:
    """Parameters of :class:`SubImageProjection`.

    Attributes:
        k_comp: number of basis components (k_PCA / k_ICA).
        grid: (rows, cols) of sub-images (thesis: 1, 4 or 16 sub-images; 6.2 used 14).
        size: (width, height) the image is resized to before splitting (divisible by the grid).
        channels: "gray" (intensity), "rgb", or "hs" (chroma S cos H, S sin H: hue without its wrap).
        random_state: seed of the PCA (randomized solver) / FastICA initialisation.
        max_iter, tol: FastICA iteration limit and tolerance.
    """

    k_comp: int = 6
    grid: tuple[int, int] = (2, 2)
    size: tuple[int, int] = (32, 24)
    channels: Literal["gray", "rgb", "hs"] = "gray"
    random_state: int = 0
    max_iter: int = 1000
    tol: float = 1e-4

    def __post_init__(self) -> None:
        rows, cols = self.grid
        w, h = self.size
        if rows < 1 or cols < 1 or w % cols or h % rows:
            raise FeatureError(f"size {self.size} must be divisible by grid (rows, cols) {self.grid}")
        if self.k_comp < 1:
            raise FeatureError("k_comp must be >= 1")
        if self.channels not in ("gray", "rgb", "hs"):
            raise FeatureError(f"unknown channels {self.channels!r}")


class SubImageProjection(FeatureExtractor):
    """Projections of the sub-images of an image on a learned PCA or ICA basis, thesis (5.21).

    Call :meth:`fit` on learning-phase images first (calling an unfitted extractor raises
    ``RuntimeError``). Dimensions (``<prefix>.pca.*`` or ``<prefix>.ica.*``): ``s{j}.c{i}`` = projection
    of sub-image j (row-major over the grid) on component i, j = 1..rows*cols, i = 1..k_comp; units are
    those of the pixel values in [0, 1] (PCA) or unit-variance sources (ICA, whiten="unit-variance").
    """

    default_prefix = "cam"

    def __init__(
        self,
        method: Literal["pca", "ica"],
        config: SubImageConfig | None = None,
        prefix: str | None = None,
        source: str | None = None,
    ) -> None:
        if method not in ("pca", "ica"):
            raise FeatureError(f"method must be 'pca' or 'ica', got {method!r}")
        super().__init__(config or SubImageConfig(), prefix, source)
        self.method = method
        self.kind = method
        self.mean_: np.ndarray | None = None
        self.components_: np.ndarray | None = None

    @property
    def n_sub(self) -> int:
        return self.config.grid[0] * self.config.grid[1]

    @property
    def fitted(self) -> bool:
        return self.components_ is not None

    def _local_dims(self) -> tuple[str, ...]:
        return tuple(f"s{j}.c{i}" for j in range(1, self.n_sub + 1) for i in range(1, self.config.k_comp + 1))

    # -- data ------------------------------------------------------------------------------------------
    def sub_images(self, image: Any) -> np.ndarray:
        """(rows*cols, pixels*channels) matrix of the flattened sub-images of one image."""
        cfg: SubImageConfig = self.config
        img = as_image(image, self.name)
        if img is None:
            raise FeatureError(f"{self.name}: no image")
        small = cv2.resize(img, cfg.size, interpolation=cv2.INTER_AREA)
        if cfg.channels == "gray":
            chan = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)[..., None]
        elif cfg.channels == "rgb":
            chan = small
        else:
            hsv = to_hsv(small)
            hue = np.deg2rad(hsv[..., 0])
            chan = np.stack([hsv[..., 1] * np.cos(hue), hsv[..., 1] * np.sin(hue)], axis=-1)
        rows, cols = cfg.grid
        h, w = chan.shape[0] // rows, chan.shape[1] // cols
        blocks = chan.reshape(rows, h, cols, w, chan.shape[2]).transpose(0, 2, 1, 3, 4)
        return blocks.reshape(rows * cols, -1).astype(np.float64)

    def fit(self, images: Iterable[Any]) -> SubImageProjection:
        """Learn the basis from training images (all their sub-images). Returns self."""
        cfg: SubImageConfig = self.config
        data = [self.sub_images(im) for im in images if im is not None]
        if not data:
            raise FeatureError(f"{self.name}: fit needs at least one training image")
        x = np.concatenate(data, axis=0)
        if x.shape[0] < cfg.k_comp:
            raise FeatureError(f"{self.name}: {x.shape[0]} training sub-images < k_comp={cfg.k_comp}")
        if self.method == "pca":
            model = PCA(n_components=cfg.k_comp, random_state=cfg.random_state)
            model.fit(x)
            self.mean_, self.components_ = model.mean_.copy(), model.components_.copy()
        else:
            model = FastICA(
                n_components=cfg.k_comp,
                whiten="unit-variance",
                random_state=cfg.random_state,
                max_iter=cfg.max_iter,
                tol=cfg.tol,
            )
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ConvergenceWarning)
                model.fit(x)
            for wrn in caught:
                if issubclass(wrn.category, ConvergenceWarning):
                    logger.warning("%s: FastICA did not converge (%s)", self.name, wrn.message)
            self.mean_, self.components_ = model.mean_.copy(), model.components_.copy()
        logger.info("%s: learned %d components from %d sub-images", self.name, cfg.k_comp, x.shape[0])
        return self

    def _extract(self, raw: Any) -> np.ndarray:
        if not self.fitted:
            raise RuntimeError(f"{self.name}: basis not learned; call fit(training_images) first")
        x = self.sub_images(raw)
        return ((x - self.mean_) @ self.components_.T).reshape(-1)

    def transform_many(self, images: Iterable[Any]) -> np.ndarray:
        """Feature rows for many images (NaN rows for ``None``)."""
        return np.stack([self(im) for im in images])

    # -- serialisation -----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict: method, prefix, source, config and the learned basis."""
        if not self.fitted:
            raise RuntimeError(f"{self.name}: nothing to serialise before fit")
        cfg = asdict(self.config)
        cfg["grid"], cfg["size"] = list(cfg["grid"]), list(cfg["size"])
        return {
            "version": 1,
            "method": self.method,
            "prefix": self.prefix,
            "source": self.source,
            "config": cfg,
            "mean": self.mean_.tolist(),
            "components": self.components_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SubImageProjection:
        if d.get("version") != 1:
            raise FeatureError(f"unsupported sub-image basis version {d.get('version')!r}")
        c = dict(d["config"])
        c["grid"], c["size"] = tuple(c["grid"]), tuple(c["size"])
        ext = cls(d["method"], SubImageConfig(**c), prefix=d["prefix"], source=d["source"])
        mean = np.asarray(d["mean"], dtype=np.float64)
        comp = np.asarray(d["components"], dtype=np.float64)
        if comp.ndim != 2 or comp.shape != (ext.config.k_comp, mean.size):
            raise FeatureError(f"basis shape {comp.shape} does not match k_comp/mean {mean.shape}")
        ext.mean_, ext.components_ = mean, comp
        return ext


def PCAProjection(
    config: SubImageConfig | None = None,
    prefix: str | None = None,  # noqa: N802
    source: str | None = None,
) -> SubImageProjection:
    """PCA sub-image projection extractor (group ``<prefix>.pca``)."""
    return SubImageProjection("pca", config, prefix, source)


def ICAProjection(
    config: SubImageConfig | None = None,
    prefix: str | None = None,  # noqa: N802
    source: str | None = None,
) -> SubImageProjection:
    """ICA sub-image projection extractor (group ``<prefix>.ica``)."""
    return SubImageProjection("ica", config, prefix, source)
