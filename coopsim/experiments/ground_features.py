"""Which ground-robot feature groups describe places? (issue 10; docs/features.md, "Which ground
features describe places").

The ATRV-Jr is driven over the whole site by the oracle ground policy (the true obstacle grid: it
visits every victim, so the data cover the site, not just the start), with the topological blimp as
in every mission. Every fourth control tick (2 Hz)'s raw sensor data are kept with the true position. Each
candidate group of :func:`coopsim.agents.learning.candidate_extractors` is extracted (bases such as
the H-S projection learned on the first ``n_basis`` samples, as a 40-s learning phase would), and a
:class:`~coopsim.topo.dynamic_em.DynamicEM` map is fitted on the standardised rows of each group and
of a few group pairs; its states are scored against the scenario's true places (purity, NMI — the
map measures of :mod:`coopsim.eval.map_measures`) and by a held-out localization: a map fitted on
alternate 10-s blocks, its states mapped to places by majority on those blocks, scored on the others.

Run: ``python -m coopsim.experiments.ground_features --out docs/results/ground_features.json``
(two missions, ~10 min on two cores).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coopsim.agents.base import register
from coopsim.agents.learning import candidate_extractors, raw_inputs
from coopsim.baselines import OracleConfig, OraclePolicy
from coopsim.eval.map_measures import mapped_accuracy, partition_scores
from coopsim.eval.metrics import place_labels
from coopsim.features import FeatureSpace
from coopsim.mission import MissionOptions, run_mission
from coopsim.scenario import load
from coopsim.topo.dynamic_em import DynamicEM

log = logging.getLogger(__name__)

#: the feature sets scored (groups joined by "+")
FEATURE_SETS = (
    "laser.free_area",
    "sonar.free_area",
    "ring.free_area",
    "cam.hspca",
    "cam.sat",
    "laser.free_area+sonar.free_area",
    "laser.free_area+cam.hspca",
)

_RECORDERS: list[_RecordingOracle] = []


class _RecordingOracle(OraclePolicy):
    """The oracle ground policy, keeping every ``every``-th tick's raw data and true position."""

    every = 4

    def __init__(self, config: OracleConfig | None = None) -> None:
        super().__init__(config)
        self.rows: list[tuple[dict[str, Any], np.ndarray]] = []
        self._n = 0
        _RECORDERS.append(self)

    def act(self, obs: Any, view: Any) -> np.ndarray:
        self._n += 1
        if view.kind == "atrv_jr" and self._n % self.every == 0:
            self.rows.append((raw_inputs(obs, view.pose), self._pose(view)[:2].copy()))
        return super().act(obs, view)


@register("recording_oracle")
def _recording_oracle(config: OracleConfig | None = None, **_: Any) -> _RecordingOracle:
    return _RecordingOracle(config)


def collect(scenario: str, seed: int) -> tuple[list[dict[str, Any]], np.ndarray]:
    """(raw samples, true xy) of the oracle-driven ATRV-Jr over one whole mission."""
    _RECORDERS.clear()
    run_mission(
        scenario, MissionOptions(seed=seed, ground_policy="recording_oracle", stop_when_reached=False)
    )
    rows = [r for rec in _RECORDERS for r in rec.rows]
    return [r for r, _ in rows], np.array([xy for _, xy in rows])


def true_places(scenario: str, xy: np.ndarray) -> np.ndarray:
    """Index of the scenario place holding each position (-1 outside every place)."""
    return place_labels(xy, [p.polygon for p in load(scenario).places])


def score(x: np.ndarray, y: np.ndarray, random_state: int = 0) -> dict[str, float]:
    """DynamicEM map of x (rows with some dimension present, inside a place) against places y."""
    keep = (y >= 0) & np.isfinite(x).any(axis=1)
    x, y = x[keep], y[keep]
    x = (x - np.nanmean(x, axis=0)) / (np.nanstd(x, axis=0) + 1e-9)
    x = x[:, np.isfinite(x).any(axis=0)]
    em = DynamicEM(random_state=random_state).fit(x)
    part = partition_scores(em.predict(x), y)
    train = (np.arange(len(y)) // 20) % 2 == 0  # alternate 10-s blocks (2 Hz rows)
    em2 = DynamicEM(random_state=random_state).fit(x[train])
    acc = mapped_accuracy(em2.predict(x), y, fit=train, score=~train)
    return {
        "rows": int(len(y)),
        "dims": int(x.shape[1]),
        "states": int(em.n_states_),
        "purity": round(part["purity"], 3),
        "nmi": round(part["nmi"], 3),
        "heldout_localization": round(acc, 3),
        "majority_place_share": round(float(np.bincount(y).max() / len(y)), 3),
    }


def run(scenario: str, seed: int, n_basis: int, feature_sets: Sequence[str]) -> dict[str, Any]:
    raws, xy = collect(scenario, seed)
    y = true_places(scenario, xy)
    exts = [e for e in candidate_extractors("atrv_jr") if e.name != "gps"]
    for e in exts:
        fit = getattr(e, "fit", None)
        if callable(fit):
            fit([e.read(r) for r in raws[:n_basis] if e.read(r) is not None])
    space = FeatureSpace(exts)
    x = np.stack([space.extract(r) for r in raws])
    by_name = {e.name: e for e in exts}
    out: dict[str, Any] = {"scenario": scenario, "seed": seed, "n_basis": n_basis, "sets": {}}
    for fs in feature_sets:
        cols = np.concatenate([space.indices(by_name[g].dim_names) for g in fs.split("+")])
        out["sets"][fs] = score(x[:, cols], y)
        log.info("%s %s: %s", scenario, fs, out["sets"][fs])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["earthquake", "river"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--n-basis", type=int, default=80, help="samples the learned bases are fitted on")
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    results = [run(s, args.seed, args.n_basis, FEATURE_SETS) for s in args.scenarios]
    text = json.dumps(results, indent=1)
    if args.out is not None:
        args.out.write_text(text + "\n")
    else:
        sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
