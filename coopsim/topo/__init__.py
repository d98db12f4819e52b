"""Topological map, localization (ch. 3), navigation (ch. 4) and link learning.

Pure numpy/scipy: nothing here imports pybullet.
"""

from coopsim.topo.localization import (
    LocalizationError,
    LocalizationEstimate,
    Localizer,
    LocalizerConfig,
    forward_backward,
    forward_filter,
    viterbi,
    window_from_tau,
)
from coopsim.topo.map import (
    InitialLinksConfig,
    Links,
    MapError,
    MapFileError,
    StateModel,
    TopologicalMap,
    initial_transition_matrix,
)

__all__ = [
    "LocalizationError",
    "LocalizationEstimate",
    "Localizer",
    "LocalizerConfig",
    "forward_backward",
    "forward_filter",
    "viterbi",
    "window_from_tau",
    "InitialLinksConfig",
    "Links",
    "MapError",
    "MapFileError",
    "StateModel",
    "TopologicalMap",
    "initial_transition_matrix",
]
