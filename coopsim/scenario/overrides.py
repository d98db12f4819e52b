"""Change fields of a loaded scenario by field path, with full re-validation.

For evaluation variants and command-line overrides::

    sc2 = override(sc, {"mission.time_limit_s": 60, "robots[0].sensors.laser.beams": 361})
    path, value = parse_assignment("robots[1].start.z=15")   # value parsed as a TOML literal
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from typing import Any

from coopsim.scenario.io import ScenarioError, format_loc, from_dict, to_dict
from coopsim.scenario.model import Scenario

_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def parse_path(path: str) -> list[str | int]:
    """``"robots[1].sensors.laser.beams"`` -> ``["robots", 1, "sensors", "laser", "beams"]``."""
    parts: list[str | int] = []
    pos = 0
    while pos < len(path):
        m = _TOKEN.match(path, pos)
        if not m or (pos == 0 and path.startswith(".")):
            raise ScenarioError(
                None, [(path, "not a field path (expected e.g. robots[1].sensors.laser.beams)")]
            )
        parts.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
        pos = m.end()
    if not parts or not isinstance(parts[0], str):
        raise ScenarioError(None, [(path, "not a field path (expected e.g. mission.time_limit_s)")])
    return parts


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"key.path=value"``; the value is read as a TOML literal (``60``, ``true``, ``[1, 2]``,
    ``"text"``), and taken as a plain string if it is not one."""
    path, sep, raw = text.partition("=")
    path, raw = path.strip(), raw.strip()
    if not sep or not path:
        raise ScenarioError(None, [("", f"expected FIELD=VALUE, got {text!r}")])
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return path, value


def override(sc: Scenario, changes: Mapping[str, Any]) -> Scenario:
    """A new scenario with the fields at the given paths replaced, validated like a loaded file."""
    label = f"{sc.source or '<scenario>'} (with overrides)"
    data: Any = to_dict(sc)
    for path, value in changes.items():
        try:
            parts = parse_path(path)
        except ScenarioError as exc:
            raise ScenarioError(label, exc.problems) from None
        node = data
        for k, (part, nxt) in enumerate(zip(parts, parts[1:] + [None], strict=True)):
            where = format_loc(tuple(parts[: k + 1]))
            last = nxt is None
            if isinstance(part, int):
                if not isinstance(node, list) or not -len(node) <= part < len(node):
                    raise ScenarioError(label, [(where, "no such list element")])
            elif not isinstance(node, dict):
                raise ScenarioError(label, [(where, "parent is not a table")])
            if last:
                node[part] = value
            else:
                if isinstance(part, str) and part not in node:
                    node[part] = [] if isinstance(nxt, int) else {}
                node = node[part]
    try:
        out = from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(label, exc.problems) from None
    out._source = sc.source
    return out
