"""Within-process A/B of the default earthquake mission: this checkout's ``coopsim`` against another
commit's, the two missions alternating in one process (issue 10: a speed-up is a ratio measured in
one run, not two figures from a shared machine at two loads), and the check that they are the same
mission (every report metric but the timing ones, the trajectories, the victim reports).

The other commit is exported with ``git archive`` to a temporary folder and its package renamed
``coopsim_ab`` (imports and module paths rewritten), so both load side by side.

Run: ``python benchmarks/mission_ab.py [--ref main] [--seconds 150] [--reps 2] [--seed 0]``
(2 x reps missions after a 10-s warm-up of each).
"""

from __future__ import annotations

import argparse
import importlib
import math
import re
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TIMING = {"wall_s", "real_time_factor", "server_latency_s"}
"""metrics that measure the machine, not the mission"""


def export(ref: str, dest: Path) -> Path:
    """``ref``'s tree under ``dest``, its package renamed ``coopsim_ab``; returns ``dest``."""
    archive = dest / "ref.tar"
    with archive.open("wb") as fh:
        subprocess.run(["git", "-C", str(REPO), "archive", ref], stdout=fh, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(dest, filter="data")
    (dest / "coopsim").rename(dest / "coopsim_ab")
    pat = re.compile(r"\bcoopsim(?=\.|\s+import\b|\"|$)", re.MULTILINE)
    for py in (dest / "coopsim_ab").rglob("*.py"):
        text = py.read_text()
        py.write_text(pat.sub("coopsim_ab", text))
    return dest


def same_mission(a, b) -> list[str]:
    """Differences between two MissionResults (empty: the same mission)."""
    out = []
    for k in sorted(set(a.metrics) | set(b.metrics)):
        if k in TIMING:
            continue
        x, y = a.metrics.get(k), b.metrics.get(k)
        if x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)):
            continue
        out.append(f"metric {k}: {x!r} != {y!r}")
    for r in sorted(set(a.trajectories) | set(b.trajectories)):
        ta, tb = a.trajectories.get(r), b.trajectories.get(r)
        if ta is None or tb is None or not np.array_equal(ta, tb):
            out.append(f"trajectory of {r} differs")
    if a.reports != b.reports:
        out.append("victim reports differ")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="main", help="the other commit (default main)")
    ap.add_argument("--seconds", type=float, default=150.0, help="simulated seconds of each mission")
    ap.add_argument("--reps", type=int, default=2, help="missions of each side")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="coopsim_ab_"))
    try:
        export(args.ref, tmp)
        sys.path[:0] = [str(tmp), str(REPO)]
        sides = {}
        for name, pkg in (("ref", "coopsim_ab"), ("this", "coopsim")):
            mod = importlib.import_module(f"{pkg}.mission")
            sides[name] = (mod.run_mission, mod.MissionOptions)
        ours = Path(importlib.import_module("coopsim").__file__).resolve()
        if REPO not in ours.parents:
            sys.stderr.write(f"mission_ab: coopsim loads from {ours}, not from this checkout\n")
            return 2

        def run(name: str, seconds: float):
            fn, opts = sides[name]
            return fn("earthquake", opts(seed=args.seed, stop_when_reached=False, time_limit_s=seconds))

        for name in sides:  # imports, compiled kernels
            run(name, 10.0)
        cpu: dict[str, list[float]] = {"ref": [], "this": []}
        first = {}
        for i in range(args.reps):
            for name in ("ref", "this") if i % 2 == 0 else ("this", "ref"):
                t0 = time.process_time()
                res = run(name, args.seconds)
                cpu[name].append(time.process_time() - t0)
                first.setdefault(name, res)
                sys.stdout.write(f"{name}: process CPU {cpu[name][-1]:.2f} s\n")
                sys.stdout.flush()
        ratios = [t / r for t, r in zip(cpu["this"], cpu["ref"], strict=True)]
        sys.stdout.write(
            f"{args.ref} vs this checkout, {args.seconds:.0f}-s earthquake mission, seed {args.seed}: "
            f"CPU {statistics.mean(cpu['ref']):.2f} s vs {statistics.mean(cpu['this']):.2f} s, "
            f"this/ref {statistics.mean(cpu['this']) / statistics.mean(cpu['ref']):.3f} "
            f"(pairs {', '.join(f'{r:.3f}' for r in ratios)})\n"
        )
        diff = same_mission(first["ref"], first["this"])
        n = len(first["this"].metrics) - len(TIMING & set(first["this"].metrics))
        sys.stdout.write(
            "same mission: " + ("yes" if not diff else "NO") + f" ({n} metrics, trajectories, reports)\n"
        )
        for d in diff:
            sys.stdout.write(f"  {d}\n")
        return 0 if not diff else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
