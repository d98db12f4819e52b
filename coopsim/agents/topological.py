"""The topological agent: one robot's local loop on the shared map (DESIGN.md §5-6, thesis 2.1, 7.2,
appendix A).

Every ``obs_every`` control ticks (2 Hz at the default 8 Hz) the agent turns its raw sensor data into a
feature vector (``coopsim.features``), sends it to the mapping server through its
:class:`~coopsim.server.RobotClient` (with its heading and any new victim sightings), and localizes on
the robot's marginal view of the newest shared map (:class:`~coopsim.topo.Localizer` with its own links
A^(r)). Every tick it chooses an action:

* **Learning phase** (cold start, ``learn_s`` seconds, 5.5): the ATRV-Jr explores at random
  (:class:`~coopsim.control.RandomExplorer`), the blimp starts its lawn-mower coverage; the raw samples
  are kept. At the end the feature model is fixed: the GPS position group, standardised with a fixed,
  site-wide scale (the same for every robot, so that ground and air observations of one place fall in
  the same states), plus the appearance groups — those the scenario's ``mission.features`` names, or
  else the ``lc`` least correlated candidates (:func:`~coopsim.features.learn_feature_model`: bases,
  selection (5.22)-(5.26), standardisation). ``lc`` defaults to 0 (a GPS-only map): every appearance
  group adds dimensions whose covariances the EM must estimate per state (the hue histogram alone has
  12), and the entropy/BIC test then keeps far fewer states — on 300 s of earthquake seed-0 data the
  batch dynamic EM found 19 states (ARI 0.53 against the true places) on GPS alone, 7 (ARI 0.47) with
  GPS + laser free area + down-camera hue. Then the robot says hello to the server and sends every
  learning-phase observation, followed by the live ones.
* **Warm start** (``mission.start = "warm"``, 5.5; the mission passes the loaded map as
  ``initial_map``): no learning phase — the feature model is the one stored with the map
  (:func:`warm_feature_model`), the robot says hello at once and localizes on the loaded map.
* **Blimp** (appendix A): flies the coverage pattern over the site at ``coverage_altitude`` (its down
  camera marks victims for the team), then follows the ground robot in formation as a radio relay
  (:func:`~coopsim.control.formation_target`, pulled toward the base station by ``relay_weight``).
* **ATRV-Jr**: its goals are the places the server's map annotates with victims seen by *other*
  robots, that its own links reach (a plan of probability > ``min_plan_prob`` with A^(ground), the
  best plan first). It drives there with the :class:`~coopsim.topo.Navigator` (re-planning when the
  localization leaves the sequence) and the behaviour law with the stall escape
  (:class:`~coopsim.control.BehaviorController`), heading θ_d = θ_ij^(r) where that link's heading is
  learned (``theta_min_count`` samples), else toward the next state's GPS mean; inside the goal state,
  or within ``direct_radius_m`` of the sighting, it heads for the sighting's position. A goal is done
  when the robot's own camera reports a victim within ``confirm_radius_m`` of it; it is given up after
  looking around on arrival (``look_s``) or after ``goal_timeout_s``. When the distance to the goal has
  not shrunk by ``progress_m`` for ``stall_s`` (a plan through a state whose GPS mean lies in a pocket
  between obstacles), it heads straight for the sighting with the stall escape; after another
  ``stall_s`` without progress it gives the goal up. Without victim goals it explores: it heads for one
  of the ``explore_choices`` nearest ``explore_cell_m`` cells of the site it has not visited yet (a
  cell it cannot reach is marked visited after the same progress test). Whatever it does, when
  it has not moved ``unstick_m`` in ``unstick_s`` (wedged in a slot too narrow to turn in) it backs out
  for ``reverse_s`` with a random turn.

Victim reports come from the mission's perception of the robot's own cameras (``RobotView.detections``,
:mod:`coopsim.agents.perception`), never from ground truth.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopsim.agents.base import RobotView, laser_scan, register
from coopsim.control import (
    BehaviorConfig,
    BlimpGuidance,
    BlimpGuidanceConfig,
    CoveragePlanner,
    ExplorationConfig,
    FormationConfig,
    RandomExplorer,
    bearing,
    camera_swath,
    ground_action,
    lawnmower,
    wrap_angle,
)
from coopsim.control.behaviors import BehaviorController
from coopsim.errors import CoopsimError
from coopsim.features import (
    FeatureExtractor,
    FeatureModel,
    FeatureSpace,
    FreeArea,
    FreeAreaConfig,
    GPSPosition,
    HistogramConfig,
    HueHistogram,
    SaturationHistogram,
    SelectionConfig,
    Standardizer,
    inertial_extractors,
    learn_feature_model,
)
from coopsim.scenario import Scenario
from coopsim.server import RobotClient, VictimSighting
from coopsim.server.transport import ClientEndpoint
from coopsim.topo import (
    Localizer,
    LocalizerConfig,
    NavigationError,
    Navigator,
    NavigatorConfig,
    TopologicalMap,
)
from coopsim.topo.navigation import best_sequence_variable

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

GPS_DIMS = ("gps.x", "gps.y")
#: histogram parameterisation (5.19) on 36 bins (10° of hue), fitted on the histogram only with at most
#: 15 EM iterations: ~2.5 ms per image instead of ~7 ms (the per-pixel refinement moves the means by a
#: fraction of a bin)
_HIST = HistogramConfig(n_bins=36, refine_iter=0, max_iter=15)


def candidate_extractors(kind: str) -> list[FeatureExtractor]:
    """The feature groups a robot kind can produce (before selection). ``gps`` = the filtered position
    (GPS fused with odometry/compass, so it is defined at every tick); ``imu.roll|pitch|yaw`` as (sin,
    cos); the ATRV-Jr's laser and sonar free area (6.1) and camera hue/saturation histograms (5.19);
    the blimp's down-camera histograms."""
    out: list[FeatureExtractor] = [GPSPosition()]
    if kind == "atrv_jr":
        out += [
            FreeArea(FreeAreaConfig(max_range=30.0), "laser"),
            FreeArea(FreeAreaConfig(max_range=5.0), "sonar"),
            HueHistogram(_HIST, "cam"),
            SaturationHistogram(_HIST, "cam"),
        ]
    elif kind == "blimp":
        out += [HueHistogram(_HIST, "down_cam"), SaturationHistogram(_HIST, "down_cam")]
    out += list(inertial_extractors("imu", "imu"))
    return out


