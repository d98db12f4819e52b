"""Issue 11's figures from a `coopsim eval configs/eval/plan_continuity.toml` results.csv.

    python docs/results/plan_continuity/compare.py docs/results/plan_continuity/results.csv

Per variant: victims reached pooled over the runs with the 95 % Wilson interval
(``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``), mean SPL and the paired Wilcoxon
signed-rank p (by seed) against ``main`` (the ablation) and ``bearing``, the mean of the per-run
``plan_steer_share`` and the pooled share (plan-step ticks / goal-driving ticks over all runs, with the
share without ``link_transit``), ``plan_len_far_mean`` (mean over runs), ``plan_unexperienced_share``,
and the pooled ``steer_counts_*`` split (all ticks of the ground robots, as shares).
"""

from __future__ import annotations

import csv
import math
import sys
from collections import defaultdict

from scipy.stats import binomtest, wilcoxon

SOURCES = (
    "link_heading",
    "plan_state",
    "link_transit",
    "frontier_plan",
    "frontier_heading",
    "explore",
    "bearing",
    "final_approach",
    "victim_camera",
    "unstick",
    "keep_inside",
    "comms_return",
    "look",
    "learn",
)


def _f(r: dict, k: str) -> float:
    try:
        return float(r.get(k, "") or "nan")
    except ValueError:
        return math.nan


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if math.isfinite(x)]
    return sum(xs) / len(xs) if xs else math.nan


def _paired(a: dict[int, float], b: dict[int, float]) -> tuple[float, float, int]:
    seeds = sorted(s for s in a if s in b and math.isfinite(a[s]) and math.isfinite(b[s]))
    d = [a[s] - b[s] for s in seeds]
    if not d or all(x == 0 for x in d):
        return (_mean(d) if d else math.nan), math.nan, len(d)
    return _mean(d), float(wilcoxon([a[s] for s in seeds], [b[s] for s in seeds]).pvalue), len(d)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        sys.stderr.write(__doc__)
        return 2
    with open(argv[0], newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(fh)]
    bad = [r["run_id"] for r in rows if r.get("status") != "ok"]
    rows = [r for r in rows if r.get("status") == "ok"]
    by: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by[r["variant"]].append(r)
    spl = {v: {int(r["seed"]): _f(r, "spl_mean") for r in rs} for v, rs in by.items()}
    reached = {v: {int(r["seed"]): _f(r, "victims_reached") for r in rs} for v, rs in by.items()}
    print(f"runs ok: {len(rows)}, failed: {len(bad)} {bad}")
    print()
    print(
        "| variant | runs | victims reached (pooled, 95 % Wilson) | mean SPL | SPL − main (Wilcoxon p) | "
        "SPL − bearing (p) | reached − main (p) | plan-steered share (mean of runs / pooled / pooled "
        "without link_transit) | plan length, goals > 30 m | plans with an unexperienced link |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for v, rs in by.items():
        k = int(sum(_f(r, "victims_reached") for r in rs))
        n = int(sum(_f(r, "victims_reachable") for r in rs))
        ci = binomtest(k, n).proportion_ci(method="wilson") if n else None
        goal = sum(_f(r, "goal_driving_ticks") for r in rs if math.isfinite(_f(r, "goal_driving_ticks")))
        # steer_counts_* are all ticks; the goal ticks' split is only in the share: pooled = weighted mean
        share_pooled = (
            sum(
                _f(r, "plan_steer_share") * _f(r, "goal_driving_ticks")
                for r in rs
                if math.isfinite(_f(r, "plan_steer_share"))
            )
            / goal
            if goal
            else math.nan
        )
        dm = _paired(spl[v], spl["main"]) if "main" in spl and v != "main" else (math.nan, math.nan, 0)
        db = (
            _paired(spl[v], spl["bearing"])
            if "bearing" in spl and v != "bearing"
            else (math.nan, math.nan, 0)
        )
        dr = (
            _paired(reached[v], reached["main"])
            if "main" in reached and v != "main"
            else (math.nan,) * 2 + (0,)
        )
        ci_s = f"[{ci.low:.2f}, {ci.high:.2f}]" if ci else ""
        spl_m = _mean([_f(r, "spl_mean") for r in rs])
        print(
            f"| {v} | {len(rs)} | {k}/{n} = {k / n:.2f} {ci_s} | {spl_m:.3f} | "
            f"{dm[0]:+.3f} ({dm[1]:.2f}) | {db[0]:+.3f} ({db[1]:.2f}) | {dr[0]:+.2f} ({dr[1]:.2f}) | "
            f"{_mean([_f(r, 'plan_steer_share') for r in rs]):.2f} / {share_pooled:.2f} / "
            f"{_pooled_without_transit(rs):.2f} | "
            f"{_mean([_f(r, 'plan_len_far_mean') for r in rs]):.2f} | "
            f"{_mean([_f(r, 'plan_unexperienced_share') for r in rs]):.3f} |"
        )
    print()
    print("Steering split, all ground-robot ticks pooled over the runs (share of ticks):")
    print()
    print("| variant | " + " | ".join(SOURCES) + " |")
    print("|---|" + "---|" * len(SOURCES))
    for v, rs in by.items():
        tot = {s: sum(_f(r, f"steer_counts_{s}") for r in rs) for s in SOURCES}
        all_ = sum(x for x in tot.values() if math.isfinite(x))
        print(f"| {v} | " + " | ".join(f"{tot[s] / all_:.3f}" for s in SOURCES) + " |")
    print()
    print("Per run (seed: reached, SPL, plan_steer_share, plan_len_far_mean):")
    for v, rs in by.items():
        cells = ", ".join(
            f"{r['seed']}: {int(_f(r, 'victims_reached'))}, {_f(r, 'spl_mean'):.2f}, "
            f"{_f(r, 'plan_steer_share'):.2f}, {_f(r, 'plan_len_far_mean'):.2f}"
            for r in sorted(rs, key=lambda r: int(r["seed"]))
        )
        print(f"- {v}: {cells}")
    return 0


def _pooled_without_transit(rs: list[dict]) -> float:
    """Pooled plan share minus the link_transit ticks (the transit ticks are all goal ticks: the
    hold is used only toward a victim)."""
    goal = sum(_f(r, "goal_driving_ticks") for r in rs)
    plan = sum(_f(r, "plan_steer_share") * _f(r, "goal_driving_ticks") for r in rs)
    tr = sum(_f(r, "steer_counts_link_transit") for r in rs)
    return (plan - tr) / goal if goal else math.nan


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
