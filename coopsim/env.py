"""PettingZoo environment of a coopsim scenario (see docs/env.md).

>>> from coopsim.env import parallel_env
>>> env = parallel_env("earthquake", seed=3)
>>> obs, infos = env.reset()
>>> actions = {a: env.action_space(a).sample() for a in env.agents}
>>> obs, rewards, terminations, truncations, infos = env.step(actions)

One ``step`` is one control tick (``mission.control_hz``, default 8 Hz; ``physics_hz / control_hz`` physics
sub-steps). The env is a plain multi-agent world: it knows nothing about topological maps. Ground truth
(poses, victims seen) goes to ``infos`` only, never to observations.
"""

from __future__ import annotations

import logging
import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
from gymnasium import logger as gym_logger
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from coopsim.errors import CoopsimError
from coopsim.scenario import Reward, Scenario, from_dict, load, to_dict
from coopsim.world import sensors as S
from coopsim.world.atrv import clip_action
from coopsim.world.specs import ACTION_SPECS, AGENT_DESCRIPTORS, ATRV_JR, atrv_sonar_ring

log = logging.getLogger(__name__)

__all__ = ["CoopsimEnv", "EnvConfig", "EnvError", "env", "parallel_env", "raw_env"]


class EnvError(CoopsimError, ValueError):
    """A bad argument to the env (the CLI reports it as exit 2 without a traceback)."""


def _check_seed(seed: Any) -> int:
    """``seed`` as an int in [0, 2**63), the range of scenario seeds; EnvError otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) < 2**63:
        raise EnvError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


@dataclass
class EnvConfig:
    """Env settings that are not part of the scenario (detection, terminations, rendering); the reward
    weights are the scenario's ``[reward]`` (override with ``reward=``)."""

    detect_range_ground: float = 8.0
    """a victim counts as seen by the ATRV-Jr within this range (m) and line of sight (not covered)"""
    detect_range_air: float = 30.0
    """... by the blimp within this range (m) and line of sight (covered victims too)"""
    flip_angle_deg: float = 70.0
    """the ATRV-Jr terminates when its z axis tilts more than this from vertical"""
    crash_speed: float = 1.0
    """the blimp terminates when it touches the ground or a structure faster than this (m/s)"""
    render_width: int = 256
    """overview image width (px); the height follows the site's aspect ratio"""

    def __post_init__(self) -> None:
        if isinstance(self.render_width, bool) or not isinstance(self.render_width, int | np.integer):
            raise EnvError(f"render_width must be an integer, got {self.render_width!r}")
        if self.render_width < 1:
            raise EnvError(f"render_width must be >= 1 px, got {self.render_width}")


_NP_RANDOM_KEY = 2**31 - 1
"""spawn key of ``np_random``'s stream under the episode seed (the world's streams use small keys)"""
_GPS_MARGIN_SIGMAS = 12.0
"""GPS positions are clipped to the site plus this many noise σ (the noise reaches 3σ near blockers)"""
_ALT_RANGE = (-20.0, 250.0)
"""altitude range (m) of GPS z and the barometer: below the lowest terrain, above any blimp flight"""
_ODO_DIAGONALS = 2.0
"""odometry x, y (from the start pose) are clipped to ± this many site diagonals (drift included)"""
_SPEED_FACTOR = 2.0
"""odometry speeds are clipped to this factor of the ATRV-Jr's top speed and turn rate (wheel slip)"""
_RATE_BOUND = 4.0 * math.pi
"""IMU body rates are clipped to ± this (rad/s, 720 °/s: beyond any manoeuvre short of a crash)"""


def _check_real(agent: str, action: Any) -> None:
    """Refuse complex, boolean, string and object actions (``np.asarray(..., float)`` would silently drop
    an imaginary part or read a string); ValueError naming the agent."""
    kind = np.asarray(action).dtype.kind if not isinstance(action, str) else "U"
    if kind not in "iuf":
        what = {"c": "complex", "b": "boolean", "U": "a string", "S": "bytes", "O": "an object"}.get(
            kind, kind
        )
        raise ValueError(f"action of {agent}: must be real numbers (float or int), got {what} {action!r}")


