"""Thesis chapter 6 experiments in simulation: the indoor map of 6.1 and the inertial map of 6.2.

    python -m coopsim.experiments.sim_thesis [--seed N] [--out DIR] [--only indoor|garden]

Everything runs on the real stack: the PettingZoo env over PyBullet (``coopsim.env.parallel_env``),
the feature learning phase (``learn_feature_model``: extractors, selection (5.22)-(5.26), fixed
standardisation), the dynamic EM (``coopsim.topo.dynamic_em.DynamicEM``, 5.2), link learning
(``learn_links``, 3.4) and the windowed localizer (``Localizer``, (3.39)-(3.53)).

The robot is driven along a scripted via-point route (the role of the via-point guidance of 6.2 or
of the operator): heading to the next via point from the true pose, turned into (V, Omega) by the
behaviour law (4.28)-(4.34) on the laser returns, turn in place when the via point is behind.  The
true pose and the scenario's ground-truth places serve the driver and the scoring only; the
algorithms see nothing but the feature stream ``o_t = FE(r_t)`` of the robot's own sensors.

Indoor (6.1, ``scenarios/indoor_lab.toml``): three feature sets (:data:`INDOOR_FEATURES`), each its
own map: the free area of the laser and of the sonar ring (6.1) -- mean, variance and scan area of
each; the orientation-invariant panoramic ring of one tick's laser and sonars (``ring.free_area``);
and the same ring over the robot's local scan memory (odometry + IMU yaw register the last metres of
laser scans, :func:`add_scan_memory`).  The maps are built from traversals in one direction only
(lab -> entrance -> corridor, the robot facing east), like the thesis's map; then the robot drives
lab -> entrance -> corridor -> entrance -> lab (figure 6.7) and localizes on each map.  On the way
back it faces west: the laser (180 deg in front) now looks into the lab from the entrance, and the
6.1 map's accuracy drops (figure 6.8); a control map built from both directions shows that the drop
comes from the direction of travel, and the ring maps show what an orientation-invariant feature buys.

Garden (6.2, ``scenarios/garden_ramp.toml``): features are the IMU roll and pitch as (sin, cos).  The
robot drives lawn -> long ramp up -> platform -> steep ramp down -> sand -> concrete; the map separates
the ramps from the flat ground.  A second drive (another seed) is localized on the map.

Scores (evaluation only): ARI / NMI of the states against the places (``map_quality``), and the
localization accuracy with each state mapped to the place it covers most in the map-building data.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from coopsim.control.behaviors import BehaviorConfig, behavior_command
from coopsim.control.geometry import bearing, ground_action, wrap_angle
from coopsim.env import parallel_env
from coopsim.errors import CoopsimError
from coopsim.eval.metrics import map_quality, place_labels
from coopsim.features import (
    FeatureModel,
    FreeArea,
    FreeAreaConfig,
    LocalScanMemory,
    RingConfig,
    RingFreeArea,
    ScanMemoryConfig,
    SelectionConfig,
    inertial_extractors,
    learn_feature_model,
)
from coopsim.resources import robot_urdf
from coopsim.scenario import Scenario, load
from coopsim.topo import LinkLearnerConfig, Localizer, LocalizerConfig, TopologicalMap, learn_links
from coopsim.topo.dynamic_em import DynamicEM
from coopsim.world.specs import atrv_sonar_ring
from coopsim.world.world import urdf_fixed_frames

log = logging.getLogger(__name__)

__all__ = [
    "ExperimentError",
    "DriveConfig",
    "Drive",
    "drive_route",
    "IndoorConfig",
    "INDOOR_FEATURES",
    "add_scan_memory",
    "atrv_ring_geometry",
    "GardenConfig",
    "run_indoor",
    "run_indoor_seeds",
    "run_garden",
    "state_to_place",
    "mapped_accuracy",
    "resolution_sweep",
    "plot_indoor",
    "plot_garden",
    "draw_site",
    "main",
]

ROBOT = "atrvjr_0"


class ExperimentError(CoopsimError):
    """A scenario that cannot host an experiment (no ATRV-Jr first, a needed sensor off, no places)."""


def _scenario_for(scenario: str | Path | Scenario, sensors: Sequence[str]) -> Scenario:
    """Load the scenario and check what the experiment needs: robots[0] an ATRV-Jr with ``sensors``
    on, and ground-truth places to score against."""
    sc = scenario if isinstance(scenario, Scenario) else load(scenario)
    if not sc.robots or sc.robots[0].kind != "atrv_jr":
        raise ExperimentError(f"scenario {sc.name}: robots[0] must be an atrv_jr")
    for key in sensors:
        st = getattr(sc.robots[0].sensors, key, None)
        if st is None or not st.enabled:
            raise ExperimentError(f"scenario {sc.name}: robots[0].sensors.{key} must be enabled")
    if not sc.places:
        raise ExperimentError(f"scenario {sc.name}: no [[places]] to score the map against")
    return sc


# ------------------------------------------------------------------------------------------ driving
@dataclass(frozen=True)
class DriveConfig:
    """The scripted via-point driver.

    V: translation speed (m/s). accept: a via point is reached within this distance (m).
    turn_deg: via point more than this off the heading -> turn in place at ``turn_rate_deg`` (deg/s)
        (the behaviour law alone cannot turn round in a 2 m corridor: the walls' repulsion cancels
        the attraction). use_laser: feed the laser returns to the behaviour law (obstacle avoidance).
    max_steps: safety stop (control ticks).
    """

    V: float = 0.5
    accept: float = 0.6
    turn_deg: float = 60.0
    turn_rate_deg: float = 60.0
    use_laser: bool = True
    max_steps: int = 20_000


@dataclass
class Drive:
    """One drive: per control tick the raw sensor data for the features and the truth for scoring.

    raw: per tick a mapping source -> raw input of the extractors (``laser``/``sonar``: (ranges,
    angles); ``imu``: [roll, pitch, yaw]; ``odom``: the wheel odometry's [x, y, theta]; ``camera``: the
    image, on the ticks with a new frame; ``ring_memory``: added by :func:`add_scan_memory`).
    leg: index of the via point being driven to (the script's own route, used to split the drive into
    its one-way parts). xy, z, yaw: true pose (scoring, plots).
    """

    raw: list[dict[str, Any]]
    leg: np.ndarray
    xy: np.ndarray
    z: np.ndarray
    yaw: np.ndarray


def _sensor_overrides(kind_sensors: Sequence[str]) -> dict[str, dict[str, dict[str, bool]]]:
    """Switch off every ATRV-Jr sensor not in ``kind_sensors`` (the cameras cost the most)."""
    every = ("laser", "sonar", "camera", "pano_camera", "gps", "compass", "imu", "odometry")
    return {"atrv_jr": {k: {"enabled": k in kind_sensors} for k in every}}


def drive_route(
    scenario: Scenario,
    waypoints: Sequence[tuple[float, float]],
    seed: int,
    sensors: Sequence[str],
    config: DriveConfig | None = None,
) -> Drive:
    """Drive the scenario's ATRV-Jr through ``waypoints`` (x, y) with the given sensors switched on."""
    cfg = config if config is not None else DriveConfig()
    if not waypoints:
        raise ValueError("drive_route: no via points")
    env = parallel_env(scenario, seed=seed, time_limit_s=86400.0, sensors=_sensor_overrides(sensors))
    beh = BehaviorConfig(V=cfg.V, omega_max=math.radians(90.0))
    sonar_angles = np.array([m.yaw for m in atrv_sonar_ring()])
    raw: list[dict[str, Any]] = []
    legs, xy, z, yaw = [], [], [], []
    try:
        obs, infos = env.reset()
        n_beams = env.observation_space(ROBOT)["laser"]["ranges"].shape[0] if "laser" in sensors else 0
        laser_angles = np.linspace(-math.pi / 2, math.pi / 2, n_beams)
        k = 0
        for _ in range(cfg.max_steps):
            pose = infos[ROBOT]["ground_truth"]["pose"]
            while (
                k < len(waypoints)
                and math.hypot(waypoints[k][0] - pose[0], waypoints[k][1] - pose[1]) < cfg.accept
            ):
                k += 1
            if k >= len(waypoints):
                break
            o = obs[ROBOT]
            sample: dict[str, Any] = {}
            if "laser" in o:
                sample["laser"] = (o["laser"]["ranges"].astype(float), laser_angles)
            if "sonar" in o:
                sample["sonar"] = (o["sonar"]["ranges"].astype(float), sonar_angles)
            if "imu" in o:
                sample["imu"] = o["imu"]["rpy"].astype(float)
            if "odometry" in o:
                sample["odom"] = np.asarray(o["odometry"]["pose"], dtype=float).copy()
            if "camera" in o and o["camera"]["fresh"]:
                sample["camera"] = o["camera"]["image"].copy()  # kept for figures, no feature reads it
            raw.append(sample)
            legs.append(k)
            xy.append(pose[:2].copy())
            z.append(float(pose[2]))
            yaw.append(float(pose[5]))
            th_e = float(wrap_angle(bearing(pose[:2], waypoints[k]) - pose[5]))
            if abs(th_e) > math.radians(cfg.turn_deg):
                v, w = 0.0, math.copysign(math.radians(cfg.turn_rate_deg), th_e)
            elif cfg.use_laser and "laser" in sample:
                v, w = behavior_command(th_e, sample["laser"][0], laser_angles, beh)
            else:
                v, w = behavior_command(th_e, None, None, beh)
            obs, _, term, trunc, infos = env.step({ROBOT: ground_action(v, w)})
            if term.get(ROBOT) or trunc.get(ROBOT):
                log.warning("drive ended early at tick %d (terminated=%s)", len(raw), term.get(ROBOT))
                break
        else:
            log.warning("drive stopped after %d ticks at via point %d/%d", cfg.max_steps, k, len(waypoints))
    finally:
        env.close()
    return Drive(raw, np.asarray(legs), np.asarray(xy).reshape(-1, 2), np.asarray(z), np.asarray(yaw))


