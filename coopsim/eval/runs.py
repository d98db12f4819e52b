"""The run function of an evaluation batch: one :class:`RunSpec` → one mission → one metric row.

:func:`run_spec` is what the workers import by name (``coopsim.eval.runs:run_spec``); everything the
mission needs — the PyBullet client, the server and its transport — is created inside the call, in the
worker, never inherited from the parent process.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from coopsim.eval.metrics import METRICS
from coopsim.eval.runner import RunSpec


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

    options = MissionOptions(seed=spec.seed, progress=False, **spec.overrides)
    result = run_mission(spec.scenario, options)
    return metric_row(result.metrics)
