"""Means of chosen metric columns of a `coopsim eval` results.csv, per scenario and variant.

    python docs/results/summarize.py docs/results/navigation_v1/results.csv map_purity map_nmi ...

Prints a Markdown table (mean over the runs with a value; n in brackets when some runs lack it).
"""

from __future__ import annotations

import csv
import math
import sys
from collections import defaultdict


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        sys.stderr.write(__doc__)
        return 2
    path, cols = argv[0], argv[1:]
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(fh) if r.get("status") == "ok"]
    missing = [c for c in cols if rows and c not in rows[0]]
    if missing:
        sys.stderr.write(f"{path}: no column(s) {missing}\n")
        return 2
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["scenario"].rsplit("/", 1)[-1].removesuffix(".toml"), r["variant"])].append(r)
    print("| scenario | variant | runs | " + " | ".join(cols) + " |")
    print("|---" * (3 + len(cols)) + "|")
    for (sc, var), rs in sorted(groups.items()):
        cells = []
        for c in cols:
            vals = [float(r[c]) for r in rs if r.get(c) not in (None, "")]
            vals = [v for v in vals if math.isfinite(v)]
            if not vals:
                cells.append("–")
                continue
            m = sum(vals) / len(vals)
            cells.append(f"{m:.3g}" + (f" (n={len(vals)})" if len(vals) < len(rs) else ""))
        print(f"| {sc} | {var} | {len(rs)} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
