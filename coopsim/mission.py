"""Run a scenario end to end: env + a policy per robot + mapping server + radio + recorder (docs/mission.md).

>>> from coopsim.mission import MissionOptions, run_mission
>>> result = run_mission("scenarios/earthquake.toml", MissionOptions(seed=0, record=Path("run.rrd")))
>>> result.metrics["victims_found"]

The loop, per control tick (DESIGN.md §6, figure 2.3):

1. every robot's :class:`~coopsim.agents.estimation.PoseTracker` (pose EKF, altitude filter) takes the
   tick's observation; fresh camera frames go through victim perception
   (:mod:`coopsim.agents.perception`) and reportable sightings become the robot's detections;
2. each policy gets the observation and a :class:`~coopsim.agents.base.RobotView` and returns an action;
   the topological agent talks to the mapping server through its endpoint;
3. the radio (:class:`Radio`) carries every message between robots and the server over the world's
   links (:class:`~coopsim.world.comms.CommsModel`: range, line of sight, loss, latency, blimp relay);
4. the in-process :class:`~coopsim.server.MappingServer` handles what arrived and refits the map at its
   low rate (or a server in another process does, with ``server=ADDRESS``);
5. the env steps; the recorder logs poses, scans, images, map versions, posteriors, plans and events.

Victims count as found when some robot reported a victim within ``mission.found_radius_m`` (5 m) of its
true position (:func:`coopsim.eval.metrics.score_victims`); reports come from the robots' own cameras,
for every policy alike. A victim is *reached* when a ground robot's true position comes within
``mission.reach_radius_m`` (3 m) of it (:mod:`coopsim.eval.rescue`, the rescue task of appendix A).
Ground truth is read only by the scoring, the stop-when-reached test and the recorder.

The run ends at the time limit; when a robot flips or crashes (the env terminates it: a failure, with
its reason in the report); or, with ``stop_when_reached`` (the default), once a ground robot has
reached every ground-reachable victim and every victim has been found (``metrics["ended"]``).
"""

from __future__ import annotations

import contextlib
import copy
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from coopsim.agents.base import Detection, RobotView, check_policy, make_policy
from coopsim.agents.estimation import PoseTracker
from coopsim.agents.perception import (
    CameraGeometry,
    DetectorConfig,
    SightingTracker,
    find_blobs,
    locate_blobs,
)
from coopsim.errors import CoopsimError
from coopsim.eval.map_measures import EARLY_MAP_S
from coopsim.scenario import Scenario, from_dict, load, override, to_dict

__all__ = ["MissionError", "MissionOptions", "MissionResult", "Radio", "run_mission"]

log = logging.getLogger(__name__)

#: camera mounts in the body frame (robots/*.urdf: camera_joint, down_camera_joint)
CAMERA_OFFSETS = {"camera": (0.12, 0.0, 0.49), "down_camera": (0.1, 0.0, -0.085)}
#: nominal height of the ATRV-Jr base frame above the ground (m)
ATRV_BASE_Z = 0.11
#: antenna height above a robot's base for line-of-sight tests (m)
ANTENNA_Z = {"atrv_jr": 0.8, "blimp": 0.0}
#: wall seconds a ``coopsim serve`` at ``--server ADDRESS`` gets to answer before the run is refused
SERVER_WAIT_S = 8.0


class MissionError(CoopsimError):
    """Bad mission options (unknown team member, server address, ...)."""


@dataclass
class MissionOptions:
    """How to run a mission.

    seed: seed of the run; None = the scenario's ``seed``.
    team: robots to keep (scenario ``name``, agent name like ``atrvjr_0``, or kind); None = all.
    policy: registered policy name (:data:`coopsim.agents.POLICIES`).
    ground_policy: policy of the ground robots (kind ``atrv_jr``); None = ``policy``. So that variants
    compare ground robots behind the same blimp (``policy`` then drives the blimps).
    stop_when_reached: end the run once every ground-reachable victim has been reached by a ground robot
    and every victim found (``ended = "all_reached"``).
    overrides: scenario field-path overrides ``{"mission.time_limit_s": 120.0}``.
    record: write a Rerun recording there. out_dir: write report.json, report.md and plots there.
    server: ``"inproc"`` (in-process server, deterministic) or a Zenoh address of ``coopsim serve``.
    time_limit_s: stop earlier than the scenario's time limit. radio: route messages through the world's
    comms model (False: perfect links). record_every: log poses every n ticks (1: every control tick).
    policy_kwargs: extra keyword arguments of the policy factory
    (e.g. ``config=TopologicalConfig(learn_s=20)``).
    on_tick: called with the running mission after every control tick (measurements of a long run,
    ``coopsim.experiments.long_mission``); it must not change the mission.
    blas_threads: BLAS threads while the mission runs and reports (threadpoolctl; 0 = the library's
    default). Every matrix in a mission is small; OpenBLAS's threads on a busy machine cost more CPU than
    they save (``benchmarks/bench_blas_threads.py``: a typical EM product 22x the CPU of one thread).
    """

    seed: int | None = None
    team: tuple[str, ...] | None = None
    policy: str = "topological"
    overrides: dict[str, Any] = field(default_factory=dict)
    record: Path | None = None
    out_dir: Path | None = None
    server: str = "inproc"
    server_credentials: str | Path | None = None
    """with ``server`` = an address: credentials file of the robots (coopsim.server.auth)"""
    progress: bool = False
    time_limit_s: float | None = None
    radio: bool = True
    record_every: int = 1
    server_config: Any = None
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    ground_policy: str | None = None
    ground_policy_kwargs: dict[str, Any] | None = None
    """keyword arguments of the ground policy's factory; None = ``policy_kwargs`` when the ground robots
    run ``policy``, else none"""
    stop_when_reached: bool = True
    on_tick: Callable[[Any], None] | None = None
    blas_threads: int = 1

    def policy_for(self, kind: str) -> tuple[str, dict[str, Any]]:
        """(policy name, factory keyword arguments) of a robot of ``kind``."""
        if kind != "atrv_jr" or self.ground_policy is None:
            return self.policy, self.policy_kwargs
        if self.ground_policy_kwargs is not None:
            return self.ground_policy, self.ground_policy_kwargs
        return self.ground_policy, (self.policy_kwargs if self.ground_policy == self.policy else {})