@functools.cache
def _sonar_angles() -> np.ndarray:
    from coopsim.world.specs import atrv_sonar_ring

    return np.array([m.yaw for m in atrv_sonar_ring()])


def _selected(ext: FeatureExtractor, selectors: Sequence[str]) -> bool:
    return any(ext.name == s or ext.name.startswith(s + ".") for s in selectors)


def check_feature_selectors(scenario: Scenario) -> None:
    """Every entry of ``mission.features`` must name a candidate group (or a prefix of some) of at least
    one of the scenario's robot kinds; CoopsimError naming ``mission.features`` otherwise."""
    selectors = scenario.mission.features or ()
    kinds = dict.fromkeys(r.kind for r in scenario.robots)
    exts = [e for k in kinds for e in candidate_extractors(k)]
    bad = [s for s in selectors if not any(_selected(e, [s]) for e in exts)]
    if bad:
        raise CoopsimError(
            f"mission.features: {bad} select no feature group of this team ({', '.join(kinds)}); "
            f"groups: {sorted({e.name for e in exts})}"
        )


def global_feature_names(scenario: Scenario) -> tuple[str, ...]:
    """The mapping server's global feature space: every candidate dimension of the scenario's robot
    kinds, in a fixed order (the server maps only the dimensions robots actually send)."""
    names: list[str] = []
    for kind in dict.fromkeys(r.kind for r in scenario.robots):
        for ext in candidate_extractors(kind):
            names += [n for n in ext.dim_names if n not in names]
    return tuple(names)