# ------------------------------------------------------------------------------------------ scoring
def state_to_place(states: np.ndarray, places: np.ndarray) -> dict[int, int]:
    """Each state id -> the place it co-occurs with most in ``places`` (labels >= 0), evaluation only."""
    out = {}
    for s in np.unique(states):
        lab = places[(states == s) & (places >= 0)]
        if lab.size:
            out[int(s)] = int(np.bincount(lab).argmax())
    return out


def mapped_accuracy(states: np.ndarray, places: np.ndarray, mapping: dict[int, int]) -> float:
    """Fraction of ticks (inside some place) whose state maps to the true place under ``mapping``."""
    keep = places >= 0
    if not keep.any():
        return float("nan")
    pred = np.array([mapping.get(int(s), -1) for s in states[keep]])
    return float(np.mean(pred == places[keep]))


@dataclass
class MapFit:
    """A map fitted from a feature stream and what the evaluation needs of it."""

    model: FeatureModel
    em: DynamicEM
    topo_map: TopologicalMap
    states: np.ndarray  # state id per map-building tick
    ari: float
    nmi: float
    mapping: dict[int, int]  # state id -> place index (evaluation only)


def _segments(mask: np.ndarray) -> list[slice]:
    """Contiguous runs of True in a boolean mask."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def build_map(
    raw: Sequence[dict[str, Any]],
    segments: Sequence[slice],
    extractors: Sequence[Any],
    places: np.ndarray,
    em_params: dict[str, Any],
    links: LinkLearnerConfig,
    seed: int,
    selection: SelectionConfig | None = None,
) -> MapFit:
    """Learning phase on the ticks of ``segments``: features (selection (5.22)-(5.26), standardisation),
    dynamic EM (5.2), links (3.4) learned segment by segment (no transition across a gap)."""
    idx = np.concatenate([np.arange(s.start, s.stop) for s in segments])
    samples = [raw[i] for i in idx]
    model, _ = learn_feature_model(samples, extractors, selection)
    X = np.stack([model(s) for s in samples])
    em = DynamicEM(random_state=seed, **em_params).fit(X)
    topo_map = em.to_map(model.names)
    states = em.predict_ids(X)
    pl = places[idx]
    ari, nmi = map_quality(states, pl)
    start = 0
    for s in segments:
        n = s.stop - s.start
        if n >= 2:
            learn_links(topo_map, ROBOT, X[start : start + n], config=links)
        start += n
    return MapFit(model, em, topo_map, states, ari, nmi, state_to_place(states, pl))


def localize(
    fit: MapFit, raw: Sequence[dict[str, Any]], config: LocalizerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Online localization of a drive on the map: filtered state id and posterior (T, N) per tick."""
    loc = Localizer(fit.topo_map, ROBOT, config=config)
    ids, post = [], []
    for r in raw:
        est = loc.update(fit.model(r))
        ids.append(est.state_id)
        post.append([est.posterior[i] for i in loc.state_ids])
    return np.asarray(ids), np.asarray(post)


