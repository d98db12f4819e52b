"""coopsim.experiments.paired: the paired variant table of docs/evaluation.md's version entries."""

from __future__ import annotations

import csv

import pytest
from scipy.stats import wilcoxon

from coopsim.experiments.paired import main, paired_table


def _write(path, rows):
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path


def test_paired_table_pairs_by_seed_and_leaves_failed_runs_out(tmp_path):
    a = [0.9, 0.8, 0.7, 0.96, 0.6]
    b = [0.5, 0.6, 0.65, 0.7, 0.1]
    grid = [0.8, 0.8, 0.8, 0.8, 0.8]
    rows = []
    for s in range(5):
        for v, x in (("new", a[s]), ("old", b[s])):
            rows.append(
                {
                    "scenario": "earthquake",
                    "variant": v,
                    "seed": str(s),
                    "status": "ok",
                    "map_purity": str(x),
                    "localization_accuracy": str(x),
                    "loc_null_grid20": str(grid[s]),
                }
            )
    rows[-1]["status"] = "error"  # old, seed 4: its pair is left out
    text = paired_table(_write(tmp_path / "r.csv", rows), "new", "old")
    assert text.startswith("4 pairs (seeds 0, 1, 2, 3); runs not ok left out: 1")
    p = wilcoxon(a[:4], b[:4]).pvalue
    ma, mb = sum(a[:4]) / 4, sum(b[:4]) / 4
    assert f"| map_purity | {ma:.3f} | {mb:.3f} | {ma - mb:+.3f} | {p:.2f} |" in text
    assert "| loc_minus_grid20 | 0.040 | -0.188 | +0.228 |" in text
    with pytest.raises(ValueError, match="no \\(scenario, seed\\)"):
        paired_table(tmp_path / "r.csv", "new", "nope")
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "missing.csv"), "new", "old"])
    assert exc.value.code == 2