def _agent_names(scenario: Scenario) -> list[str]:
    counts: dict[str, int] = {}
    out = []
    for r in scenario.robots:
        d = AGENT_DESCRIPTORS[r.kind]
        out.append(f"{d}_{counts.get(d, 0)}")
        counts[d] = counts.get(d, 0) + 1
    return out


def _resolve_scenario(scenario: str | Path | Scenario) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    return load(scenario)


_MISSION_OVERRIDES = ("physics_hz", "control_hz", "time_limit_s")


def _apply_overrides(sc: Scenario, names: list[str], overrides: dict[str, Any]) -> Scenario:
    """Scenario-level overrides: mission rates / time limit, camera_size, per-agent or per-kind sensors."""
    mission = {k: overrides[k] for k in _MISSION_OVERRIDES if overrides.get(k) is not None}
    sensors = overrides.get("sensors") or {}
    cam_size = overrides.get("camera_size")
    reward = overrides.get("reward")
    if not mission and not sensors and cam_size is None and reward is None:
        return sc
    targets = set(names) | set(AGENT_DESCRIPTORS)  # a kind absent from the team is not an error
    unknown = sorted(str(k) for k in set(sensors) - targets) if isinstance(sensors, Mapping) else None
    if unknown is None or unknown:
        raise EnvError(
            f"sensors: keys must be robot kinds or agent names of {sc.name} {sorted(targets)}, "
            f"got {unknown if unknown is not None else sensors!r}"
        )
    if cam_size is not None:
        try:
            w, h = (operator.index(v) for v in cam_size)
        except (TypeError, ValueError):
            raise EnvError(f"camera_size must be two integers (width, height), got {cam_size!r}") from None
    d = to_dict(sc)
    if reward is not None:  # a Reward or a mapping of its fields, validated with the scenario
        d["reward"] = (
            reward.model_dump(mode="json", exclude_none=True) if isinstance(reward, Reward) else reward
        )
    # numbers as floats (the scenario's types are strict); anything else goes to validation as given
    d["mission"].update(
        {k: float(v) if isinstance(v, int | float | np.number) else v for k, v in mission.items()}
    )
    for name, robot in zip(names, d["robots"], strict=True):
        rs = robot.setdefault("sensors", {})
        if cam_size is not None:
            for key in ("camera", "down_camera"):
                if rs.get(key) is not None:
                    rs[key] = {**rs[key], "width": w, "height": h}
        for target in (robot["kind"], name):
            for key, vals in (sensors.get(target) or {}).items():
                rs[key] = {**(rs.get(key) or {}), **vals}
    return from_dict(d)


