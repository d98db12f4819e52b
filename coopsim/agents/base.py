"""The policy interface every coopsim robot controller implements (topological agent, baselines).

One :class:`Policy` instance drives one robot. Each control tick the mission loop builds a
:class:`RobotView` (what the policy may use beyond the raw observation) and calls
:meth:`Policy.act` with the robot's observation dict from :class:`coopsim.env.CoopsimEnv`; the
returned array is that robot's env action (ATRV-Jr ``[V, Ω]``, blimp ``[forward, yaw, vertical]``,
all in ``[-1, 1]``).

Ground truth reaches a policy only through ``RobotView.truth`` and only when the policy declares
``uses_ground_truth = True`` (oracle baselines); the mission loop passes ``None`` otherwise.

Policies are registered by name in :data:`POLICIES` (``register("name")`` decorator on a factory
``factory(**kwargs) -> Policy``); :func:`make_policy` builds one. The mission calls every factory with
the keyword arguments ``robot`` (agent name), ``kind``, ``scenario`` and ``endpoint`` (a
:class:`coopsim.server.ClientEndpoint` to the mapping server through the world's radio, for policies
that use the shared map); factories must accept and ignore the ones they do not need (``**_``).
The mission's ``--policy`` option and the evaluation batches pick policies by these names.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from coopsim.errors import CoopsimError
from coopsim.scenario import Scenario

__all__ = [
    "LASER_FOV",
    "POLICIES",
    "Detection",
    "Policy",
    "RobotView",
    "UnknownPolicyError",
    "check_policy",
    "laser_scan",
    "make_policy",
    "register",
]


@dataclass(frozen=True)
class Detection:
    """A victim sighting made by one robot from its own sensors (never from ground truth)."""

    t: float
    """sim time of the sighting (s)"""
    position: tuple[float, float]
    """estimated world position (x, y) of the victim (m)"""
    confidence: float = 1.0
    """detector confidence in [0, 1]"""
    sensor: str = "camera"
    """the sensor key that saw it (``camera`` / ``down_camera``)"""


@dataclass
class RobotView:
    """What a policy may use each tick, besides the robot's raw observation dict."""

    name: str
    """env agent name, e.g. ``atrvjr_0``, ``blimp_0``"""
    kind: str
    """robot kind: ``atrv_jr`` or ``blimp``"""
    t: float
    """sim time (s)"""
    pose: np.ndarray
    """estimated (x, y, yaw) from the robot's own pose EKF — never ground truth"""
    scenario: Scenario
    """the scenario (site size, sensor settings, mission); policies without ground truth must not read
    victim positions or places from it"""
    truth: dict[str, Any] | None = None
    """``infos[agent]`` from the env (ground truth) — ONLY for policies with ``uses_ground_truth``"""
    detections: list[Detection] = field(default_factory=list)
    """this robot's own victim detections so far"""
    z: float = 0.0
    """estimated altitude (m) from the robot's barometric filter (blimp); 0 for ground robots"""
    vz: float = 0.0
    """estimated vertical speed (m/s) from the same filter"""
    teammates: dict[str, np.ndarray] = field(default_factory=dict)
    """other robots' estimated (x, y, yaw) as last received over the radio (their own EKF estimates);
    empty when no message got through"""


@runtime_checkable
class Policy(Protocol):
    """One robot's controller."""

    uses_ground_truth: bool
    """True: the mission passes ground truth in ``RobotView.truth`` (oracle baselines only)"""

    def reset(self, view: RobotView, rng: np.random.Generator) -> None:
        """Start of an episode: ``view`` at t = 0; every random draw of the policy comes from ``rng``."""
        ...

    def act(self, obs: Mapping[str, Any], view: RobotView) -> np.ndarray:
        """The env action for this robot given its observation dict and view."""
        ...


PolicyFactory = Callable[..., Policy]

#: registry name → factory; ``topological`` (coopsim.agents.topological), ``random_walk`` and ``oracle``
#: (coopsim.baselines) register themselves on import
POLICIES: dict[str, PolicyFactory] = {}

#: modules imported on first lookup so that their policies are registered
_PROVIDERS = ("coopsim.agents.topological", "coopsim.baselines")


class UnknownPolicyError(CoopsimError):
    """A policy name that no module registered."""


def register(name: str) -> Callable[[PolicyFactory], PolicyFactory]:
    """Decorator: register ``factory`` under ``name`` in :data:`POLICIES`."""

    def deco(factory: PolicyFactory) -> PolicyFactory:
        POLICIES[name] = factory
        return factory

    return deco


def _load_providers() -> None:
    import importlib

    for mod in _PROVIDERS:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise


def check_policy(name: str) -> None:
    """UnknownPolicyError unless ``name`` is registered (the provider modules are imported first)."""
    if name not in POLICIES:
        _load_providers()
    if name not in POLICIES:
        raise UnknownPolicyError(f"unknown policy {name!r}; registered: {sorted(POLICIES)}")


def make_policy(name: str, **kwargs: Any) -> Policy:
    """Build the registered policy ``name`` (``kwargs`` go to its factory)."""
    check_policy(name)
    return POLICIES[name](**kwargs)


#: SICK LMS-200 field of view: 180° in front
LASER_FOV = np.pi


def laser_scan(obs: Mapping[str, Any]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Laser ranges and robot-frame bearings (right to left over 180°), or (None, None)."""
    laser = obs.get("laser")
    if not laser or "ranges" not in laser:
        return None, None
    r = np.asarray(laser["ranges"], dtype=float)
    return r, np.linspace(-LASER_FOV / 2, LASER_FOV / 2, len(r))
