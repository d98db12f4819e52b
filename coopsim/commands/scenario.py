"""``coopsim scenario list | check FILE... | schema | show FILE``."""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter

from coopsim.errors import CoopsimError
from coopsim.scenario import Scenario, ScenarioError, json_schema_text, load, to_toml


def _quiet_broken_pipe() -> None:
    """Output piped into ``head`` & co.: stop writing quietly instead of a BrokenPipeError traceback."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def summary(sc: Scenario) -> str:
    """One line: name, robots, victims, size, duration."""
    kinds = Counter(r.kind for r in sc.robots)
    robots = ", ".join(f"{n} {k}" for k, n in kinds.items())
    covered = sum(v.covered for v in sc.victims)
    victims = f"{len(sc.victims)} victims" + (f" ({covered} covered)" if covered else "")
    w, h = sc.site.size
    return (
        f"{sc.name}, {len(sc.robots)} robot{'s' if len(sc.robots) != 1 else ''} ({robots}), {victims}, "
        f"{w:g} x {h:g} m, {sc.mission.time_limit_s:g} s, goal {sc.mission.goal}, {sc.mission.start} start"
    )


def _list(args: argparse.Namespace) -> int:
    from coopsim.resources import shipped_scenarios

    try:
        files = shipped_scenarios()
    except FileNotFoundError as exc:
        raise CoopsimError(str(exc)) from None
    for path in files:
        try:
            sc = load(path)
            print(f"{path.stem:<16} {sc.description}")
        except ScenarioError as exc:
            print(f"{path.stem:<16} (invalid: {exc})")
    return 0


def _check(args: argparse.Namespace) -> int:
    from coopsim.resources import shipped_scenarios

    files = args.files or [str(p) for p in shipped_scenarios()]
    status = 0
    for name in files:
        try:
            sc = load(name)
            _check_map_file(sc)
        except CoopsimError as exc:
            print(f"coopsim: error: {exc}", file=sys.stderr)
            status = 2
            continue
        print(f"{name}: ok, {summary(sc)}")
    return status


def _check_map_file(sc: Scenario) -> None:
    """A warm start's map file must be a readable map (loading a scenario only checks that it exists)."""
    if sc.mission.start != "warm" or sc.map_path is None:
        return
    from coopsim.topo.map import MapFileError, TopologicalMap

    try:
        TopologicalMap.load(sc.map_path)
    except MapFileError as exc:
        raise ScenarioError(sc.source, [("mission.map_file", str(exc))]) from None


def _schema(args: argparse.Namespace) -> int:
    try:
        print(json_schema_text())
    except BrokenPipeError:
        _quiet_broken_pipe()
    return 0


def _show(args: argparse.Namespace) -> int:
    text = to_toml(load(args.file))
    try:
        sys.stdout.write(text)
    except BrokenPipeError:
        _quiet_broken_pipe()
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "scenario",
        help="list, check and describe scenario files",
        description="Scenario files (TOML, see docs/scenario-format.md).",
    )
    sub = p.add_subparsers(dest="scenario_command", metavar="ACTION")
    sub.required = True

    q = sub.add_parser("list", help="list the shipped scenarios with their description")
    q.set_defaults(func=_list)

    q = sub.add_parser(
        "check",
        help="validate scenario files (exit 2 if any is invalid)",
        description="Validate each FILE (a path or a shipped scenario name) and print one summary line "
        "per file; invalid files are reported on stderr and the exit status is 2. No FILE: check all "
        "shipped scenarios.",
    )
    q.add_argument("files", nargs="*", metavar="FILE")
    q.set_defaults(func=_check)

    q = sub.add_parser("schema", help="print the JSON Schema of the scenario format")
    q.set_defaults(func=_schema)

    q = sub.add_parser("show", help="print a scenario as fully resolved TOML (all defaults filled in)")
    q.add_argument("file", metavar="FILE")
    q.set_defaults(func=_show)
