"""The topological agent: one robot's local loop on the shared map (DESIGN.md §5-6, thesis 2.1, 7.2,
appendix A), composed of one object per role:

* the **learning phase** (:mod:`coopsim.agents.learning`, 5.5): a cold-started robot keeps its first
  ``learn_s`` seconds of raw data (random exploration on the ground, the start of the coverage
  flight in the air: its victim sightings must not wait for the whole flight) and then fixes
  its feature model — appearance groups by default, GPS only in the documented ``hybrid`` map;
  a warm-started robot takes the model stored with the map;
* the **map client** (:mod:`coopsim.agents.map_client`): every ``obs_every`` ticks (2 Hz at the default
  8 Hz) the observation goes to the mapping server (with the robot's heading, and its position as
  co-observation metadata) and the robot localizes on its marginal view of the newest map with its
  own links A^(r);
* the **ground navigation** (:mod:`coopsim.agents.ground`, ch. 4, appendix A) for the ATRV-Jr: reach
  the victims on the map by plans over its own experienced links, θ_d = θ_ij, the behaviours
  (4.28)-(4.34), every tick's steering source counted;
* the **air role** (:mod:`coopsim.agents.air`, appendix A) for the blimp: coverage flight, then
  formation relay over the ground robot.

Victim reports come from the mission's perception of the robot's own cameras (``RobotView.detections``,
:mod:`coopsim.agents.perception`), never from ground truth. Policies registered here: ``topological``
and ``bearing`` (the ablation: the same agent, but the ground robot steers straight at the reported
victim instead of following the map, :class:`~coopsim.agents.ground.GroundConfig` ``navigation``), and
``teleop`` (the same agent with the ATRV-Jr driven on a learning tour of the site by an operator who
sees the true obstacle grid, :mod:`coopsim.agents.teleop`: the map it leaves is a warm start).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from coopsim.agents.air import AirConfig, AirRole
from coopsim.agents.base import RobotView, register
from coopsim.agents.ground import GroundConfig, GroundNavigation
from coopsim.agents.learning import (
    GPS_DIMS,
    LearningConfig,
    candidate_extractors,
    check_feature_selectors,
    global_feature_names,
    gps_standardization,
    gps_standardizer,
    learn_robot_model,
    raw_inputs,
    warm_feature_model,
)
from coopsim.agents.map_client import MapClient
from coopsim.agents.teleop import TeleopGround
from coopsim.baselines import OracleConfig
from coopsim.control import BehaviorConfig
from coopsim.errors import CoopsimError
from coopsim.features import FeatureModel
from coopsim.scenario import Scenario
from coopsim.server import VictimSighting
from coopsim.server.transport import ClientEndpoint
from coopsim.topo import LocalizerConfig, NavigatorConfig, TopologicalMap

__all__ = [
    "GPS_DIMS",
    "TopologicalAgent",
    "TopologicalConfig",
    "candidate_extractors",
    "check_feature_selectors",
    "global_feature_names",
    "gps_standardization",
    "gps_standardizer",
    "raw_inputs",
    "state_positions",
    "warm_feature_model",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TopologicalConfig:
    """Parameters of the topological agent: the loop's rates and one config per role.

    ``navigator``, ``behavior`` and ``navigation`` are the ground navigation's planner, behaviour law
    and steering mode (kept at the top so that evaluation variants name them as ``navigator.L``,
    ``navigation``); ``ground`` holds the rest of the ground role, ``air`` the blimp's, ``learning``
    the learning phase's feature selection, ``teleop`` the driver of the ``teleop`` policy's learning tour
    (``teleop.tour_cell_m``: the tour's cell size).
    """

    learn_s: float = 40.0
    obs_every: int = 4
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    navigator: NavigatorConfig = field(default_factory=lambda: NavigatorConfig(L=16, min_count=0.5))
    behavior: BehaviorConfig = field(default_factory=lambda: BehaviorConfig(V=0.8, omega_max=1.2))
    navigation: str = "topological"
    learning: LearningConfig = field(default_factory=LearningConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    air: AirConfig = field(default_factory=AirConfig)
    teleop: OracleConfig = field(default_factory=lambda: OracleConfig(tour="site"))

    def __post_init__(self) -> None:
        # the ground role's planner, behaviour law and steering mode are the top-level fields: the
        # copies inside ``ground`` are replaced by them, so a change made there would do nothing
        base = GroundConfig()
        moved = [
            k for k in ("navigator", "behavior", "navigation") if getattr(self.ground, k) != getattr(base, k)
        ]
        if moved:
            raise ValueError(
                "; ".join(f"ground.{k}: set {k} instead (ground.{k} is replaced by it)" for k in moved)
            )

    def ground_config(self) -> GroundConfig:
        return replace(
            self.ground, navigator=self.navigator, behavior=self.behavior, navigation=self.navigation
        )


def state_positions(topo_map: TopologicalMap, scenario: Scenario) -> np.ndarray:
    """(N, 2) world positions of the states, **for plots and evaluation only**: the ``position``
    annotation the server gives each state (mean position metadata of its observations), else — in a
    ``hybrid`` map — the GPS means de-standardised; NaN where neither exists."""
    out = np.full((topo_map.n_states, 2), np.nan)
    if topo_map.n_states == 0:
        return out
    for k, st in enumerate(topo_map.states()):
        p = st.annotations.get("position") if isinstance(st.annotations, Mapping) else None
        if isinstance(p, (list, tuple)) and len(p) == 2:
            out[k] = (float(p[0]), float(p[1]))
    if all(n in topo_map.feature_names for n in GPS_DIMS):
        idx = topo_map.feature_index(list(GPS_DIMS))
        centre, scale = gps_standardization(scenario)
        gps = topo_map.state_means()[:, idx] * scale + centre
        out = np.where(np.isfinite(out), out, gps)
    return out


class TopologicalAgent:
    """One robot's topological loop (see the module docstring)."""

    uses_ground_truth = False

    def __init__(
        self,
        robot: str,
        kind: str,
        scenario: Scenario,
        endpoint: ClientEndpoint | None = None,
        config: TopologicalConfig | None = None,
        initial_map: TopologicalMap | None = None,
    ) -> None:
        self.name, self.kind, self.scenario = robot, kind, scenario
        self.config = config if config is not None else TopologicalConfig()
        check_feature_selectors(scenario)
        self._warm_model: FeatureModel | None = None
        if initial_map is not None:  # warm start (5.5): extract features as the map was built
            try:
                self._warm_model = warm_feature_model(initial_map, robot, kind, scenario)
            except (ValueError, CoopsimError) as exc:
                raise CoopsimError(f"mission.map_file {scenario.map_path}: {exc}") from None
        self.dt = 1.0 / float(scenario.mission.control_hz)
        self.mapc = MapClient(robot, kind, endpoint, self.config.localizer, self._clock)
        self.events: list[tuple[float, str, str]] = []  # (t, kind, text) for the recorder
        self.role: GroundNavigation | AirRole | TeleopGround
        if kind == "blimp":
            self.role = AirRole(scenario, self.config.air, self.dt, name=robot)
        elif self.config.navigation == "teleop":  # the driven learning tour (agents/teleop.py)
            self.role = TeleopGround(self.config.teleop)
            self.role.events = self.events
            self.uses_ground_truth = True  # the operator's eyes only: truth never enters the map
        else:
            self.role = GroundNavigation(robot, scenario, self.config.ground_config(), self.dt)
            self.role.events = self.events
        self.phase = "learn"
        self.samples: list[dict[str, Any]] = []
        self._sample_meta: list[tuple[float, float, tuple[float, float]]] = []  # (t, heading, xy)
        self.learning_info: dict[str, Any] = {}
        self._tick = -1
        self._sent_detections = 0
        self._now = 0.0

    # the mission loop, the recorder and the report read these
    @property
    def client(self):
        return self.mapc.client

    @property
    def model(self) -> FeatureModel | None:
        return self.mapc.model

    @property
    def map(self) -> TopologicalMap | None:
        return self.mapc.map

    @property
    def map_version(self) -> int:
        return self.mapc.map_version

    @property
    def estimate(self):
        return self.mapc.estimate

    @property
    def localizer(self):
        return self.mapc.localizer

    @property
    def navigator(self):
        return getattr(self.role, "navigator", None)

    @property
    def n_observations(self) -> int:
        return self.mapc.n_observations

    def __getattr__(self, name: str) -> Any:
        # the ground role's statistics (steer_counts, goal_ticks, goal_log, plan_log) for the report
        if name in ("steer_counts", "goal_ticks", "goal_log", "plan_log") and isinstance(
            self.__dict__.get("role"), GroundNavigation
        ):
            return getattr(self.__dict__["role"], name)
        raise AttributeError(name)

    def _clock(self) -> float:
        return self._now

    # ----------------------------------------------------------------------------------- set-up
    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        self.rng = rng
        self.role.reset(view, rng)
        self.phase = "learn"
        if self._warm_model is not None:  # no learning phase: localize on the loaded map from the start
            self.mapc.connect(self._warm_model)
            self.phase = "mission"
            names = list(self._warm_model.names)
            self.events.append((view.t, "phase", f"{self.name}: warm start, features {names}"))

    def _learn(self, t: float) -> None:
        """End of the learning phase (5.5): feature model, client, backlog of observations."""
        model, self.learning_info = learn_robot_model(
            self.samples, self.kind, self.scenario, self.config.learning
        )
        self.mapc.connect(model)
        for raw, (ts, heading, xy) in zip(self.samples, self._sample_meta, strict=True):
            self.mapc.send(ts, model(raw), heading, xy)
        self.samples = []
        self.phase = "mission"
        self.events.append((t, "phase", f"{self.name}: learning done, features {list(model.names)}"))

    # -------------------------------------------------------------------------------- the tick
    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        self._tick += 1
        t = self._now = view.t
        c = self.config
        xy = (float(view.pose[0]), float(view.pose[1]))
        if self._tick % c.obs_every == 0:
            raw = raw_inputs(obs, view.pose)
            if self.phase == "learn":
                self.samples.append(raw)
                self._sample_meta.append((t, float(view.pose[2]), xy))
                if t >= c.learn_s and len(self.samples) >= 30:
                    self._learn(t)
            else:
                self._observe(t, raw, view, xy)
        self.mapc.step(t)
        if isinstance(self.role, AirRole):
            return self.role.act(obs, view)
        return self.role.act(obs, view, self.mapc, learning=self.phase == "learn")

    def _observe(self, t: float, raw: Mapping[str, Any], view: RobotView, xy: tuple[float, float]) -> None:
        model = self.mapc.model
        assert model is not None
        x = model(raw)
        new = view.detections[self._sent_detections :]
        self._sent_detections = len(view.detections)
        sightings = [
            VictimSighting(d.t, (float(d.position[0]), float(d.position[1])), self.name, d.confidence)
            for d in new
        ]
        self.mapc.send(t, x, float(view.pose[2]), xy, sightings)
        self.mapc.localize(x, xy)


def _factory(navigation: str):
    def make(
        robot: str,
        kind: str,
        scenario: Scenario,
        endpoint: ClientEndpoint | None = None,
        config: TopologicalConfig | None = None,
        initial_map: TopologicalMap | None = None,
        **_: Any,
    ) -> TopologicalAgent:
        cfg = config if config is not None else TopologicalConfig()
        if navigation != "topological":
            cfg = replace(cfg, navigation=navigation)
        return TopologicalAgent(robot, kind, scenario, endpoint, cfg, initial_map)

    return make


register("topological")(_factory("topological"))
register("bearing")(_factory("bearing"))
register("teleop")(_factory("teleop"))
