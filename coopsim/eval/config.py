"""Evaluation configs: which scenarios × seeds × variants a batch runs (docs/evaluation.md).

A config is a TOML file::

    title = "Team comparison on the earthquake site"
    scenarios = ["earthquake"]          # shipped names, or paths relative to this file
    seeds = "0-9"                        # "0-19", "0,3,5-7", 4 or [0, 1, 2]
    time_limit_s = 300                   # optional: shortens every run (mission.time_limit_s)

    [variants.team]                      # one table per variant; the table name names it
    policy = "topological"
    [variants.random_walk]
    policy = "random_walk"
    [variants.ground_only]
    team = ["ground"]
    comms_loss = 0.3                     # shorthands for scenario fields ...
    overrides = { "robots[0].sensors.laser.beams" = 361 }   # ... or any scenario field path

Every variant becomes the keyword options of one :class:`coopsim.mission.MissionOptions` (``team``,
``policy``, ``overrides`` = scenario field paths, ``time_limit_s`` and the extra ``options``), plus
``policy_config`` (the policy's own config fields, e.g. the planning horizon Δ; see
:mod:`coopsim.eval.runs`). The
whole batch is checked when the config is read — each variant's overrides are applied to each scenario
and re-validated — so a typo fails at once with the file and the field named, not as N failed runs.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator

from coopsim.eval.runner import EvalError, RunSpec, plan_runs
from coopsim.scenario import ScenarioError, format_loc, load, override, parse_assignment
from coopsim.scenario.limits import TomlLimitError, parse_toml

#: policies a variant may name (coopsim.agents.base.POLICIES registers them; ``bearing`` is the
#: topological agent with straight-bearing ground navigation, no map, coopsim.agents)
POLICY_NAMES = ("topological", "bearing", "teleop", "random_walk", "oracle")
PolicyName = Literal["topological", "bearing", "teleop", "random_walk", "oracle"]

#: variant shorthands → the scenario field each one sets
SHORTHANDS: dict[str, str] = {
    "features": "mission.features",
    "comms_loss": "comms.loss",
    "start": "mission.start",
    "map_file": "mission.map_file",
}

#: MissionOptions fields the batch sets itself (a variant may not)
BATCH_OWNED = frozenset({"seed", "record", "out_dir", "progress", "policy_kwargs", "ground_policy_kwargs"})

_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$"
VariantName = Annotated[str, Strict(), Field(pattern=_NAME, max_length=64)]
Seed = Annotated[int, Strict(), Field(ge=0, lt=2**63)]


#: seeds of one batch at most (a batch is runs = scenarios x seeds x variants), and the largest seed
#: (numpy's SeedSequence takes any int, but a seed is a run's name in the results table)
MAX_SEEDS = 10_000
MAX_SEED = 2**32 - 1


def parse_seeds(text: str | int | list[int]) -> tuple[int, ...]:
    """``"0-19"`` → 0..19; ``"0,3,5-7"`` → 0, 3, 5, 6, 7; an int n → 0..n−1; a list as is.

    Raises ``ValueError`` on bad ranges, negative or repeated seeds, more than ``MAX_SEEDS`` seeds
    or a seed above ``MAX_SEED`` (checked before any list is built).
    """
    if isinstance(text, bool):
        raise ValueError("seeds must be a range like '0-19', a count or a list of integers")
    if isinstance(text, int):
        if text < 1:
            raise ValueError(f"a seed count must be >= 1, got {text}")
        if text > MAX_SEEDS:
            raise ValueError(f"{text} seeds: at most {MAX_SEEDS} per batch")
        return tuple(range(text))
    if isinstance(text, (list, tuple)):
        if len(text) > MAX_SEEDS:
            raise ValueError(f"{len(text)} seeds: at most {MAX_SEEDS} per batch")
        seeds = list(text)
        if not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
            raise ValueError(f"seeds must be integers, got {seeds!r}"[:200])
    else:
        seeds = []
        if len(str(text)) > 100_000:
            raise ValueError(f"seed text of {len(str(text))} characters is too long")
        for part in str(text).split(","):
            part = part.strip()
            m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
            if not m:
                raise ValueError(f"bad seed range {part!r} (expected e.g. '0-19' or '0,3,5-7')")
            lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
            if hi < lo:
                raise ValueError(f"bad seed range {part!r}: the end is before the start")
            if hi > MAX_SEED:
                raise ValueError(f"seed {hi} > {MAX_SEED}")
            if len(seeds) + hi - lo + 1 > MAX_SEEDS:
                raise ValueError(f"more than {MAX_SEEDS} seeds per batch")
            seeds += range(lo, hi + 1)
    if not seeds:
        raise ValueError("no seeds")
    if any(s < 0 for s in seeds):
        raise ValueError("seeds must be >= 0")
    if any(s > MAX_SEED for s in seeds):
        raise ValueError(f"seeds must be <= {MAX_SEED}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"repeated seeds in {text!r}")
    return tuple(seeds)


class Variant(BaseModel):
    """One setting of the team/mission compared in a batch."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    policy: PolicyName = "topological"
    """controller of every robot (of the blimps when ground_policy is set): the topological agent, the
    bearing agent, the random-walk lower bound or the oracle"""
    ground_policy: PolicyName | None = None
    """controller of the ground robots (ATRV-Jr); None = ``policy``"""
    ground_policy_config: dict[str, Any] = Field(default_factory=dict)
    """fields of the ground policy's config dataclass by dotted path (like ``policy_config``); only
    with ``ground_policy``"""
    team: tuple[Annotated[str, Strict()], ...] | None = None
    """robots to field: scenario ``robots[].name``, agent names (``atrvjr_0``) or kinds; None = all"""
    features: tuple[Annotated[str, Strict()], ...] | None = None
    """feature groups or prefixes used for mapping (sets ``mission.features``)"""
    comms_loss: Annotated[float, Strict(), Field(ge=0, le=1)] | None = None
    """packet loss per hop (sets ``comms.loss``)"""
    start: Literal["cold", "warm"] | None = None
    """cold (learning phase) or warm start from ``map_file`` (sets ``mission.start``)"""
    map_file: Annotated[str, Strict()] | None = None
    """map for a warm start, relative to the config file (sets ``mission.map_file``)"""
    horizon: Annotated[int, Strict(), Field(ge=1, le=64)] | None = None
    """fixed planning horizon Δ of the topological agent (sets navigator.Delta, navigator.L = None)"""
    horizon_max: Annotated[int, Strict(), Field(ge=1, le=64)] | None = None
    """variable horizon Δ ≤ L (4.3) of the topological agent (sets navigator.L)"""
    policy_config: dict[str, Any] = Field(default_factory=dict)
    """fields of the policy's config dataclass by dotted path, e.g. ``"navigator.Delta" = 4``"""
    overrides: dict[str, Any] = Field(default_factory=dict)
    """any scenario field by path, e.g. ``"robots[0].sensors.laser.beams" = 361``"""
    options: dict[str, Any] = Field(default_factory=dict)
    """further :class:`coopsim.mission.MissionOptions` fields (e.g. the planning horizon)"""

    def scenario_overrides(self, base: Path | None) -> dict[str, Any]:
        """The scenario field paths this variant sets (shorthands expanded, map_file made absolute)."""
        out: dict[str, Any] = {}
        for key, path in SHORTHANDS.items():
            value = getattr(self, key)
            if value is None:
                continue
            if key == "features":
                value = list(value)
            if key == "map_file" and base is not None and not Path(value).is_absolute():
                value = str((base / value).resolve())
            out[path] = value
        clash = sorted(set(out) & set(self.overrides))
        if clash:
            raise ValueError(f"{', '.join(clash)} set both by a shorthand and in overrides")
        return {**out, **self.overrides}

    def policy_changes(self) -> dict[str, Any]:
        """The policy config paths this variant sets (horizon shorthands expanded)."""
        out: dict[str, Any] = {}
        if self.horizon is not None and self.horizon_max is not None:
            raise ValueError("horizon (fixed Δ) and horizon_max (variable Δ ≤ L) exclude each other")
        if self.horizon is not None:
            out = {"navigator.Delta": self.horizon, "navigator.L": None}
        elif self.horizon_max is not None:
            out = {"navigator.L": self.horizon_max}
        if out and self.policy != "topological":
            raise ValueError("horizon / horizon_max apply to the topological policy only")
        clash = sorted(set(out) & set(self.policy_config))
        if clash:
            raise ValueError(f"{', '.join(clash)} set both by a horizon key and in policy_config")
        return {**out, **self.policy_config}


