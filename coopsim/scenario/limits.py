"""TOML parsing with size and shape limits (scenario files, eval configs).

``tomllib`` is correct but not hardened: a deeply nested array recurses until ``RecursionError``, a
100 000-digit integer raises a ``ValueError`` from ``int()``, and one dotted key of 50 000 parts
takes minutes (the cost is quadratic in the parts). :func:`parse_toml` scans the text first (strings
and comments blanked out) and refuses, with a message naming the line, anything over the limits
below; then it parses and turns every parser failure into :class:`TomlLimitError`. The limits are far
above any real scenario or config (docs/scenario-format.md, "Limits").
"""

from __future__ import annotations

import re
import tomllib
from typing import Any

from coopsim.errors import CoopsimError

MAX_TOML_BYTES = 4 * 1024 * 1024
MAX_TOML_DEPTH = 32  # nested arrays / inline tables
MAX_DIGITS = 100  # digits in one number literal
MAX_KEY_PARTS = 32  # parts of one dotted key or table header
MAX_VALUES = 1_000_000  # keys + array items in the whole document

_DIGITS_RE = re.compile(r"\d[\d_]{" + str(MAX_DIGITS) + ",}")
_DOTTED_RE = re.compile(r"(?:[A-Za-z0-9_\-]+[ \t]*\.[ \t]*){" + str(MAX_KEY_PARTS) + ",}")


class TomlLimitError(CoopsimError):
    """TOML text that is not valid or is over a limit; ``field`` is where (may be empty)."""

    def __init__(self, message: str, field: str = "") -> None:
        super().__init__(message)
        self.message, self.field = message, field


def _skeleton(text: str) -> str:
    """The text with every string replaced by ``s`` and comments removed (linear scan)."""
    out: list[str] = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if c in "\"'":
            triple = text.startswith(c * 3, i)
            q = c * 3 if triple else c
            j = i + len(q)
            while j < n:
                if c == '"' and text[j] == "\\":
                    j += 2
                    continue
                if text.startswith(q, j):
                    break
                if not triple and text[j] == "\n":
                    break
                j += 1
            out.append("s")
            i = j + len(q)
            continue
        out.append(c)
        i += 1
    return "".join(out)


def check_toml_text(text: str) -> None:
    """TomlLimitError if ``text`` is over a size or shape limit (before parsing it)."""
    size = len(text.encode("utf-8", errors="replace"))
    if size > MAX_TOML_BYTES:
        raise TomlLimitError(f"file of {size} bytes is over the limit of {MAX_TOML_BYTES}")
    sk = _skeleton(text)
    depth = 0
    line = 1
    for c in sk:
        if c == "\n":
            line += 1
        elif c in "[{":
            depth += 1
            if depth > MAX_TOML_DEPTH:
                raise TomlLimitError(f"line {line}: arrays/tables nested deeper than {MAX_TOML_DEPTH}")
        elif c in "]}":
            depth = max(0, depth - 1)
    m = _DIGITS_RE.search(sk)
    if m:
        line = sk.count("\n", 0, m.start()) + 1
        raise TomlLimitError(f"line {line}: a number with more than {MAX_DIGITS} digits")
    m = _DOTTED_RE.search(sk)
    if m:
        line = sk.count("\n", 0, m.start()) + 1
        raise TomlLimitError(f"line {line}: a dotted key with more than {MAX_KEY_PARTS} parts")
    if sk.count(",") + sk.count("=") + sk.count("\n") > MAX_VALUES:
        raise TomlLimitError(f"more than {MAX_VALUES} keys and values")


def parse_toml(text: str, invalid: str = "invalid TOML") -> dict[str, Any]:
    """Parse TOML text within the limits; raises only TomlLimitError (parser errors prefixed with
    ``invalid``)."""
    check_toml_text(text)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TomlLimitError(f"{invalid}: {exc}") from None
    except (ValueError, RecursionError, MemoryError, OverflowError) as exc:  # parser limits
        raise TomlLimitError(f"{invalid}: {type(exc).__name__}: {str(exc)[:200]}") from None