class CoopsimEnv(ParallelEnv):
    """Parallel PettingZoo env: agents ``atrvjr_<n>`` and ``blimp_<n>`` (scenario order per kind).

    Actions (``Box(-1, 1)``, float32; values outside are clipped, NaN/inf/wrong shape → ``ValueError``,
    an unknown agent → ``KeyError``; a live agent missing from the dict gets the zero action; actions for
    agents that are already done are ignored):

    Every agent has the same ``Box(-1, 1, (3,))`` layout ``[forward, turn, vertical]``
    (:data:`coopsim.world.specs.ACTION_LAYOUT`):

    - ATRV-Jr ``[V, Ω, unused]``: V · 1 m/s forward speed, Ω · 120 °/s turn rate (counter-clockwise
      positive); the third component is ignored (no vertical actuator) but must be finite. The
      two-component ``[V, Ω]`` is accepted too.
    - blimp ``[forward, yaw, vertical]``: side-thrusters' sum (· 1.2 N), their difference as a yaw torque
      (counter-clockwise positive), vertical thruster (· 1 N, up positive).

    Observations: a ``Dict`` per agent with one ``Dict`` per enabled sensor (see
    :mod:`coopsim.world.sensors` and docs/env.md).
    """

    metadata = {
        "name": "coopsim_v0",
        "render_modes": ["human", "rgb_array"],
        "is_parallelizable": True,
        "render_fps": 8,
    }

    def __init__(
        self,
        scenario: str | Path | Scenario = "earthquake",
        seed: int | None = None,
        render_mode: str | None = None,
        max_cycles: int | None = None,
        **overrides: Any,
    ) -> None:
        cfg_names = {f.name for f in fields(EnvConfig)}
        known = cfg_names | set(_MISSION_OVERRIDES) | {"sensors", "camera_size", "config", "reward"}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise TypeError(f"unknown override(s) {unknown}; valid: {sorted(known)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        base_cfg = overrides.get("config") or EnvConfig()
        if not isinstance(base_cfg, EnvConfig):
            raise TypeError(f"config must be an EnvConfig, got {type(base_cfg).__name__}")
        self.config = EnvConfig(
            **{**vars(base_cfg), **{k: v for k, v in overrides.items() if k in cfg_names}}
        )
        sc = _resolve_scenario(scenario)
        self.possible_agents = _agent_names(sc)
        self.scenario = _apply_overrides(sc, self.possible_agents, overrides)
        if max_cycles is not None and (
            isinstance(max_cycles, bool) or not isinstance(max_cycles, int | np.integer) or max_cycles < 1
        ):
            raise EnvError(f"max_cycles must be a positive integer or None, got {max_cycles!r}")
        self.max_cycles = None if max_cycles is None else int(max_cycles)
        """episode length in steps (truncation) besides ``mission.time_limit_s``; None: time limit only"""
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.scenario.mission.control_hz}
        self._kinds = {a: r.kind for a, r in zip(self.possible_agents, self.scenario.robots, strict=True)}
        self._seed = _check_seed(seed) if seed is not None else int(self.scenario.seed)
        self._episode = 0
        self._seed_np_random(self._seed)
        self.world: Any = None
        self.suites: dict[str, S.SensorSuite] = {}
        self.frames: S.FrameCache | None = None
        self.agents: list[str] = []
        self._blockers = S.sky_blockers(self.scenario)
        # spaces from configs only (no world needed); the same objects for the env's lifetime. The
        # sensors' own bounds are tightened to what this scenario can produce (readings clipped to them)
        self._clips: dict[str, list[tuple[str, str, np.ndarray, np.ndarray]]] = {}
        self.observation_spaces: dict[str, spaces.Dict] = {}
        self._bearings: dict[str, dict[str, np.ndarray]] = {}
        for a in self.possible_agents:
            dry = self._dry_suite(a)
            self.observation_spaces[a], self._clips[a] = self._bounded_space(a, dry.space())
            self._bearings[a] = {
                k: np.asarray(s.angles if k == "laser" else [m.yaw for m in atrv_sonar_ring()])
                for k, s in dry.sensors.items()
                if k in ("laser", "sonar")
            }
        self.action_spaces: dict[str, spaces.Box] = {
            a: spaces.Box(-1.0, 1.0, shape=ACTION_SPECS[k].shape, dtype=np.float32)
            for a, k in self._kinds.items()
        }
        nv = len(self.scenario.victims)
        n = len(self.possible_agents)
        self._state_dim = 1 + n * 14 + nv
        self.state_space = spaces.Box(-S.POS_MAX, S.POS_MAX, shape=(self._state_dim,), dtype=np.float64)
        self._victims_covered = np.array([v.covered for v in self.scenario.victims], dtype=bool)
        self._victims_xy = np.array([v.position for v in self.scenario.victims], dtype=float).reshape(-1, 2)
        self.victims_seen = np.zeros(nv, dtype=bool)
        self.victims_reached = np.zeros(nv, dtype=bool)
        self.reward_terms = {a: self.scenario.reward.terms(k) for a, k in self._kinds.items()}
        """per agent: the reward weights that apply to it (the scenario's ``[reward]``, per kind)"""
        self._cells: set[tuple[int, int]] = set()
        self._last_frame: np.ndarray | None = None

    @property
    def agent_kinds(self) -> dict[str, str]:
        """agent -> its robot kind (``"atrv_jr"``, ``"blimp"``)."""
        return dict(self._kinds)

    # ---------------------------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> spaces.Space:
        """The same object on every call (``observation_spaces[agent]``)."""
        if agent not in self.observation_spaces:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """The same object on every call (``action_spaces[agent]``)."""
        if agent not in self.action_spaces:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return self.action_spaces[agent]

    def beam_bearings(self, agent: str) -> dict[str, np.ndarray]:
        """Robot-frame bearing (rad, counter-clockwise from forward) of each beam of the agent's range
        sensors, in reading order: ``laser`` (right to left over its field of view), ``sonar`` (0..16)."""
        return {k: v.copy() for k, v in self._bearings[agent].items()}

    def observation_bounds(self, agent: str) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
        """(sensor, entry) -> (low, high) of every observation entry the env clips to this scenario's
        range (the sensors' generic bounds are looser); see docs/env.md, "Observation bounds"."""
        return {(k, e): (lo, hi) for k, e, lo, hi in self._clips[agent]}

    def _bounded_space(
        self, agent: str, space: spaces.Dict
    ) -> tuple[spaces.Dict, list[tuple[str, str, np.ndarray, np.ndarray]]]:
        """``space`` with the bounds this scenario can produce; the entries whose bounds changed."""
        sc = self.scenario
        sx, sy = sc.site.size
        diag = math.hypot(sx, sy)
        rcfg = self._robot_cfg(agent)
        gps = rcfg.sensors.gps
        margin = _GPS_MARGIN_SIGMAS * (gps.sigma if gps is not None else 0.0) + 1.0
        zmin, zmax = _ALT_RANGE
        wheel = (ATRV_JR.v_max + ATRV_JR.omega_max * ATRV_JR.axle_track / 2) / ATRV_JR.wheel_radius
        tighter: dict[tuple[str, str], tuple[list[float], list[float]]] = {
            ("gps", "position"): (
                [-margin, -margin, zmin - margin],
                [sx + margin, sy + margin, zmax + margin],
            ),
            ("odometry", "pose"): (
                [-_ODO_DIAGONALS * diag, -_ODO_DIAGONALS * diag, -math.pi],
                [_ODO_DIAGONALS * diag, _ODO_DIAGONALS * diag, math.pi],
            ),
            ("odometry", "velocity"): (
                [-_SPEED_FACTOR * ATRV_JR.v_max, -_SPEED_FACTOR * ATRV_JR.omega_max],
                [_SPEED_FACTOR * ATRV_JR.v_max, _SPEED_FACTOR * ATRV_JR.omega_max],
            ),
            ("odometry", "wheel_speeds"): ([-_SPEED_FACTOR * wheel] * 2, [_SPEED_FACTOR * wheel] * 2),
            ("imu", "rates"): ([-_RATE_BOUND] * 3, [_RATE_BOUND] * 3),
            ("barometer", "altitude"): ([zmin], [zmax]),
        }
        t_end = float(sc.mission.time_limit_s)
        if self.max_cycles is not None:
            t_end = min(t_end, self.max_cycles / float(sc.mission.control_hz))
        clips = []
        out = {}
        for key, sub in space.spaces.items():
            entries = dict(sub.spaces)
            for name, box in sub.spaces.items():
                if name == "stamp":
                    lo, hi = [0.0], [t_end]
                elif (key, name) in tighter:
                    lo, hi = tighter[key, name]
                else:
                    continue
                lo = np.maximum(np.asarray(lo, dtype=box.dtype), box.low)
                hi = np.minimum(np.asarray(hi, dtype=box.dtype), box.high)
                entries[name] = spaces.Box(lo, hi, shape=box.shape, dtype=box.dtype)
                clips.append((key, name, lo, hi))
            out[key] = spaces.Dict(entries)
        return spaces.Dict(out), clips

    # ---------------------------------------------------------------------------------- sensors
    def _robot_cfg(self, agent: str):
        return self.scenario.robots[self.possible_agents.index(agent)]

    def _dry_suite(self, agent: str) -> S.SensorSuite:
        return self._build_suite(agent, None, seed=0)

    def _build_suite(self, agent: str, robot: Any, seed: int) -> S.SensorSuite:
        """Sensors of ``agent`` from its scenario settings; ``robot`` None: unmounted (spaces only)."""
        rcfg = self._robot_cfg(agent)
        ri = self.possible_agents.index(agent)
        client = self.world.client if robot is not None else -1
        settings = rcfg.sensors

        def mount(name: str) -> S.Mount:
            if robot is None:
                return S.Mount(-1)
            return robot.mount(name)

        suite = S.SensorSuite()
        for si, key in enumerate(S.SENSOR_ORDER):
            st = getattr(settings, key, None)
            if st is None or not st.enabled:
                continue
            rng = S.sensor_rng(seed, ri, si)
            if key == "laser":
                suite.add(S.Laser(S.LaserConfig.from_settings(st), rng, mount("laser"), client))
            elif key == "sonar":
                n = 17
                mounts = [mount(f"sonar_{i}") for i in range(n)]
                suite.add(S.SonarRing(S.SonarConfig.from_settings(st), rng, mounts, client))
            elif key in ("camera", "down_camera"):
                cfg = S.CameraConfig.from_settings(st)
                suite.add(S.Camera(cfg, rng, mount(key), client, key=key))
            elif key == "pano_camera":
                pcfg = S.PanoCameraConfig.from_settings(st)
                suite.add(S.PanoramaCamera(pcfg, rng, mount("camera"), client))
            elif key == "gps":
                suite.add(S.Gps(S.GpsConfig.from_settings(st), rng, mount("gps"), self._blockers))
            elif key == "compass":
                suite.add(S.Compass(S.CompassConfig.from_settings(st), rng, mount("compass")))
            elif key == "imu":
                suite.add(S.Imu(S.ImuConfig.from_settings(st), rng, mount("imu")))
            elif key == "barometer":
                suite.add(S.Barometer(S.BarometerConfig.from_settings(st), rng, mount("baro")))
            elif key == "odometry":
                cfg = S.OdometryConfig.from_settings(
                    st, wheel_radius=ATRV_JR.wheel_radius, axle_track=ATRV_JR.axle_track
                )
                if robot is None:
                    left, right, body = [0], [1], -1
                else:
                    body = robot.body_id
                    names = {
                        p.getJointInfo(body, j, physicsClientId=client)[1].decode(): j
                        for j in range(p.getNumJoints(body, physicsClientId=client))
                    }
                    left = [names[n] for n in ATRV_JR.left_joints]
                    right = [names[n] for n in ATRV_JR.right_joints]
                suite.add(S.Odometry(cfg, rng, client, body, left, right))
        return suite

    # ---------------------------------------------------------------------------------- seeding
    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator for wrappers and users (e.g. SuperSuit's ``frame_skip_v0``), reseeded
        from the episode seed at every ``reset``; a stream of its own, so drawing from it never changes
        the simulation (sensor noise, wind, movers draw from their own streams)."""
        return self._np_random

    @property
    def np_random_seed(self) -> int:
        """The episode seed ``np_random`` was last seeded from."""
        return self._np_random_seed

    def _seed_np_random(self, seed: int) -> None:
        self._np_random = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_NP_RANDOM_KEY,)))
        self._np_random_seed = seed

    def _episode_seed(self) -> int:
        if self._episode == 0:
            return self._seed
        ss = np.random.SeedSequence(self._seed, spawn_key=(self._episode,))
        return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))

    # ---------------------------------------------------------------------------------- api
    def reset(self, seed: int | None = None, options: dict | None = None):
        from coopsim.world.world import World

        if seed is not None:
            self._seed = _check_seed(seed)
            self._episode = 0
        ep_seed = self._episode_seed()
        self._episode += 1
        self._seed_np_random(ep_seed)
        if self.world is not None:
            self.world.close()
        m = self.scenario.mission
        self.world = World(self.scenario, seed=ep_seed, physics_hz=m.physics_hz, control_hz=m.control_hz)
        self.frames = S.FrameCache(self.world.client)
        self.suites = {a: self._build_suite(a, self.world.robots[a], ep_seed) for a in self.possible_agents}
        self.agents = list(self.possible_agents)
        self._locate_victims()
        self.victims_seen[:] = False
        self.victims_reached[:] = False
        self._cells = set()
        self._steps = 0
        self._speed = {a: 0.0 for a in self.possible_agents}
        t = float(self.world.time)
        for a in self.agents:
            self.suites[a].step(t, 0.0, self.frames)
        # victims visible or within reach from the start pose count as seen / reached, cells as covered,
        # without reward
        self._update_seen()
        xy = {a: self.frames.link_frame(self.world.robots[a].body_id, -1)[0][:2] for a in self.agents}
        self._update_reached(xy)
        self._update_coverage(xy)
        self._dist = {a: self._target_distance(a, xy[a]) for a in self.agents}
        obs = {a: self._observe(a) for a in self.agents}
        infos = {a: self._info(a) for a in self.agents}
        return obs, infos

    def step(self, actions: Mapping[str, Any]):
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        acts = self._validate_actions(actions)
        live = list(self.agents)
        for a in live:
            self._speed[a] = float(np.linalg.norm(self.frames.base_velocity(self.world.robots[a].body_id)[0]))
        self.world.step(acts)
        self._steps += 1
        self.frames.invalidate()
        t = float(self.world.time)
        dt = float(self.world.dt_control)
        for a in live:
            self.suites[a].step(t, dt, self.frames)
        terms = self.reward_terms
        rewards = {a: -terms[a].time for a in live}
        for a, k in self._update_seen(live).items():
            rewards[a] += terms[a].victim_found * k
        xy = {a: self.frames.link_frame(self.world.robots[a].body_id, -1)[0][:2] for a in live}
        for a, k in self._update_reached(xy).items():
            rewards[a] += terms[a].victim_reached * k
        for a, k in self._update_coverage(xy).items():
            rewards[a] += terms[a].coverage * k
        for a in live:  # potential-based approach shaping (Ng et al. 1999): closer to the target pays
            d = self._target_distance(a, xy[a])
            if terms[a].approach and math.isfinite(d) and math.isfinite(self._dist[a]):
                rewards[a] += terms[a].approach * (self._dist[a] - d)
            self._dist[a] = d
        terminations = {}
        for a in live:
            contacts = int(self.world.contacts(a))
            if contacts > 0:
                rewards[a] -= terms[a].collision
            term = self._terminated(a, contacts)
            if term:
                rewards[a] -= terms[a].crash
                log.info(
                    "%s terminated at t=%.2f s (%s)",
                    a,
                    t,
                    "flipped" if self._kinds[a] == "atrv_jr" else "crash",
                )
            terminations[a] = term
        trunc = t >= self.scenario.mission.time_limit_s - 1e-9
        trunc = trunc or (self.max_cycles is not None and self._steps >= self.max_cycles)
        truncations = {a: bool(trunc and not terminations[a]) for a in live}
        obs = {a: self._observe(a) for a in live}
        infos = {a: self._info(a) for a in live}
        rewards = {a: float(r) for a, r in rewards.items()}
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _validate_actions(self, actions: Mapping[str, Any]) -> dict[str, np.ndarray]:
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        for a in actions:
            if a not in self._kinds:
                raise KeyError(f"unknown agent {a!r} in actions; agents are {self.possible_agents}")
        out = {}
        for a in self.possible_agents:
            kind = self._kinds[a]
            if a in self.agents and a in actions:
                _check_real(a, actions[a])
                try:
                    out[a] = clip_action(actions[a], kind)
                except (ValueError, TypeError) as e:
                    raise ValueError(f"action of {a}: {e}") from e
            else:
                out[a] = np.zeros(ACTION_SPECS[kind].shape)
        return out

    # ---------------------------------------------------------------------------------- rules
    def _terminated(self, agent: str, contacts: int) -> bool:
        robot = self.world.robots[agent]
        pos, R = self.frames.link_frame(robot.body_id, -1)
        if self._kinds[agent] == "atrv_jr":
            return bool(R[2, 2] < math.cos(math.radians(self.config.flip_angle_deg)))
        if contacts > 0:
            v_now = float(np.linalg.norm(self.frames.base_velocity(robot.body_id)[0]))
            return max(v_now, self._speed[agent]) > self.config.crash_speed
        return False

    def _update_seen(self, agents: list[str] | None = None) -> dict[str, int]:
        """Mark victims newly seen (range + line of sight, ground truth); returns agent → count."""
        agents = self.agents if agents is None else agents
        if not len(self._victim_bodies):
            return {}
        pairs, starts, ends = [], [], []
        vbodies, targets = self._victim_bodies, self._victim_targets
        for a in agents:
            robot = self.world.robots[a]
            pos, _ = self.frames.link_frame(robot.body_id, -1)
            air = self._kinds[a] == "blimp"
            rng_ = self.config.detect_range_air if air else self.config.detect_range_ground
            # ground robot: camera height (≈ 0.6 m); blimp: under the gondola
            eye = pos + np.array([0.0, 0.0, -1.0 if air else 0.6])
            for v in np.flatnonzero(~self.victims_seen):
                if self._victims_covered[v] and not air:
                    continue
                if np.linalg.norm(targets[v] - eye) <= rng_:
                    pairs.append((a, int(v)))
                    starts.append(eye)
                    ends.append(targets[v])
        if not pairs:
            return {}
        res = p.rayTestBatch(
            np.array(starts).tolist(), np.array(ends).tolist(), physicsClientId=self.world.client
        )
        gained: dict[str, int] = {}
        newly: set[int] = set()
        for (a, v), r, s0, e0 in zip(pairs, res, starts, ends, strict=True):
            length = float(np.linalg.norm(e0 - s0))
            clear = r[0] < 0 or r[0] == vbodies[v] or r[0] == self.world.robots[a].body_id
            clear = clear or r[2] * length >= length - 0.3
            if clear:
                newly.add(v)
                gained[a] = gained.get(a, 0) + 1
        for v in newly:
            self.victims_seen[v] = True
        return gained

    def _update_reached(self, xy: Mapping[str, np.ndarray]) -> dict[str, int]:
        """Mark victims newly reached: a ground robot's true position within ``mission.reach_radius_m``
        (horizontal distance, the rule of coopsim.eval.rescue); returns agent → count."""
        gained: dict[str, int] = {}
        if not len(self._victims_xy):
            return gained
        radius = float(self.scenario.mission.reach_radius_m)
        for a, pos in xy.items():
            if self._kinds[a] != "atrv_jr":
                continue
            near = np.linalg.norm(self._victims_xy - pos, axis=1) <= radius
            new = near & ~self.victims_reached
            if new.any():
                self.victims_reached |= new
                gained[a] = int(new.sum())
        return gained

    def _update_coverage(self, xy: Mapping[str, np.ndarray]) -> dict[str, int]:
        """The coverage cell of each agent's true position; returns agent → 1 for a cell the team had
        not visited yet this episode (the first agent in scenario order gets it)."""
        cell = float(self.scenario.reward.coverage_cell_m)
        gained: dict[str, int] = {}
        for a, pos in xy.items():
            c = (int(math.floor(pos[0] / cell)), int(math.floor(pos[1] / cell)))
            if c not in self._cells:
                self._cells.add(c)
                gained[a] = 1
        return gained

    def _target_distance(self, agent: str, pos: np.ndarray) -> float:
        """Horizontal distance (m) to the approach target: the nearest victim not yet reached (ATRV-Jr)
        or not yet seen (blimp); inf when there is none."""
        left = ~(self.victims_reached if self._kinds[agent] == "atrv_jr" else self.victims_seen)
        if not left.any():
            return math.inf
        return float(np.min(np.linalg.norm(self._victims_xy[left] - pos, axis=1)))

    def _observe(self, agent: str) -> dict[str, dict[str, Any]]:
        """The agent's observation, clipped to the bounds of its observation space."""
        obs = self.suites[agent].observation()
        for key, name, lo, hi in self._clips[agent]:
            entry = obs[key] = dict(obs[key])
            entry[name] = S.clip(entry[name], lo, hi).astype(lo.dtype, copy=False)
        return obs

    def _locate_victims(self) -> None:
        """Victim bodies and their centres (static bodies: looked up once per episode)."""
        bodies = self.world.victim_bodies
        self._victim_bodies = [int(bodies[v.name]) for v in self.scenario.victims]
        cid = self.world.client
        xyz = [p.getBasePositionAndOrientation(b, physicsClientId=cid)[0] for b in self._victim_bodies]
        self._victim_targets = np.array(xyz, dtype=float).reshape(-1, 3)

    def _info(self, agent: str) -> dict[str, Any]:
        return {
            "ground_truth": self.world.ground_truth(agent),
            "time": float(self.world.time),
            "victims_seen": self.victims_seen.copy(),
            "victims_reached": self.victims_reached.copy(),
            "cells_covered": len(self._cells),
        }

    def state(self) -> np.ndarray:
        """Global state: [t / time_limit, per agent (position 3, quaternion 4, linear 3 and angular 3
        velocity, alive 1), per victim seen 0/1]; float64, bounded by ±POS_MAX."""
        if self.world is None:
            raise RuntimeError("call reset() before state()")
        out = [float(self.world.time) / self.scenario.mission.time_limit_s]
        for a in self.possible_agents:
            body = self.world.robots[a].body_id
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.world.client)
            lin, ang = p.getBaseVelocity(body, physicsClientId=self.world.client)
            out += [*pos, *orn, *lin, *ang, float(a in self.agents)]
        out += self.victims_seen.astype(float).tolist()
        return np.clip(np.asarray(out, dtype=np.float64), -S.POS_MAX, S.POS_MAX)

    # ---------------------------------------------------------------------------------- render
    def render(self) -> np.ndarray | None:
        """``rgb_array``: top-down view of the whole site, H×W×3 uint8. ``human``: the same image is
        computed and kept in ``last_frame`` (no window is opened: the sim runs headless); returns None."""
        if self.render_mode is None:
            gym_logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self.world is None:
            raise RuntimeError("call reset() before render()")
        frame = self._overview()
        self._last_frame = frame
        if self.render_mode == "human":
            log.debug("human render: %s frame kept in last_frame (headless, no window)", frame.shape)
            return None
        return frame

    @property
    def last_frame(self) -> np.ndarray | None:
        return self._last_frame

    def _overview(self) -> np.ndarray:
        sx, sy = self.scenario.site.size
        w = int(self.config.render_width)
        h = max(8, int(round(w * sy / sx)))
        fov = 60.0
        dist = 0.5 * sy / math.tan(math.radians(fov / 2)) * 1.05
        c = (sx / 2, sy / 2, 0.0)
        view = p.computeViewMatrix((c[0], c[1], dist), c, (0.0, 1.0, 0.0))
        proj = p.computeProjectionMatrixFOV(fov, w / h, 1.0, dist + 50.0)
        return S.render(self.world.client, w, h, view, proj)

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None
        self.agents = []

    def sensor_costs(self) -> dict[str, dict[str, tuple[float, int]]]:
        """Per agent, per sensor: (cumulated measuring wall time s, measurements) since reset."""
        return {a: s.costs() for a, s in self.suites.items()}