# ------------------------------------------------------------------------------------------ indoor
@dataclass
class IndoorConfig:
    """The 6.1 experiment.

    lab_points: one map-building lap per entry: from this lab point through the door (12.5, 10) and
        the entrance into the corridor end and back; corridor_y: the lateral line of each lap in the
        corridor. The map uses the eastbound parts (lab -> corridor) only.
    test_route: the figure 6.7 route lab -> entrance -> corridor -> entrance -> lab; legs before
        ``test_reverse_leg`` face east (as in the map), the rest west.
    em: DynamicEM parameters of the free-area map (laser + sonar, 6.1). ``reg_covar`` is the map's
        resolution, the thesis's "low accuracy": every state spreads over at least sqrt(reg_covar) of
        each feature's overall deviation.
    ring_em: DynamicEM parameters of the two ring maps (``ring_scan``, ``ring``): their three features
        spread less inside a place, and ``reg_covar = 0.1`` gives the three places (``--sweep``).
    ring: the panoramic ring (``coopsim.features.ring``); None -> ``max_range`` = the sonars' range,
        laser and sonar positions from ``robots/atrv_jr.urdf`` (:func:`atrv_ring_geometry`).
    memory: the local scan memory (``coopsim.features.scan_memory``); None -> the laser's range and
        position, ``max_range`` and ``n_bins`` of the ring.
    camera: record the camera on the map drive (figure 6.5 only; no feature reads it).
    """

    seed: int = 0
    lab_points: tuple[tuple[float, float], ...] = ((4.0, 8.5), (4.0, 11.5), (6.0, 9.0), (6.0, 11.0))
    corridor_y: tuple[float, ...] = (9.8, 10.2, 10.0, 9.9)
    door: tuple[float, float] = (12.5, 10.0)
    hall: tuple[float, float] = (16.0, 10.0)
    corridor_end_x: float = 27.5
    test_route: tuple[tuple[float, float], ...] = (
        (12.5, 10.0),
        (16.0, 10.0),
        (27.5, 10.0),
        (16.0, 10.0),
        (12.5, 10.0),
        (5.0, 10.0),
    )
    test_reverse_leg: int = 3
    drive: DriveConfig = field(default_factory=DriveConfig)
    em: dict[str, Any] = field(default_factory=lambda: {"reg_covar": 0.3, "occupancy_min": 0.1})
    ring_em: dict[str, Any] = field(default_factory=lambda: {"reg_covar": 0.1, "occupancy_min": 0.1})
    ring: RingConfig | None = None
    memory: ScanMemoryConfig | None = None
    camera: bool = True
    links: LinkLearnerConfig = field(default_factory=LinkLearnerConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)

    def mapping_route(self) -> list[tuple[float, float]]:
        route: list[tuple[float, float]] = []
        for p, cy in zip(self.lab_points, self.corridor_y, strict=True):
            route += [self.door, (self.hall[0], cy), (self.corridor_end_x, cy), self.hall, self.door, p]
        return route


_INDOOR_SENSORS = ("laser", "sonar", "odometry", "imu")  # odometry and IMU yaw: the scan memory
_EAST_LEGS = 3  # legs 0..2 of every mapping lap (door, hall, corridor end) face east

#: the indoor feature sets, in table order (the ablation of docs/experiments.md); the last one is the
#: headline map of the figures
INDOOR_FEATURES: dict[str, str] = {
    "free_area": "laser + sonar free area (6.1)",
    "ring_scan": "ring free area, one tick's scans",
    "ring": "ring free area + local scan memory",
}
_HEADLINE = "ring"


def atrv_ring_geometry() -> tuple[tuple[float, float], tuple[tuple[float, float], ...]]:
    """(laser origin, sonar origins) of the ATRV-Jr in its body frame (x forward, y left) [m], from
    ``robots/atrv_jr.urdf``; the sonars in the order of the sonar readings (``atrv_sonar_ring``)."""
    frames = urdf_fixed_frames(robot_urdf("atrv_jr"))
    laser = (float(frames["laser"][0][0]), float(frames["laser"][0][1]))
    sonars = tuple((float(frames[m.name][0][0]), float(frames[m.name][0][1])) for m in atrv_sonar_ring())
    return laser, sonars


def _ring_configs(sc: Scenario, cfg: IndoorConfig) -> tuple[RingConfig, ScanMemoryConfig]:
    sensors = sc.robots[0].sensors
    laser_xy, sonar_xy = atrv_ring_geometry()
    ring = cfg.ring or RingConfig(
        max_range=float(sensors.sonar.max_range), laser_origin=laser_xy, sonar_origins=sonar_xy
    )
    memory = cfg.memory or ScanMemoryConfig(
        max_range=ring.max_range,
        laser_max_range=float(sensors.laser.max_range),
        laser_origin=ring.laser_origin,
        n_bins=ring.n_bins,
    )
    return ring, memory


def add_scan_memory(drive: Drive, config: ScanMemoryConfig, key: str = "ring_memory") -> None:
    """Run the robot's local scan memory along a drive, tick by tick in time order as the robot would
    online: ``raw[key] = LocalScanMemory.update(laser, odometry pose, IMU yaw)`` on every tick."""
    memory = LocalScanMemory(config)
    for i, r in enumerate(drive.raw):
        if "odom" not in r or "imu" not in r:
            raise ExperimentError(f"tick {i}: the scan memory needs the odometry and the IMU on every tick")
        r[key] = memory.update(r.get("laser"), r["odom"], float(r["imu"][2]))