@dataclass
class MissionResult:
    metrics: dict[str, float | int | str]
    report_path: Path | None = None
    record_path: Path | None = None
    reports: list[tuple[float, float, float, str]] = field(default_factory=list)
    trajectories: dict[str, np.ndarray] = field(default_factory=dict)
    map_path: Path | None = None
    """the final shared map, ``<out_dir>/map.topomap`` (a warm start's ``mission.map_file``)"""
    report_cpu_s: float = 0.0
    """CPU time (this thread) of the end-of-run work: the metrics, the report with its plots, the map"""
    map_update_cpu: list[tuple[float, float]] = field(default_factory=list)
    """(sim time, CPU time of this thread) of every in-process server pump that published a map"""
    close_cpu_s: float = 0.0
    """process CPU time of closing the run: the recording's flush and deterministic re-encoding
    (:mod:`coopsim.record_canon`), the world"""


# ------------------------------------------------------------------------------------------- radio


class Radio:
    """Carries robot↔server messages over the world's :class:`~coopsim.world.comms.CommsModel`.

    Each robot gets an endpoint (:meth:`endpoint`) wrapping its real transport endpoint. Uplink: a
    message sent by a robot is transmitted robot → base (or robot → blimp → base) at the current sim
    time, and handed to the real endpoint when it arrives. Downlink: everything the server sent to the
    robot (its real endpoint received it) is transmitted base → robot and handed over on arrival. A lost
    message is gone: the protocol's acks and resends recover. Map queries need a route at that moment.
    With ``comms=None`` links are perfect (no loss, no latency)."""

    def __init__(self, comms: Any | None) -> None:
        self.comms = comms
        self.inner: dict[str, Any] = {}
        self.inbox: dict[str, list[bytes]] = {}
        self.t = 0.0
        self.positions: dict[str, np.ndarray] = {}
        self.uplink_delivered = 0
        self.arrivals: list[float] = []  # wall times of uplink deliveries since the last map update

    def endpoint(self, robot: str, inner: Any) -> _RadioEndpoint:
        self.inner[robot] = inner
        self.inbox[robot] = []
        return _RadioEndpoint(self, robot)

    def set_state(self, t: float, positions: Mapping[str, np.ndarray]) -> None:
        self.t = float(t)
        self.positions = dict(positions)

    def send_up(self, robot: str, data: bytes) -> None:
        if self.comms is None:
            self._arrive_up(robot, data)
        elif robot in self.positions:
            self.comms.send(robot, "base", data, self.t, self.positions)

    def _arrive_up(self, robot: str, data: bytes) -> None:
        self.uplink_delivered += 1
        self.arrivals.append(time.perf_counter())
        self.inner[robot].send(data)

    def pump(self) -> None:
        """Deliver what is due, then put the server's new messages on the air."""
        if self.comms is not None:
            for d in self.comms.deliver_messages(self.t):
                if d.dst == "base":
                    if d.src in self.inner:
                        self._arrive_up(d.src, d.payload)
                elif d.dst in self.inbox:
                    self.inbox[d.dst].append(d.payload)
        for robot, ep in self.inner.items():
            for data in ep.receive(0.0):
                if self.comms is None:
                    self.inbox[robot].append(data)
                elif robot in self.positions:
                    self.comms.send("base", robot, data, self.t, self.positions)

    def route_up(self, robot: str) -> bool:
        if self.comms is None:
            return True
        return robot in self.positions and self.comms.route(robot, "base", self.positions) is not None


class _RadioEndpoint:
    """A robot's ClientEndpoint through the :class:`Radio`."""

    def __init__(self, radio: Radio, robot: str) -> None:
        self.radio, self.robot_id = radio, robot

    def send(self, data: bytes) -> None:
        self.radio.send_up(self.robot_id, bytes(data))

    def receive(self, timeout: float = 0.0) -> list[bytes]:
        box = self.radio.inbox[self.robot_id]
        out = list(box)
        box.clear()
        return out

    def query(self, data: bytes, timeout: float = 1.0) -> bytes | None:
        if not self.radio.route_up(self.robot_id):
            return None
        return self.radio.inner[self.robot_id].query(data, timeout)

    def close(self) -> None:
        self.radio.inner[self.robot_id].close()


