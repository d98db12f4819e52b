"""Locate the data files coopsim needs at run time (robot URDFs, scenarios).

Lookup order: ``coopsim/data/<kind>`` inside the installed package (a wheel build copies the
top-level folders there, see ``setup.py``), then ``<repo>/<kind>`` next to the package in a checkout
or editable install.
"""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def data_dir(kind: str) -> Path:
    """Directory holding ``kind`` ("robots" or "scenarios"); raises FileNotFoundError if absent."""
    if kind not in ("robots", "scenarios"):
        raise ValueError(f"unknown data kind {kind!r}; expected 'robots' or 'scenarios'")
    for candidate in (_PKG / "data" / kind, _PKG.parent / kind):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"coopsim data folder {kind!r} not found (looked in {_PKG / 'data'} and {_PKG.parent})"
    )


def robot_urdf(name: str) -> Path:
    """Path of ``robots/<name>.urdf``."""
    path = data_dir("robots") / f"{name}.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"robot description {path} not found")
    return path


def scenario_path(name: str) -> Path:
    """Resolve a scenario given as a path or as a shipped name (``earthquake`` or ``earthquake.toml``)."""
    p = Path(name)
    if p.is_file():
        return p
    stem = p.name if p.suffix == ".toml" else f"{p.name}.toml"
    shipped = data_dir("scenarios") / stem
    if shipped.is_file():
        return shipped
    raise FileNotFoundError(f"scenario {name!r} not found (neither a file nor a shipped scenario)")


def shipped_scenarios() -> list[Path]:
    """All shipped scenario files, sorted by name."""
    return sorted(data_dir("scenarios").glob("*.toml"))