class EvalConfig(BaseModel):
    """An evaluation batch (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    title: Annotated[str, Strict()] = "coopsim evaluation"
    """heading of summary.md"""
    scenarios: Annotated[tuple[Annotated[str, Strict()], ...], Field(min_length=1)]
    """scenario files (relative to the config file) or shipped scenario names"""
    seeds: tuple[Seed, ...] = (0, 1, 2)
    """seeds: "0-19", "0,3,5-7", a count n (0..n-1) or a list"""
    time_limit_s: Annotated[float, Strict(), Field(gt=0)] | None = None
    """cap on every run's simulated duration (s); None = each scenario's mission.time_limit_s"""
    workers: Annotated[int, Strict(), Field(ge=1, le=256)] = 2
    """parallel runs (worker processes, or Ray tasks)"""
    backend: Literal["process", "ray"] = "process"
    """process pool on this machine, or a Ray cluster"""
    address: Annotated[str, Strict()] | None = None
    """Ray cluster address (None: start a local Ray instance)"""
    out: Annotated[str, Strict()] | None = None
    """results folder, relative to the config file (default eval_out/<config name>)"""
    metrics: tuple[Annotated[str, Strict()], ...] | None = None
    """metrics shown in summary.md (default: all; the table always holds all)"""
    variants: Annotated[dict[VariantName, Variant], Field(min_length=1)]
    """the variants compared, one table each: [variants.<name>]"""

    @field_validator("seeds", mode="before")
    @classmethod
    def _seeds(cls, v: Any) -> Any:
        return parse_seeds(v)

    @field_validator("metrics")
    @classmethod
    def _known_metrics(cls, v: tuple[str, ...] | None) -> tuple[str, ...] | None:
        from coopsim.eval.metrics import METRICS

        bad = [m for m in v or () if m not in METRICS]
        if bad:
            raise ValueError(f"unknown metric(s) {bad}; known: {', '.join(METRICS)}")
        return v


@dataclass(frozen=True)
class Batch:
    """A loaded config: the validated model, where it came from and the resolved scenario files."""

    config: EvalConfig
    source: Path | None
    scenarios: tuple[str, ...]

    @property
    def base(self) -> Path | None:
        return self.source.parent if self.source is not None else None

    def out_dir(self) -> Path:
        if self.config.out is not None:
            return (self.base or Path.cwd()) / self.config.out
        stem = self.source.stem if self.source is not None else "batch"
        return Path("eval_out") / stem

    def specs(self) -> list[RunSpec]:
        """Every run of the batch (scenario × variant × seed)."""
        variants = {
            name: mission_options(self.config, v, self.base) for name, v in self.config.variants.items()
        }
        return plan_runs(self.scenarios, self.config.seeds, variants)


#: largest magnitude of a number in policy_config (the policies' parameters are all far below)
MAX_POLICY_VALUE = 1e6


def _check_policy_values(policy: str, changes: dict[str, Any]) -> None:
    """Each change must have the type of the field's default (a finite number of at most
    MAX_POLICY_VALUE for a numeric field, a bool for a bool): the config dataclasses do not all check
    their own types, and a string or inf would otherwise reach a run and fail there."""
    from coopsim.eval.runs import policy_config

    base = policy_config(policy, {})
    for path, value in changes.items():
        cur: Any = base
        for part in path.split("."):
            cur = getattr(cur, part, None)
        if value is None:
            continue  # optional fields (navigator.L = None): the dataclass checks them
        if isinstance(cur, bool):
            ok = isinstance(value, bool)
        elif isinstance(cur, int | float):
            ok = (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and (isinstance(value, int) or isinstance(cur, float))
                and math.isfinite(value)
                and abs(value) <= MAX_POLICY_VALUE
            )
        else:
            continue  # None defaults and containers: the dataclass checks them
        if not ok:
            raise ValueError(
                f"{path}: expected a {type(cur).__name__} like the default {cur!r}"
                + (f" (|value| <= {MAX_POLICY_VALUE:g})" if not isinstance(cur, bool) else "")
                + f", got {value!r}"[:80]
            )


def mission_options(cfg: EvalConfig, v: Variant, base: Path | None) -> dict[str, Any]:
    """The keyword options of :class:`coopsim.mission.MissionOptions` for one variant (minus the seed)."""
    opts: dict[str, Any] = {"policy": v.policy, "overrides": v.scenario_overrides(base)}
    changes = v.policy_changes()
    if changes:
        from coopsim.eval.runs import policy_config

        _check_policy_values(v.policy, changes)
        policy_config(v.policy, changes)  # fails here, at load time, on a bad path or value
        opts["policy_config"] = changes
    if v.ground_policy is not None:
        opts["ground_policy"] = v.ground_policy
    if v.ground_policy_config:
        if v.ground_policy is None:
            raise ValueError("ground_policy_config needs ground_policy (else use policy_config)")
        from coopsim.eval.runs import policy_config

        _check_policy_values(v.ground_policy, v.ground_policy_config)
        policy_config(v.ground_policy, v.ground_policy_config)
        opts["ground_policy_config"] = dict(v.ground_policy_config)
    if v.team is not None:
        opts["team"] = list(v.team)
    if cfg.time_limit_s is not None:
        opts["time_limit_s"] = cfg.time_limit_s
    clash = sorted(set(opts) & set(v.options))
    if clash:
        raise ValueError(f"options {clash} have their own variant keys")
    from dataclasses import fields

    from coopsim.mission import MissionOptions

    allowed = {f.name for f in fields(MissionOptions)} - BATCH_OWNED
    bad = sorted(set(v.options) - allowed)
    if bad:
        raise ValueError(f"options: unknown or batch-owned {bad}; allowed: {', '.join(sorted(allowed))}")
    if "server_config" in v.options:
        _check_server_config(v.options["server_config"])
    return {**opts, **v.options}


def _check_server_config(changes: Any) -> None:
    """``options.server_config``: a table of :class:`coopsim.server.ServerConfig` fields, checked here
    (at load time) as the mission will build it."""
    from dataclasses import fields

    from coopsim.errors import CoopsimError
    from coopsim.server import ServerConfig

    if not isinstance(changes, dict):
        raise ValueError(
            f"options.server_config must be a table of ServerConfig fields, got {changes!r}"[:160]
        )
    names = {f.name for f in fields(ServerConfig)}
    unknown = sorted(set(changes) - names)
    if unknown:
        raise ValueError(f"options.server_config: unknown fields {unknown}")
    defaults = {f.name: f.default for f in fields(ServerConfig)}
    for key, value in changes.items():
        want = type(defaults[key])
        if want is bool:
            ok, what = isinstance(value, bool), "true or false"
        elif want in (int, float):
            ok, what = isinstance(value, int | float) and not isinstance(value, bool), "a number"
        elif want is str:
            ok, what = isinstance(value, str), "a string"
        else:  # a field without a scalar default (allocation): not settable here
            ok, what = False, "a field set by the mission, not by options"
        if not ok:
            raise ValueError(f"options.server_config.{key}: expected {what}, got {value!r}"[:160])
        if isinstance(value, float) and not math.isfinite(value):  # a default's inf is left out, not written
            raise ValueError(f"options.server_config.{key}: must be finite, got {value!r}")
    try:
        ServerConfig(**changes)
    except (TypeError, ValueError, CoopsimError) as exc:
        raise ValueError(f"options.server_config: {exc}") from None


def _describe(exc: ValidationError) -> list[tuple[str, str]]:
    out = []
    for err in exc.errors(include_url=False):
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        if err.get("type") == "extra_forbidden":
            msg = "unknown key"
        elif err.get("type") == "missing":
            msg = "missing required field"
        elif "input" in err and err.get("type") not in ("model_type", "dict_type"):
            text = repr(err["input"])
            msg += f" (got {text if len(text) <= 60 else text[:57] + '...'})"
        out.append((format_loc(tuple(err.get("loc", ()))), msg))
    return out


class ConfigError(EvalError):
    """A bad evaluation config; names the file and each bad field."""

    def __init__(self, file: str | Path | None, problems: list[tuple[str, str]]):
        self.file = str(file) if file is not None else "<eval config>"
        self.problems = problems
        lines = [f"{p}: {m}" if p else m for p, m in problems]
        text = f"{self.file}: " + (
            lines[0] if len(lines) == 1 else f"{len(lines)} problems:\n" + "\n".join(f"  {x}" for x in lines)
        )
        super().__init__(text)


def _resolve_scenario(name: str, base: Path | None) -> str:
    if base is not None and (base / name).is_file():
        return str((base / name).resolve())
    return name


def from_dict(data: dict[str, Any], source: str | Path | None = None) -> Batch:
    """Validate a config mapping; checks every scenario × variant override. Raises :class:`ConfigError`."""
    src = Path(source) if source is not None else None
    try:
        cfg = EvalConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(src, _describe(exc)) from None
    base = src.parent if src is not None else None
    scenarios = tuple(_resolve_scenario(s, base) for s in cfg.scenarios)
    problems: list[tuple[str, str]] = []
    loaded = []
    for i, name in enumerate(scenarios):
        try:
            loaded.append(load(name))
        except ScenarioError as exc:
            problems.append((f"scenarios[{i}]", str(exc)))
    for vname, v in cfg.variants.items():
        where = f"variants.{vname}"
        try:
            changes = v.scenario_overrides(base)
            mission_options(cfg, v, base)
        except ValueError as exc:
            problems.append((where, str(exc)))
            continue
        if cfg.time_limit_s is not None:
            changes = {**changes, "mission.time_limit_s": float(cfg.time_limit_s)}
        for sc in loaded:
            try:
                sc2 = override(sc, changes) if changes else sc
            except ScenarioError as exc:
                problems += [(f"{where}.overrides", f"{sc.name}: {p}: {m}") for p, m in exc.problems]
                continue
            problems += [(f"{where}.team", f"{sc.name}: {m}") for m in _team_problems(sc2, v.team)]
    if problems:
        raise ConfigError(src, problems)
    return Batch(cfg, src, scenarios)


def _team_problems(sc: Any, team: tuple[str, ...] | None) -> list[str]:
    if team is None:
        return []
    from coopsim.env import _agent_names

    agents = _agent_names(sc)
    known = set(agents) | {r.name for r in sc.robots if r.name} | {r.kind for r in sc.robots}
    bad = [t for t in team if t not in known]
    out = [f"no robot {t!r} (robots: {', '.join(sorted(known))})" for t in bad]
    if not team:
        out.append("the team is empty")
    return out


def read_config(path: str | Path) -> dict[str, Any]:
    """The raw TOML mapping of a config file (not validated yet)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(p, [("", f"cannot read file: {exc}")]) from None
    try:
        return parse_toml(text, invalid="not valid TOML")
    except TomlLimitError as exc:
        raise ConfigError(p, [(exc.field, exc.message)]) from None