def _indoor_extractors(scenario: Scenario) -> list[FreeArea]:
    robot = scenario.robots[0].sensors
    return [
        FreeArea(FreeAreaConfig(max_range=float(robot.laser.max_range)), "laser"),
        # the ring closes on itself; its side sonars share angles, so say so rather than detect it
        FreeArea(FreeAreaConfig(max_range=float(robot.sonar.max_range), wrap=True), "sonar"),
    ]


def _feature_sets(sc: Scenario, cfg: IndoorConfig) -> dict[str, tuple[list[Any], dict[str, Any]]]:
    """Feature set name -> (candidate extractors, DynamicEM parameters)."""
    ring, _ = _ring_configs(sc, cfg)
    return {
        "free_area": (_indoor_extractors(sc), cfg.em),
        "ring_scan": ([RingFreeArea(replace(ring, memory_source=None))], cfg.ring_em),
        "ring": ([RingFreeArea(ring)], cfg.ring_em),
    }


def _accuracies(fit: MapFit, ids: np.ndarray, places: np.ndarray, fwd: np.ndarray) -> tuple[float, float]:
    return mapped_accuracy(ids[fwd], places[fwd], fit.mapping), mapped_accuracy(
        ids[~fwd], places[~fwd], fit.mapping
    )


def run_indoor(
    cfg: IndoorConfig | None = None, scenario: str | Path | Scenario = "indoor_lab"
) -> dict[str, Any]:
    """Maps from eastbound traversals with each feature set of :data:`INDOOR_FEATURES`, localized on
    the figure 6.7 round trip; numbers (headline = the ring with memory) and plot data."""
    cfg = cfg if cfg is not None else IndoorConfig()
    sc = _scenario_for(scenario, _INDOOR_SENSORS)
    polys = [p.polygon for p in sc.places]
    t0 = time.perf_counter()
    map_sensors = _INDOOR_SENSORS + (("camera",) if cfg.camera else ())
    mdrive = drive_route(sc, cfg.mapping_route(), cfg.seed, map_sensors, cfg.drive)
    tdrive = drive_route(sc, list(cfg.test_route), cfg.seed + 1, _INDOOR_SENSORS, cfg.drive)
    t_sim = time.perf_counter() - t0
    _, memory = _ring_configs(sc, cfg)
    add_scan_memory(mdrive, memory)
    add_scan_memory(tdrive, memory)
    m_places = place_labels(mdrive.xy, polys)
    t_places = place_labels(tdrive.xy, polys)
    east = (mdrive.leg % 6) < _EAST_LEGS
    fwd = tdrive.leg < cfg.test_reverse_leg
    sets = _feature_sets(sc, cfg)
    place_names = [p.name for p in sc.places]
    fits, ids, posts, rows = {}, {}, {}, {}
    for name, (ext, em) in sets.items():
        fit = build_map(
            mdrive.raw, _segments(east), ext, m_places, em, cfg.links, cfg.seed, SelectionConfig(lc=len(ext))
        )
        fits[name] = fit
        ids[name], posts[name] = localize(fit, tdrive.raw, cfg.localizer)
        acc_f, acc_r = _accuracies(fit, ids[name], t_places, fwd)
        back_est = np.array([fit.mapping.get(int(i), -1) for i in ids[name][~fwd]])
        back_ent = t_places[~fwd] == place_names.index("entrance") if "entrance" in place_names else None
        rows[name] = {
            "n_states": fit.em.n_states_,
            "ari": fit.ari,
            "nmi": fit.nmi,
            "state_place": {str(k): sc.places[v].name for k, v in fit.mapping.items()},
            "acc_forward": acc_f,
            "acc_reverse": acc_r,
            # the thesis's confusion: entrance ticks of the way back localized in the lab's state
            "back_entrance_as_lab": (
                float(np.mean(back_est[back_ent] == place_names.index("lab")))
                if back_ent is not None and back_ent.any() and "lab" in place_names
                else None
            ),
            "feature_names": list(fit.model.names),
            "em": dict(em),
            "state_ids": list(fit.topo_map.state_ids),
            "state_means": fit.model.standardizer.inverse_transform(fit.topo_map.state_means()).tolist(),
            "A": fit.topo_map.get_links(ROBOT).A.tolist(),
        }
    # control: the free-area map from the traversals in both directions
    ext, em = sets["free_area"]
    both = build_map(mdrive.raw, [slice(0, len(mdrive.raw))], ext, m_places, em, cfg.links, cfg.seed)
    ids_b, _ = localize(both, tdrive.raw, cfg.localizer)
    both_f, both_r = _accuracies(both, ids_b, t_places, fwd)
    fit = fits[_HEADLINE]
    res = {
        **{k: v for k, v in rows[_HEADLINE].items() if k != "em"},
        "headline": _HEADLINE,
        "features": rows,
        "n_map_ticks": int(east.sum()),
        "both_n_states": both.em.n_states_,
        "both_ari": both.ari,
        "both_acc_forward": both_f,
        "both_acc_reverse": both_r,
        "n_test_ticks": len(tdrive.raw),
        "sim_seconds": t_sim,
    }
    plot = {
        "scenario": sc,
        "map_drive": mdrive,
        "east": east,
        "fit": fit,
        "fits": fits,
        "test_drive": tdrive,
        "fwd": fwd,
        "test_ids": ids[_HEADLINE],
        "test_post": posts[_HEADLINE],
        "ids": ids,
        "test_places": t_places,
        "config": cfg,
    }
    return {"numbers": res, "plot": plot}


def run_indoor_seeds(seeds: Sequence[int], cfg: IndoorConfig | None = None) -> list[dict[str, Any]]:
    """The indoor experiment on several seeds (no camera): per seed, each feature set's states, ARI,
    forward and way-back accuracy, and the both-directions control of the free-area map."""
    base = cfg if cfg is not None else IndoorConfig()
    out = []
    for seed in seeds:
        n = run_indoor(replace(base, seed=int(seed), camera=False))["numbers"]
        keep = ("n_states", "ari", "nmi", "acc_forward", "acc_reverse")
        out.append(
            {
                "seed": int(seed),
                "features": {k: {f: v[f] for f in keep} for k, v in n["features"].items()},
                "both_acc_reverse": n["both_acc_reverse"],
            }
        )
        log.info("indoor seed %d done", seed)
    return out


