"""Topological map, localization (ch. 3), navigation (ch. 4) and link learning.

Pure numpy/scipy: nothing here imports pybullet.
"""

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
    "InitialLinksConfig",
    "Links",
    "MapError",
    "MapFileError",
    "StateModel",
    "TopologicalMap",
    "initial_transition_matrix",
]
