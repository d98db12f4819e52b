"""Motion layer (pure numpy/scipy): pose EKF (B.12)-(B.17), behaviours (4.27)-(4.34), blimp guidance
(appendix A) and the random exploration of the learning phase. See docs/control.md."""

from coopsim.control.behaviors import BehaviorConfig, behavior_command, behavior_terms
from coopsim.control.ekf import AltitudeFilter, AltitudeFilterConfig, PoseEKF, PoseEKFConfig, SmoothedTrack
from coopsim.control.geometry import bearing, body_velocity, wheel_speeds, wrap_angle

__all__ = [
    "AltitudeFilter",
    "AltitudeFilterConfig",
    "BehaviorConfig",
    "PoseEKF",
    "PoseEKFConfig",
    "SmoothedTrack",
    "bearing",
    "behavior_command",
    "behavior_terms",
    "body_velocity",
    "wheel_speeds",
    "wrap_angle",
]
