"""A long earthquake mission with recording on, measured for health (issue 14 point 3, docs/mission.md
"Long missions").

    python -m coopsim.experiments.long_mission [--scenario earthquake] [--minutes 120] [--seed 0]
        [--repeat-minutes M] [--dir DIR] [--out results.json]

Runs ``coopsim run <scenario> --record`` (the same :func:`coopsim.mission.run_mission`, in-process
server, the scenario's radio, no early stop) for ``--minutes`` simulated minutes and measures, in the
same process:

* **pose error when GPS is available**, per robot: RMS over the ticks at which the robot's receiver
  gave a valid fix in the last :data:`GPS_RECENT_S` s of the true (x, y) against the robot's own
  estimate (``PoseTracker.pose``), and over all ticks; the worst one-minute RMS;
* **inside the site**, per blimp: the share of ticks at which the true (x, y) is inside the site's
  rectangle;
* **server cost per map update**: the CPU time (``time.thread_time``, this thread: the in-process
  server runs in it) of the server pumps that published a map, the median over minutes 5–15 against
  the median over the last 10 simulated minutes (ratio), beside the map's number of states each minute;
* **memory**: the process RSS (psutil) every simulated minute; the growth per simulated minute is the
  least-squares slope after minute :data:`WARMUP_MIN` (the learning phase and the map's first growth
  come before) and the plain (end − warm-up) difference per minute;
* **report**: CPU time of the end-of-run work (metrics, report.json/.md with plots, map export);
* **recording**: its size, and with ``--repeat-minutes M`` two more runs of M minutes with the same seed
  compared for size, content (:func:`recording_digest`: every chunk's entity, static flag and columns
  but the row ids) and bytes up to the footer with the blueprint store's random id masked
  (:func:`coopsim.record_canon.message_stream`). ``--repeat-minutes 0`` skips the pair.
* **closing**: process CPU time of closing the run (the recording's flush and deterministic
  re-encoding, :mod:`coopsim.record_canon`), reported beside the report's.

Writes the results as JSON (``--out``; default ``docs/results/long_mission/long_mission_<min>min.json``)
and prints a summary with the issue's acceptance limits beside each figure.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: a tick "has GPS" when the robot's receiver gave a valid fix at most this long ago
GPS_RECENT_S = 2.0
#: simulated minutes before the memory slope is measured
WARMUP_MIN = 10.0
#: acceptance limits of issue 14 (point 3)
LIMITS = {
    "pose_rms_gps_m": 5.0,
    "blimp_inside_frac": 0.99,
    "server_cost_ratio": 1.3,
    "rss_mb_per_min": 1.0,
    "report_s": 2.0,
}


@dataclass
class _RobotStats:
    kind: str
    sq_gps: float = 0.0
    n_gps: int = 0
    sq_all: float = 0.0
    n_all: int = 0
    inside: int = 0
    last_valid_t: float = -math.inf
    minute_sq: float = 0.0
    minute_n: int = 0
    minute_rms: list[float] = field(default_factory=list)
    max_err_gps: float = 0.0
    reinit: int = 0


class Probe:
    """The per-tick measurements (``MissionOptions.on_tick``); O(1) memory per tick, O(1) per minute."""

    def __init__(self, site_size: tuple[float, float], checkpoint: Any = None) -> None:
        import psutil

        #: called with the probe and the run every 10 simulated minutes (partial results of a long run)
        self.checkpoint = checkpoint
        self.proc = psutil.Process()
        self.sx, self.sy = (float(v) for v in site_size)
        self.robots: dict[str, _RobotStats] = {}
        self.rss: list[tuple[float, float]] = []  # (sim minute, RSS MB)
        self.cpu: list[tuple[float, float]] = []  # (sim minute, process CPU s so far)
        self.states: list[tuple[float, int]] = []  # (sim minute, map states)
        self._next_min = 0

    def __call__(self, run: Any) -> None:
        t = float(run.t)
        for a in run.names:
            if a not in run.infos:
                continue
            st = self.robots.get(a)
            if st is None:
                st = self.robots[a] = _RobotStats(run.kinds[a])
            gps = run.obs.get(a, {}).get("gps")
            if gps and bool(np.asarray(gps.get("fresh", 1))) and int(np.asarray(gps["valid"])) == 1:
                st.last_valid_t = t
            g = run.infos[a]["ground_truth"]["position"]
            p = run.robots[a].tracker.pose
            e2 = (float(g[0]) - float(p[0])) ** 2 + (float(g[1]) - float(p[1])) ** 2
            st.sq_all += e2
            st.n_all += 1
            if t - st.last_valid_t <= GPS_RECENT_S:
                st.sq_gps += e2
                st.n_gps += 1
                st.max_err_gps = max(st.max_err_gps, math.sqrt(e2))
                st.minute_sq += e2
                st.minute_n += 1
            st.inside += int(0.0 <= float(g[0]) <= self.sx and 0.0 <= float(g[1]) <= self.sy)
            st.reinit = int(run.robots[a].tracker.n_reinit)
        if t >= 60.0 * self._next_min:
            self.rss.append((t / 60.0, self.proc.memory_info().rss / 2**20))
            self.cpu.append((t / 60.0, time.process_time()))
            self.states.append((t / 60.0, int(run.n_states_t[-1][1]) if run.n_states_t else 0))
            for st in self.robots.values():
                if self._next_min > 0:
                    st.minute_rms.append(math.sqrt(st.minute_sq / st.minute_n) if st.minute_n else math.nan)
                st.minute_sq, st.minute_n = 0.0, 0
            if self._next_min % 10 == 0 and self._next_min:
                log.info(
                    "t = %.0f min: RSS %.0f MB, CPU %.0f s; %s",
                    t / 60.0,
                    self.rss[-1][1],
                    self.cpu[-1][1],
                    "; ".join(
                        f"{a} RMS(gps) {math.sqrt(st.sq_gps / max(st.n_gps, 1)):.2f} m, last minute "
                        f"{st.minute_rms[-1] if st.minute_rms else math.nan:.2f} m, "
                        f"inside {st.inside / max(st.n_all, 1):.4f}"
                        for a, st in self.robots.items()
                    ),
                )
                if self.checkpoint is not None:
                    self.checkpoint(self, run)
            self._next_min += 1


def recording_digest(path: Path) -> dict[str, Any]:
    """Size (bytes), number of chunks and a SHA-256 over every chunk's (entity, static, columns other
    than ``rerun.controls.RowId``), in file order, and a SHA-256 of the bytes up to the footer with the
    blueprint store's id masked (``stream_sha256``). Two recordings with equal content digests hold the
    same data at the same times in the same chunks; equal stream digests, the same bytes but that id."""
    import rerun.chunk as rc

    reader = rc.RrdReader(str(path))
    h = hashlib.sha256()
    n = 0
    for ch in reader.stream(store=reader.recordings()[0]).to_chunks():
        rb = ch.to_record_batch()
        rb = rb.drop_columns([c for c in rb.schema.names if c == "rerun.controls.RowId"])
        h.update(f"{ch.entity_path}|{ch.is_static}|{'|'.join(rb.schema.names)}|".encode())
        h.update(rb.serialize().to_pybytes())  # the batch's buffers (no schema metadata: no chunk id)
        n += 1
    from coopsim.record_canon import message_stream

    return {
        "size_bytes": path.stat().st_size,
        "chunks": n,
        "content_sha256": h.hexdigest(),
        # the bytes up to the footer, the blueprint store's random id masked (coopsim.record_canon)
        "stream_sha256": hashlib.sha256(message_stream(path)).hexdigest(),
    }


def _slope(xy: list[tuple[float, float]], after: float) -> float:
    pts = np.array([p for p in xy if p[0] >= after])
    if len(pts) < 3:
        return math.nan
    return float(np.polyfit(pts[:, 0], pts[:, 1], 1)[0])


def figures(probe: Probe, map_update_cpu: list[tuple[float, float]], t_end: float) -> dict[str, Any]:
    """Pose, inside-site, server-cost and memory figures from a probe (at the end or part-way)."""
    out: dict[str, Any] = {"robots": {}}
    for a, st in probe.robots.items():
        out["robots"][a] = {
            "kind": st.kind,
            "pose_rms_gps_m": math.sqrt(st.sq_gps / st.n_gps) if st.n_gps else math.nan,
            "pose_max_gps_m": st.max_err_gps,
            "gps_tick_frac": st.n_gps / st.n_all if st.n_all else math.nan,
            "pose_rms_all_m": math.sqrt(st.sq_all / st.n_all) if st.n_all else math.nan,
            "worst_minute_rms_gps_m": float(np.nanmax(st.minute_rms)) if st.minute_rms else math.nan,
            "inside_site_frac": st.inside / st.n_all if st.n_all else math.nan,
            "reinit": st.reinit,
            "minute_rms_gps_m": [round(v, 3) for v in st.minute_rms],
        }
    # server cost per map update: minutes 5-15 against the last 10 minutes
    upd = np.array(map_update_cpu, dtype=float).reshape(-1, 2)
    early = upd[(upd[:, 0] >= 300.0) & (upd[:, 0] < 900.0), 1]
    late = upd[upd[:, 0] >= t_end - 600.0, 1]
    srv = {
        "map_updates": len(upd),
        "early_window_s": [300.0, 900.0],
        "late_window_s": [t_end - 600.0, t_end],
        "early_median_cpu_s": float(np.median(early)) if len(early) else math.nan,
        "late_median_cpu_s": float(np.median(late)) if len(late) else math.nan,
        "early_mean_cpu_s": float(np.mean(early)) if len(early) else math.nan,
        "late_mean_cpu_s": float(np.mean(late)) if len(late) else math.nan,
    }
    srv["cost_ratio"] = (
        srv["late_median_cpu_s"] / srv["early_median_cpu_s"] if len(early) and len(late) else math.nan
    )
    out["server"] = srv
    after = min(WARMUP_MIN, 0.5 * t_end / 60.0)
    rss = probe.rss
    base = next((v for tm, v in rss if tm >= after), math.nan)
    last = rss[-1] if rss else (math.nan, math.nan)
    out["memory"] = {
        "warmup_min": after,
        "rss_start_mb": rss[0][1] if rss else math.nan,
        "rss_at_warmup_mb": base,
        "rss_end_mb": last[1],
        "rss_mb_per_min_slope": _slope(rss, after),
        "rss_mb_per_min_diff": (last[1] - base) / (last[0] - after) if last[0] > after else math.nan,
        "rss_per_min": [[round(tm, 2), round(v, 1)] for tm, v in rss],
    }
    cpu_m = np.diff(np.array([c for _, c in probe.cpu]))
    out["cpu_per_sim_minute_s"] = [round(float(v), 3) for v in cpu_m]
    #: the map's states each simulated minute (the EM's cost per update grows with them)
    out["map_states_per_min"] = [[round(tm, 2), n] for tm, n in probe.states]
    return out


def run_once(scenario: str, minutes: float, seed: int, folder: Path) -> dict[str, Any]:
    """One measured run; returns its figures (see the module docstring)."""
    from coopsim.mission import MissionOptions, run_mission
    from coopsim.scenario import load

    sc = load(scenario)
    folder.mkdir(parents=True, exist_ok=True)
    rec = folder / f"run_seed{seed}_{minutes:g}min.rrd"
    part = folder / f"partial_seed{seed}_{minutes:g}min.json"

    def checkpoint(pr: Probe, run: Any) -> None:
        res = {"sim_minutes": run.t / 60.0, "partial": True}
        res.update(figures(pr, run.map_update_cpu, float(run.t)))
        part.write_text(json.dumps(_jsonable(res), indent=1) + "\n")

    probe = Probe(tuple(sc.site.size), checkpoint=checkpoint)
    limit = 60.0 * minutes
    opts = MissionOptions(
        seed=seed,
        record=rec,
        out_dir=folder / f"report_seed{seed}_{minutes:g}min",
        overrides={"mission.time_limit_s": limit},
        stop_when_reached=False,
        on_tick=probe,
    )
    w0, c0 = time.perf_counter(), time.process_time()
    res = run_mission(scenario, opts)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    m = res.metrics
    out: dict[str, Any] = {
        "scenario": sc.name,
        "seed": seed,
        "sim_minutes": float(m["sim_time_s"]) / 60.0,
        "ended": m["ended"],
        "wall_s": wall,
        "cpu_s": cpu,
        "real_time_factor_cpu": float(m["sim_time_s"]) / cpu if cpu > 0 else math.nan,
        "report_cpu_s": res.report_cpu_s,
        "close_cpu_s": res.close_cpu_s,
        "robots": {},
    }
    out.update(figures(probe, res.map_update_cpu, float(m["sim_time_s"])))
    out["recording"] = recording_digest(rec)
    out["metrics"] = {
        k: m[k]
        for k in (
            "victims_found",
            "victims_reached",
            "n_states",
            "map_updates",
            "map_last_update_s",
            "comms_delivered",
            "comms_dropped",
            "comms_resent",
            "observations_stored",
        )
        if k in m
    }
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    return v


def _check(res: dict[str, Any]) -> dict[str, bool]:
    rob = res["robots"].values()
    ok = {
        "pose_rms_gps_m": all(r["pose_rms_gps_m"] <= LIMITS["pose_rms_gps_m"] for r in rob),
        "blimp_inside_frac": all(
            r["inside_site_frac"] >= LIMITS["blimp_inside_frac"] for r in rob if r["kind"] == "blimp"
        ),
        "server_cost_ratio": res["server"]["cost_ratio"] <= LIMITS["server_cost_ratio"],
        "rss_mb_per_min": res["memory"]["rss_mb_per_min_slope"] <= LIMITS["rss_mb_per_min"],
        "report_s": res["report_cpu_s"] <= LIMITS["report_s"],
    }
    return ok


def _summary(res: dict[str, Any]) -> str:
    lines = [
        f"{res['scenario']} seed {res['seed']}: {res['sim_minutes']:.1f} simulated minutes "
        f"in {res['wall_s']:.0f} s wall, {res['cpu_s']:.0f} s CPU "
        f"({res['real_time_factor_cpu']:.1f}x real time, CPU)"
    ]
    for a, r in res["robots"].items():
        lines.append(
            f"  {a}: pose RMS {r['pose_rms_gps_m']:.2f} m with GPS ({100 * r['gps_tick_frac']:.0f} % of "
            f"ticks; limit {LIMITS['pose_rms_gps_m']} m), worst minute {r['worst_minute_rms_gps_m']:.2f} m, "
            f"all ticks {r['pose_rms_all_m']:.2f} m; inside the site {100 * r['inside_site_frac']:.2f} %"
        )
    s = res["server"]
    lines.append(
        f"  server per map update (CPU): {1e3 * s['early_median_cpu_s']:.0f} ms at 5-15 min, "
        f"{1e3 * s['late_median_cpu_s']:.0f} ms in the last 10 min: ratio {s['cost_ratio']:.2f} "
        f"(limit {LIMITS['server_cost_ratio']})"
    )
    mm = res["memory"]
    lines.append(
        f"  RSS {mm['rss_at_warmup_mb']:.0f} MB at {mm['warmup_min']:.0f} min -> {mm['rss_end_mb']:.0f} MB: "
        f"{mm['rss_mb_per_min_slope']:.3f} MB per simulated minute (slope; limit {LIMITS['rss_mb_per_min']})"
    )
    lines.append(
        f"  report {res['report_cpu_s']:.2f} s CPU (limit {LIMITS['report_s']}); closing the run "
        f"(recording flush and re-encoding) {res.get('close_cpu_s', math.nan):.2f} s CPU"
    )
    rc = res["recording"]
    lines.append(f"  recording {rc['size_bytes'] / 2**20:.1f} MB, {rc['chunks']} chunks")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="earthquake")
    ap.add_argument("--minutes", type=float, default=120.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--repeat-minutes", type=float, default=10.0, help="same-seed pair for the recording (0: none)"
    )
    ap.add_argument("--dir", type=Path, default=Path("long_mission_runs"), help="recordings and reports")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    log.setLevel(logging.INFO)
    res = run_once(args.scenario, args.minutes, args.seed, args.dir / "long")
    print(_summary(res), flush=True)
    out: dict[str, Any] = {
        "command": "python -m coopsim.experiments.long_mission " + " ".join(argv or sys.argv[1:])
    }
    out["long"] = res
    if args.repeat_minutes > 0:
        pair = [
            run_once(args.scenario, args.repeat_minutes, args.seed, args.dir / f"pair{k}") for k in range(2)
        ]
        ra, rb = pair[0]["recording"], pair[1]["recording"]
        out["pair"] = {
            "minutes": args.repeat_minutes,
            "a": ra,
            "b": rb,
            "same_size": ra["size_bytes"] == rb["size_bytes"],
            "same_content": ra["content_sha256"] == rb["content_sha256"],
            "same_stream_bytes": ra["stream_sha256"] == rb["stream_sha256"],
        }
        print(
            f"  same seed, {args.repeat_minutes:g} min twice: sizes {ra['size_bytes']} / "
            f"{rb['size_bytes']} bytes, "
            f"content {'equal' if out['pair']['same_content'] else 'DIFFERENT'}, bytes up to the footer "
            f"{'equal' if out['pair']['same_stream_bytes'] else 'DIFFERENT'}"
        )
    ok = _check(res)
    if "pair" in out:
        ok["recording_same"] = out["pair"]["same_size"] and out["pair"]["same_content"]
    out["pass"] = ok
    print("  acceptance: " + ", ".join(f"{k} {'ok' if v else 'FAIL'}" for k, v in ok.items()))
    path = args.out or Path("docs/results/long_mission") / f"long_mission_{args.minutes:g}min.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(out), indent=1) + "\n")
    print(f"results written to {path}")
    return 0 if all(ok.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