def parallel_env(
    scenario: str | Path | Scenario = "earthquake",
    seed: int | None = None,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    **overrides,
) -> CoopsimEnv:
    """The parallel env. ``scenario``: a path, a shipped name or a :class:`Scenario`. ``max_cycles``:
    truncate every agent after that many steps (besides ``mission.time_limit_s``). ``overrides``:
    ``physics_hz``, ``control_hz``, ``time_limit_s`` (mission), ``camera_size=(w, h)`` (every camera),
    ``sensors={"atrv_jr" | "atrvjr_0": {"laser": {"beams": 361}}}`` (per kind or agent),
    ``reward=Reward(...)`` or a mapping of its fields (replaces the scenario's ``[reward]``), and any
    :class:`EnvConfig` field (or ``config=EnvConfig(...)``)."""
    return CoopsimEnv(scenario, seed=seed, render_mode=render_mode, max_cycles=max_cycles, **overrides)


def raw_env(*args: Any, **kwargs: Any) -> CoopsimEnv:
    """Alias of :func:`parallel_env` (the unwrapped env)."""
    return parallel_env(*args, **kwargs)


def env(
    scenario: str | Path | Scenario = "earthquake",
    seed: int | None = None,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    **overrides,
) -> AECEnv:
    """AEC form: ``parallel_to_aec(parallel_env(...))`` (order-enforcing wrapper included)."""
    return parallel_to_aec(
        parallel_env(scenario, seed=seed, render_mode=render_mode, max_cycles=max_cycles, **overrides)
    )
