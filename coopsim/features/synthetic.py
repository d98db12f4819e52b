"""Procedural outdoor-like images for tests and the feature-selection experiment (no renderer needed).

A *route* visits ``n_places`` places; each place has a fixed layout (sky and ground colours, buildings
with vertical edges, trees), and each image is a view of the current place with a random horizontal
viewpoint shift, lighting gain, pixel noise and sometimes a passer-by. All draws come from the
Generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["SceneConfig", "PlaceLayout", "random_place", "render_place", "route_images"]


@dataclass(frozen=True)
class SceneConfig:
    """Image size and variability of :func:`route_images`.

    Attributes:
        width, height: image size [px].
        max_shift: largest horizontal viewpoint shift [fraction of the width].
        light: lighting gain drawn uniformly in [1 - light, 1 + light].
        noise: std of additive pixel noise (0..1 scale).
        p_person: probability that a passer-by (random-coloured box) appears.
    """

    width: int = 80
    height: int = 60
    max_shift: float = 0.15
    light: float = 0.15
    noise: float = 0.02
    p_person: float = 0.2


@dataclass(frozen=True)
class PlaceLayout:
    """One place: colours (RGB 0..1) and objects in panorama coordinates (x in [0, 2) image widths)."""

    sky: tuple[float, float, float]
    ground: tuple[float, float, float]
    horizon: float
    buildings: tuple[tuple[float, float, float, tuple[float, float, float]], ...]  # x, w, h, colour
    trees: tuple[tuple[float, float, float], ...]  # x, radius, height


def random_place(rng: np.random.Generator) -> PlaceLayout:
    """A random place layout."""
    sky = tuple(np.clip([0.45, 0.65, 0.95] + rng.normal(0, 0.08, 3), 0, 1))
    ground = tuple(
        np.clip(
            rng.choice([[0.3, 0.55, 0.2], [0.5, 0.5, 0.5], [0.6, 0.5, 0.35]]) + rng.normal(0, 0.05, 3), 0, 1
        )
    )
    nb = int(rng.integers(0, 4))
    buildings = tuple(
        (
            float(rng.uniform(0, 1.8)),
            float(rng.uniform(0.1, 0.4)),
            float(rng.uniform(0.3, 0.6)),
            tuple(float(v) for v in rng.uniform(0.2, 0.95, 3)),
        )
        for _ in range(nb)
    )
    nt = int(rng.integers(0, 4))
    trees = tuple(
        (float(rng.uniform(0, 1.9)), float(rng.uniform(0.05, 0.12)), float(rng.uniform(0.25, 0.5)))
        for _ in range(nt)
    )
    return PlaceLayout(sky, ground, float(rng.uniform(0.45, 0.65)), buildings, trees)


def render_place(
    place: PlaceLayout,
    shift: float,
    gain: float,
    cfg: SceneConfig,
    rng: np.random.Generator,
    person: bool = False,
) -> np.ndarray:
    """Render one RGB uint8 view (H, W, 3) of a place seen from horizontal offset ``shift``."""
    w, h = cfg.width, cfg.height
    img = np.empty((h, w, 3), np.float32)
    hz = int(place.horizon * h)
    grad = np.linspace(1.0, 0.8, max(hz, 1))[:, None, None]
    img[:hz] = np.asarray(place.sky, np.float32) * grad
    img[hz:] = place.ground
    for x, bw, bh, col in place.buildings:
        x0 = int((x - shift) * w)
        x1 = x0 + int(bw * w)
        y0 = hz - int(bh * h)
        cv2.rectangle(img, (x0, y0), (x1, hz + 2), col, thickness=-1)
        for wx in range(x0 + 3, x1 - 2, 6):  # windows
            cv2.rectangle(img, (wx, y0 + 3), (wx + 2, y0 + 6), (0.15, 0.15, 0.2), thickness=-1)
    for x, r, th in place.trees:
        cx = int((x - shift) * w)
        cv2.rectangle(img, (cx - 1, hz - int(0.4 * th * h)), (cx + 1, hz + 2), (0.35, 0.22, 0.1), -1)
        cv2.circle(img, (cx, hz - int(th * h)), int(r * w), (0.1, 0.45, 0.12), -1)
    if person:
        px = int(rng.uniform(0.1, 0.9) * w)
        ph = int(rng.uniform(0.2, 0.35) * h)
        col = tuple(float(v) for v in rng.uniform(0, 1, 3))
        cv2.rectangle(img, (px, h - 2 - ph), (px + max(2, ph // 4), h - 2), col, -1)
    img = img * gain + rng.normal(0.0, cfg.noise, img.shape).astype(np.float32)
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def route_images(
    rng: np.random.Generator, n_images: int, n_places: int = 6, cfg: SceneConfig | None = None
) -> tuple[list[np.ndarray], np.ndarray]:
    """Images along a route through ``n_places`` places visited in order (equal dwell).

    Returns (images, place label per image).
    """
    cfg = cfg or SceneConfig()
    places = [random_place(rng) for _ in range(n_places)]
    labels = (np.arange(n_images) * n_places) // max(n_images, 1)
    images = []
    for p in labels:
        shift = float(rng.uniform(-cfg.max_shift, cfg.max_shift)) + 0.5
        gain = float(rng.uniform(1 - cfg.light, 1 + cfg.light))
        person = bool(rng.random() < cfg.p_person)
        images.append(render_place(places[p], shift, gain, cfg, rng, person=person))
    return images, labels