def gps_standardization(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(centre, scale) of the GPS dims, shared by all robots: the site centre and the standard deviation
    of a uniform distribution over the site, size/√12 per axis."""
    sx, sy = (float(v) for v in scenario.site.size)
    return np.array([sx / 2, sy / 2]), np.array([sx, sy]) / math.sqrt(12.0)


def gps_standardizer(scenario: Scenario, n_obs: int = 0) -> Standardizer:
    """Standardizer of the GPS dims with the site-wide :func:`gps_standardization`."""
    centre, scale = gps_standardization(scenario)
    return Standardizer(GPS_DIMS, centre, scale, np.zeros(2, bool), np.zeros(2, bool), np.full(2, n_obs))


def warm_feature_model(topo_map: TopologicalMap, robot: str, kind: str, scenario: Scenario) -> FeatureModel:
    """The feature model a robot warm-starting on ``topo_map`` extracts with (5.5): its own entry of
    the map's ``metadata["feature_models"]`` (written by ``coopsim run``, docs/map-format.md), else the
    first entry of its kind, else — when the map has the GPS dims — the GPS group with the site-wide
    scale (that is the whole model of a default, GPS-only map). Raises ValueError otherwise."""
    models = topo_map.metadata.get("feature_models", {})
    if not isinstance(models, dict):
        raise ValueError("metadata.feature_models must be an object")
    entry = models.get(robot)
    if not (isinstance(entry, dict) and entry.get("kind") == kind):
        entry = next((e for e in models.values() if isinstance(e, dict) and e.get("kind") == kind), None)
    if entry is not None:
        try:
            return FeatureModel.from_dict(entry["model"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"metadata.feature_models: bad model for {kind}: {exc}") from None
    if all(n in topo_map.feature_names for n in GPS_DIMS):
        return FeatureModel(FeatureSpace([GPSPosition()]), gps_standardizer(scenario))
    raise ValueError(
        f"no feature model for robot kind {kind!r} in the map's metadata and no GPS dims to fall back on "
        "(write warm-start maps with `coopsim run --out DIR`: DIR/map.topomap)"
    )


def state_positions(topo_map: TopologicalMap, scenario: Scenario) -> np.ndarray:
    """(N, 2) world positions of the states: their GPS means de-standardised; NaN without GPS dims."""
    out = np.full((topo_map.n_states, 2), np.nan)
    if not all(n in topo_map.feature_names for n in GPS_DIMS) or topo_map.n_states == 0:
        return out
    idx = topo_map.feature_index(list(GPS_DIMS))
    centre, scale = gps_standardization(scenario)
    return topo_map.state_means()[:, idx] * scale + centre


def raw_inputs(obs: Mapping[str, Any], pose: Sequence[float]) -> dict[str, Any]:
    """The raw-data mapping (source → raw) the extractors read from one observation dict."""
    raw: dict[str, Any] = {"gps": np.asarray(pose, dtype=float)[:2]}
    r, a = laser_scan(obs)
    if r is not None:
        raw["laser"] = (r, a)
    if obs.get("sonar"):
        rs = np.asarray(obs["sonar"]["ranges"], dtype=float)
        if len(rs) == len(_sonar_angles()):
            raw["sonar"] = (rs, _sonar_angles())
    if obs.get("imu"):
        raw["imu"] = np.asarray(obs["imu"]["rpy"], dtype=float)
    if obs.get("camera"):
        raw["cam"] = obs["camera"]["image"]
    if obs.get("down_camera"):
        raw["down_cam"] = obs["down_camera"]["image"]
    return raw


@dataclass(frozen=True)
class TopologicalConfig:
    """Parameters of the topological agent (see the module docstring for their roles)."""

    learn_s: float = 40.0
    obs_every: int = 4
    lc: int = 0
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    navigator: NavigatorConfig = field(default_factory=lambda: NavigatorConfig(L=16))
    behavior: BehaviorConfig = field(default_factory=lambda: BehaviorConfig(V=0.8, omega_max=1.2))
    exploration_hold_s: tuple[float, float] = (8.0, 25.0)
    theta_min_count: float = 3.0
    direct_radius_m: float = 15.0
    arrive_m: float = 3.0
    look_s: float = 10.0
    goal_timeout_s: float = 150.0
    progress_m: float = 2.0
    stall_s: float = 30.0
    unstick_m: float = 0.4
    unstick_s: float = 6.0
    reverse_s: float = 2.5
    reverse_speed: float = 0.3
    explore_cell_m: float = 10.0
    explore_choices: int = 3
    min_plan_prob: float = 1e-30
    confirm_radius_m: float = 5.0
    coverage_altitude: float = 20.0
    coverage_overlap: float = 0.15
    coverage_margin: float = 6.0
    blimp: BlimpGuidanceConfig = field(default_factory=lambda: BlimpGuidanceConfig(cruise=0.7))
    formation: FormationConfig = field(
        default_factory=lambda: FormationConfig(offset_xy=(-4.0, 0.0), altitude_above=15.0, relay_weight=0.5)
    )


@dataclass
class Goal:
    """A victim sighting of another robot that the ground robot drives to."""

    xy: np.ndarray
    state_id: int | None
    t_start: float
    t_arrived: float | None = None
    best_d: float = math.inf  # closest approach so far (m) and when
    t_best: float = 0.0
    direct: bool = False  # the plan made no progress: head straight for the sighting
    explore: bool = False  # not a victim: a site cell not visited yet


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
        self.endpoint = endpoint
        self.config = config if config is not None else TopologicalConfig()
        check_feature_selectors(scenario)
        self._warm_model: FeatureModel | None = None
        if initial_map is not None:  # warm start (5.5): extract features as the map was built
            try:
                self._warm_model = warm_feature_model(initial_map, robot, kind, scenario)
            except (ValueError, CoopsimError) as exc:
                raise CoopsimError(f"mission.map_file {scenario.map_path}: {exc}") from None
        self.dt = 1.0 / float(scenario.mission.control_hz)
        self.client: RobotClient | None = None
        self.model: FeatureModel | None = None
        self.phase = "learn"
        self.samples: list[dict[str, Any]] = []
        self._sample_meta: list[tuple[float, float]] = []  # (t, heading) of each learning sample
        self.map: TopologicalMap | None = None
        self.map_version = -1
        self.localizer: Localizer | None = None
        self.navigator: Navigator | None = None
        self.estimate = None  # last LocalizationEstimate
        self.goal: Goal | None = None
        self.failed: list[np.ndarray] = []
        self.done: list[np.ndarray] = []
        self.events: list[tuple[float, str, str]] = []  # (t, kind, text) for the recorder
        self.n_observations = 0
        self._tick = -1
        self._sent_detections = 0
        self._map_cols: np.ndarray | None = None
        self._now = 0.0
        self._motion_ref: tuple[float, np.ndarray] | None = None
        self._reverse_until = -1.0
        self._reverse_turn = 0.0
        self._visited: set[tuple[int, int]] = set()

    def _clock(self) -> float:
        return self._now

    # ----------------------------------------------------------------------------------- set-up
    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        c = self.config
        sx, sy = (float(v) for v in self.scenario.site.size)
        self.rng = rng
        if self.kind == "atrv_jr":
            ex = ExplorationConfig(
                hold_min_s=c.exploration_hold_s[0],
                hold_max_s=c.exploration_hold_s[1],
                bounds=(0.0, 0.0, sx, sy),
                bounds_margin=min(3.0, 0.2 * min(sx, sy)),
                behavior=c.behavior,
            )
            self.explorer = RandomExplorer(ex, rng, theta0=float(view.pose[2]))
            self.controller = BehaviorController(c.behavior)
        else:
            self.guidance = BlimpGuidance(c.blimp)
            fov = math.radians(self._down_fov())
            swath = camera_swath(c.coverage_altitude, fov, c.coverage_overlap)
            m = min(c.coverage_margin, 0.25 * min(sx, sy))
            pts = lawnmower(0.0, 0.0, sx, sy, swath, margin=m)
            # start with the lane end nearest to the start position
            if np.linalg.norm(pts[-1] - view.pose[:2]) < np.linalg.norm(pts[0] - view.pose[:2]):
                pts = pts[::-1]
            self.coverage = CoveragePlanner(pts, accept_radius=4.0)
        self.phase = "learn"
        if self._warm_model is not None:  # no learning phase: localize on the loaded map from the start
            self.model = self._warm_model
            self._connect()
            self.phase = "mission"
            names = list(self.model.names)
            self.events.append((view.t, "phase", f"{self.name}: warm start, features {names}"))

    def _down_fov(self) -> float:
        for r in self.scenario.robots:
            if r.kind == "blimp" and r.sensors.down_camera is not None:
                return float(r.sensors.down_camera.fov_deg)
        return 60.0

    # -------------------------------------------------------------------------------- features
    def _learn(self, t: float) -> None:
        """End of the learning phase: feature model, client, backlog of observations."""
        c = self.config
        cands = candidate_extractors(self.kind)
        selectors = self.scenario.mission.features
        if selectors:  # the scenario names the groups: keep those this robot has (that show spread)
            wanted = [e for e in cands if _selected(e, selectors)]
            if not wanted:
                log.warning("%s: no group in mission.features %s; maps on GPS", self.name, selectors)
            use_gps = any(e.name == "gps" for e in wanted)
            others = [e for e in wanted if e.name != "gps"]
            lc = len(others)
        else:
            use_gps, others, lc = True, cands[1:], c.lc
        chosen: list[FeatureExtractor] = []
        st_other: Standardizer | None = None
        if others and lc > 0:
            try:
                m, res = learn_feature_model(self.samples, others, SelectionConfig(lc=lc))
                chosen, st_other = list(m.space.extractors), m.standardizer
                log.info("%s: learning phase selected %s", self.name, res.selected)
            except ValueError as exc:  # too few samples, or no group with spread
                log.warning("%s: feature selection failed (%s)", self.name, exc)
        if not chosen:
            use_gps = True  # a robot always maps with something: its position
        parts = [st_other] if st_other is not None else []
        if use_gps:
            parts.insert(0, gps_standardizer(self.scenario, len(self.samples)))
        std = Standardizer(
            tuple(nm for p in parts for nm in p.names),
            np.concatenate([p.mean for p in parts]),
            np.concatenate([p.scale for p in parts]),
            np.concatenate([p.zero_spread for p in parts]),
            np.concatenate([p.unobserved for p in parts]),
            np.concatenate([p.n_obs for p in parts]),
        )
        self.model = FeatureModel(FeatureSpace(([cands[0]] if use_gps else []) + chosen), std)
        self._connect()
        if self.client is not None:
            for raw, (ts, heading) in zip(self.samples, self._sample_meta, strict=True):
                self.client.add_observation(ts, self.model(raw), heading=heading)
                self.n_observations += 1
        self.samples = []
        self.phase = "mission"
        self.events.append((t, "phase", f"{self.name}: learning done, features {list(self.model.names)}"))

    def _connect(self) -> None:
        """The robot's client to the mapping server (its hello carries the model's dims)."""
        assert self.model is not None
        if self.endpoint is not None:
            self.client = RobotClient(
                self.endpoint, self.name, self.kind, self.model.names, resend_after_s=2.0, clock=self._clock
            )

    # ------------------------------------------------------------------------------------ map
    def _sync_map(self, t: float) -> None:
        if self.client is None or self.client.map_version == self.map_version:
            return
        m = self.client.map
        if m is None or m.n_states == 0:
            return
        self.map, self.map_version = m, self.client.map_version
        assert self.model is not None
        pos = {n: k for k, n in enumerate(self.model.names)}
        self._map_cols = np.array([pos.get(n, -1) for n in m.feature_names], dtype=np.intp)
        if not (self._map_cols >= 0).any():
            return
        if self.localizer is None or tuple(self.localizer.map.feature_names) != tuple(m.feature_names):
            # first map, or the map's feature dims changed (a robot of another kind joined): start afresh
            self.localizer = Localizer(m, self.name, self.kind, self.config.localizer)
            self.navigator = Navigator(m, self.name, self.kind, self.config.navigator)
        else:
            self.localizer.on_map_update(m)
            assert self.navigator is not None
            self.navigator.map = m
            if self.navigator.goal is not None and self.navigator.goal not in m.state_ids:
                self.navigator.goal = None

    def map_vector(self, x_robot: np.ndarray) -> np.ndarray:
        """The robot's standardised observation in the current map's feature order (NaN elsewhere)."""
        assert self.map is not None and self._map_cols is not None
        out = np.full(self.map.n_features, np.nan)
        ok = self._map_cols >= 0
        out[ok] = x_robot[self._map_cols[ok]]
        return out

    # -------------------------------------------------------------------------------- the tick
    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        self._tick += 1
        t = self._now = view.t
        c = self.config
        if self._tick % c.obs_every == 0:
            raw = raw_inputs(obs, view.pose)
            if self.phase == "learn":
                self.samples.append(raw)
                self._sample_meta.append((t, float(view.pose[2])))
                if t >= c.learn_s and len(self.samples) >= 30:
                    self._learn(t)
            else:
                self._observe(t, raw, view)
        if self.client is not None:
            self.client.step(t)
            self._sync_map(t)
        if self.kind == "blimp":
            return self._act_blimp(obs, view)
        return self._act_ground(obs, view)

    def _observe(self, t: float, raw: Mapping[str, Any], view: RobotView) -> None:
        assert self.model is not None
        x = self.model(raw)
        new = view.detections[self._sent_detections :]
        self._sent_detections = len(view.detections)
        sightings = [
            VictimSighting(d.t, (float(d.position[0]), float(d.position[1])), self.name, d.confidence)
            for d in new
        ]
        if self.client is not None:
            self.client.add_observation(t, x, heading=float(view.pose[2]), sightings=sightings)
            self.n_observations += 1
        if self.localizer is not None and self.map is not None:
            self.estimate = self.localizer.update(self.map_vector(x))

    # ----------------------------------------------------------------------------------- ground
    def _victim_candidates(self, view: RobotView) -> list[tuple[np.ndarray, int | None]]:
        if self.client is None or self.client.map_update is None:
            return []
        out: list[tuple[np.ndarray, int | None]] = []
        own = [np.asarray(d.position, dtype=float) for d in view.detections]
        r = self.config.confirm_radius_m
        for v in self.client.map_update.annotations.get("victims", []):
            if v.get("robot_id") == self.name:
                continue
            xy = np.array([float(v["x"]), float(v["y"])])
            if any(np.linalg.norm(xy - p) <= r for p in own + self.failed + self.done):
                continue
            if any(np.linalg.norm(xy - p) <= 1.0 for p, _ in out):
                continue
            sid = v.get("state_id")
            out.append(
                (xy, int(sid) if sid is not None and self.map is not None and sid in self.map else None)
            )
        return out

    def _choose_goal(self, view: RobotView) -> None:
        cands = self._victim_candidates(view)
        if not cands:
            return
        cur = self.estimate.state_id if self.estimate is not None else None
        if cur is not None and (self.map is None or cur not in self.map):
            cur = None  # the estimate predates the latest map update
        best, best_key = None, None
        for xy, sid in cands:
            d = float(np.linalg.norm(xy - view.pose[:2]))
            prob = 1.0
            if sid is not None and cur is not None and self.map is not None and sid != cur:
                ids = self.map.state_ids
                A = self.map.get_links(self.name, self.kind).A
                _, prob = best_sequence_variable(
                    A,
                    self.map.recognisability(),
                    ids.index(cur),
                    ids.index(sid),
                    self.config.navigator.L or 16,
                )
            if prob <= self.config.min_plan_prob:
                continue
            key = -math.log(max(prob, 1e-300)) + d / 10.0
            if best_key is None or key < best_key:
                best, best_key = (xy, sid), key
        if best is not None:
            self.goal = Goal(best[0], best[1], view.t, t_best=view.t)
            if best[1] is not None and self.navigator is not None:
                self.navigator.set_goal(best[1])
            self.events.append(
                (
                    view.t,
                    "replan",
                    f"{self.name}: goal victim at ({best[0][0]:.1f}, {best[0][1]:.1f}) state {best[1]}",
                )
            )

    def _goal_heading(self, view: RobotView) -> float:
        """Desired world heading toward the goal: topological plan, or direct when close."""
        assert self.goal is not None
        pose = view.pose
        direct = bearing(pose[:2], self.goal.xy)
        d = float(np.linalg.norm(self.goal.xy - pose[:2]))
        est = self.estimate
        if (
            d <= self.config.direct_radius_m
            or self.goal.direct
            or self.goal.state_id is None
            or self.navigator is None
            or est is None
            or est.lost
            or self.map is None
            or self.navigator.goal is None
        ):
            return direct
        ids = self.map.state_ids
        if est.state_id not in ids or self.navigator.goal not in ids:
            return direct  # the estimate or the goal predates the latest map update
        try:
            cmd = self.navigator.step(est.state_id)
        except NavigationError as exc:  # no plan on the current map
            log.debug("%s: %s; heading straight", self.name, exc)
            return direct
        if cmd.replanned:
            self.events.append((view.t, "replan", f"{self.name}: plan {cmd.sequence}"))
        if cmd.reached or cmd.next_state is None:
            return direct
        links = self.map.get_links(self.name, self.kind)
        i, j = ids.index(est.state_id), ids.index(cmd.next_state)
        if math.isfinite(cmd.theta_d) and links.theta_count[i, j] >= self.config.theta_min_count:
            return float(cmd.theta_d)
        pos = state_positions(self.map, self.scenario)[j]
        return bearing(pose[:2], pos) if np.all(np.isfinite(pos)) else direct

    def _unstick(self, view: RobotView) -> np.ndarray | None:
        """Back out of a wedge: when the robot has not moved ``unstick_m`` in ``unstick_s`` (a slot too
        narrow to turn in, where the behaviour law stops at d_stop and neither it nor the detour
        reverses), reverse with a turn for ``reverse_s``. Returns the action while reversing."""
        c, t, xy = self.config, view.t, np.asarray(view.pose[:2], dtype=float)
        if t < self._reverse_until:
            return ground_action(-c.reverse_speed, self._reverse_turn)
        if self._motion_ref is None or np.linalg.norm(xy - self._motion_ref[1]) > c.unstick_m:
            self._motion_ref = (t, xy)
            return None
        looking = self.goal is not None and self.goal.t_arrived is not None
        if t - self._motion_ref[0] > c.unstick_s and not looking:
            self._reverse_until = t + c.reverse_s
            self._reverse_turn = float(self.rng.choice([-0.6, 0.6]))
            self._motion_ref = (t + c.reverse_s, xy)
            self.controller.reset()
            self.events.append((t, "replan", f"{self.name}: wedged, backing out"))
            return ground_action(-c.reverse_speed, self._reverse_turn)
        return None

    def _cell(self, xy: Any) -> tuple[int, int]:
        k = self.config.explore_cell_m
        return int(float(xy[0]) // k), int(float(xy[1]) // k)

    def _choose_exploration(self, view: RobotView) -> None:
        """Head for one of the ``explore_choices`` nearest site cells the robot has not visited yet."""
        c = self.config
        sx, sy = (float(v) for v in self.scenario.site.size)
        k = c.explore_cell_m
        cells = [(i, j) for i in range(int(math.ceil(sx / k))) for j in range(int(math.ceil(sy / k)))]
        free = [ij for ij in cells if ij not in self._visited]
        if not free:
            self._visited.clear()
            return
        centres = np.array([[(i + 0.5) * k, (j + 0.5) * k] for i, j in free])
        d = np.linalg.norm(centres - view.pose[:2], axis=1)
        pick = self.rng.choice(np.argsort(d)[: c.explore_choices])
        self.goal = Goal(centres[pick], None, view.t, t_best=view.t, explore=True)

    def _act_ground(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        c = self.config
        ranges, angles = laser_scan(obs)
        self._visited.add(self._cell(view.pose[:2]))
        back = self._unstick(view)
        if back is not None:
            return back
        if self.phase == "mission":
            g = self.goal
            if g is not None and g.explore:
                if self._cell(g.xy) in self._visited:
                    self.goal = None  # reached (or passed through) that cell
            elif g is not None:
                own = [np.asarray(d.position, dtype=float) for d in view.detections]
                if any(np.linalg.norm(g.xy - p) <= c.confirm_radius_m for p in own):
                    self.done.append(g.xy)
                    self.events.append((view.t, "mission", f"{self.name}: confirmed victim at goal"))
                    self.goal = None
                elif view.t - g.t_start > c.goal_timeout_s or (
                    g.t_arrived is not None and view.t - g.t_arrived > c.look_s
                ):
                    self.failed.append(g.xy)
                    self.events.append((view.t, "mission", f"{self.name}: gave up goal, no victim seen"))
                    self.goal = None
            if (self.goal is None or self.goal.explore) and self._tick % 8 == 0:
                explore = self.goal
                self.goal = None
                self._choose_goal(view)
                if self.goal is None:
                    self.goal = explore
            if self.goal is None:
                self._choose_exploration(view)
        if self.goal is None:
            v, w = self.explorer.step(view.pose, ranges, angles, self.dt)
            return ground_action(v, w)
        d = float(np.linalg.norm(self.goal.xy - view.pose[:2]))
        g = self.goal
        if d < g.best_d - c.progress_m:
            g.best_d, g.t_best = d, view.t
        elif view.t - g.t_best > c.stall_s and g.t_arrived is None:
            if g.direct or g.explore:
                if g.explore:
                    self._visited.add(self._cell(g.xy))  # unreachable (a building?): do not try again
                else:
                    self.failed.append(g.xy)
                    self.events.append((view.t, "mission", f"{self.name}: gave up goal, no progress"))
                self.goal = None
                v, w = self.explorer.step(view.pose, ranges, angles, self.dt)
                return ground_action(v, w)
            g.direct, g.t_best = True, view.t
            self.events.append((view.t, "replan", f"{self.name}: no progress on the plan, heading straight"))
        if not g.explore and (d <= c.arrive_m or g.t_arrived is not None):
            if g.t_arrived is None:
                g.t_arrived = view.t
            return ground_action(0.0, 0.6)  # look around on the spot
        theta_d = bearing(view.pose[:2], g.xy) if g.explore else self._goal_heading(view)
        v, w = self.controller.step(float(wrap_angle(theta_d - view.pose[2])), ranges, angles, self.dt)
        return ground_action(v, w)

    # ------------------------------------------------------------------------------------ blimp
    def _act_blimp(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        c = self.config
        z = view.z
        rate = float(np.asarray(obs["imu"]["rates"]).reshape(-1)[2]) if obs.get("imu") else None
        target = self.coverage.target(view.pose[:2])
        if target is not None:
            act = self.guidance.go_to(
                view.pose, z, view.vz, target, c.coverage_altitude, self.dt, yaw_rate=rate
            )
            return act.astype(np.float32)
        if self.phase == "learn":
            self._learn(view.t)
        ground = sorted(n for n in view.teammates if not n.startswith("blimp"))
        if not ground:  # nobody to follow: hold over the site centre
            sx, sy = self.scenario.site.size
            act = self.guidance.go_to(
                view.pose, z, view.vz, (sx / 2, sy / 2), c.coverage_altitude, self.dt, yaw_rate=rate
            )
            return act.astype(np.float32)
        base = self.scenario.comms.base_station[:2] if self.scenario.comms is not None else None
        act = self.guidance.follow(
            view.pose,
            z,
            view.vz,
            view.teammates[ground[0]],
            self.dt,
            c.formation,
            base_xy=base,
            yaw_rate=rate,
        )
        return act.astype(np.float32)


@register("topological")
def _topological(
    robot: str,
    kind: str,
    scenario: Scenario,
    endpoint: ClientEndpoint | None = None,
    config: TopologicalConfig | None = None,
    initial_map: TopologicalMap | None = None,
    **_: Any,
) -> TopologicalAgent:
    return TopologicalAgent(robot, kind, scenario, endpoint, config, initial_map)
