"""Image features: vertical edges (5.18), Hue/Saturation histograms (5.19), H-S regions (5.20).

Images are RGB, uint8 (0..255) or float (0..1), shape (H, W, 3) (see :func:`coopsim.features.base.as_image`);
``None`` (no image this tick) gives an all-NaN group. HSV comes from ``cv2.cvtColor`` on float32 input:
H in degrees [0, 360), S and V in [0, 1]. Hue is circular: every hue-valued output is (sin, cos).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from coopsim.features.base import FeatureError, FeatureExtractor, as_image, nan_vector
from coopsim.features.histogram import (
    fit_circular_histogram_gmm,
    fit_histogram_gmm,
    merge_close,
    refine_on_samples,
)

logger = logging.getLogger(__name__)

__all__ = [
    "VerticalEdgesConfig",
    "VerticalEdges",
    "HistogramConfig",
    "HueHistogram",
    "SaturationHistogram",
    "HS2DConfig",
    "HSRegions",
    "to_hsv",
]


def to_hsv(img01: np.ndarray) -> np.ndarray:
    """RGB float32 [0,1] -> HSV float32 with H in degrees [0, 360), S, V in [0, 1] (cv2.cvtColor)."""
    hsv = cv2.cvtColor(np.ascontiguousarray(img01, dtype=np.float32), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = np.mod(hsv[..., 0], 360.0)
    return hsv


# --------------------------------------------------------------------------------------------------
# vertical edges (5.18)
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VerticalEdgesConfig:
    """Parameters of :class:`VerticalEdges`.

    Attributes:
        k_edges: number of edges kept (the k_edges strongest near-vertical Hough lines).
        max_tilt_deg: near-vertical means theta in [0, max_tilt] or [180 - max_tilt, 180) deg (thesis: 5).
        canny_low, canny_high: hysteresis thresholds of ``cv2.Canny`` on the 0..255 grey image.
        blur_ksize: Gaussian blur kernel before Canny (0 or 1: none).
        theta_step_deg: angular resolution of the Hough accumulator.
        min_votes_frac: a line needs at least this fraction of the image height in edge pixels.
        min_separation_px: lines closer than this at mid-height are one edge (the weaker is dropped).
        representation: "positions" -> x_i (positions at mid-height / (W-1), in [0, 1], left to right);
            "gaps" -> d_i = x_{i+1} - x_i (the thesis's (5.18) orientation-robust form), k_edges - 1 dims.
        pad: rule for slots without an edge when fewer than k_edges are found: "value" (default:
            x = 0.5, d = 0, strength 0, tilt 0 -- the zero strength and ``count`` say the slot is empty) or
            "nan" (missing). Fewer than k_edges edges is the common case (77 % of the synthetic route
            images with k_edges = 4), so "nan" makes most rows incomplete; sparse NaN slots also inflate
            pairwise correlations in feature selection (few co-observed rows).
    """

    k_edges: int = 4
    max_tilt_deg: float = 5.0
    canny_low: float = 50.0
    canny_high: float = 150.0
    blur_ksize: int = 3
    theta_step_deg: float = 0.5
    min_votes_frac: float = 0.3
    min_separation_px: float = 3.0
    representation: Literal["positions", "gaps"] = "positions"
    pad: Literal["nan", "value"] = "value"

    def __post_init__(self) -> None:
        if self.k_edges < 1:
            raise FeatureError("k_edges must be >= 1")
        if self.representation == "gaps" and self.k_edges < 2:
            raise FeatureError("representation='gaps' needs k_edges >= 2")
        if not 0 < self.max_tilt_deg < 45:
            raise FeatureError("max_tilt_deg must be in (0, 45)")


def detect_vertical_lines(img01: np.ndarray, cfg: VerticalEdgesConfig) -> np.ndarray:
    """Near-vertical Hough lines of an RGB float image: array (L, 3) of (x_mid_px, votes, tilt_rad).

    Canny on the grey image, ``cv2.HoughLinesWithAccumulator`` (line x cos(theta) + y sin(theta) = phi),
    keep theta within ``max_tilt`` of vertical, sort by votes, and suppress lines closer than
    ``min_separation_px`` at mid-height (non-maximum suppression). ``tilt`` is the signed angle from
    vertical (theta, or theta - pi for theta near pi).
    """
    h, w = img01.shape[:2]
    gray = cv2.cvtColor((img01 * 255.0 + 0.5).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    if cfg.blur_ksize > 1:
        k = cfg.blur_ksize | 1
        gray = cv2.GaussianBlur(gray, (k, k), 0)
    edges = cv2.Canny(gray, cfg.canny_low, cfg.canny_high)
    thresh = max(2, int(np.ceil(cfg.min_votes_frac * h)))
    lines = cv2.HoughLinesWithAccumulator(edges, 1.0, np.deg2rad(cfg.theta_step_deg), thresh)
    if lines is None or len(lines) == 0:
        return np.zeros((0, 3))
    lines = lines.reshape(-1, 3).astype(np.float64)
    rho, theta, votes = lines[:, 0], lines[:, 1], lines[:, 2]
    tilt = np.where(theta > np.pi / 2, theta - np.pi, theta)
    keep = np.abs(tilt) <= np.deg2rad(cfg.max_tilt_deg) + 1e-9
    rho, theta, votes, tilt = rho[keep], theta[keep], votes[keep], tilt[keep]
    yc = (h - 1) / 2.0
    x = (rho - yc * np.sin(theta)) / np.cos(theta)
    order = np.lexsort((np.abs(tilt), -votes))  # strongest first; ties -> the more vertical
    chosen: list[tuple[float, float, float]] = []
    for i in order:
        if all(abs(x[i] - cx) >= cfg.min_separation_px for cx, _, _ in chosen):
            chosen.append((float(x[i]), float(votes[i]), float(tilt[i])))
    return np.array(chosen, dtype=np.float64).reshape(-1, 3)


class VerticalEdges(FeatureExtractor):
    """Vertical edges via Canny + Hough restricted to near-vertical lines, thesis (5.18).

    The k_edges strongest near-vertical lines (most edge pixels) are kept and ordered left to right.

    Dimensions (``<prefix>.edges.*``, k = k_edges):
        count        number of near-vertical edges found, capped at k (always present),
        x1..xk       positions at mid-height / (W-1) in [0, 1]   (representation "positions"), or
        d1..d{k-1}   gaps between consecutive edges, same units (representation "gaps", (5.18)),
        s1..sk       strength = Hough votes / image height (~ fraction of the height the edge spans),
        tilt1..tiltk signed angle from vertical [rad], |tilt| <= max_tilt; a bounded angle that cannot
                     wrap, so it enters raw (its cosine would be a zero-spread dimension).
    Slots without an edge follow ``pad`` ("nan": missing; "value": neutral filler).
    """

    kind = "edges"
    default_prefix = "cam"

    def __init__(
        self, config: VerticalEdgesConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        super().__init__(config or VerticalEdgesConfig(), prefix, source)

    def _local_dims(self) -> tuple[str, ...]:
        cfg: VerticalEdgesConfig = self.config
        k = cfg.k_edges
        pos = (
            [f"x{i}" for i in range(1, k + 1)]
            if cfg.representation == "positions"
            else [f"d{i}" for i in range(1, k)]
        )
        return ("count", *pos, *(f"s{i}" for i in range(1, k + 1)), *(f"tilt{i}" for i in range(1, k + 1)))

    def _extract(self, raw: Any) -> np.ndarray:
        cfg: VerticalEdgesConfig = self.config
        img = as_image(raw, self.name)
        h, w = img.shape[:2]
        k = cfg.k_edges
        lines = detect_vertical_lines(img, cfg)[:k]
        lines = lines[np.argsort(lines[:, 0], kind="stable")]
        n = lines.shape[0]
        nan_pad = cfg.pad == "nan"
        x = np.full(k, np.nan if nan_pad else 0.5)
        s = np.full(k, np.nan if nan_pad else 0.0)
        t = np.full(k, np.nan if nan_pad else 0.0)
        x[:n] = lines[:, 0] / max(w - 1, 1)
        s[:n] = lines[:, 1] / h
        t[:n] = lines[:, 2]
        if cfg.representation == "gaps":
            d = np.full(k - 1, np.nan if nan_pad else 0.0)
            if n >= 2:
                d[: n - 1] = np.diff(x[:n])
            pos = d
        else:
            pos = x
        return np.concatenate([[float(n)], pos, s, t])


def _subsample(values: np.ndarray, n: int) -> np.ndarray:
    """Deterministic evenly strided subsample of at most n values."""
    v = np.asarray(values).reshape(-1)
    if v.size <= n:
        return v
    return v[:: int(np.ceil(v.size / n))]


# --------------------------------------------------------------------------------------------------
# Hue / Saturation histograms (5.19)
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HistogramConfig:
    """Parameters of :class:`HueHistogram` and :class:`SaturationHistogram`.

    Attributes:
        k_hist: number of Gaussians of the parameterisation (thesis 6.2 used 3).
        n_bins: histogram bins (hue over [0, 360) deg, saturation over [0, 1]).
        min_sat, min_val: pixels with S < min_sat or V < min_val have no meaningful hue and are left out
            of the hue histogram (the saturation histogram only drops V < min_val).
        min_pixels: fewer usable pixels than this -> the group is NaN (e.g. a grey image has no hue).
        order: components sorted by "weight" (descending) or "mean" (saturation only; hue has no order).
        max_iter: EM iterations on the histogram.
        refine_iter: EM iterations on the pixel values afterwards (removes the bin quantisation of the
            means; 0: histogram fit only).
        max_refine_samples: at most this many pixels (an evenly strided subsample) are used to refine.
        merge_tol_bins: components whose means are closer than this many bin widths are merged; freed
            components are *empty*: weight 0, mean and variance NaN (0 disables merging).
    """

    k_hist: int = 3
    n_bins: int = 72
    min_sat: float = 0.15
    min_val: float = 0.1
    min_pixels: int = 10
    order: Literal["weight", "mean"] = "weight"
    max_iter: int = 200
    refine_iter: int = 2
    max_refine_samples: int = 4096
    merge_tol_bins: float = 1.0

    def __post_init__(self) -> None:
        if self.k_hist < 1 or self.n_bins < 2:
            raise FeatureError("k_hist must be >= 1 and n_bins >= 2")


class HueHistogram(FeatureExtractor):
    """Hue histogram parameterised by k_hist Gaussians on the circle, thesis (5.19).

    The hue histogram (pixels with S >= min_sat and V >= min_val) is cut at its emptiest arc, fitted by a
    weighted EM, and the means wrapped back (:func:`fit_circular_histogram_gmm`); components sorted by
    weight, largest first.

    Dimensions (``<prefix>.hue.*``, i = 1..k_hist):
        c{i}        weight (fraction of the hue pixels),
        mu{i}.sin, mu{i}.cos   mean hue as (sin, cos),
        var{i}      variance [rad^2].
    With fewer modes than k_hist, coincident components are merged and the rest are empty (c = 0,
    mean and variance NaN). The whole group is NaN when fewer than ``min_pixels`` pixels have a hue.
    """

    kind = "hue"
    fixed_length = False  # k_hist Gaussians: components present or NaN with the scene
    default_prefix = "cam"

    def __init__(
        self, config: HistogramConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        super().__init__(config or HistogramConfig(), prefix, source)

    def _local_dims(self) -> tuple[str, ...]:
        k = self.config.k_hist
        return (
            *(f"c{i}" for i in range(1, k + 1)),
            *(f"mu{i}.{f}" for i in range(1, k + 1) for f in ("sin", "cos")),
            *(f"var{i}" for i in range(1, k + 1)),
        )

    def _extract(self, raw: Any) -> np.ndarray:
        cfg: HistogramConfig = self.config
        hsv = to_hsv(as_image(raw, self.name))
        mask = (hsv[..., 1] >= cfg.min_sat) & (hsv[..., 2] >= cfg.min_val)
        if int(mask.sum()) < cfg.min_pixels:
            return nan_vector(self.dim)
        hue = hsv[..., 0][mask]
        counts, edges = np.histogram(hue, bins=cfg.n_bins, range=(0.0, 360.0))
        centers = 0.5 * (edges[:-1] + edges[1:])
        width = 360.0 / cfg.n_bins
        c, mu, var = fit_circular_histogram_gmm(
            centers,
            counts,
            cfg.k_hist,
            width**2 / 12.0,
            cfg.max_iter,
            samples_deg=_subsample(hue, cfg.max_refine_samples),
            refine_iter=cfg.refine_iter,
        )
        c, mu, var = merge_close(c, mu, var, cfg.merge_tol_bins * width, period=360.0)
        mu, var = np.deg2rad(mu), var * (np.pi / 180.0) ** 2
        sc = np.column_stack([np.sin(mu), np.cos(mu)]).reshape(-1)
        return np.concatenate([c, sc, var])


class SaturationHistogram(FeatureExtractor):
    """Saturation histogram parameterised by k_hist Gaussians, thesis (5.19).

    Dimensions (``<prefix>.sat.*``, i = 1..k_hist): c{i} weight, mu{i} mean saturation [0..1],
    var{i} variance; pixels with V < min_val are left out; NaN below ``min_pixels``; empty components
    (fewer modes than k_hist) as for hue: c = 0, mean and variance NaN.
    """

    kind = "sat"
    fixed_length = False  # k_hist Gaussians: components present or NaN with the scene
    default_prefix = "cam"

    def __init__(
        self, config: HistogramConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        super().__init__(config or HistogramConfig(n_bins=32), prefix, source)

    def _local_dims(self) -> tuple[str, ...]:
        k = self.config.k_hist
        return (
            *(f"c{i}" for i in range(1, k + 1)),
            *(f"mu{i}" for i in range(1, k + 1)),
            *(f"var{i}" for i in range(1, k + 1)),
        )

    def _extract(self, raw: Any) -> np.ndarray:
        cfg: HistogramConfig = self.config
        hsv = to_hsv(as_image(raw, self.name))
        mask = hsv[..., 2] >= cfg.min_val
        if int(mask.sum()) < cfg.min_pixels:
            return nan_vector(self.dim)
        sat = hsv[..., 1][mask]
        counts, edges = np.histogram(sat, bins=cfg.n_bins, range=(0.0, 1.0))
        centers = 0.5 * (edges[:-1] + edges[1:])
        floor = (1.0 / cfg.n_bins) ** 2 / 12.0
        c, mu, var = fit_histogram_gmm(centers, counts, cfg.k_hist, floor, cfg.max_iter)
        c, mu, var = refine_on_samples(
            _subsample(sat, cfg.max_refine_samples), c, mu, var, floor, cfg.refine_iter
        )
        c, mu, var = merge_close(c, mu, var, cfg.merge_tol_bins / cfg.n_bins)
        if cfg.order == "weight":
            order = np.arange(c.size)  # merge_close sorts by weight, empty last
        else:
            order = np.argsort(np.where(c > 0, mu, np.inf), kind="stable")
        return np.concatenate([c[order], mu[order], var[order]])


# --------------------------------------------------------------------------------------------------
# 2-D Hue-Saturation regions (5.20)
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HS2DConfig:
    """Parameters of :class:`HSRegions`.

    Attributes:
        k_2dhist: number of regions (most populated H-S bins; thesis 6.2 used the first 4).
        hue_bins, sat_bins: bins of the 2-D histogram (hue over [0, 360), saturation over [0, 1]).
        min_val: pixels darker than this are left out (their hue and saturation are noise).
        min_pixels: bins with fewer pixels are not regions.
    """

    k_2dhist: int = 4
    hue_bins: int = 18
    sat_bins: int = 4
    min_val: float = 0.1
    min_pixels: int = 5

    def __post_init__(self) -> None:
        if self.k_2dhist < 1 or self.hue_bins < 1 or self.sat_bins < 1:
            raise FeatureError("k_2dhist, hue_bins and sat_bins must be >= 1")


class HSRegions(FeatureExtractor):
    """Regions of the k_2dhist most significant H-S colours, thesis (5.20).

    The 2-D Hue x Saturation histogram is built (pixels with V >= min_val); the k_2dhist most populated
    bins are the significant colours, and each colour's region is the smallest bounding box of all its
    pixels (``cv2.boundingRect``); the box position is not recorded (5.20). Regions sorted by pixels.

    Dimensions (``<prefix>.hs2d.*``, j = 1..k_2dhist):
        b{j}.width, b{j}.height  box size / image width, height (0..1],
        b{j}.pixels              pixels of that colour / image area,
        b{j}.hue.sin, b{j}.hue.cos, b{j}.sat   the colour (bin centre).
    Slots beyond the number of populated bins are NaN (missing).
    """

    kind = "hs2d"
    fixed_length = False  # the most populated regions: present or NaN with the scene
    default_prefix = "cam"
    _box_dims = ("width", "height", "pixels", "hue.sin", "hue.cos", "sat")

    def __init__(
        self, config: HS2DConfig | None = None, prefix: str | None = None, source: str | None = None
    ) -> None:
        super().__init__(config or HS2DConfig(), prefix, source)

    def _local_dims(self) -> tuple[str, ...]:
        return tuple(f"b{j}.{d}" for j in range(1, self.config.k_2dhist + 1) for d in self._box_dims)

    def _extract(self, raw: Any) -> np.ndarray:
        cfg: HS2DConfig = self.config
        img = as_image(raw, self.name)
        h, w = img.shape[:2]
        hsv = to_hsv(img)
        hb = np.minimum((hsv[..., 0] / 360.0 * cfg.hue_bins).astype(np.int64), cfg.hue_bins - 1)
        sb = np.minimum((hsv[..., 1] * cfg.sat_bins).astype(np.int64), cfg.sat_bins - 1)
        label = hb * cfg.sat_bins + sb
        label[hsv[..., 2] < cfg.min_val] = -1
        counts = np.bincount(label[label >= 0].ravel(), minlength=cfg.hue_bins * cfg.sat_bins)
        order = np.argsort(-counts, kind="stable")
        out = nan_vector(self.dim)
        nd = len(self._box_dims)
        for j, b in enumerate(order[: cfg.k_2dhist]):
            if counts[b] < cfg.min_pixels:
                break
            mask = (label == b).astype(np.uint8)
            _, _, bw, bh = cv2.boundingRect(mask)
            hue = np.deg2rad((b // cfg.sat_bins + 0.5) * 360.0 / cfg.hue_bins)
            sat = (b % cfg.sat_bins + 0.5) / cfg.sat_bins
            out[j * nd : (j + 1) * nd] = [bw / w, bh / h, counts[b] / (h * w), np.sin(hue), np.cos(hue), sat]
        return out
