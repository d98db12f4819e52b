"""Issue 12, case 9: generated malformed scenario, map and eval-config files each end with a message
naming the file and the field (or line), exit status 2, no traceback, well under 10 s.

The files are generated from the shipped ones by seeded mutations that are malformed by construction
(a numeric field set to inf/NaN/a string/a list/a table/a bool or out of range, an unknown key, a
TOML bomb: deep nesting, a 200-digit integer, a 40-part dotted key, a syntax error; for maps: header
fields removed or of the wrong type, huge integers, a deep header, .npy headers claiming 1e13
elements, means of 1e308, truncated or bit-flipped archives). They run through the CLI entry point in
this process (fast); test_cli_subprocess_on_bombs runs a few as real `coopsim` processes.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from coopsim.cli import main
from coopsim.eval.config import ConfigError, load_config
from coopsim.resources import shipped_scenarios
from coopsim.topo.map import TopologicalMap

ROOT = Path(__file__).resolve().parents[1]
BAD_VALUES = [math.inf, -math.inf, math.nan, "x", [], {"k": 1}, True, 1e9, -1e9]
BOMBS = {
    "deep nesting": "bomb = " + "[" * 5000 + "]" * 5000,
    "long integer": "bomb = " + "7" * 200,
    "dotted key": "bomb" + ".k" * 40 + " = 1",
    "syntax error": "= = broken",
    "unterminated string": 'bomb = "abc',
}


def _leaves(obj, path=()):
    """(path, value) of every numeric leaf (int or float, not bool)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, (*path, i))
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield path, obj


def _set(obj, path, value):
    obj = json.loads(json.dumps(obj))  # deep copy
    cur = obj
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    return obj


