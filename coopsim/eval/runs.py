"""The run function of an evaluation batch: one :class:`RunSpec` → one mission → one metric row.

:func:`run_spec` is what the workers import by name (``coopsim.eval.runs:run_spec``); everything the
mission needs — the PyBullet client, the server and its transport — is created inside the call, in the
worker, never inherited from the parent process.

A variant may change the policy's own config (``policy_config``, dotted field paths of the policy's
config dataclass, e.g. ``{"navigator.Delta": 4, "navigator.L": None}`` for a fixed horizon Δ = 4): the
worker builds that config and hands it to the policy factories (``MissionOptions.policy_kwargs``);
``ground_policy_config`` likewise for the ground robots' ``ground_policy``
(``MissionOptions.ground_policy_kwargs``).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from collections.abc import Mapping
from typing import Any

from coopsim.eval.metrics import METRICS
from coopsim.eval.runner import RunSpec

#: the config dataclass of each policy (its module registers the policy on import)
POLICY_CONFIGS: dict[str, str] = {
    "topological": "coopsim.agents.topological:TopologicalConfig",
    "bearing": "coopsim.agents.topological:TopologicalConfig",
    "random_walk": "coopsim.baselines:RandomWalkConfig",
    "oracle": "coopsim.baselines:OracleConfig",
}


def _config_class(policy: str) -> type:
    if policy not in POLICY_CONFIGS:
        raise ValueError(f"policy {policy!r} has no configurable fields")
    mod, _, name = POLICY_CONFIGS[policy].partition(":")
    return getattr(importlib.import_module(mod), name)


def _replace(obj: Any, parts: list[str], value: Any, path: str) -> Any:
    if not dataclasses.is_dataclass(obj):
        raise ValueError(f"{path}: {type(obj).__name__} has no fields")
    names = {f.name for f in dataclasses.fields(obj)}
    if parts[0] not in names:
        raise ValueError(
            f"{path}: no field {parts[0]!r} in {type(obj).__name__} ({', '.join(sorted(names))})"
        )
    cur = getattr(obj, parts[0])
    if len(parts) > 1:
        value = _replace(cur, parts[1:], value, path)
    elif isinstance(cur, tuple) and isinstance(value, list):
        value = tuple(value)
    return dataclasses.replace(obj, **{parts[0]: value})


def policy_config(policy: str, changes: Mapping[str, Any]) -> Any:
    """The policy's default config with the dotted-path ``changes`` applied (``ValueError`` naming the
    path on an unknown field or a value the config rejects)."""
    cfg = _config_class(policy)()
    for path, value in changes.items():
        try:
            cfg = _replace(cfg, path.split("."), value, path)
        except Exception as exc:  # the configs' own checks raise various types
            raise ValueError(str(exc) if str(exc).startswith(path) else f"{path}: {exc}") from None
    return cfg


def metric_row(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The known metric columns of a mission's flat metrics dict (missing ones empty, bools as 0/1)."""
    row: dict[str, Any] = {}
    for name in METRICS:
        v = metrics.get(name)
        if isinstance(v, bool):
            v = int(v)
        elif isinstance(v, float) and not math.isfinite(v):
            v = None
        row[name] = v
    return row


def run_spec(spec: RunSpec) -> dict[str, Any]:
    """Run ``spec`` as a mission (no recording, no progress bar) and return its metric row."""
    from coopsim.mission import MissionOptions, run_mission

    opts = dict(spec.overrides)
    changes = opts.pop("policy_config", None)
    if changes:
        config = policy_config(opts.get("policy", "topological"), changes)
        opts["policy_kwargs"] = {**opts.get("policy_kwargs", {}), "config": config}
    ground_changes = opts.pop("ground_policy_config", None)
    if ground_changes:
        opts["ground_policy_kwargs"] = {"config": policy_config(opts["ground_policy"], ground_changes)}
    result = run_mission(spec.scenario, MissionOptions(seed=spec.seed, progress=False, **opts))
    return metric_row(result.metrics)
