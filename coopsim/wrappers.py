"""PettingZoo wrappers that make the coopsim env fit trainers (SuperSuit, SB3, RLlib, TorchRL); docs/env.md.

All are ``pettingzoo.utils.BaseParallelWrapper``s around :class:`coopsim.env.CoopsimEnv` (or each other):

- :class:`FlattenObservation`: each agent's nested ``Dict`` observation as one float32 ``Box`` with finite
  bounds; ``layout[agent]`` lists the :class:`Slice` of every entry (``"laser.ranges"``, ``"gps.valid"``).
- :class:`FeaturesObservation`: instead of raw readings, the thesis's features of each reading (free area
  (6.1) of the laser and the sonar ring, the regions of the significant H-S colours (5.20) of each
  camera, roll / pitch / yaw and heading as (sin, cos), GPS position, speeds, altitude) with a presence
  flag per dimension — a few dozen floats instead of ~58 000, computed by :mod:`coopsim.features`.
- :class:`PadObservations`: every agent's ``Box`` padded to the longest one plus a one-hot of its robot
  kind, so that trainers needing equal spaces (SuperSuit's vector envs, parameter sharing) can take a
  mixed team; the kind flag tells padding from data.
- :class:`FlatInfos`: infos of scalars and flat arrays only; the ground truth behind ``ground_truth=True``.

:func:`rl_env` chains them: ``rl_env("earthquake", observation="features")``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import BaseParallelWrapper

from coopsim.features import (
    FeatureExtractor,
    FeatureSpace,
    FreeArea,
    FreeAreaConfig,
    GPSPosition,
    HS2DConfig,
    HSRegions,
    ScalarFeature,
    heading_extractor,
    inertial_extractors,
)
from coopsim.world.specs import AGENT_DESCRIPTORS

log = logging.getLogger(__name__)

__all__ = [
    "FeaturesObservation",
    "FlatInfos",
    "FlattenObservation",
    "PadObservations",
    "Slice",
    "rl_env",
]

OBS_DTYPE = np.float32


@dataclass(frozen=True)
class Slice:
    """Where one observation entry sits in a flat vector: ``vector[start:stop].reshape(shape)``."""

    name: str
    start: int
    stop: int
    shape: tuple[int, ...]

    def of(self, vector: np.ndarray) -> np.ndarray:
        """This entry of a flat observation (or of the last axis of a batch of them)."""
        v = np.asarray(vector)
        return v[..., self.start : self.stop].reshape(*v.shape[:-1], *self.shape)


class _ObservationWrapper(BaseParallelWrapper):
    """Base: per-agent ``Box`` spaces in ``observation_spaces`` and ``layout``; subclasses map one obs."""

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        self.observation_spaces: dict[str, spaces.Box] = {}
        self.layout: dict[str, tuple[Slice, ...]] = {}
        """agent -> the slices of its observation vector, in order"""

    def observation_space(self, agent: str) -> spaces.Box:
        if agent not in self.observation_spaces:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return self.observation_spaces[agent]

    def _map(self, agent: str, obs: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return {a: self._map(a, o) for a, o in obs.items()}, infos

    def step(self, actions: Mapping[str, Any]):
        obs, rew, term, trunc, infos = self.env.step(actions)
        return {a: self._map(a, o) for a, o in obs.items()}, rew, term, trunc, infos


def _leaves(space: spaces.Space, prefix: str = "") -> list[tuple[str, spaces.Space]]:
    if isinstance(space, spaces.Dict):
        return [leaf for k, s in space.spaces.items() for leaf in _leaves(s, f"{prefix}{k}.")]
    return [(prefix[:-1], space)]


class FlattenObservation(_ObservationWrapper):
    """Each agent's ``Dict`` observation as one float32 vector (``Box`` with the entries' own bounds).

    Entries in the order of the ``Dict`` (sensor order, then the sensor's entries); a ``Box`` is raveled
    (images row-major H, W, RGB), a ``Discrete(n)`` (``fresh``, ``gps.valid``, ``gps.satellites``) is one
    number in [0, n-1]. ``sensors``: keep only these sensor keys (e.g. drop ``camera``); default all.
    """

    def __init__(self, env: ParallelEnv, sensors: Sequence[str] | None = None) -> None:
        super().__init__(env)
        keep = None if sensors is None else set(sensors)
        self._leaves: dict[str, list[tuple[str, tuple[str, ...], spaces.Space]]] = {}
        for a in self.possible_agents:
            space = env.observation_space(a)
            if not isinstance(space, spaces.Dict):
                raise TypeError(f"FlattenObservation needs Dict observations, {a} has {type(space).__name__}")
            leaves = [
                (name, tuple(name.split(".")), s)
                for name, s in _leaves(space)
                if keep is None or name.split(".")[0] in keep
            ]
            if not leaves:
                raise ValueError(f"{a}: no observation entry left (sensors={sorted(keep or ())})")
            lows, highs, slices, at = [], [], [], 0
            for name, _, s in leaves:
                if isinstance(s, spaces.Box):
                    lo, hi, shape = s.low.ravel(), s.high.ravel(), s.shape
                elif isinstance(s, spaces.Discrete):
                    lo, hi, shape = np.array([s.start]), np.array([s.start + s.n - 1]), (1,)
                else:
                    raise TypeError(f"{a}.{name}: cannot flatten a {type(s).__name__}")
                n = int(np.prod(shape))
                slices.append(Slice(name, at, at + n, tuple(shape)))
                lows.append(lo.astype(np.float64))
                highs.append(hi.astype(np.float64))
                at += n
            self._leaves[a] = leaves
            self.layout[a] = tuple(slices)
            self.observation_spaces[a] = spaces.Box(
                np.concatenate(lows).astype(OBS_DTYPE),
                np.concatenate(highs).astype(OBS_DTYPE),
                dtype=OBS_DTYPE,
            )

    def _map(self, agent: str, obs: Any) -> np.ndarray:
        parts = []
        for _, path, _ in self._leaves[agent]:
            v = obs
            for k in path:
                v = v[k]
            parts.append(np.asarray(v, dtype=OBS_DTYPE).ravel())
        return np.concatenate(parts)


# ------------------------------------------------------------------------------------------- features

#: regions of the 4 most significant H-S colours (5.20): ~0.5 ms per 160x120 image, where the (5.19)
#: hue / saturation Gaussians cost ~3.6 ms (their EM) and would cut the env's throughput by a quarter
_HS2D = HS2DConfig()


def _feature_plan(
    obs_space: spaces.Dict, bearings: Mapping[str, np.ndarray]
) -> list[tuple[str, FeatureExtractor, Any]]:
    """(sensor key, extractor, raw reader) for every feature group an agent's sensors allow;
    ``bearings``: the range sensors' beam bearings (``CoopsimEnv.beam_bearings``)."""
    plan: list[tuple[str, FeatureExtractor, Any]] = []
    keys = set(obs_space.spaces)
    if "laser" in keys:
        rmax = float(obs_space["laser"]["ranges"].high.max())
        ang = bearings["laser"]
        plan.append(
            ("laser", FreeArea(FreeAreaConfig(rmax, wrap=False), "laser"), lambda o, a=ang: (o["ranges"], a))
        )
    if "sonar" in keys:
        rmax = float(obs_space["sonar"]["ranges"].high.max())
        ang = bearings["sonar"]
        plan.append(
            ("sonar", FreeArea(FreeAreaConfig(rmax, wrap=True), "sonar"), lambda o, a=ang: (o["ranges"], a))
        )
    for key, prefix in (("camera", "cam"), ("down_camera", "down_cam")):
        if key in keys:
            plan.append((key, HSRegions(_HS2D, prefix), lambda o: o["image"]))
    if "imu" in keys:
        for ext in inertial_extractors("imu", "imu"):
            plan.append(("imu", ext, lambda o: o["rpy"]))
    if "compass" in keys:
        plan.append(("compass", heading_extractor("compass", "compass"), lambda o: float(o["yaw"][0])))
    if "gps" in keys:
        plan.append(
            ("gps", GPSPosition(), lambda o: o["position"] if int(o["valid"]) else np.full(3, np.nan))
        )
    if "odometry" in keys:
        plan.append(("odometry", ScalarFeature("odo", "speed", 0, "odometry"), lambda o: o["velocity"]))
        plan.append(("odometry", ScalarFeature("odo", "turn_rate", 1, "odometry"), lambda o: o["velocity"]))
    if "barometer" in keys:
        plan.append(("barometer", ScalarFeature("baro", "altitude", 0, "barometer"), lambda o: o["altitude"]))
    return plan


def _feature_bounds(name: str, obs_space: spaces.Dict) -> tuple[float, float]:
    """Bounds of one feature dimension (the value is clipped to them; see docs/env.md)."""

    def rmax(key: str) -> float:
        return float(obs_space[key]["ranges"].high.max())

    kind = name.rsplit(".", 1)[-1]
    if name.endswith((".sin", ".cos")):
        return -1.0, 1.0
    if ".free_area." in name:
        r = rmax(name.split(".")[0])
        full = name.startswith("sonar")  # the ring closes on itself; the laser spans half a disc
        return 0.0, {"area": (1.0 if full else 0.5) * math.pi * r * r, "mean": r, "var": r * r / 4}[kind]
    if ".hs2d." in name:  # box width, height, pixel share, saturation: fractions
        return 0.0, 1.0
    if name in ("gps.x", "gps.y"):
        box = obs_space["gps"]["position"]
        i = 0 if name == "gps.x" else 1
        return float(box.low[i]), float(box.high[i])
    if name.startswith("odo."):
        box = obs_space["odometry"]["velocity"]
        i = 0 if name == "odo.speed" else 1
        return float(box.low[i]), float(box.high[i])
    if name == "baro.altitude":
        box = obs_space["barometer"]["altitude"]
        return float(box.low[0]), float(box.high[0])
    raise KeyError(f"no bounds for feature {name!r}")  # pragma: no cover - every planned group is above


class FeaturesObservation(_ObservationWrapper):
    """Each agent's observation as the thesis's features of its sensors, with a presence flag per dimension.

    Vector ``[f_1..f_n, p_1..p_n]``: ``f_i`` the feature (:mod:`coopsim.features` names and units,
    e.g. ``laser.free_area.mean`` m, ``cam.hs2d.b1.hue.sin``), clipped to its bounds and 0 where
    missing (``p_i = 0``: no GPS fix, a colour region the image does not have);
    ``p_i = 1`` where present. Features of a reading are computed once, when it is fresh.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        self._plan: dict[str, list[tuple[str, FeatureExtractor, Any]]] = {}
        self._space: dict[str, FeatureSpace] = {}
        self._bounds: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._cache: dict[str, dict[str, tuple[float, np.ndarray]]] = {}
        for a in self.possible_agents:
            space = env.observation_space(a)
            if not isinstance(space, spaces.Dict):
                raise TypeError(f"FeaturesObservation needs the env's Dict observations, {a} has {space}")
            plan = _feature_plan(space, env.unwrapped.beam_bearings(a))
            fs = FeatureSpace(e for _, e, _ in plan)
            lo, hi = np.array([_feature_bounds(n, space) for n in fs.names], dtype=np.float64).T
            n = fs.dim
            self._plan[a], self._space[a], self._bounds[a] = plan, fs, (lo, hi)
            self.layout[a] = tuple(
                [Slice(name, i, i + 1, (1,)) for i, name in enumerate(fs.names)]
                + [Slice(f"present.{name}", n + i, n + i + 1, (1,)) for i, name in enumerate(fs.names)]
            )
            self.observation_spaces[a] = spaces.Box(
                np.concatenate([lo, np.zeros(n)]).astype(OBS_DTYPE),
                np.concatenate([hi, np.ones(n)]).astype(OBS_DTYPE),
                dtype=OBS_DTYPE,
            )

    @property
    def feature_names(self) -> dict[str, tuple[str, ...]]:
        """agent -> the names of its feature dimensions (the first half of its vector)."""
        return {a: fs.names for a, fs in self._space.items()}

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._cache = {a: {} for a in self.possible_agents}
        return super().reset(seed=seed, options=options)

    def _map(self, agent: str, obs: Any) -> np.ndarray:
        cache = self._cache.setdefault(agent, {})
        fs = self._space[agent]
        x = np.empty(fs.dim)
        for key, ext, read in self._plan[agent]:
            stamp = float(obs[key]["stamp"][0])
            hit = cache.get(ext.name)
            if hit is None or hit[0] != stamp:  # a repeated reading has the features it had
                hit = cache[ext.name] = (stamp, ext(read(obs[key])))
            x[fs.group_slice(ext.name)] = hit[1]
        present = np.isfinite(x)
        lo, hi = self._bounds[agent]
        out = np.zeros(2 * fs.dim, dtype=OBS_DTYPE)
        out[: fs.dim] = np.where(present, np.clip(x, lo, hi), 0.0)
        out[fs.dim :] = present
        return out


# ------------------------------------------------------------------------------------------- padding


class PadObservations(_ObservationWrapper):
    """Every agent's ``Box`` observation zero-padded to the longest agent's, plus a one-hot of its robot
    kind (``kind.atrv_jr``, ``kind.blimp``): one space object for the whole team (vector envs, shared
    policies), whose bounds are per component the union of the agents' bounds.

    The layout keeps each agent's own slices; the padding is ``pad`` and the indicator tells a padded
    zero from a reading, so an absent sensor is still *missing* for whoever reads the layout.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        inner = {a: env.observation_space(a) for a in self.possible_agents}
        for a, s in inner.items():
            if not isinstance(s, spaces.Box) or len(s.shape) != 1:
                raise TypeError(
                    f"PadObservations needs flat Box observations (wrap in FlattenObservation), {a}: {s}"
                )
        n = max(s.shape[0] for s in inner.values())
        kinds = list(AGENT_DESCRIPTORS)
        self._kinds = kinds
        agent_kinds = env.unwrapped.agent_kinds
        self._onehot: dict[str, np.ndarray] = {}
        self._sizes: dict[str, tuple[int, int]] = {}
        lows, highs = [], []
        for a, s in inner.items():
            one = np.zeros(len(kinds), dtype=OBS_DTYPE)
            one[kinds.index(agent_kinds[a])] = 1.0
            self._onehot[a] = one
            m = s.shape[0]
            lows.append(np.concatenate([s.low, np.zeros(n - m + len(kinds))]))
            highs.append(np.concatenate([s.high, np.zeros(n - m), np.ones(len(kinds))]))
            own = tuple(getattr(env, "layout", {}).get(a, (Slice("obs", 0, m, (m,)),)))
            self.layout[a] = (
                *own,
                Slice("pad", m, n, (n - m,)),
                *(Slice(f"kind.{k}", n + i, n + i + 1, (1,)) for i, k in enumerate(kinds)),
            )
            self._sizes[a] = (m, n)
        # one space for all: per component the union of the agents' bounds (padding reads 0)
        shared = spaces.Box(
            np.min(lows, axis=0).astype(OBS_DTYPE), np.max(highs, axis=0).astype(OBS_DTYPE), dtype=OBS_DTYPE
        )
        self.observation_spaces = dict.fromkeys(inner, shared)

    def _map(self, agent: str, obs: Any) -> np.ndarray:
        m, n = self._sizes[agent]
        out = np.zeros(n + len(self._kinds), dtype=OBS_DTYPE)
        out[:m] = obs
        out[n:] = self._onehot[agent]
        return out


# ---------------------------------------------------------------------------------------------- infos


class FlatInfos(BaseParallelWrapper):
    """Infos of scalars and flat float32 arrays only (TorchRL, RLlib and SB3 stack them).

    Per agent: ``time`` (s), ``victims_seen``, ``victims_reached`` (0/1 per victim), ``cells_covered``;
    with ``ground_truth=True`` also ``gt.position`` (3,), ``gt.rpy`` (3,), ``gt.linear_velocity`` (3,),
    ``gt.angular_velocity`` (3,) — the true state, for evaluation and oracles only.
    """

    GT_KEYS = ("position", "rpy", "linear_velocity", "angular_velocity")

    def __init__(self, env: ParallelEnv, ground_truth: bool = False) -> None:
        super().__init__(env)
        self.ground_truth = bool(ground_truth)

    def _flat(self, info: Mapping[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {
            "time": float(info["time"]),
            "victims_seen": np.asarray(info["victims_seen"], dtype=OBS_DTYPE),
            "victims_reached": np.asarray(info["victims_reached"], dtype=OBS_DTYPE),
            "cells_covered": int(info["cells_covered"]),
        }
        if self.ground_truth:
            gt = info["ground_truth"]
            for k in self.GT_KEYS:
                out[f"gt.{k}"] = np.asarray(gt[k], dtype=OBS_DTYPE).ravel()
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return obs, {a: self._flat(i) for a, i in infos.items()}

    def step(self, actions: Mapping[str, Any]):
        obs, rew, term, trunc, infos = self.env.step(actions)
        return obs, rew, term, trunc, {a: self._flat(i) for a, i in infos.items()}


def rl_env(
    scenario: Any = "earthquake",
    observation: str = "flat",
    pad: bool = True,
    ground_truth: bool = False,
    sensors: Sequence[str] | None = None,
    **kwargs: Any,
) -> ParallelEnv:
    """The env ready for a trainer: ``observation`` ``"flat"`` (:class:`FlattenObservation`, keeping
    ``sensors``) or ``"features"`` (:class:`FeaturesObservation`), then :class:`PadObservations` when
    ``pad`` (needed by SuperSuit's vector envs on a mixed team) and :class:`FlatInfos`. ``kwargs`` go to
    :func:`coopsim.env.parallel_env` (``seed``, ``max_cycles``, ``camera_size``, ``reward``...)."""
    from coopsim.env import parallel_env

    if observation not in ("flat", "features"):
        raise ValueError(f"observation must be 'flat' or 'features', got {observation!r}")
    env: ParallelEnv = parallel_env(scenario, **kwargs)
    if observation == "features":
        if sensors is not None:
            raise ValueError("sensors= selects raw entries; it applies to observation='flat' only")
        env = FeaturesObservation(env)
    else:
        env = FlattenObservation(env, sensors=sensors)
    if pad:
        env = PadObservations(env)
    return FlatInfos(env, ground_truth=ground_truth)
