"""Summary of a batch: tables per scenario and variant, and bar plots (PNG).

Continuous metrics: mean ± half-width of the 95 % Student-t interval over the runs. Proportions
(:data:`coopsim.eval.metrics.PROPORTIONS`: victims reached / reachable, victims found / total, success):
pooled over the runs — k = Σ numerator, n = Σ denominator — with the 95 % Wilson score interval.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopsim.eval.metrics import PROPORTIONS, mean_ci95, wilson_ci


@dataclass(frozen=True)
class Proportion:
    """A pooled proportion k/n with its 95 % Wilson interval [low, high]."""

    k: int
    n: int
    p: float
    low: float
    high: float


def pooled_proportion(rows: Sequence[dict[str, str]], metric: str) -> Proportion:
    """Pool ``metric`` (a key of :data:`PROPORTIONS`) over ``rows``: k = Σ numerator, n = Σ denominator
    (one per run when the denominator is None), over the rows where both are defined."""
    num, den = PROPORTIONS[metric]
    k = n = 0
    for r in rows:
        a = _num(r.get(num))
        b = _num(r.get(den)) if den is not None else (1.0 if a is not None else None)
        if a is None or b is None:
            continue
        k, n = k + int(round(a)), n + int(round(b))
    p, lo, hi = wilson_ci(k, n)
    return Proportion(k, n, p, lo, hi)


def _num(v: str | None) -> float | None:
    if v is None or v == "":
        return None
    try:
        x = float(v)
    except ValueError:
        return None
    return x


def aggregate(rows: Sequence[dict[str, str]], metrics: Sequence[str]) -> dict[tuple[str, str], dict]:
    """(scenario, variant) → {metric: (mean, half-width, n)} over the runs with status ok; for the
    proportions of :data:`PROPORTIONS` a pooled :class:`Proportion` instead."""
    groups: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        if r.get("status") == "ok":
            groups[(Path(r["scenario"]).stem, r["variant"])].append(r)
    out: dict[tuple[str, str], dict] = {}
    for key, rs in sorted(groups.items()):
        out[key] = {
            m: pooled_proportion(rs, m)
            if m in PROPORTIONS
            else mean_ci95([x for x in (_num(r.get(m)) for r in rs) if x is not None])
            for m in metrics
        }
        out[key]["_runs"] = len(rs)
    return out


def _count(cell: tuple | Proportion) -> int:
    return cell.n if isinstance(cell, Proportion) else cell[2]


def _fmt_cell(cell: tuple | Proportion) -> str:
    if isinstance(cell, Proportion):
        if cell.n == 0:
            return "–"
        return f"{cell.p:.3g} [{cell.low:.2f}, {cell.high:.2f}] ({cell.k}/{cell.n})"
    return _fmt(*cell)


def _fmt(mean: float, half: float, n: int) -> str:
    if n == 0 or math.isnan(mean):
        return "–"
    if math.isnan(half):
        return f"{mean:.3g} (n={n})"
    return f"{mean:.3g} ± {half:.2g} (n={n})"


def write_summary(
    rows: Sequence[dict[str, str]],
    out_dir: Path,
    metrics: Sequence[str],
    plot_metrics: Sequence[str] | None = None,
    title: str = "coopsim evaluation",
    variant_order: Sequence[str] = (),
) -> list[Path]:
    """Write ``summary.md`` and one PNG per plotted metric; returns the files written. Variants are
    listed in ``variant_order`` (e.g. the config's), others after them by name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    rank = {v: i for i, v in enumerate(variant_order)}
    agg = dict(
        sorted(
            aggregate(rows, metrics).items(),
            key=lambda kv: (kv[0][0], rank.get(kv[0][1], len(rank)), kv[0][1]),
        )
    )
    failed = [r for r in rows if r.get("status") != "ok"]
    scenarios = sorted({k[0] for k in agg})
    lines = [
        f"# {title}",
        "",
        f"{len(rows)} runs in the table, {len(failed)} failed. "
        "Cells: mean ± half-width of the 95 % Student-t interval (n runs); proportions "
        f"({', '.join(m for m in PROPORTIONS if m in metrics)}): pooled over the runs, "
        "p [95 % Wilson interval] (k/n).",
        "",
    ]
    for sc in scenarios:
        variants = [k[1] for k in agg if k[0] == sc]
        shown = [m for m in metrics if any(_count(agg[(sc, v)][m]) for v in variants)]
        lines += [
            f"## {sc}",
            "",
            "| variant | runs | " + " | ".join(shown) + " |",
            "|---|---|" + "---|" * len(shown),
        ]
        for v in variants:
            cells = [_fmt_cell(agg[(sc, v)][m]) for m in shown]
            lines.append(f"| {v} | {agg[(sc, v)]['_runs']} | " + " | ".join(cells) + " |")
        lines.append("")
    if failed:
        lines += ["## Failed runs", ""] + [f"- `{r['run_id']}`: {r.get('error', '')}" for r in failed] + [""]
    written = [out_dir / "summary.md"]
    plots = [m for m in (plot_metrics or metrics) if any(_count(agg[k][m]) for k in agg)]
    for m in plots:
        fig, ax = plt.subplots(figsize=(max(4, 1.6 * len(agg)), 3.2))
        labels, means, lo, hi = [], [], [], []
        for (sc, v), d in agg.items():
            labels.append(f"{sc}\n{v}")
            cell = d[m]
            if isinstance(cell, Proportion):
                means.append(cell.p if cell.n else np.nan)
                lo.append(cell.p - cell.low if cell.n else 0.0)
                hi.append(cell.high - cell.p if cell.n else 0.0)
                continue
            mean, half, n = cell
            means.append(mean if n else np.nan)
            e = 0 if n < 2 or math.isnan(half) else half
            lo.append(e)
            hi.append(e)
        ax.bar(range(len(labels)), means, yerr=[lo, hi], capsize=4, color="tab:blue", alpha=0.8)
        ax.set_xticks(range(len(labels)), labels, fontsize=7)
        kind = "pooled, 95 % Wilson interval" if m in PROPORTIONS else "mean ± 95 % CI"
        ax.set(title=f"{m} ({kind})", ylabel=m)
        name = out_dir / f"plot_{m}.png"
        fig.savefig(name, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(name)
        lines.append(f"![{m}]({name.name})")
    (out_dir / "summary.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return written