# ------------------------------------------------------------------------------------------ set-up


def _select_team(sc: Scenario, team: tuple[str, ...] | None) -> Scenario:
    if not team:
        return sc
    from coopsim.env import _agent_names

    names = _agent_names(sc)
    keep = []
    for k, (r, agent) in enumerate(zip(sc.robots, names, strict=True)):
        if any(m in (r.name, agent, r.kind) for m in team):
            keep.append(k)
    known = {r.name for r in sc.robots} | set(names) | {r.kind for r in sc.robots}
    unknown = [m for m in team if m not in known]
    if unknown or not keep:
        raise MissionError(
            f"--team: unknown robot(s) {unknown or list(team)}; "
            f"the scenario has {sorted(x for x in known if x)}"
        )
    d = to_dict(sc)
    d["robots"] = [d["robots"][k] for k in keep]
    return from_dict(d)


def _camera_geometry(key: str, settings: Any) -> CameraGeometry:
    kind = "down" if key == "down_camera" else "forward"
    pan = math.radians(getattr(settings, "pan_deg", 0.0)) if kind == "forward" else 0.0
    tilt = math.radians(getattr(settings, "tilt_deg", 0.0)) if kind == "forward" else 0.0
    return CameraGeometry(
        int(settings.width),
        int(settings.height),
        math.radians(float(settings.fov_deg)),
        kind,
        CAMERA_OFFSETS[key],
        pan,
        tilt,
    )


@dataclass
class _Robot:
    """Robot-side runtime that every policy shares: pose tracking, perception, detections."""

    name: str
    kind: str
    tracker: PoseTracker
    cameras: dict[str, CameraGeometry]
    sightings: SightingTracker
    policy: Any
    rng: np.random.Generator
    detections: list[Detection] = field(default_factory=list)
    alive: bool = True


def _line_of_sight(world: Any) -> Any:
    import pybullet as p

    robots = {r.body_id for r in world.robots.values()}
    victims = set(world.victim_bodies.values())
    cid = world.client

    def los(a: np.ndarray, b: np.ndarray) -> bool:
        hit = p.rayTest(list(map(float, a)), list(map(float, b)), physicsClientId=cid)[0]
        return hit[0] < 0 or hit[0] in robots or hit[0] in victims

    return los


def _touching(world: Any, name: str) -> str:
    """What robot ``name`` is in contact with now (other robots by name, else "scenery"), for the
    event of a flip or crash."""
    import pybullet as p

    robots = {r.body_id: a for a, r in world.robots.items()}
    me = world.robots[name].body_id
    hits = {c[2] for c in p.getContactPoints(bodyA=me, physicsClientId=world.client)} - {me}
    names = sorted({robots.get(b, "scenery") for b in hits})
    return ", ".join(names) if names else "nothing"


def _static_shapes(world: Any) -> list[dict]:
    """The world's static primitives (``world.static_geometry``) as :meth:`Recorder.log_static_world`
    takes them."""
    out = []
    for s in world.static_geometry:
        half = [0.5 * s.size[0], 0.5 * s.size[1], 0.5 * s.size[2]]
        if s.shape == "cylinder":
            half = [s.size[0], s.size[1], 0.5 * s.size[2]]
        elif s.shape == "sphere":
            half = list(s.size)
        d = {
            "shape": s.shape,
            "center": list(s.position),
            "half_size": half,
            "quaternion": list(s.orientation),
            "color": s.color[:3],
            "role": s.role,
        }
        if s.shape == "mesh":
            if s.vertices is None or s.indices is None:
                d["shape"] = "box"
            else:
                d["vertices"], d["indices"] = s.vertices, s.indices
        out.append(d)
    return out


def _check_outputs(opts: MissionOptions) -> None:
    """``out_dir`` and ``record`` must be writable before the mission runs (not after it)."""

    def probe(folder: Path, label: str) -> None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            p = folder / f".coopsim-probe-{id(opts)}"
            p.write_bytes(b"")
            p.unlink()
        except OSError as exc:
            raise MissionError(f"{label} {exc.strerror or exc}") from None

    if opts.out_dir is not None:
        probe(Path(opts.out_dir), f"--out {opts.out_dir}: cannot write the report there:")
    if opts.record is not None:
        rec = Path(opts.record)
        if rec.is_dir():
            raise MissionError(f"--record {rec}: cannot write the recording: is a directory")
        probe(rec.parent, f"--record {rec}: cannot write the recording:")


