"""``coopsim eval CONFIG.toml``: missions over scenarios × seeds × variants (docs/evaluation.md)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="run a batch of missions and summarise it (mean ± 95%% CI per variant)",
        description="Run every scenario × variant × seed of an evaluation config in parallel worker "
        "processes (or on a Ray cluster), stream one row per run to <out>/results.csv (a re-run skips "
        "finished runs), then write <out>/summary.md and PNG plots. Exit status 1 if some runs failed.",
    )
    p.add_argument(
        "config", type=Path, help="evaluation config (TOML), e.g. configs/eval/team_comparison.toml"
    )
    p.add_argument("--scenarios", nargs="+", metavar="SCENARIO", help="replace the config's scenarios")
    p.add_argument(
        "--seeds", metavar="SEEDS", help="replace the config's seeds: a range '0-19' or a list '0,3,5-7'"
    )
    p.add_argument(
        "--variant",
        action="append",
        metavar="NAME|KEY=VALUE,...",
        help="run only this variant: a config variant's name, or a new one as key=value pairs "
        '(policy=random_walk,team=["ground"],comms_loss=0.3,mission.features=["imu"],name=x); repeatable',
    )
    p.add_argument("--workers", type=int, metavar="N", help="parallel runs (default: the config's, 2)")
    p.add_argument("--backend", choices=("process", "ray"), help="process pool (default) or Ray")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--out", type=Path, help="results folder (default: the config's, or eval_out/<config>)")
    p.add_argument("--time-limit", type=float, metavar="S", help="cap every run's simulated time (s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--summary-only", action="store_true", help="only rewrite summary.md and plots from results.csv"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from coopsim.eval.config import from_dict, read_config, variants_from_args
    from coopsim.eval.metrics import METRICS
    from coopsim.eval.report import write_summary
    from coopsim.eval.runner import EvalError, final_rows, read_results, run_batch

    data = read_config(args.config)
    replace: dict = {}
    if args.scenarios:
        replace["scenarios"] = list(args.scenarios)
    if args.seeds is not None:
        replace["seeds"] = args.seeds
    if args.time_limit is not None:
        replace["time_limit_s"] = float(args.time_limit)
    for key in ("workers", "backend", "address"):
        if getattr(args, key) is not None:
            replace[key] = getattr(args, key)
    if args.variant:
        replace["variants"] = variants_from_args(args.variant, data.get("variants") or {})
    batch = from_dict({**data, **replace}, args.config)
    cfg = batch.config
    out = args.out if args.out is not None else batch.out_dir()
    specs = batch.specs()
    if args.summary_only:
        rows = read_results(out / "results.csv")
        if not rows:
            raise EvalError(f"{out / 'results.csv'}: no results to summarise")
    else:
        print(
            f"{len(specs)} runs: {len(batch.scenarios)} scenario(s) × {len(cfg.variants)} variant(s) × "
            f"{len(cfg.seeds)} seed(s), {cfg.workers} worker(s) on {cfg.backend} → {out}"
        )
        rows = run_batch(
            specs,
            out,
            metric_columns=METRICS,
            workers=cfg.workers,
            backend=cfg.backend,
            address=cfg.address,
            progress=not args.no_progress,
        )
    wanted = {s.run_id for s in specs}
    rows = [r for r in final_rows(rows) if r["run_id"] in wanted]
    files = write_summary(
        rows, out, list(cfg.metrics or METRICS), title=cfg.title, variant_order=list(cfg.variants)
    )
    for f in files:
        print(f"wrote {f}")
    failed = [r for r in rows if r.get("status") != "ok"]
    missing = len(wanted) - sum(r.get("status") == "ok" for r in rows)
    if failed:
        print(f"{len(failed)} run(s) failed (see summary.md); re-run the same command to retry them")
    return 1 if missing else 0
