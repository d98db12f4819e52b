"""Topological map, localization (ch. 3), navigation (ch. 4) and link learning.

Pure numpy/scipy: nothing here imports pybullet.
"""

from coopsim.topo.dynamic_em import DynamicEM, EMInputError, NotFittedError
from coopsim.topo.links import (
    LinkLearnerConfig,
    LinkLearningError,
    aggregate_links,
    circular_mean,
    expected_transitions,
    learn_links,
)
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
from coopsim.topo.navigation import (
    Frontier,
    NavigationCommand,
    NavigationError,
    Navigator,
    NavigatorConfig,
    best_sequence,
    best_sequence_bruteforce,
    best_sequence_log,
    best_sequence_variable,
    collapse,
    experienced_mask,
    kind_counts,
    planning_matrix,
)

__all__ = [
    "DynamicEM",
    "EMInputError",
    "NotFittedError",
    "LinkLearnerConfig",
    "LinkLearningError",
    "aggregate_links",
    "circular_mean",
    "expected_transitions",
    "learn_links",
    "Frontier",
    "NavigationCommand",
    "NavigationError",
    "Navigator",
    "NavigatorConfig",
    "best_sequence",
    "best_sequence_bruteforce",
    "best_sequence_log",
    "best_sequence_variable",
    "collapse",
    "experienced_mask",
    "kind_counts",
    "planning_matrix",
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