def _warm_start_map(sc: Scenario, server: str) -> Any:
    """The map of a warm start (``mission.start = "warm"``, thesis 5.5), or None for a cold start.

    The in-process server starts from it; with a ``coopsim serve`` server (``server`` = an address) the
    server's own map (its ``--map`` or database) is used and this file only gives the robots the
    feature models the map was built with."""
    from coopsim.agents.topological import global_feature_names
    from coopsim.topo.map import MapFileError, TopologicalMap

    if sc.mission.start != "warm":
        return None
    if sc.map_path is None:
        raise MissionError('mission.map_file: a warm start (mission.start = "warm") needs a map file')
    try:
        m = TopologicalMap.load(sc.map_path)
    except MapFileError as exc:
        raise MissionError(f"mission.map_file: {exc}") from None
    known = set(global_feature_names(sc))
    foreign = [n for n in m.feature_names if n not in known]
    if foreign:
        raise MissionError(
            f"mission.map_file {sc.map_path}: feature dims {foreign[:5]} are not produced by the "
            "scenario's robots (a map of another team or scenario?)"
        )
    if server != "inproc":
        log.info(
            "warm start: the robots extract features as %s was built; the map itself is the one of the "
            "coopsim serve at %s (start it with --map %s)",
            sc.map_path,
            server,
            sc.map_path,
        )
    else:
        log.info("warm start from %s: %d states", sc.map_path, m.n_states)
    return m


# -------------------------------------------------------------------------------------------- run


def run_mission(scenario: str | Path | Scenario, options: MissionOptions | None = None) -> MissionResult:
    """Run one mission to its end (time limit, or every robot done) and return its metrics."""

    opts = options if options is not None else MissionOptions()
    sc = scenario if isinstance(scenario, Scenario) else load(scenario)
    if opts.overrides:
        sc = override(sc, opts.overrides)
    sc = _select_team(sc, opts.team)
    if opts.seed is None:
        opts = replace(opts, seed=sc.seed)
    check_policy(opts.policy)  # before the world is built
    if opts.ground_policy is not None:
        check_policy(opts.ground_policy)
    _check_outputs(opts)
    if opts.server != "inproc":  # a malformed address is refused before the world is built
        from coopsim.server.zenoh_transport import parse_address

        try:
            parse_address(opts.server)
        except CoopsimError as exc:
            raise MissionError(f"--server {opts.server}: {exc}") from None
    if opts.blas_threads < 0:
        raise MissionError(f"blas_threads must be >= 0, got {opts.blas_threads}")
    from coopsim.server.server import _blas_limit

    with _blas_limit(opts.blas_threads):
        return _run_mission(sc, opts)


def _run_mission(sc: Scenario, opts: MissionOptions) -> MissionResult:
    from coopsim.mission_report import collect_metrics, write_report

    limit = float(sc.mission.time_limit_s)
    if opts.time_limit_s is not None:
        if not opts.time_limit_s > 0:
            raise MissionError(f"time limit must be > 0 s, got {opts.time_limit_s}")
        if opts.time_limit_s > limit:
            log.info(
                "time limit %.0f s capped at the scenario's mission.time_limit_s = %.0f s",
                opts.time_limit_s,
                limit,
            )
        limit = min(limit, float(opts.time_limit_s))
        sc = override(sc, {"mission.time_limit_s": limit})
    run = _Mission(sc, opts)
    t0 = time.perf_counter()
    try:
        run.loop()
    except KeyboardInterrupt:  # Ctrl-C: write the partial report (``"interrupted": true``), then re-raise
        if opts.out_dir is None:
            raise
        run.interrupted, run.wall_s = True, time.perf_counter() - t0
        run.ended = "interrupted"
        log.warning("interrupted at t = %.1f s; writing the partial report to %s", run.t, opts.out_dir)
    finally:
        p0 = time.process_time()
        run.close()
        close_cpu = time.process_time() - p0
    c0 = time.thread_time()
    metrics = collect_metrics(run)
    report_path = map_path = None
    if opts.out_dir is not None:
        report_path = write_report(run, metrics, Path(opts.out_dir))
        map_path = _export_map(run, Path(opts.out_dir))
    report_cpu = time.thread_time() - c0
    if run.interrupted:
        raise KeyboardInterrupt
    return MissionResult(
        metrics,
        report_path,
        opts.record,
        reports=run.reports,
        trajectories={a: np.asarray(v) for a, v in run.truth_xy.items()},
        map_path=map_path,
        report_cpu_s=report_cpu,
        map_update_cpu=list(run.map_update_cpu),
        close_cpu_s=close_cpu,
    )


def _export_map(run: _Mission, out_dir: Path) -> Path | None:
    """Write the final shared map to ``out_dir/map.topomap`` with every robot's feature model in its
    ``metadata["feature_models"]`` (docs/map-format.md), so that a warm start extracts features the way
    the map was built. None when there is no map yet."""
    m = run._current_map()
    if m is None or m.n_states == 0:
        log.info("no map to export (the server has no states yet)")
        return None
    m = m.copy()
    old = run.initial_map.metadata.get("feature_models", {}) if run.initial_map is not None else {}
    models = dict(old) if isinstance(old, dict) else {}
    for a, r in run.robots.items():
        fm = getattr(r.policy, "model", None)
        if fm is not None and hasattr(fm, "to_dict"):
            models[a] = {"kind": r.kind, "model": fm.to_dict()}
    if models:
        m.metadata["feature_models"] = models
    path = out_dir / "map.topomap"
    m.save(path)
    return path


