"""Memory of the Rerun recorder alone over a long run (issue 14 point 3): a mission's logging mix — two
robots' poses (truth and estimate) every control tick, laser scans every 4 ticks, a 160x120 camera frame
every 2 ticks (the recorder keeps one in 4), a posterior over 8 states every tick, the scoreboard and an
event once a second, a map of 8 states every 10 s — into one ``coopsim.record.Recorder``, with no
simulation. Prints the process RSS every 5 simulated minutes and its least-squares slope after minute 5
(MB per simulated minute), then the file's size and chunk count.

    python benchmarks/bench_recorder_memory.py [--minutes 12] [--flush-bytes 65536] [--flush-rows 64]
        [--out /tmp/recorder_memory.rrd]

``--flush-bytes`` / ``--flush-rows`` replace the batcher of ``coopsim.record.BATCHER`` (default: as
shipped) to compare settings in separate processes.
"""

from __future__ import annotations

import argparse
from datetime import timedelta
from pathlib import Path

import numpy as np
import psutil
import rerun as rr

import coopsim.record as record


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=int, default=12)
    ap.add_argument("--flush-bytes", type=int, default=None)
    ap.add_argument("--flush-rows", type=int, default=None)
    ap.add_argument("--out", default="/tmp/recorder_memory.rrd")
    args = ap.parse_args(argv)
    if args.flush_bytes is not None or args.flush_rows is not None:
        record.BATCHER = rr.ChunkBatcherConfig(
            flush_tick=timedelta(days=365),
            flush_num_bytes=args.flush_bytes or record.BATCHER.flush_num_bytes,
            flush_num_rows=args.flush_rows or record.BATCHER.flush_num_rows,
        )
    b = record.BATCHER
    print(f"batcher: {b.flush_num_bytes} bytes / {b.flush_num_rows} rows")
    slope, size, n = run(args.minutes, args.out, verbose=True)
    print(f"RSS slope after minute 5: {slope:.2f} MB per simulated minute")
    print(f"file {size / 2**20:.1f} MB, {n} chunks")
    return 0


def run(minutes: int, out: str, verbose: bool = False) -> tuple[float, int, int]:
    """(RSS slope after minute 5 in MB per simulated minute, file size in bytes, chunks)."""
    proc = psutil.Process()
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    robots = {"atrvjr_0": "atrv_jr", "blimp_0": "blimp"}
    rec = record.Recorder(out, robots=robots, run_id="bench", site_size=(100, 80))
    rss = []
    ids = list(range(8))
    A, th = np.full((8, 8), 1 / 8), np.zeros((8, 8))
    for k in range(480 * minutes + 1):
        t = k / 8
        rec.set_time(k, t)
        for a in robots:
            x = (0.01 * k) % 100
            rec.log_pose(a, (x, 40.0, 0.1, 0.0, 0.0, 0.1), (x, 40.0, 0.1, 0.1))
            if k % 4 == 0:
                rec.log_scan(a, rng.random((150, 3)))
            if k % 2 == 0:
                rec.log_image(a, "camera" if a == "atrvjr_0" else "down_camera", img)
            rec.log_posterior(a, ids, np.full(8, 1 / 8))
        if k % 8 == 0:
            rec.log_score(1, 0)
            rec.log_event("mission", f"t={t}")
        if k % 80 == 0:
            rec.log_map(k, ids, rng.random((8, 3)) * 50, {"atrv_jr": (A, th), "blimp": (A, th)})
        if k % 480 == 0:
            rss.append(proc.memory_info().rss / 2**20)
            if verbose and (k // 480) % 5 == 0:
                print(f"  minute {k // 480:3d}: RSS {rss[-1]:.1f} MB", flush=True)
    rec.close()
    r = np.array(rss)
    m = np.arange(len(r))
    slope = float(np.polyfit(m[5:], r[5:], 1)[0]) if len(r) > 7 else float("nan")
    import rerun.chunk as rc

    reader = rc.RrdReader(out)
    n = len(reader.stream(store=reader.recordings()[0]).to_chunks())
    return slope, Path(out).stat().st_size, n


if __name__ == "__main__":
    raise SystemExit(main())