def _tables(obj, path=()):
    if isinstance(obj, dict):
        yield path
        for k, v in obj.items():
            yield from _tables(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _tables(v, (*path, i))


def _last_key(path) -> str:
    keys = [k for k in path if isinstance(k, str)]
    return keys[-1] if keys else ""


def _toml_mutations(text: str, rng: np.random.Generator, n: int, extra_ok=(), unbounded=()):
    """n (description, new text, words the message must contain) from one valid TOML text. Keys in
    ``unbounded`` accept any large number (e.g. ``coobs_dt_s``, where inf is the default): a huge value
    there is replaced by NaN, which no numeric field accepts."""
    data = tomllib.loads(text)
    leaves = [
        (p, v) for p, v in _leaves(data) if p and not any(k in extra_ok for k in p if isinstance(k, str))
    ]
    tables = list(_tables(data))
    lines = text.splitlines()
    out = []
    for k in range(n):
        kind = k % 4
        if kind <= 1 and leaves:  # a numeric field with a bad value
            path, _ = leaves[int(rng.integers(len(leaves)))]
            bad = BAD_VALUES[int(rng.integers(len(BAD_VALUES)))]
            if bad in (1e9, -1e9) and _last_key(path) in (*extra_ok, *unbounded):
                bad = math.nan
            out.append((f"{path}={bad!r}", tomli_w.dumps(_set(data, path, bad)), [_last_key(path)]))
        elif kind == 2:  # an unknown key in a random table
            path = tables[int(rng.integers(len(tables)))]
            cur = data
            for p in path:
                cur = cur[p]
            key = f"unknown_{k}"
            new = json.loads(json.dumps(data))
            tgt = new
            for p in path:
                tgt = tgt[p]
            tgt[key] = 1
            out.append((f"unknown key at {path}", tomli_w.dumps(new), [key]))
        else:  # a TOML bomb or a syntax error on a random line boundary (outside multi-line values)
            name = list(BOMBS)[int(rng.integers(len(BOMBS)))]
            at = [i for i, ln in enumerate(lines) if ln.startswith("[")] + [len(lines)]
            i = at[int(rng.integers(len(at)))]
            new = "\n".join(lines[:i] + [BOMBS[name]] + lines[i:]) + "\n"
            out.append((name, new, ["line"]))
    return out


def _run_cli(args, capsys):
    t0 = time.perf_counter()
    code = main(args)
    dt = time.perf_counter() - t0
    err = capsys.readouterr().err
    return code, err, dt


def _check(code, err, dt, path: Path, words, what):
    assert code == 2, (what, err)
    assert "Traceback" not in err, (what, err)
    assert path.name in err, (what, err)
    for w in words:
        assert str(w) in err, (what, w, err)
    assert dt < 10.0, (what, dt)


def test_generated_malformed_scenarios_exit_2_naming_file_and_field(tmp_path, capsys):
    rng = np.random.default_rng(0)
    n = 0
    for k, src in enumerate(sorted(shipped_scenarios())):
        for j, (what, text, words) in enumerate(_toml_mutations(src.read_text(), rng, 100)):
            path = tmp_path / f"s{k}_{j}.toml"
            path.write_text(text)
            code, err, dt = _run_cli(["-q", "scenario", "check", str(path)], capsys)
            _check(code, err, dt, path, words, f"{src.name}: {what}")
            n += 1
    assert n >= 500


def _map_members(tmp_path):
    m = TopologicalMap(["a", "b", "c"])
    rng = np.random.default_rng(1)
    for _ in range(3):
        m.add_state(rng.normal(size=3), np.eye(3))
    m.set_links("atrvjr_0", m.initial_links())
    good = tmp_path / "good.topomap"
    m.save(good)
    with zipfile.ZipFile(good) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def _zip(members) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    return buf.getvalue()


def _with_member(members, header, name, blob):
    h = {**header, "checksums": {**header["checksums"], name: hashlib.sha256(blob).hexdigest()}}
    return {**members, name: blob, "header.json": json.dumps(h).encode()}


def _map_mutations(members, rng, n):
    header = json.loads(members["header.json"])
    arrays = [k for k in members if k.endswith(".npy")]
    good_zip = _zip(members)
    out = []
    for k in range(n):
        kind = k % 8
        if kind == 0:  # a required header field removed
            key = ["format_version", "feature_names", "next_id", "states", "links", "version"][k // 8 % 6]
            h = {kk: v for kk, v in header.items() if kk != key}
            out.append((f"no {key}", _zip({**members, "header.json": json.dumps(h).encode()})))
        elif kind == 1:  # a header field of the wrong type
            key = ["next_id", "states", "feature_names", "version", "links"][k // 8 % 5]
            bad = [{"x": 1}, "s", 3.5, None, [[1]]][int(rng.integers(5))]
            h = {**header, key: bad}
            out.append((f"{key}={bad!r}", _zip({**members, "header.json": json.dumps(h).encode()})))
        elif kind == 2:  # huge integers
            key = ["next_id", "version"][k // 8 % 2]
            h = json.dumps({**header, key: 0}).replace(
                f'"{key}": 0', f'"{key}": ' + "9" * int(rng.integers(20, 6000))
            )
            out.append((f"huge {key}", _zip({**members, "header.json": h.encode()})))
        elif kind == 3:  # a deep header
            depth = int(rng.integers(2000, 200_000))
            h = json.dumps(header)[:-1] + ', "x": ' + "[" * depth + "]" * depth + "}"
            out.append((f"deep header {depth}", _zip({**members, "header.json": h.encode()})))
        elif kind == 4:  # an .npy header claiming far more elements than it holds
            name = arrays[int(rng.integers(len(arrays)))]
            blob = members[name]
            end = blob.index(b")")
            start = blob.rindex(b"(", 0, end)
            shape = "(10000000, 1000000)" if rng.random() < 0.5 else "(100000000000000,)"
            fake = blob[:start] + shape.encode() + blob[end + 1 :]
            out.append((f"{name} claims {shape}", _zip(_with_member(members, header, name, fake))))
        elif kind == 5:  # extreme values in a state's arrays
            sid = header["states"][int(rng.integers(len(header["states"])))]["id"]
            name = f"state_{sid}_means.npy"
            buf = io.BytesIO()
            np.save(buf, np.full((1, 3), float(rng.choice([1e308, -1e308, 1e200, 3e7]))))
            out.append((f"{name} extreme", _zip(_with_member(members, header, name, buf.getvalue()))))
        elif kind == 6:  # truncated archive
            cut = int(rng.integers(10, len(good_zip) - 10))
            out.append((f"truncated at {cut}", good_zip[:cut]))
        else:  # flipped bytes
            b = bytearray(good_zip)
            for _ in range(int(rng.integers(1, 8))):
                b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
            out.append(("flipped bytes", bytes(b)))
    return out


def test_generated_malformed_map_files_exit_2_naming_file_and_field(tmp_path, capsys):
    rng = np.random.default_rng(2)
    members = _map_members(tmp_path)
    base = tomllib.loads((ROOT / "scenarios" / "indoor_lab.toml").read_text())
    n = 0
    for j, (what, blob) in enumerate(_map_mutations(members, rng, 360)):
        mp = tmp_path / f"m{j}.topomap"
        mp.write_bytes(blob)
        sc = _set(base, ("mission", "start"), "warm")
        sc = _set(sc, ("mission", "map_file"), str(mp))
        path = tmp_path / f"warm{j}.toml"
        path.write_text(tomli_w.dumps(sc))
        code, err, dt = _run_cli(["-q", "scenario", "check", str(path)], capsys)
        _check(code, err, dt, path, [mp.name, "mission.map_file"], what)
        n += 1
    assert n >= 350


def test_generated_malformed_eval_configs_exit_2_naming_file_and_field(tmp_path, capsys):
    rng = np.random.default_rng(3)
    n = 0
    for k, src in enumerate(sorted((ROOT / "configs" / "eval").glob("*.toml"))):
        data = tomllib.loads(src.read_text())
        data["scenarios"] = [str((src.parent / s).resolve()) for s in data["scenarios"]]
        data["out"] = str(tmp_path / "out")
        text = tomli_w.dumps(data)
        muts = _toml_mutations(text, rng, 30, unbounded=("coobs_dt_s", "coobs_radius_m"))
        muts += [
            ("seeds 20000000", tomli_w.dumps({**data, "seeds": 20_000_000}), ["seeds"]),
            ("seeds range", tomli_w.dumps({**data, "seeds": "0-20000000"}), ["seeds"]),
        ]
        for j, (what, text2, words) in enumerate(muts):
            path = tmp_path / f"c{k}_{j}.toml"
            path.write_text(text2)
            with pytest.raises(ConfigError):  # malformed by construction: never runs a batch
                load_config(path)
            code, err, dt = _run_cli(["-q", "eval", str(path), "--no-progress"], capsys)
            _check(code, err, dt, path, words, f"{src.name}: {what}")
            n += 1
    assert n >= 150


@pytest.mark.slow
def test_cli_subprocess_on_bombs(tmp_path):
    """A few of them as real processes: exit 2, one message, no traceback, quick."""
    base = (ROOT / "scenarios" / "earthquake.toml").read_text()
    files = {
        "deep.toml": base + "\n" + BOMBS["deep nesting"] + "\n",
        "digits.toml": "bomb = " + "1" * 100_000 + "\n" + base,
        "dotted.toml": "a" + ".a" * 50_000 + " = 1\n" + base,
        "inf.toml": base.replace("size = [100.0, 80.0]", "size = [inf, 80.0]", 1),
    }
    for name, text in files.items():
        (tmp_path / name).write_text(text)
        t0 = time.perf_counter()
        p = subprocess.run(
            [sys.executable, "-m", "coopsim", "scenario", "check", str(tmp_path / name)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2 and "Traceback" not in p.stderr and name in p.stderr, (name, p.stderr)
        assert time.perf_counter() - t0 < 10
    assert "site.size" in p.stderr