class Rows:
    """Append-only rows of numbers in a doubling numpy buffer, for what a mission keeps per tick: 8 bytes
    a value, where a list of float tuples costs about 100 bytes a row (a 2-hour mission has 57 600 ticks
    a robot). ``np.asarray(rows)`` is the (n, width) array (1-D for ``width=None``); ``rows[-1]`` a
    row as a tuple (a scalar for 1-D); iteration, ``len`` and truth as for a list."""

    def __init__(self, width: int | None = None, dtype: Any = float) -> None:
        self._a = np.empty((256,) if width is None else (256, width), dtype=dtype)
        self._n = 0

    def append(self, row: Any) -> None:
        if self._n == len(self._a):
            self._a = np.concatenate([self._a, np.empty_like(self._a)])
        self._a[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        a = self._a[: self._n]
        return a.astype(dtype) if dtype is not None and np.dtype(dtype) != a.dtype else a.copy()

    def __getitem__(self, k: Any) -> Any:
        v = self._a[: self._n][k]
        if isinstance(k, (int, np.integer)):
            return tuple(v.tolist()) if self._a.ndim == 2 else v.item()
        return v

    def __iter__(self) -> Any:
        return iter(self[k] for k in range(self._n))


class _Mission:
    """State of one running mission (the loop, and what the report needs afterwards)."""

    def __init__(self, sc: Scenario, opts: MissionOptions) -> None:
        from coopsim.env import parallel_env
        from coopsim.world.comms import CommsConfig, CommsModel

        self.sc, self.opts = sc, opts
        self.env = parallel_env(sc, seed=opts.seed)
        self.obs, self.infos = self.env.reset(seed=opts.seed)
        self.world = self.env.world
        self.names = list(self.env.possible_agents)
        self.kinds = {a: r.kind for a, r in zip(self.names, sc.robots, strict=True)}
        self.dt = float(self.world.dt_control)
        ss = np.random.SeedSequence(opts.seed)
        comms_seed, policy_seed = ss.spawn(2)
        comms = None
        if opts.radio and sc.comms is not None:
            comms = CommsModel(
                CommsConfig.from_scenario(sc.comms),
                np.random.default_rng(comms_seed),
                los=_line_of_sight(self.world),
                kinds={a: ("air" if k == "blimp" else "ground") for a, k in self.kinds.items()},
            )
        self.radio = Radio(comms)
        self.server = None
        self.server_endpoint = None
        self.initial_map = _warm_start_map(sc, opts.server)
        self._setup_server()
        prngs = [np.random.default_rng(s) for s in policy_seed.spawn(len(self.names))]
        self.robots: dict[str, _Robot] = {}
        for a, rcfg, rng in zip(self.names, sc.robots, prngs, strict=True):
            st = rcfg.start
            z0 = float(st.z or 0.0)
            tracker = PoseTracker(
                rcfg.kind, rcfg.sensors, (st.x, st.y, math.radians(st.yaw_deg), z0), self.dt
            )
            cams = {}
            for key in ("camera", "down_camera"):
                s = getattr(rcfg.sensors, key, None)
                if s is not None and s.enabled:
                    cams[key] = _camera_geometry(key, s)
            endpoint = self.radio.endpoint(a, self._client_endpoint(a))
            pname, pkwargs = opts.policy_for(rcfg.kind)
            policy = make_policy(
                pname,
                robot=a,
                kind=rcfg.kind,
                scenario=sc,
                endpoint=endpoint,
                initial_map=self.initial_map,
                **pkwargs,
            )
            self.robots[a] = _Robot(a, rcfg.kind, tracker, cams, SightingTracker(), policy, rng)
        if self.hub is None and self.robots:
            self._check_server()
        self.recording = None
        if opts.record is not None:
            from coopsim.mission_record import MissionRecording

            self.recording = MissionRecording(opts.record, self, _static_shapes(self.world))
        # what the metrics and the report need
        self.reports: list[tuple[float, float, float, str]] = []  # (t, x, y, robot)
        # per tick (numpy-backed :class:`Rows`: a long mission keeps 57 600 ticks a robot in 2 hours)
        self.truth_xy: dict[str, Rows] = {a: Rows(2) for a in self.names}
        self.est_xy: dict[str, Rows] = {a: Rows(2) for a in self.names}
        self.truth_t = Rows()
        #: (t, most probable state id, true x, true y) at each localization step
        self.localization: dict[str, Rows] = {a: Rows(4) for a in self.names}
        self.gps_fixes: dict[str, Rows] = {a: Rows(dtype=np.int64) for a in self.names}  # fused fixes so far
        self.n_states_t: list[tuple[float, int]] = []
        self.map_latencies: list[float] = []
        #: (t, CPU s of this thread) of each server pump that published a map (one per map period)
        self.map_update_cpu: list[tuple[float, float]] = []
        self.collisions = 0
        self.t = 0.0
        self.steps = 0
        self.wall_s = 0.0
        self.interrupted = False
        self.ended = "time_limit"
        self.failure_reason: str | None = None
        self.flips = 0
        #: the server's map when the mission passed ``map_measures.EARLY_MAP_S`` (the "places kept"
        #: measure compares it with the final map), and that time
        self.early_map: Any = None
        self.early_map_t: float | None = None
        self.rescue, self.rescue_grid = self._setup_rescue()
        self._last_map_version = -1
        self._events: list[tuple[float, str, str]] = []
        #: the allocation trace (see _trace_goals)
        self.goal_trace: list[tuple[float, str, int | None, float, float]] = []
        self.goal_conflict_ticks = 0
        self._goal_now: dict[str, tuple[int | None, float, float] | None] = {}

    # -- the rescue task ------------------------------------------------------------------------
    def _setup_rescue(self) -> tuple[Any, Any]:
        """(tracker, grid) of the victims a ground robot can reach (ground truth, for scoring and the
        stop-when-reached test only); (None, None) without victims or ground robots."""
        from coopsim.eval.rescue import RescueGrid, RescueTracker

        starts = [
            self.infos[a]["ground_truth"]["position"][:2]
            for a in self.names
            if self.kinds[a] == "atrv_jr" and a in self.infos
        ]
        if not self.sc.victims or not starts:
            return None, None
        grid = RescueGrid(self.sc)
        reachable = grid.reachable(starts)
        log.info(
            "%d of %d victims reachable on the ground (reach radius %.1f m)",
            int(reachable.sum()),
            len(reachable),
            grid.radius,
        )
        return RescueTracker(grid.victims, grid.radius, reachable), grid

    def _check_reached(self) -> None:
        if self.rescue is None:
            return
        pos = {a: xy[-1] for a, xy in self.truth_xy.items() if self.kinds[a] == "atrv_jr" and xy}
        for k in self.rescue.update(self.t, pos):
            v = self.sc.victims[k]
            self._event(
                "victim_reached",
                f"{self.rescue.reached_by[k]} reached victim {v.name} at "
                f"({v.position[0]:.1f}, {v.position[1]:.1f})"
                + ("" if self.rescue.reachable[k] else " (not ground-reachable on the grid)"),
            )

    def _done(self) -> bool:
        """stop_when_reached: every ground-reachable victim reached and every victim found."""
        return (
            self.opts.stop_when_reached
            and self.rescue is not None
            and self.rescue.all_reached()
            and self._n_found() == len(self.sc.victims)
        )

    # -- server ---------------------------------------------------------------------------------
    def _setup_server(self) -> None:
        from coopsim.agents.topological import global_feature_names

        if self.opts.server == "inproc":
            from coopsim.server import InProcessHub, MappingServer, ServerConfig
            from coopsim.server.allocation import AllocationConfig

            self.hub = InProcessHub()
            cfg = self.opts.server_config
            if cfg is None or isinstance(cfg, Mapping):  # the mission's defaults, with a dict's changes
                changes = dict(cfg or {})
                try:
                    cfg = ServerConfig(
                        **{
                            "map_period_s": 10.0,
                            "synchronous": "NORMAL",
                            "random_state": self.opts.seed,
                            "allocation": AllocationConfig()
                            if self.sc.mission.allocation == "hungarian"
                            else None,
                            **changes,
                        }
                    )
                except (TypeError, ValueError, CoopsimError) as exc:
                    raise MissionError(f"server_config {changes}: {exc}") from None
            self.server = MappingServer(
                global_feature_names(self.sc), cfg, db_path=":memory:", initial_map=self.initial_map
            )
            self.server_endpoint = self.hub.server_endpoint()
            self.server_endpoint.set_query_handler(self.server.answer_query)
        else:
            try:
                from coopsim.server import connect  # noqa: F401
            except ImportError as exc:  # pragma: no cover - depends on the server package
                raise MissionError(
                    f"--server {self.opts.server}: no network transport available ({exc})"
                ) from exc
            self.hub = None

    def _check_server(self) -> None:
        """``--server ADDRESS``: a ``coopsim serve`` must answer a map query within
        :data:`SERVER_WAIT_S` of wall time (a typo in the port would otherwise give a run with no map)."""
        from coopsim.server import messages

        robot, ep = next(iter(self.radio.inner.items()))
        wait = getattr(ep, "wait_for_server", None)
        up = wait(SERVER_WAIT_S) if wait is not None else True
        if not up or ep.query(messages.encode(messages.MapRequest(robot)), SERVER_WAIT_S) is None:
            for other in self.radio.inner.values():
                other.close()
            self.env.close()
            raise MissionError(
                f"--server {self.opts.server}: no coopsim serve answering at {self.opts.server} "
                f"(waited {SERVER_WAIT_S:.0f} s)"
            )

    def _client_endpoint(self, robot: str) -> Any:
        if self.hub is not None:
            return self.hub.client_endpoint(robot)
        from coopsim.server import connect

        try:
            creds = None
            if self.opts.server_credentials is not None:
                from coopsim.server.auth import load_credentials

                creds = load_credentials(self.opts.server_credentials)
            return connect(self.opts.server, robot, credentials=creds)
        except CoopsimError:
            raise
        except Exception as exc:  # noqa: BLE001 - zenoh errors carry no common type
            raise MissionError(f"--server {self.opts.server}: cannot connect ({exc})") from exc

    # -- one tick -------------------------------------------------------------------------------
    def _perceive(self, r: _Robot, obs: Mapping[str, Any]) -> None:
        for key, cam in r.cameras.items():
            d = obs.get(key)
            if not d or not bool(np.asarray(d.get("fresh", 1))):
                continue
            blobs = find_blobs(d["image"], self.opts.detector)
            if not blobs:
                continue
            roll, pitch = float(r.tracker.rpy[0]), float(r.tracker.rpy[1])
            body_z = r.tracker.z if r.kind == "blimp" else ATRV_BASE_Z
            for xy in locate_blobs(
                blobs, cam, r.tracker.pose, body_z, roll, pitch, self.opts.detector.max_range_m
            ):
                tr = r.sightings.add(self.t, xy)
                if tr is not None:
                    det = Detection(self.t, (float(tr.position[0]), float(tr.position[1])), 1.0, key)
                    r.detections.append(det)
                    self.reports.append((self.t, det.position[0], det.position[1], r.name))
                    if self.recording is not None:  # the detection's frame, full resolution
                        self.recording.keyframe(self, r.name, key, np.asarray(d["image"]), det.position)
                    self._event(
                        "victim_reported",
                        f"{r.name} reports a victim at ({det.position[0]:.1f}, "
                        f"{det.position[1]:.1f}) from its {key}",
                    )

    def _event(self, kind: str, text: str) -> None:
        """An event of the report (``kind``, text) and of the recording (a ``failure`` at level WARN)."""
        self._events.append((self.t, kind, text))
        if self.recording is not None:
            self.recording.event(self, kind, text)

    def _positions(self) -> dict[str, np.ndarray]:
        out = {}
        for a in self.env.agents:
            g = self.infos[a]["ground_truth"]["position"]
            out[a] = np.array([g[0], g[1], g[2] + ANTENNA_Z[self.kinds[a]]])
        return out

    def loop(self) -> None:
        limit = float(self.sc.mission.time_limit_s)
        n_steps = int(round(limit / self.dt))
        bar = None
        if self.opts.progress:  # disable=None: no bar when stderr is not a terminal
            from tqdm import tqdm
            from tqdm.contrib.logging import logging_redirect_tqdm

            bar = tqdm(total=n_steps, unit="tick", desc=f"{self.sc.name} seed {self.opts.seed}", disable=None)
        t0 = time.perf_counter()
        for a, r in self.robots.items():
            r.tracker.update(self.obs[a])
            r.policy.reset(self._view(r), r.rng)
        ground = self.opts.policy_for("atrv_jr")[0]
        self._event(
            "mission",
            f"start: {len(self.names)} robots, policy {self.opts.policy}"
            + (f", ground policy {ground}" if ground != self.opts.policy else ""),
        )
        with (
            logging_redirect_tqdm() if bar is not None else contextlib.nullcontext()
        ):  # log lines above the bar
            while self.env.agents and self.steps < n_steps:
                self._tick()
                if self.opts.on_tick is not None:
                    self.opts.on_tick(self)
                if bar is not None:
                    bar.update(1)
                    if self.steps % 40 == 0:
                        bar.set_postfix(found=self._n_found(), states=self._n_states())
                if self.failure_reason is not None:
                    break
                if self._done():
                    self.ended = "all_reached"
                    break
        self.wall_s = time.perf_counter() - t0
        if bar is not None:
            bar.close()
        reached = (
            f", {sum(self.rescue.reachable[k] for k in self.rescue.reached_t)}/{self.rescue.n_reachable} "
            "reachable victims reached"
            if self.rescue is not None
            else ""
        )
        found = self._n_found()
        self._event("mission", f"end at t={self.t:.1f}s ({self.ended}): {found} victims found{reached}")

    def _n_found(self) -> int:
        from coopsim.eval.metrics import score_victims

        if not self.reports:
            return 0
        v = np.array([x.position for x in self.sc.victims], dtype=float)
        return score_victims([r[:3] for r in self.reports], v, self.sc.mission.found_radius_m).n_found

    def _n_states(self) -> int:
        return self.n_states_t[-1][1] if self.n_states_t else 0

    def _view(self, r: _Robot) -> RobotView:
        truth = self.infos.get(r.name) if r.policy.uses_ground_truth else None
        mates = {a: o.tracker.pose for a, o in self.robots.items() if a != r.name and o.alive}
        return RobotView(
            r.name,
            r.kind,
            self.t,
            r.tracker.pose,
            self.sc,
            truth,
            r.detections,
            r.tracker.z,
            r.tracker.vz,
            mates,
        )

    def _tick(self) -> None:
        positions = self._positions()
        self.radio.set_state(self.t, positions)
        actions = {}
        for a in self.env.agents:
            r = self.robots[a]
            self._perceive(r, self.obs[a])
            act = np.asarray(r.policy.act(self.obs[a], self._view(r)), dtype=np.float32)
            actions[a] = act
        self.radio.pump()
        if self.server is not None:
            self._pump_server()
        self.radio.pump()
        if self.recording is not None:
            self.recording.tick(self)
        obs, _, term, trunc, infos = self.env.step(actions)
        self.steps += 1
        self.t = float(self.world.time)
        for a in list(obs):
            self.obs[a], self.infos[a] = obs[a], infos[a]
            self.collisions += int(self.world.contacts(a) > 0)
            if term.get(a):
                self.robots[a].alive = False
                self.flips += 1
                what = "flipped" if self.kinds[a] == "atrv_jr" else "crashed"
                self._event("mission", f"{a} terminated")
                self._event("mission", f"{a} was touching {_touching(self.world, a)} when terminated")
                if self.failure_reason is None:
                    self.failure_reason = f"{a} {what} at {self.t:.1f} s"
                    self.ended = "flip" if self.kinds[a] == "atrv_jr" else "crash"
                    self._event("failure", f"mission failed: {self.failure_reason}")
        for a in self.env.agents:
            self.robots[a].tracker.update(self.obs[a])
        self._collect()
        self._check_reached()
        self._trace_goals()

    def _pump_server(self) -> None:
        assert self.server is not None and self.server_endpoint is not None
        before = self.server.map_version
        c0 = time.thread_time()
        self.server.pump(self.server_endpoint)
        cpu = time.thread_time() - c0
        if self.early_map is None and self.t >= EARLY_MAP_S and self.server.map is not None:
            self.early_map, self.early_map_t = copy.deepcopy(self.server.map), self.t
        if self.server.map_version != before:
            self.map_update_cpu.append((self.t, cpu))
            now = time.perf_counter()
            self.map_latencies += [now - a for a in self.radio.arrivals]
            self.radio.arrivals = []

    # -- bookkeeping ----------------------------------------------------------------------------
    def _trace_goals(self) -> None:
        """The ground robots' victim goals this tick (the allocation trace, docs/mission.md): a row
        ``(t, robot, victim id or None, x, y)`` in :attr:`goal_trace` whenever a robot's goal changes,
        and :attr:`goal_conflict_ticks` += 1 on a tick where two ground robots drive to goals within
        ``mission.found_radius_m`` of each other (one victim chased twice)."""
        goals = []
        for a, r in self.robots.items():
            if r.kind != "atrv_jr" or not r.alive:
                continue
            g = getattr(getattr(r.policy, "role", None), "goal", None)
            cur = None if g is None or g.explore else (g.victim_id, float(g.xy[0]), float(g.xy[1]))
            if self._goal_now.get(a) != cur:
                self._goal_now[a] = cur
                self.goal_trace.append((self.t, a, *(cur if cur is not None else (None, math.nan, math.nan))))
            if cur is not None:
                goals.append(cur)
        rad = float(self.sc.mission.found_radius_m)
        clash = any(
            math.hypot(p[1] - q[1], p[2] - q[2]) <= rad or (p[0] is not None and p[0] == q[0])
            for i, p in enumerate(goals)
            for q in goals[i + 1 :]
        )
        self.goal_conflict_ticks += int(clash)

    def _collect(self) -> None:
        self.truth_t.append(self.t)
        for a in self.names:
            if a in self.infos:
                g = self.infos[a]["ground_truth"]["position"]
                self.truth_xy[a].append((float(g[0]), float(g[1])))
                p = self.robots[a].tracker.pose
                self.est_xy[a].append((float(p[0]), float(p[1])))
                self.gps_fixes[a].append(int(self.robots[a].tracker.n_gps))
        for a, r in self.robots.items():
            pol = r.policy
            err = getattr(getattr(pol, "client", None), "last_error", None)
            if err is not None and err.code == "unknown_feature":
                raise MissionError(
                    f"--server {self.opts.server}: the server refused {a}'s feature dims ({err.detail}); "
                    f"start it with `coopsim serve --scenario {self.sc.name}` (or the scenario file)"
                )
            est = getattr(pol, "estimate", None)
            if est is not None and getattr(pol, "_tick", 0) % getattr(pol.config, "obs_every", 1) == 0:
                g = self.infos[a]["ground_truth"]["position"]
                self.localization[a].append((self.t, int(est.state_id), float(g[0]), float(g[1])))
            for ev in getattr(pol, "events", [])[:]:
                self._event(ev[1], ev[2])
            if getattr(pol, "events", None):
                pol.events.clear()
        m = self._current_map()
        if m is not None and self._last_map_version != self._map_version():
            self._last_map_version = self._map_version()
            self.n_states_t.append((self.t, m.n_states))
            self._event("map_updated", f"map v{self._last_map_version}: {m.n_states} states")
            if self.recording is not None:
                self.recording.map(self, m, self._last_map_version)

    def _map_version(self) -> int:
        if self.server is not None:
            return self.server.map_version
        versions = [getattr(r.policy, "map_version", -1) for r in self.robots.values()]
        return max(versions) if versions else -1

    def _current_map(self) -> Any:
        if self.server is not None:
            return self.server.map
        best = None
        for r in self.robots.values():
            m = getattr(r.policy, "map", None)
            if m is not None and (best is None or r.policy.map_version > best[0]):
                best = (r.policy.map_version, m)
        return None if best is None else best[1]

    def close(self) -> None:
        if self.recording is not None:
            self.recording.close()
        self.env.close()

    # -- for the report -------------------------------------------------------------------------
    def events(self) -> list[tuple[float, str, str]]:
        return list(self._events)
