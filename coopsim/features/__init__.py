"""Feature extraction and selection (thesis 5.4, 6.1, 6.2): ``o_t = FE(r_t)`` on plain arrays.

Pure numpy/scipy/OpenCV/scikit-learn; never imports pybullet. See docs/features.md for every group's
dimensions, units and parameters.
"""

from coopsim.features.base import (
    FeatureError,
    FeatureExtractor,
    FeatureSpace,
    angle_sincos,
    as_image,
    nan_vector,
)
from coopsim.features.inertial import (
    AngleConfig,
    AngleFeature,
    GPSConfig,
    GPSPosition,
    ScalarFeature,
    heading_extractor,
    inertial_extractors,
)
from coopsim.features.laser import FreeArea, FreeAreaConfig, scan_area
from coopsim.features.pipeline import (
    FeatureModel,
    extractor_from_dict,
    extractor_to_dict,
    learn_feature_model,
)
from coopsim.features.ring import RingConfig, RingFreeArea, RingShape, panoramic_profile, ring_bearings
from coopsim.features.scan_memory import LocalScanMemory, ScanMemoryConfig
from coopsim.features.selection import (
    SelectionConfig,
    SelectionResult,
    group_correlation,
    pairwise_correlation,
    select_features,
)
from coopsim.features.standardize import Standardizer
from coopsim.features.subspace import ICAProjection, PCAProjection, SubImageConfig, SubImageProjection
from coopsim.features.surface import (
    DOWN_CENTRE,
    GROUND_BAND,
    SURFACE_CENTRE,
    SURFACE_SCALE,
    GroundSurface,
    SurfaceConfig,
)
from coopsim.features.vision import (
    HistogramConfig,
    HS2DConfig,
    HSRegions,
    HueHistogram,
    SaturationHistogram,
    VerticalEdges,
    VerticalEdgesConfig,
)

__all__ = [
    "FeatureError",
    "FeatureExtractor",
    "FeatureSpace",
    "angle_sincos",
    "as_image",
    "nan_vector",
    "AngleConfig",
    "AngleFeature",
    "GPSConfig",
    "GPSPosition",
    "ScalarFeature",
    "heading_extractor",
    "inertial_extractors",
    "FreeArea",
    "FreeAreaConfig",
    "scan_area",
    "FeatureModel",
    "extractor_from_dict",
    "extractor_to_dict",
    "learn_feature_model",
    "RingConfig",
    "RingFreeArea",
    "RingShape",
    "panoramic_profile",
    "ring_bearings",
    "LocalScanMemory",
    "ScanMemoryConfig",
    "SelectionConfig",
    "DOWN_CENTRE",
    "GROUND_BAND",
    "SURFACE_CENTRE",
    "SURFACE_SCALE",
    "GroundSurface",
    "SurfaceConfig",
    "SelectionResult",
    "group_correlation",
    "pairwise_correlation",
    "select_features",
    "Standardizer",
    "ICAProjection",
    "PCAProjection",
    "SubImageConfig",
    "SubImageProjection",
    "HistogramConfig",
    "HS2DConfig",
    "HSRegions",
    "HueHistogram",
    "SaturationHistogram",
    "VerticalEdges",
    "VerticalEdgesConfig",
]
