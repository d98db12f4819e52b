"""Paired comparison of two variants of an eval batch (docs/evaluation.md's version tables).

Reads a ``coopsim eval`` results.csv, pairs the runs of two variants by (scenario, seed), and writes a
markdown table: each variant's mean over *all* its paired runs, the mean paired difference and the
two-sided Wilcoxon signed-rank p (scipy; "–" when every difference is zero). Runs whose status is not
``ok`` are counted and left out of the pairs.

Run: ``python -m coopsim.experiments.paired docs/results/view_search/results.csv view default
--out docs/results/view_search/paired.md``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: the measures of issue 10's map-quality acceptance, and the task measures beside them
DEFAULT_METRICS = (
    "n_states",
    "map_purity",
    "map_nmi",
    "map_purity_atrv_jr",
    "map_nmi_atrv_jr",
    "map_purity_blimp",
    "map_nmi_blimp",
    "map_cross_kind_share",
    "localization_accuracy",
    "loc_null_grid20",
    "loc_null_one_state",
    "localization_accuracy_heldout",
    "loc_null_grid20_heldout",
    "path_length_ground_m",
    "victims_reached",
    "spl_mean",
    "server_latency_s",
)


def _float(x: str) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def paired_table(path: Path, a: str, b: str, metrics: Sequence[str] = DEFAULT_METRICS) -> str:
    """The markdown table comparing variant ``a`` with ``b`` (see the module docstring)."""
    from scipy.stats import wilcoxon

    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    runs: dict[str, dict[tuple[str, str], dict[str, str]]] = {a: {}, b: {}}
    bad = 0
    for r in rows:
        if r.get("variant") in runs:
            if r.get("status") != "ok":
                bad += 1
                continue
            runs[r["variant"]][(r["scenario"], r["seed"])] = r
    keys = sorted(set(runs[a]) & set(runs[b]), key=lambda k: (k[0], int(k[1])))
    if not keys:
        raise ValueError(f"{path}: no (scenario, seed) has an ok run of both {a!r} and {b!r}")
    seeds = ", ".join(k[1] for k in keys)
    out = [
        f"{len(keys)} pairs (seeds {seeds}); runs not ok left out: {bad}",
        "",
        f"| measure | {a} | {b} | paired difference | Wilcoxon p |",
        "|---|---|---|---|---|",
    ]
    for m in metrics:
        if m not in rows[0]:
            continue
        x = np.array([_float(runs[a][k][m]) for k in keys])
        y = np.array([_float(runs[b][k][m]) for k in keys])
        ok = np.isfinite(x) & np.isfinite(y)
        if not ok.any():
            continue
        d = x[ok] - y[ok]
        p = "–" if np.all(d == 0) else f"{wilcoxon(x[ok], y[ok]).pvalue:.2f}"
        n = "" if ok.all() else f" (n = {int(ok.sum())})"
        out.append(f"| {m}{n} | {x[ok].mean():.3f} | {y[ok].mean():.3f} | {d.mean():+.3f} | {p} |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="a coopsim eval results.csv")
    ap.add_argument("a", help="variant (first column)")
    ap.add_argument("b", help="variant it is compared with (the ablation)")
    ap.add_argument("--out", type=Path, default=None, help="write the table here (markdown)")
    args = ap.parse_args(argv)
    if not args.results.is_file():
        ap.error(f"{args.results}: no such file")
    try:
        table = paired_table(args.results, args.a, args.b)
    except ValueError as exc:
        ap.error(str(exc))
    sys.stdout.write(table)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
