"""The ground surface's colour: the one feature both robot kinds physically observe (DESIGN.md 3).

The ATRV-Jr's camera sees façades and the blimp's down camera roofs and ground, so their feature blocks
share no dimension and the missing-data EM (5.10)-(5.13) has nothing to put a ground row and an air
row of one place into one state with — except what both *see*: the surface under the robot. The
ground robot's forward camera sees it in the bottom band of its image (the ground 2-4 m ahead), the
blimp's down camera in the centre of its image (the ground below it, when no roof or canopy is in
between). :class:`GroundSurface` reads that region of either image and returns its colour as the
median CIE L*a*b* (robust to the few pixels of an obstacle or a victim in the region; L*a*b* rather
than hue because the grey surfaces of a disaster site — asphalt, concrete, rubble — have no stable
hue). The two kinds' groups have the *same* global names (``surface.L``, ``surface.a``,
``surface.b``), and :data:`SURFACE_SCALE` standardises them with one fixed, physical scale for every
robot (a per-robot fit would put the same colour at different standardised values for the two kinds).

Measured with the renderer of this project (TinyRenderer, Lambertian shading: a flat surface has the
same colour from every viewpoint): both kinds over the same point of the earthquake site read the
same L*a*b* to 0.1 when both see the surface (asphalt L* 24.9, the site ground 47.4); they differ where
the blimp's view centre holds a tree crown or a roof. ``python -m coopsim.experiments.surface_agreement``
reproduces the comparison.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from coopsim.features.base import FeatureError, FeatureExtractor, as_image

__all__ = ["SurfaceConfig", "GroundSurface", "SURFACE_CENTRE", "SURFACE_SCALE", "GROUND_BAND", "DOWN_CENTRE"]

#: fixed standardisation of (L*, a*, b*), shared by all robots: L* in [0, 100] around mid-grey, a* and b*
#: (about ±100) around neutral grey, scales of the spread between a site's surfaces (asphalt to bare
#: ground is ~22 in L*, ~13 in b*)
SURFACE_CENTRE = np.array([50.0, 0.0, 0.0])
SURFACE_SCALE = np.array([15.0, 10.0, 10.0])


@dataclass(frozen=True)
class SurfaceConfig:
    """Image region of the surface, as fractions of the image height (rows, top = 0) and width (cols)."""

    rows: tuple[float, float] = (0.8, 1.0)
    cols: tuple[float, float] = (0.3, 0.7)

    def __post_init__(self) -> None:
        for what, (a, b) in (("rows", self.rows), ("cols", self.cols)):
            if not 0.0 <= a < b <= 1.0:
                raise FeatureError(f"SurfaceConfig.{what}: need 0 <= start < end <= 1, got ({a}, {b})")


#: the ATRV-Jr's forward camera: the bottom fifth, middle 40 % (the ground a few metres ahead)
GROUND_BAND = SurfaceConfig(rows=(0.8, 1.0), cols=(0.3, 0.7))
#: the blimp's down camera: the central 16 % x 16 % (the ground under the blimp)
DOWN_CENTRE = SurfaceConfig(rows=(0.42, 0.58), cols=(0.42, 0.58))


class GroundSurface(FeatureExtractor):
    """Median CIE L*a*b* of an image region (see the module docstring); dims ``surface.{L,a,b}``.

    ``source`` names the camera (``"cam"`` on the ATRV-Jr, ``"down_cam"`` on the blimp); the prefix
    is ``surface`` for both, so both kinds fill the same dimensions.
    """

    kind = ""
    default_prefix = "surface"

    def __init__(
        self, config: SurfaceConfig | None = None, prefix: str | None = None, source: str | None = None
    ):
        super().__init__(config or SurfaceConfig(), prefix, source if source is not None else "cam")

    def _local_dims(self) -> tuple[str, ...]:
        return ("L", "a", "b")

    def region(self, image: Any) -> np.ndarray:
        """The configured region (h, w, 3) of an RGB image as float32 in [0, 1]."""
        img = as_image(image, self.name)
        assert img is not None
        h, w = img.shape[:2]
        c = self.config
        r0, r1 = int(c.rows[0] * h), max(int(c.rows[0] * h) + 1, int(round(c.rows[1] * h)))
        c0, c1 = int(c.cols[0] * w), max(int(c.cols[0] * w) + 1, int(round(c.cols[1] * w)))
        return img[r0:r1, c0:c1]

    def _extract(self, raw: Any) -> np.ndarray:
        lab = cv2.cvtColor(np.ascontiguousarray(self.region(raw)), cv2.COLOR_RGB2Lab)
        return np.median(lab.reshape(-1, 3), axis=0).astype(np.float64)
