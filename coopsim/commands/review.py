"""``coopsim review RUN.rrd [--out DIR] [--open]``: summary and plots of a recorded run."""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
from pathlib import Path

from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "review",
        help="summarise a recorded run and write its plots",
        description="Read a run's Rerun recording back (no viewer needed), print a summary and write plots: "
        "posteriors per robot, number of states over time, transition matrices and headings per robot kind, "
        "trajectories.",
    )
    p.add_argument("recording", type=Path, help="the .rrd file written by `coopsim run --record`")
    p.add_argument(
        "--out", type=Path, default=None, help="folder for the PNG plots (default: <recording>_review/)"
    )
    p.add_argument("--open", action="store_true", help="also open the Rerun viewer (needs a display)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from coopsim.review import read_recording, summary, write_plots

    rec = read_recording(args.recording)
    print(summary(rec))
    out = args.out or args.recording.with_name(args.recording.stem + "_review")
    for path in write_plots(rec, out):
        print(f"wrote {path}")
    if args.open:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise CoopsimError("--open needs a display (DISPLAY or WAYLAND_DISPLAY is not set)")
        viewer = shutil.which("rerun")
        if viewer is None:
            raise CoopsimError("the `rerun` viewer executable is not on PATH")
        subprocess.Popen([viewer, str(args.recording)])
    return 0
