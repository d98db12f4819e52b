"""``coopsim run SCENARIO``: run a mission end to end with a progress bar; write the recording and report.

See docs/mission.md. Exit status 0 when the run finished (whatever it found, a flip included: the report
says failure), 2 on a user error.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a mission (robots + mapping server + radio) and write a recording and a report",
        description="Run SCENARIO to its end: the robots' agents, the mapping server (in this process, or "
        "`coopsim serve` at --server ADDRESS), the radio links of the scenario. Writes a Rerun recording "
        "(--record) and a report (report.json, report.md, PNG plots) into --out.",
    )
    p.add_argument("scenario", help="scenario file or shipped scenario name (see `coopsim scenario list`)")
    p.add_argument("--seed", type=int, default=None, help="seed of the run (default: the scenario's seed)")
    p.add_argument("--record", type=Path, default=None, metavar="RUN.rrd", help="write a Rerun recording")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="report folder, also gets map.topomap, the final map for a warm start (default: <recording "
        "stem>_report/ next to --record, else run_report/)",
    )
    p.add_argument(
        "--server",
        default="inproc",
        metavar="inproc|ADDRESS",
        help="in-process mapping server (default) or the Zenoh address of `coopsim serve`",
    )
    p.add_argument(
        "--server-credentials",
        default=None,
        metavar="FILE",
        help="with --server tls/HOST:PORT: TOML naming the robots' users file (robot_id:password) and "
        "the CA certificate that pins the server (docs/protocol.md, identity and access)",
    )
    p.add_argument(
        "--team",
        action="append",
        default=None,
        metavar="ROBOT[,ROBOT...]",
        help="robots to keep: scenario name, agent name or kind; a comma list and/or repeated "
        "(--team ground,blimp or --team ground --team blimp)",
    )
    p.add_argument("--policy", default="topological", help="registered policy (default: topological)")
    p.add_argument(
        "--ground-policy",
        default=None,
        metavar="NAME",
        help="policy of the ground robots (ATRV-Jr); --policy then drives the blimps (default: --policy)",
    )
    p.add_argument(
        "--no-stop-when-reached",
        dest="stop_when_reached",
        action="store_false",
        help="run to the time limit even when every ground-reachable victim has been reached and every "
        "victim found (default: the run ends then)",
    )
    p.add_argument("--time-limit", type=float, default=None, metavar="S", help="stop after S sim seconds")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override a scenario field, e.g. --set mission.time_limit_s=120 (repeatable)",
    )
    p.add_argument("--no-radio", action="store_true", help="perfect links instead of the scenario's comms")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--print-features",
        action="store_true",
        help="print the scenario's global feature names (for `coopsim serve --feature-names`) and exit",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from coopsim.mission import MissionOptions, run_mission
    from coopsim.scenario import parse_assignment

    if args.print_features:
        from coopsim.agents.topological import global_feature_names
        from coopsim.scenario import load

        print(",".join(global_feature_names(load(args.scenario))))
        return 0

    overrides = {}
    for text in args.set:
        try:
            k, v = parse_assignment(text)
        except (ValueError, CoopsimError) as exc:
            raise CoopsimError(f"--set {text!r}: {exc}") from None
        overrides[k] = v
    out = args.out
    if out is None:
        out = args.record.with_name(args.record.stem + "_report") if args.record else Path("run_report")
    opts = MissionOptions(
        seed=args.seed,
        team=tuple(t.strip() for a in args.team for t in a.split(",") if t.strip()) if args.team else None,
        policy=args.policy,
        ground_policy=args.ground_policy,
        stop_when_reached=args.stop_when_reached,
        overrides=overrides,
        record=args.record,
        out_dir=out,
        server=args.server,
        server_credentials=args.server_credentials,
        progress=not args.no_progress,
        time_limit_s=args.time_limit,
        radio=not args.no_radio,
    )
    result = run_mission(args.scenario, opts)
    m = result.metrics
    reached = ""
    if "victims_reachable" in m:
        reached = (
            f"{m['victims_reached']}/{m['victims_reachable']} reachable victims reached "
            f"(mean SPL {m['spl_mean']:.2f}), "
        )
    print(
        f"{m['scenario']} seed {m['seed']}: {m['victims_found']}/{m['victims_total']} victims found, "
        f"{reached}{m['n_states']} states, {m['sim_time_s']:.0f} s simulated in {m['wall_s']:.0f} s "
        f"(x{m['real_time_factor']:.1f}), ended: {m['ended']}"
    )
    if m.get("failure_reason"):
        print(f"FAILURE: {m['failure_reason']}")
    print(f"report: {result.report_path}")
    if result.map_path is not None:
        print(f'map: {result.map_path} (warm start: mission.start = "warm", mission.map_file)')
    if result.record_path is not None:
        print(f"recording: {result.record_path}")
    return 0
