"""Motion layer (pure numpy/scipy): pose EKF (B.12)-(B.17), behaviours (4.27)-(4.34), blimp guidance
(appendix A), the random exploration of the learning phase and the tilt guard. See docs/coverage.md
(the coverage flight) and docs/tilt_guard.md."""

from coopsim.control.behaviors import BehaviorConfig, BehaviorTerms, behavior_command, behavior_terms
from coopsim.control.blimp_guidance import (
    AltitudeHold,
    AltitudeHoldConfig,
    BlimpGuidance,
    BlimpGuidanceConfig,
    CoverageConfig,
    CoverageFlight,
    CoveragePlanner,
    FormationConfig,
    camera_swath,
    coverage_lanes,
    formation_target,
    lawnmower,
)
from coopsim.control.ekf import AltitudeFilter, AltitudeFilterConfig, PoseEKF, PoseEKFConfig, SmoothedTrack
from coopsim.control.exploration import ExplorationConfig, RandomExplorer
from coopsim.control.geometry import bearing, body_velocity, ground_action, wheel_speeds, wrap_angle
from coopsim.control.tilt import TiltGuard, TiltGuardConfig

__all__ = [
    "AltitudeFilter",
    "AltitudeFilterConfig",
    "AltitudeHold",
    "AltitudeHoldConfig",
    "BehaviorConfig",
    "BehaviorTerms",
    "BlimpGuidance",
    "BlimpGuidanceConfig",
    "CoverageConfig",
    "CoverageFlight",
    "CoveragePlanner",
    "ExplorationConfig",
    "FormationConfig",
    "PoseEKF",
    "PoseEKFConfig",
    "RandomExplorer",
    "SmoothedTrack",
    "TiltGuard",
    "TiltGuardConfig",
    "bearing",
    "behavior_command",
    "behavior_terms",
    "body_velocity",
    "camera_swath",
    "coverage_lanes",
    "formation_target",
    "ground_action",
    "lawnmower",
    "wheel_speeds",
    "wrap_angle",
]