def load_config(path: str | Path, replace: dict[str, Any] | None = None) -> Batch:
    """Read and validate an evaluation config file; ``replace`` sets top-level keys first (the CLI
    flags), e.g. ``{"seeds": "0-4"}``."""
    return from_dict({**read_config(path), **(replace or {})}, path)


def variants_from_args(texts: list[str], config_variants: dict[str, Any]) -> dict[str, Any]:
    """The variant tables chosen by ``--variant`` flags: a bare name picks a variant of the config, a
    ``key=value,...`` list defines a new one."""
    out: dict[str, Any] = {}
    for text in texts:
        name, table = parse_variant(text)
        if not table:
            if name not in config_variants:
                known = ", ".join(sorted(config_variants)) or "none"
                raise EvalError(f"--variant {name!r}: no such variant in the config (variants: {known})")
            table = config_variants[name]
        if name in out:
            raise EvalError(f"--variant {name!r} given twice")
        out[name] = table
    return out


def _split_pairs(text: str) -> list[str]:
    """Split ``a=1,b=[1, 2],c="x,y"`` on the commas outside brackets and quotes."""
    parts, depth, quote, cur = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        cur += ch
    parts.append(cur)
    return [p.strip() for p in parts if p.strip()]


def parse_variant(text: str) -> tuple[str | None, dict[str, Any]]:
    """``--variant`` text → (name, variant table). ``NAME`` alone selects a config variant (empty
    table); ``key=value,...`` defines one (``name=...`` names it; keys with a dot or bracket are
    scenario field paths and go to ``overrides``; values are TOML literals)."""
    pairs = _split_pairs(text)
    if len(pairs) == 1 and "=" not in pairs[0]:
        return pairs[0], {}
    table: dict[str, Any] = {}
    name = None
    for pair in pairs:
        try:
            key, value = parse_assignment(pair)
        except ScenarioError:
            raise EvalError(f"--variant {text!r}: expected key=value pairs, got {pair!r}") from None
        if key == "name":
            name = str(value)
        elif "." in key or "[" in key:
            table.setdefault("overrides", {})[key] = value
        else:
            table[key] = value
    if name is None:
        name = "_".join(f"{k}-{v}" for k, v in table.items() if k != "overrides") or "custom"
        name = re.sub(r"[^A-Za-z0-9_.\-]", "", name)[:64] or "custom"
    return name, table
