"""Screenshot of a recording in the real Rerun web viewer (headless Chromium, software WebGL).

    python docs/viewer_screenshot.py RUN.rrd OUT.png [--closeup ROBOT] [--wait SECONDS]

Starts ``rerun --web-viewer`` on the recording (its own ports), opens it in headless Chromium through
Playwright (``pip install 'coopsim[docs]'``; the browser is the system's ``chromium``, e.g.
``apt-get install chromium``) with SwiftShader software rendering, waits until the viewer has loaded,
writes the PNG. ``--closeup ROBOT`` replaces the recording's default blueprint by one 3-D view looking
at that robot's last true pose from 8 m (a ``.rbl`` blueprint file given to the viewer beside the
recording). Used for the figures of docs/mission.md.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _closeup_blueprint(recording: Path, robot: str, path: Path) -> Path:
    import rerun.blueprint as rrb

    from coopsim.record import APPLICATION_ID
    from coopsim.review import read_recording

    d = read_recording(recording).poses[robot]
    x, y, z = (float(d[q].v[-1]) for q in ("x", "y", "z"))
    eye = rrb.EyeControls3D(position=[x - 5, y - 6, z + 4], look_target=[x, y, z], eye_up=[0, 0, 1])
    view = rrb.Spatial3DView(name=f"{robot} close-up", origin="/world", eye_controls=eye)
    rrb.Blueprint(view, collapse_panels=True).save(APPLICATION_ID, path)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--wait", type=float, default=45.0, help="seconds to let the viewer load and render")
    ap.add_argument("--size", default="1800x1100")
    ap.add_argument("--closeup", metavar="ROBOT", help="one 3-D view close to this robot (e.g. atrvjr_0)")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("no chromium on PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    web, grpc = _free_port(), _free_port()
    files = [str(args.recording)]
    if args.closeup:
        files.append(str(_closeup_blueprint(args.recording, args.closeup, args.out.with_suffix(".rbl"))))
    viewer = subprocess.Popen(
        [rerun, "--web-viewer", "--web-viewer-port", str(web), "--port", str(grpc), *files],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={"BROWSER": "true", "PATH": "/usr/bin:/bin"},
        start_new_session=True,  # `rerun` runs the viewer binary as a child: stop the whole group
    )
    try:
        time.sleep(3.0)
        url = f"http://127.0.0.1:{web}/?url={quote(f'rerun+http://127.0.0.1:{grpc}/proxy', safe='')}"
        w, h = (int(v) for v in args.size.split("x"))
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=chromium,
                args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"],
            )
            page = browser.new_page(viewport={"width": w, "height": h})
            page.goto(url)
            time.sleep(args.wait)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(args.out))
            browser.close()
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(10)
        if args.closeup:
            args.out.with_suffix(".rbl").unlink(missing_ok=True)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