#: map resolutions compared by ``--sweep`` (DynamicEM parameters); the first is the estimator's default
RESOLUTIONS: tuple[dict[str, Any], ...] = (
    {},
    {"occupancy_min": 0.1},
    {"reg_covar": 0.05, "occupancy_min": 0.1},
    {"reg_covar": 0.1, "occupancy_min": 0.1},
    {"reg_covar": 0.15, "occupancy_min": 0.1},
    {"reg_covar": 0.3},
    {"reg_covar": 0.3, "occupancy_min": 0.1},
)


def resolution_sweep(
    result: dict[str, Any],
    settings: Sequence[dict[str, Any]] = RESOLUTIONS,
    feature_sets: Sequence[str] = ("free_area", "ring"),
) -> list[dict]:
    """The indoor map-building data of each feature set refitted at other resolutions: number of
    states, ARI, and the localization accuracy forward / on the way back with that map."""
    P = result["plot"]
    md, td, east, fwd, cfg = P["map_drive"], P["test_drive"], P["east"], P["fwd"], P["config"]
    polys = [p.polygon for p in P["scenario"].places]
    places = place_labels(md.xy, polys)[east]
    t_places = P["test_places"]
    rows = []
    for name in feature_sets:
        model = P["fits"][name].model
        X = np.stack([model(md.raw[i]) for i in np.flatnonzero(east)])
        for params in settings:
            t0 = time.perf_counter()
            em = DynamicEM(random_state=cfg.seed, **params).fit(X)
            topo_map = em.to_map(model.names)
            states = em.predict_ids(X)
            ari, nmi = map_quality(states, places)
            start = 0
            for seg in _segments(east):
                n = seg.stop - seg.start
                if n >= 2:
                    learn_links(topo_map, ROBOT, X[start : start + n], config=cfg.links)
                start += n
            fit = MapFit(model, em, topo_map, states, ari, nmi, state_to_place(states, places))
            ids, _ = localize(fit, td.raw, cfg.localizer)
            acc_f, acc_r = _accuracies(fit, ids, t_places, fwd)
            rows.append(
                {
                    "features": name,
                    "params": dict(params),
                    "n_states": em.n_states_,
                    "ari": ari,
                    "nmi": nmi,
                    "acc_forward": acc_f,
                    "acc_reverse": acc_r,
                    "seconds": time.perf_counter() - t0,
                }
            )
    return rows


