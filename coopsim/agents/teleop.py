"""The teleoperated learning tour of the ground robot (thesis 6.1-6.2, 5.5; DESIGN.md 6 "warm start").

In the thesis the maps are learned from data acquired while the robot is *driven* through the
environment, and navigation then runs on the learned map. :class:`TeleopGround` is that driver for the
ATRV-Jr: the operator's knowledge is the true obstacle grid (:class:`~coopsim.baselines.OraclePolicy`
with ``tour = "site"``: the centres of 20-m cells of the site, each taken to its nearest
ground-reachable point, nearest-first — no victim is known to it). Everything else is the topological
agent's: the learning phase fixes the feature model from the robot's own sensors, the map client sends
the observations, and the server learns the ATRV-Jr's links A^(r) and θ_ij from the transitions the
robot made on the tour. The map written at the end (``coopsim run --out DIR``: ``DIR/map.topomap``) is
the warm start of later missions, in which the ground robot navigates by the links it learned here
(``mission.start = "warm"``; docs/evaluation.md, "Navigation on a learned map").

Policy ``teleop`` (the blimp of such a run flies as the topological agent's air role). The ground truth
serves only the driving, as the operator's eyes; it never enters the map.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np

from coopsim.agents.base import RobotView
from coopsim.agents.map_client import MapClient
from coopsim.baselines import OracleConfig, OraclePolicy

__all__ = ["TeleopGround"]


class TeleopGround:
    """The ATRV-Jr's role on a teleoperated learning tour (see the module docstring)."""

    def __init__(self, config: OracleConfig | None = None) -> None:
        self.driver = OraclePolicy(config if config is not None else OracleConfig(tour="site"))
        self.steer_counts: Counter[str] = Counter()
        self.events: list[tuple[float, str, str]] = []

    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        self.driver.reset(view, rng)

    def act(self, obs: Mapping[str, Any], view: RobotView, mapc: MapClient, learning: bool) -> np.ndarray:
        self.steer_counts["teleop"] += 1
        return self.driver.act(obs, view)
