"""Real-time factor of the default earthquake mission in process CPU, against the same mission without
the ATRV-Jr's panoramic camera in the same process (issue 10: "the default mission stays >= 5x real
time"; docs/mission.md "Results").

Run: ``python benchmarks/mission_rtf.py [--seed 0]`` (two 600-s missions, a few CPU minutes).
"""

from __future__ import annotations

import argparse
import sys
import time

from coopsim.mission import MissionOptions, run_mission


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rtf = {}
    for label, ov in (("no_pano", {"robots[0].sensors.pano_camera.enabled": False}), ("default", {})):
        t0 = time.process_time()
        res = run_mission("earthquake", MissionOptions(seed=args.seed, stop_when_reached=False, overrides=ov))
        cpu = time.process_time() - t0
        sim = float(res.metrics["sim_time_s"])
        rtf[label] = sim / cpu
        sys.stdout.write(
            f"{label}: sim {sim:.0f} s, process CPU {cpu:.1f} s, CPU real-time factor {rtf[label]:.2f}\n"
        )
    sys.stdout.write(f"default / no_pano cost ratio: {rtf['no_pano'] / rtf['default']:.3f}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