# ------------------------------------------------------------------------------------------ garden
@dataclass
class GardenConfig:
    """The 6.2 inertial experiment: lawn -> long ramp -> platform -> steep ramp -> sand -> concrete.

    noise_spread: a feature dimension whose spread is below sin(noise_spread * IMU sigma) carries
        nothing but sensor noise: feature selection drops a group made only of such dimensions (the
        roll, on a site whose slopes all lie along the route).
    slope_classes: evaluation classes of the places (the inertial map can only tell slopes apart).
    """

    seed: int = 0
    route: tuple[tuple[float, float], ...] = ((125.0, 20.0), (125.0, 48.0))
    drive: DriveConfig = field(default_factory=lambda: DriveConfig(V=1.0, accept=1.0, use_laser=False))
    em: dict[str, Any] = field(default_factory=dict)
    links: LinkLearnerConfig = field(default_factory=LinkLearnerConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    noise_spread: float = 2.0
    slope_classes: dict[str, str] = field(
        default_factory=lambda: {
            "lawn": "flat",
            "platform": "flat",
            "sand": "flat",
            "concrete": "flat",
            "ramp_up": "ramp up",
            "ramp_down": "ramp down",
        }
    )


def run_garden(
    cfg: GardenConfig | None = None, scenario: str | Path | Scenario = "garden_ramp"
) -> dict[str, Any]:
    """Inertial map (roll, pitch as sin/cos) of the garden; ARI vs places and vs slope classes."""
    cfg = cfg if cfg is not None else GardenConfig()
    sc = _scenario_for(scenario, ("imu",))
    missing = sorted({p.name for p in sc.places} - set(cfg.slope_classes))
    if missing:
        raise ExperimentError(f"scenario {sc.name}: places {missing} have no slope class in GardenConfig")
    polys = [p.polygon for p in sc.places]
    t0 = time.perf_counter()
    mdrive = drive_route(sc, list(cfg.route), cfg.seed, ("imu",), cfg.drive)
    tdrive = drive_route(sc, list(cfg.route), cfg.seed + 1, ("imu",), cfg.drive)
    t_sim = time.perf_counter() - t0
    classes = sorted(set(cfg.slope_classes.values()))
    to_class = np.array([classes.index(cfg.slope_classes[p.name]) for p in sc.places] + [-1])
    m_places = place_labels(mdrive.xy, polys)
    t_places = place_labels(tdrive.xy, polys)
    m_cls, t_cls = to_class[m_places], to_class[t_places]
    roll, pitch, _ = inertial_extractors()
    sigma = math.radians(float(sc.robots[0].sensors.imu.sigma_deg))
    selection = SelectionConfig(min_spread=math.sin(cfg.noise_spread * sigma))
    whole = [slice(0, len(mdrive.raw))]
    fit = build_map(mdrive.raw, whole, [roll, pitch], m_cls, cfg.em, cfg.links, cfg.seed, selection)
    ari_places, nmi_places = map_quality(fit.states, m_places)
    # the same data with the roll forced in: cos of a near-zero noisy angle is one-sided (not Gaussian)
    forced = build_map(mdrive.raw, whole, [roll, pitch], m_cls, cfg.em, cfg.links, cfg.seed)
    ids, post = localize(fit, tdrive.raw, cfg.localizer)
    res = {
        "n_states": fit.em.n_states_,
        "ari_slope": fit.ari,
        "nmi_slope": fit.nmi,
        "ari_places": ari_places,
        "nmi_places": nmi_places,
        "state_class": {str(k): classes[v] for k, v in fit.mapping.items()},
        "acc_slope_map": mapped_accuracy(fit.states, m_cls, fit.mapping),
        "acc_slope_localization": mapped_accuracy(ids, t_cls, fit.mapping),
        "forced_roll_n_states": forced.em.n_states_,
        "forced_roll_ari_slope": forced.ari,
        "n_map_ticks": len(mdrive.raw),
        "sim_seconds": t_sim,
        "feature_names": list(fit.model.names),
        "state_ids": list(fit.topo_map.state_ids),
        "A": fit.topo_map.get_links(ROBOT).A.tolist(),
    }
    plot = {
        "scenario": sc,
        "map_drive": mdrive,
        "fit": fit,
        "test_drive": tdrive,
        "test_ids": ids,
        "test_post": post,
        "test_classes": t_cls,
        "classes": classes,
    }
    return {"numbers": res, "plot": plot}


# ------------------------------------------------------------------------------------------ figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _state_style(fit: MapFit, names: Sequence[str]) -> tuple[dict[int, Any], dict[int, str]]:
    """Colour and legend label ("s<id> ~ <place>") of every state of a map."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    ids = list(fit.topo_map.state_ids)
    colours = {sid: cmap(k % 10) for k, sid in enumerate(ids)}
    labels = {sid: f"s{sid} ~ {names[fit.mapping[sid]]}" if sid in fit.mapping else f"s{sid}" for sid in ids}
    return colours, labels


def draw_site(ax: Any, sc: Scenario) -> None:
    """Floor plan of a scenario: terrain patches, places (dashed), walls, debris, movers' paths, trees."""
    from matplotlib.patches import Circle, Polygon, Rectangle
    from matplotlib.transforms import Affine2D

    for t in sc.terrain:
        ax.add_patch(Polygon(np.asarray(t.polygon), closed=True, fc=t.color, ec="none", alpha=0.35))
    for pl in sc.places:
        poly = np.asarray(pl.polygon)
        ax.add_patch(Polygon(poly, closed=True, fill=False, ec="0.4", ls="--", lw=0.8))
        x0, y1 = poly[:, 0].min(), poly[:, 1].max()
        ax.text(x0 + 0.2, y1 - 0.2, pl.name, ha="left", va="top", fontsize=8, color="0.3", zorder=4)
    for w in sc.walls:
        (x0, y0), (x1, y1) = w.start, w.end
        ax.plot([x0, x1], [y0, y1], color="k", lw=2.0, solid_capstyle="butt")
    for d in sc.debris:
        (cx, cy), (sx, sy) = d.center, d.size
        r = Rectangle((cx - sx / 2, cy - sy / 2), sx, sy, fc=d.color, ec="k", lw=0.5, alpha=0.8)
        r.set_transform(Affine2D().rotate_deg_around(cx, cy, d.yaw_deg) + ax.transData)
        ax.add_patch(r)
    for mv in sc.movers:
        path = np.asarray(list(mv.waypoints) + ([mv.waypoints[0]] if mv.loop else []))
        ax.plot(path[:, 0], path[:, 1], color=mv.color or "0.5", ls=":", lw=1.0)
    for tr in sc.trees:
        ax.add_patch(Circle(tuple(tr.position), tr.crown_radius, fc="darkgreen", alpha=0.4))
    ax.set_aspect("equal")


def _scatter_states(
    ax: Any,
    xy: np.ndarray,
    states: np.ndarray,
    colours: dict[int, Any],
    labels: dict[int, str],
    size: float = 6.0,
) -> None:
    for sid, c in colours.items():
        m = states == sid
        if m.any():
            ax.scatter(xy[m, 0], xy[m, 1], s=size, color=c, label=labels[sid], zorder=3)


def plot_indoor(result: dict[str, Any], out: Path) -> list[Path]:
    """sim_indoor_map.png, sim_indoor_posteriors.png, sim_indoor_features.png, sim_indoor_images.png.

    The headline map (ring free area + scan memory) throughout, with the free-area map of 6.1 (laser
    + sonar) beside it where the comparison shows what the invariance buys."""
    plt = _plt()
    P, n = result["plot"], result["numbers"]
    sc, fit, old = P["scenario"], P["fit"], P["fits"]["free_area"]
    n_old = n["features"]["free_area"]
    names = [pl.name for pl in sc.places]
    colours, labels = _state_style(fit, names)
    colours_o, labels_o = _state_style(old, names)
    md, td, east, fwd = P["map_drive"], P["test_drive"], P["east"], P["fwd"]
    files = []

    fig, axs = plt.subplots(4, 1, figsize=(9, 15.5))
    panels = [
        (
            md.xy[east],
            fit.states,
            colours,
            labels,
            f"map building: eastbound traversals, ring free area + scan memory, dynamic EM states "
            f"(N = {n['n_states']}, ARI {n['ari']:.2f})",
        ),
        (
            td.xy[fwd],
            P["test_ids"][fwd],
            colours,
            labels,
            f"ring map, lab -> corridor (as mapped): accuracy {n['acc_forward']:.3f}",
        ),
        (
            td.xy[~fwd],
            P["test_ids"][~fwd],
            colours,
            labels,
            f"ring map, corridor -> lab (reverse direction): accuracy {n['acc_reverse']:.3f}",
        ),
        (
            td.xy[~fwd],
            P["ids"]["free_area"][~fwd],
            colours_o,
            labels_o,
            f"6.1 free-area map (laser + sonar), corridor -> lab: accuracy {n_old['acc_reverse']:.3f}",
        ),
    ]
    for ax, (xy, st, col, lab, title) in zip(axs, panels, strict=True):
        draw_site(ax, sc)
        _scatter_states(ax, xy, st, col, lab)
        ax.set_xlim(1, 30)
        ax.set_ylim(2, 18)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    axs[0].legend(loc="upper right", fontsize=8, markerscale=2)
    axs[3].legend(loc="upper right", fontsize=8, markerscale=2)
    files.append(_save(fig, out / "sim_indoor_map.png"))

    dt = 1.0 / sc.mission.control_hz
    t = np.arange(len(td.raw)) * dt
    post = P["test_post"]
    fig, axs = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for k, sid in enumerate(fit.topo_map.state_ids):
        axs[0].plot(t, post[:, k], color=colours[sid], label=labels[sid], lw=1.2)
    t_rev = t[np.flatnonzero(~fwd)[0]] if (~fwd).any() else None
    est = np.array([fit.mapping.get(int(s), -1) for s in P["test_ids"]])
    est_o = np.array([old.mapping.get(int(s), -1) for s in P["ids"]["free_area"]])
    axs[1].step(t, P["test_places"], where="post", color="k", lw=2.5, label="true place")
    axs[1].step(t, est_o, where="post", color="0.6", lw=1, label="estimate, 6.1 free area (laser + sonar)")
    axs[1].step(t, est, where="post", color="tab:red", lw=1, label="estimate, ring + scan memory")
    axs[1].set_yticks(range(len(names)), names)
    for ax in axs:
        if t_rev is not None:
            ax.axvline(t_rev, color="0.3", ls=":", lw=1.5)
    axs[0].set_ylabel("P(q_t = s | o_1..t)")
    axs[0].set_title(
        f"figure 6.8 in simulation, ring map: lab -> entrance -> corridor -> entrance -> lab; "
        f"reversal at the dotted line (forward {n['acc_forward']:.3f}, reverse {n['acc_reverse']:.3f})",
        fontsize=9,
    )
    axs[0].legend(fontsize=8, loc="center left")
    axs[1].legend(fontsize=7, loc="lower left")
    axs[1].set_xlabel("time (s)")
    files.append(_save(fig, out / "sim_indoor_posteriors.png"))

    rows = [
        (
            old,
            colours_o,
            labels_o,
            [
                ("laser.free_area.mean", "sonar.free_area.mean"),
                ("laser.free_area.mean", "laser.free_area.var"),
            ],
        ),
        (
            fit,
            colours,
            labels,
            [("ring.free_area.mean", "ring.free_area.var"), ("ring.free_area.mean", "ring.free_area.area")],
        ),
    ]
    fig, axs = plt.subplots(2, 2, figsize=(11, 9))
    for r, (f, col, lab, pairs) in enumerate(rows):
        space = f.model.space
        Xm = np.stack([space.extract(md.raw[i]) for i in np.flatnonzero(east)])
        Xr = np.stack([space.extract(td.raw[i]) for i in np.flatnonzero(~fwd)])
        for c, (a, b) in enumerate(pairs):
            ax = axs[r, c]
            ia, ib = space.index(a), space.index(b)
            ax.scatter(Xr[:, ia], Xr[:, ib], s=8, marker="x", color="0.6", label="reverse drive", zorder=1)
            for sid, cc in col.items():
                m = f.states == sid
                ax.scatter(Xm[m, ia], Xm[m, ib], s=5, color=cc, label=lab[sid], zorder=2)
            ax.set_xlabel(a)
            ax.set_ylabel(b)
        axs[r, 0].legend(fontsize=8, markerscale=2)
    axs[0, 0].set_title("6.1 free area, laser (180 deg front) + sonars", fontsize=10)
    axs[1, 0].set_title("panoramic ring + scan memory (orientation-invariant)", fontsize=10)
    fig.suptitle(
        "features of the eastbound map-building ticks by state (cf. figure 6.4); "
        "grey: the reverse-direction drive",
        fontsize=10,
    )
    files.append(_save(fig, out / "sim_indoor_features.png"))

    frames = [(i, md.raw[i]["camera"]) for i in np.flatnonzero(east) if "camera" in md.raw[i]]
    if frames:
        tick_state = dict(zip(np.flatnonzero(east).tolist(), fit.states.tolist(), strict=True))
        ids = list(fit.topo_map.state_ids)
        per = 6
        fig, axs = plt.subplots(len(ids), per, figsize=(2.0 * per, 1.7 * len(ids)), squeeze=False)
        for r, sid in enumerate(ids):
            mine = [f for i, f in frames if tick_state[i] == sid]
            pick = np.linspace(0, len(mine) - 1, per).round().astype(int) if mine else []
            for c in range(per):
                ax = axs[r, c]
                ax.set_xticks([])
                ax.set_yticks([])
                if c < len(pick):
                    ax.imshow(mine[pick[c]])
            axs[r, 0].set_ylabel(labels[sid], fontsize=8)
        fig.suptitle(
            "camera images of the map-building drive by state, the states from range data only "
            "(cf. figure 6.5)",
            fontsize=10,
        )
        files.append(_save(fig, out / "sim_indoor_images.png"))
    return files


def _save(fig: Any, path: Path) -> Path:
    """Lay out, write (90 dpi) and close a figure; return its path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_garden(result: dict[str, Any], out: Path) -> list[Path]:
    """sim_garden_map.png (plan and profile by state), sim_garden_posteriors.png (pitch, posteriors)."""
    plt = _plt()
    P, n = result["plot"], result["numbers"]
    sc, fit, classes = P["scenario"], P["fit"], P["classes"]
    colours, labels = _state_style(fit, classes)
    md, td = P["map_drive"], P["test_drive"]
    files = []

    fig, axs = plt.subplots(2, 1, figsize=(11, 8), gridspec_kw={"height_ratios": [2, 1]})
    draw_site(axs[0], sc)
    _scatter_states(axs[0], md.xy, fit.states, colours, labels)
    axs[0].set_xlim(0, sc.site.size[0])
    axs[0].set_ylim(0, sc.site.size[1])
    axs[0].set_title(
        f"garden_ramp, inertial map ({', '.join(n['feature_names'])}): {n['n_states']} states, "
        f"ARI {n['ari_slope']:.2f} vs slope classes",
        fontsize=10,
    )
    axs[0].legend(loc="upper left", fontsize=8, markerscale=2)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(md.xy, axis=0).T))])
    for sid, c in colours.items():
        m = fit.states == sid
        axs[1].scatter(along[m], md.z[m], s=5, color=c)
    axs[1].set_xlabel("distance driven (m)")
    axs[1].set_ylabel("true height (m)")
    axs[1].set_title("profile along the drive, coloured by state", fontsize=10)
    files.append(_save(fig, out / "sim_garden_map.png"))

    dt = 1.0 / sc.mission.control_hz
    t = np.arange(len(td.raw)) * dt
    pitch = np.degrees([r["imu"][1] for r in td.raw])
    fig, axs = plt.subplots(3, 1, figsize=(10, 7), sharex=True, gridspec_kw={"height_ratios": [1, 1.5, 0.8]})
    axs[0].plot(t, pitch, color="k", lw=0.8)
    axs[0].set_ylabel("IMU pitch (deg)")
    for k, sid in enumerate(fit.topo_map.state_ids):
        axs[1].plot(t, P["test_post"][:, k], color=colours[sid], label=labels[sid], lw=1.2)
    axs[1].set_ylabel("P(q_t = s | o_1..t)")
    axs[1].legend(fontsize=8, loc="center right")
    est = np.array([fit.mapping.get(int(s), -1) for s in P["test_ids"]])
    axs[2].step(t, P["test_classes"], where="post", color="k", lw=2, label="true slope class")
    axs[2].step(t, est, where="post", color="tab:red", lw=1, label="estimate")
    axs[2].set_yticks(range(len(classes)), classes)
    axs[2].legend(fontsize=8, loc="lower right")
    axs[2].set_xlabel("time (s)")
    axs[0].set_title(
        f"second drive localized on the inertial map: slope accuracy {n['acc_slope_localization']:.3f}",
        fontsize=10,
    )
    files.append(_save(fig, out / "sim_garden_posteriors.png"))
    return files


# ------------------------------------------------------------------------------------------ main
def _seed_list(text: str) -> list[int]:
    """``"0-4"`` or ``"0,1,2"`` -> list of seeds (argparse type)."""
    try:
        if "-" in text and "," not in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            seeds = list(range(lo, hi + 1))
        else:
            seeds = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds: want 'a-b' or 'a,b,c' (integers), got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"--seeds: want non-negative seeds, got {text!r}")
    return seeds


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("sim_thesis_out"))
    ap.add_argument("--only", choices=("indoor", "garden"), default=None)
    ap.add_argument("--sweep", action="store_true", help="also fit the indoor data at other map resolutions")
    ap.add_argument(
        "--seeds",
        type=_seed_list,
        default=None,
        help="run only the indoor experiment, on each of these seeds ('0-4' or '0,1,2'), no figures; "
        "writes DIR/sim_thesis_seeds.json",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        if args.seeds is not None:
            rows = run_indoor_seeds(args.seeds)
            _print_seed_table(rows)
            (args.out / "sim_thesis_seeds.json").write_text(json.dumps(rows, indent=2))
            return 0
        results = _run_all(args)
    except (CoopsimError, OSError) as exc:
        print(f"sim_thesis: {exc}", file=sys.stderr)
        return 2
    (args.out / "sim_thesis.json").write_text(json.dumps(results, indent=2))
    return 0


def _print_seed_table(rows: Sequence[dict[str, Any]]) -> None:
    """Markdown table: per seed, each feature set's forward / way-back accuracy (states)."""
    names = list(INDOOR_FEATURES)
    print(
        "| seed | " + " | ".join(f"{INDOOR_FEATURES[k]}: forward / way back (states)" for k in names) + " |"
    )
    print("|---|" + "---|" * len(names))
    for row in rows:
        cells = [
            f"{f['acc_forward']:.3f} / {f['acc_reverse']:.3f} ({f['n_states']})"
            for f in (row["features"][k] for k in names)
        ]
        print(f"| {row['seed']} | " + " | ".join(cells) + " |")
    for k in names:
        fw = [r["features"][k]["acc_forward"] for r in rows]
        bk = [r["features"][k]["acc_reverse"] for r in rows]
        print(
            f"{k}: forward min {min(fw):.3f} mean {np.mean(fw):.3f}; "
            f"way back min {min(bk):.3f} mean {np.mean(bk):.3f}"
        )


def _run_all(args: argparse.Namespace) -> dict[str, Any]:
    results: dict[str, Any] = {}
    if args.only in (None, "indoor"):
        r = run_indoor(IndoorConfig(seed=args.seed))
        results["indoor"] = r["numbers"]
        n = r["numbers"]
        print(f"indoor_lab: maps from {n['n_map_ticks']} eastbound ticks, localized on the round trip")
        for name, f in n["features"].items():
            c = f["back_entrance_as_lab"]
            confusion = "n/a" if c is None else f"{c:.3f}"
            print(
                f"  {INDOOR_FEATURES[name]} ({name}): {f['n_states']} states, ARI {f['ari']:.3f}, "
                f"NMI {f['nmi']:.3f}; accuracy forward {f['acc_forward']:.3f}, "
                f"reverse {f['acc_reverse']:.3f} (entrance as lab: {confusion}); "
                f"states -> {f['state_place']}"
            )
        plot_indoor(r, args.out)
        if args.sweep:
            results["indoor_resolution"] = resolution_sweep(r)
            for row in results["indoor_resolution"]:
                print(
                    f"  resolution {row['features']} {row['params'] or 'default'}: {row['n_states']} states, "
                    f"ARI {row['ari']:.3f}, forward {row['acc_forward']:.3f}, "
                    f"reverse {row['acc_reverse']:.3f}, "
                    f"{row['seconds']:.1f} s"
                )
        print(
            f"  control free-area map from both directions: {n['both_n_states']} states, "
            f"ARI {n['both_ari']:.3f}, forward {n['both_acc_forward']:.3f}, "
            f"reverse {n['both_acc_reverse']:.3f}"
        )
    if args.only in (None, "garden"):
        r = run_garden(GardenConfig(seed=args.seed))
        results["garden"] = r["numbers"]
        n = r["numbers"]
        print(
            f"garden_ramp: {n['n_states']} states, ARI {n['ari_slope']:.3f} vs slope classes, "
            f"{n['ari_places']:.3f} vs the 6 places; states -> {n['state_class']}"
        )
        print(
            f"  features {n['feature_names']}; slope accuracy: map {n['acc_slope_map']:.3f}, "
            f"localization {n['acc_slope_localization']:.3f}"
        )
        plot_garden(r, args.out)
        print(f"  roll forced in: {n['forced_roll_n_states']} states, ARI {n['forced_roll_ari_slope']:.3f}")
    return results


if __name__ == "__main__":
    sys.exit(main())
