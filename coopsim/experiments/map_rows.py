"""The rows a mission's mapping server stored, with each row's true place, for offline map studies
(docs/mapping.md, "The BIC price with missing data").

``dump``: runs one mission (the ``coopsim run`` defaults, no early stop, no recording) and writes an
npz: ``X`` (rows x the final map's dims; NaN = not observed), ``names``, ``robot``, ``kind``, ``t``,
``place`` (index into ``places``; -1 outside every place), ``xy`` (the robot's true position) —
every ``--every``-th row of those in some place.

``compare``: fits :class:`~coopsim.topo.dynamic_em.DynamicEM` on such a file's rows with the
missing-data-aware structure search and without it (``missing_aware``; ``--variants`` picks other
settings, e.g. the per-view search ``view``), for a few seeds, and reports
the states and each kind's purity and NMI against the true places (the pooled ones beside them);
beside them scikit-learn's ``GaussianMixture`` on each kind's rows alone, for 5 to 30 components.

Run: ``python -m coopsim.experiments.map_rows dump earthquake --seed 2 --every 2 --out
tests/data/earthquake_seed2_rows.npz`` (one mission, a few CPU minutes), then ``python -m
coopsim.experiments.map_rows compare tests/data/earthquake_seed2_rows.npz --out
docs/results/missing_aware_rows.json``.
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

from coopsim.eval.map_measures import partition_scores
from coopsim.topo.dynamic_em import DynamicEM

log = logging.getLogger(__name__)


def dump(scenario: str, seed: int, out: Path, every: int = 1) -> dict[str, Any]:
    """Run the mission and write its stored rows (see the module docstring); returns what was written."""
    from coopsim.eval import map_measures as mm
    from coopsim.mission import MissionOptions, _Mission
    from coopsim.scenario import load

    sc = load(scenario)
    run = _Mission(sc, MissionOptions(seed=seed, stop_when_reached=False))
    try:
        run.loop()
    finally:
        run.close()
    rows = mm._stored_rows(run)
    if rows is None:
        raise RuntimeError(f"{scenario} seed {seed}: the server built no map")
    places = [p.polygon for p in sc.places]
    lab = mm._true_places(run, rows["robot"], rows["t"], places)
    keep = np.flatnonzero(lab >= 0)[::every]
    out_d = {
        "X": rows["X"][keep],
        "names": np.array(list(rows["map"].feature_names)),
        "robot": rows["robot"][keep],
        "kind": np.array([run.kinds.get(str(r), "") for r in rows["robot"][keep]]),
        "t": rows["t"][keep],
        "place": lab[keep],
        "places": np.array([p.name for p in sc.places]),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **out_d)
    return out_d


#: the DynamicEM settings ``compare --variants`` can fit (names as in the docs' tables)
VARIANTS: dict[str, dict[str, Any]] = {
    "missing_aware": {"missing_aware": True},
    "full_price": {"missing_aware": False},
    "view": {"view_search": True, "view_weights": True},
    "view_search": {"view_search": True},
    "view_weights": {"view_weights": True},
}


def fit_scores(data: Any, missing_aware: bool, random_state: int, **em_params: Any) -> dict[str, float]:
    """One DynamicEM fit on the rows of ``data`` (a :func:`dump` file's arrays): states, pooled and
    per-kind purity / NMI of the rows' most probable states against their places, the rows of each
    kind in states where that kind holds the majority (``own_share_<kind>``), and the fit's CPU
    seconds."""
    import time

    X, kind, place = np.asarray(data["X"]), np.asarray(data["kind"]), np.asarray(data["place"])
    t0 = time.process_time()
    em = DynamicEM(random_state=random_state, missing_aware=missing_aware, **em_params).fit(X)
    cpu = time.process_time() - t0
    states = em.predict(X)
    out: dict[str, float] = {"states": int(em.n_states_), "cpu_s": round(cpu, 2)}
    kinds = np.unique(kind)
    count = np.array([[np.sum((states == j) & (kind == k)) for k in kinds] for j in range(em.n_states_)])
    for c, k in enumerate(kinds):
        mine = count[:, c] >= count.max(axis=1)
        out[f"own_share_{k}"] = round(float(count[mine, c].sum() / max(count[:, c].sum(), 1)), 3)
    for k, sel in (("pooled", np.ones(len(X), dtype=bool)), *((str(k), kind == k) for k in np.unique(kind))):
        s = partition_scores(states[sel], place[sel])
        out[f"purity_{k}"], out[f"nmi_{k}"] = round(s["purity"], 3), round(s["nmi"], 3)
    return out


def kind_baselines(data: Any, components: Sequence[int], random_state: int = 0) -> list[dict[str, Any]]:
    """scikit-learn's ``GaussianMixture`` (full covariances) on each kind's rows alone, on the dims
    every row of that kind observes: purity / NMI against the places and BIC, per number of
    components — what a mixture of that size can do on one kind's view, for the maps' per-kind
    figures."""
    from sklearn.mixture import GaussianMixture

    X, kind, place = np.asarray(data["X"]), np.asarray(data["kind"]), np.asarray(data["place"])
    out = []
    for k in np.unique(kind):
        Xk = X[kind == k]
        Xk = Xk[:, ~np.isnan(Xk).any(axis=0)]
        Xk = (Xk - Xk.mean(axis=0)) / (Xk.std(axis=0) + 1e-9)
        for n in components:
            gm = GaussianMixture(n, reg_covar=1e-3, random_state=random_state).fit(Xk)
            s = partition_scores(gm.predict(Xk), place[kind == k])
            out.append(
                {
                    "kind": str(k),
                    "components": int(n),
                    "purity": round(s["purity"], 3),
                    "nmi": round(s["nmi"], 3),
                    "bic": round(float(gm.bic(Xk)), 1),
                }
            )
    return out


def compare(
    path: Path, seeds: Sequence[int], variants: Sequence[str] = ("missing_aware", "full_price")
) -> dict[str, Any]:
    """:func:`fit_scores` for each of ``variants`` (names of :data:`VARIANTS`; by default with and
    without the missing-data-aware search), per seed, and the per-kind :func:`kind_baselines` (5, 10,
    15, 20, 30 components)."""
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    res: dict[str, Any] = {"file": str(path), "rows": int(len(data["X"])), "fits": []}
    for seed in seeds:
        for name in variants:
            params = dict(VARIANTS[name])
            aware = bool(params.pop("missing_aware", False))
            r = {"random_state": int(seed), "variant": name, "missing_aware": aware}
            r.update(fit_scores(data, aware, seed, **params))
            log.info("%s", r)
            res["fits"].append(r)
    res["gaussian_mixture_per_kind"] = kind_baselines(data, (5, 10, 15, 20, 30))
    return res


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump", help="run a mission, write its stored rows")
    d.add_argument("scenario")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--every", type=int, default=1, help="keep every n-th row (default 1)")
    d.add_argument("--out", type=Path, required=True)
    c = sub.add_parser("compare", help="DynamicEM with and without the missing-data-aware search")
    c.add_argument("rows", type=Path)
    c.add_argument("--seeds", default="0,1,2", help="comma-separated random states (default 0,1,2)")
    c.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    c.add_argument(
        "--variants",
        default="missing_aware,full_price",
        help=f"comma-separated DynamicEM settings among {', '.join(VARIANTS)} (default: the first two)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.cmd == "dump":
        if args.every < 1:
            ap.error("--every must be >= 1")
        got = dump(args.scenario, args.seed, args.out, args.every)
        sys.stdout.write(f"wrote {len(got['X'])} rows x {got['X'].shape[1]} dims to {args.out}\n")
        return 0
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants:
        ap.error(f"--variants: unknown {unknown}; choose among {', '.join(VARIANTS)}")
    if not args.rows.is_file():
        ap.error(f"{args.rows}: no such file")
    res = compare(args.rows, seeds, variants)
    for r in res["fits"] + res["gaussian_mixture_per_kind"]:
        sys.stdout.write(json.dumps(r) + "\n")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
