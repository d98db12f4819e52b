"""The table of docs/evaluation.md "v4": map and localization measures of the runs in this folder.

    python docs/results/shared_surface/table.py

Each run is a ``report.json`` of ``coopsim run`` (``*_before.json``: commit 1784c30, before the shared
surface group, which is what ``learning.shared_surface = false`` switches back to;
``*_default.json``: commit 069f4bb, the default with it) or a ``results.csv`` row of ``coopsim eval
configs/eval/shared_surface.toml --variant no_surface`` (``*_no_surface.csv``, commit 069f4bb).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

COLS = (
    "n_states",
    "map_purity",
    "map_nmi",
    "map_purity_atrv_jr",
    "map_purity_blimp",
    "map_cross_kind_share",
    "localization_accuracy",
    "loc_null_grid20",
    "loc_null_one_state",
    "victims_reached",
    "spl_mean",
)


def rows(folder: Path) -> list[tuple[str, dict]]:
    out = []
    for p in sorted(folder.glob("*.json")):
        out.append((p.stem, json.loads(p.read_text())["metrics"]))
    for p in sorted(folder.glob("*.csv")):
        with p.open(newline="") as fh:
            out += [(p.stem, r) for r in csv.DictReader(fh)]
    return out


def main() -> int:
    folder = Path(__file__).resolve().parent
    sys.stdout.write("| run | " + " | ".join(COLS) + " |\n|---|" + "---|" * len(COLS) + "\n")
    for name, m in rows(folder):
        cells = []
        for c in COLS:
            v = m.get(c)
            cells.append("–" if v in (None, "") else f"{float(v):.2f}" if "." in str(v) else str(v))
        sys.stdout.write(f"| {name} | " + " | ".join(cells) + " |\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
