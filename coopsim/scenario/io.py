"""Reading and writing scenario files, and turning validation failures into readable errors."""

from __future__ import annotations

import difflib
import json
import logging
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, ValidationError

from coopsim.errors import CoopsimError
from coopsim.scenario.limits import TomlLimitError, parse_toml
from coopsim.scenario.model import Scenario

log = logging.getLogger(__name__)


class ScenarioError(CoopsimError):
    """A scenario file that cannot be used. ``problems`` holds ``(field path, message)`` pairs."""

    def __init__(self, file: str | Path | None, problems: list[tuple[str, str]]):
        self.file = str(file) if file is not None else "<scenario>"
        self.problems = problems
        lines = [f"{path}: {msg}" if path else msg for path, msg in problems]
        where = f"{file}: " if file is not None else ""  # no file: the caller names the source
        if len(lines) == 1:
            text = f"{where}{lines[0]}"
        else:
            text = f"{where}{len(lines)} problems:\n" + "\n".join(f"  {line}" for line in lines)
        super().__init__(text)


# ---------------------------------------------------------------------------------------- field paths


def format_loc(loc: tuple[int | str, ...]) -> str:
    """``('robots', 1, 'sensors', 'laser', 'beams')`` -> ``robots[1].sensors.laser.beams``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _unwrap(tp: Any) -> Any:
    """Strip Annotated / Optional / unions down to a model class or container type."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp
            tp = args[0]
        else:
            return tp


def model_at(loc: tuple[int | str, ...], root: type[BaseModel] = Scenario) -> type[BaseModel] | None:
    """The model class that holds the fields at ``loc`` (None if ``loc`` does not lead to a model)."""
    tp: Any = root
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(part, int):
            if typing.get_origin(tp) in (tuple, list):
                tp = typing.get_args(tp)[0]
            else:
                return None
        elif isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            tp = tp.model_fields[part].annotation
        else:
            return None
    tp = _unwrap(tp)
    return tp if isinstance(tp, type) and issubclass(tp, BaseModel) else None


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _describe(err: Mapping[str, Any]) -> list[tuple[str, str]]:
    loc = tuple(err.get("loc", ()))
    kind = err.get("type", "")
    msg = str(err.get("msg", ""))
    if kind == "extra_forbidden":
        key = str(loc[-1]) if loc else "?"
        model = model_at(loc[:-1])
        allowed = sorted(model.model_fields) if model else []
        hint = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
        text = f"unknown key {key!r}"
        if hint:
            text += f"; did you mean {hint[0]!r}?"
        if allowed:
            text += f" (expected one of: {', '.join(allowed)})"
        return [(format_loc(loc), text)]
    if kind == "missing":
        return [(format_loc(loc), "missing required field")]
    if kind == "value_error":
        # model validators report "<sub path>: <message>" lines; join them to the location
        text = msg.removeprefix("Value error, ")
        out = []
        for line in text.split("\n"):
            sub, sep, rest = line.partition(": ")
            if sep and sub and " " not in sub:
                path = format_loc(loc)
                path = f"{path}.{sub}" if path and not sub.startswith("[") else (path + sub if path else sub)
                out.append((path, rest))
            else:
                out.append((format_loc(loc), line))
        return out
    text = msg
    if "input" in err and kind not in ("model_type", "dict_type"):
        text += f" (got {_short(err['input'])})"
    elif kind in ("model_type", "dict_type"):
        text = f"expected a table, got {_short(err.get('input'))}"
    return [(format_loc(loc), text)]


# ------------------------------------------------------------------------------------------ load/dump


def from_dict(data: Mapping[str, Any], source: str | Path | None = None) -> Scenario:
    """Validate a TOML-shaped mapping into a :class:`Scenario` (raises :class:`ScenarioError`)."""
    try:
        sc = Scenario.model_validate(dict(data))
    except ValidationError as exc:
        problems: list[tuple[str, str]] = []
        for err in exc.errors(include_url=False):
            problems += _describe(err)
        raise ScenarioError(source, problems) from None
    if source is not None:
        sc._source = Path(source).resolve()
    return sc


def loads(text: str, source: str | Path | None = None) -> Scenario:
    """Parse and validate scenario TOML text."""
    try:
        data = parse_toml(text)
    except TomlLimitError as exc:
        raise ScenarioError(source, [(exc.field, exc.message)]) from None
    return from_dict(data, source)


def load(path: str | Path) -> Scenario:
    """Load a scenario file; ``path`` may also be a shipped scenario name (``"earthquake"``)."""
    from coopsim.resources import scenario_path

    try:
        p = scenario_path(str(path))
    except FileNotFoundError:
        why = "is a directory, not a scenario file" if Path(path).is_dir() else "no such file"
        raise ScenarioError(path, [("", f"{why} (and no shipped scenario of that name)")]) from None
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(p, [("", f"cannot read file: {exc}")]) from None
    sc = loads(text, p)
    mp = sc.map_path
    if sc.mission.start == "warm" and mp is not None and not mp.is_file():
        raise ScenarioError(p, [("mission.map_file", f"map file {str(mp)!r} not found")])
    log.debug("loaded scenario %s from %s", sc.name, p)
    return sc


def to_dict(sc: Scenario) -> dict[str, Any]:
    """A TOML-ready mapping (None values and empty lists left out)."""
    data = sc.model_dump(mode="json", exclude_none=True)
    return {k: v for k, v in data.items() if v != []}


def _compact_arrays(text: str, width: int = 100) -> str:
    """Put tomli-w's one-item-per-line arrays on one line each (``size = [100.0, 80.0]``); an array of
    arrays too long for ``width`` keeps one inner array per line. Returns ``text`` unchanged if the
    result would not parse to the same data."""
    out: list[str] = []
    stack: list[tuple[str, list[str]]] = []  # (prefix, items) of the arrays being collected
    for line in text.split("\n"):
        s = line.strip()
        if not stack:
            if line.endswith("= ["):
                stack.append((line[:-1], []))
            else:
                out.append(line)
            continue
        if s == "[":
            stack.append(("", []))
        elif s in ("]", "],"):
            prefix, items = stack.pop()
            one_line = "[" + ", ".join(items) + "]"
            if stack:
                stack[-1][1].append(one_line)
            elif len(prefix) + len(one_line) <= width or not all(i.startswith("[") for i in items):
                out.append(prefix + one_line)
            else:
                indent = " " * (len(prefix) - len(prefix.lstrip()) + 4)
                out.append(prefix + "[")
                out += [f"{indent}{item}," for item in items]
                out.append(" " * (len(prefix) - len(prefix.lstrip())) + "]")
        else:
            stack[-1][1].append(s[:-1] if s.endswith(",") else s)
    if stack:
        return text
    compact = "\n".join(out)
    try:
        same = tomllib.loads(compact) == tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        same = False
    return compact if same else text


def to_toml(sc: Scenario) -> str:
    """TOML text that loads back to an equal scenario."""
    return _compact_arrays(tomli_w.dumps(to_dict(sc)))


def dump(sc: Scenario, path: str | Path) -> None:
    """Write ``sc`` as TOML to ``path``."""
    Path(path).write_text(to_toml(sc), encoding="utf-8")


def json_schema() -> dict[str, Any]:
    """JSON Schema of the file format (for editors, and to validate TOML converted to a dict)."""
    schema = Scenario.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "coopsim scenario"
    return schema


def json_schema_text() -> str:
    return json.dumps(json_schema(), indent=2)
