"""Blimp coverage flight measured in the real env (issue 11 point 6, docs/coverage.md).

    python -m coopsim.experiments.coverage --scenario earthquake --seeds 0 1 2 3 [--variant lanes]
        [--out results.json] [--plot fig.png]

The scenario's blimp flies alone (the other robots are removed) in :class:`coopsim.env.CoopsimEnv`
with the scenario's wind, from its own pose estimate (:class:`~coopsim.agents.estimation.PoseTracker`:
GPS, compass, gyro, barometer), and its down camera runs the mission's victim detector
(:mod:`coopsim.agents.perception`). Variants:

* ``waypoints``: the coverage flight as the topological agent flew it before issue 11 — lanes
  :func:`~coopsim.control.camera_swath` apart in the site shrunk by a 6 m margin
  (:func:`~coopsim.control.lawnmower`), waypoint chasing with :meth:`BlimpGuidance.go_to`, a waypoint
  accepted within 4 m of it.
* ``lanes``: :class:`~coopsim.control.CoverageFlight` — lanes from the footprint, half a spacing inside
  the side edges, ends ``end_inset`` inside, integral line-of-sight tracking of each lane, waypoints
  accepted when passed along the lane, slow-down before each turn.

Both fly at 20 m with 15 % side overlap and the agent's cruise thrust 0.7. Measured on the TRUE
trajectory from the start to the end of the pattern (the blimp's estimate steers, the truth scores):

* ``d_max``: max over the site (1 m grid) of the distance to the nearest track point, against the
  footprint's half-width (11.5 m at 20 m for a 60° camera);
* ``seen``: share of the site inside the down camera's real footprint (pinhole, true attitude and
  altitude, flat ground) in at least 2 frames — the detector reports a victim after 2 sightings;
* ``out``: share of the coverage time with the blimp outside the site;
* ``t_cover``: time to finish the pattern (s); ``xte``: RMS cross-track error on the lanes (m);
* ``found``: victims reported by the detector (within the scenario's ``found_radius_m``), and per
  victim the nearest pass and the number of frames it was in view.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from coopsim.agents.estimation import PoseTracker
from coopsim.agents.perception import (
    CameraGeometry,
    DetectorConfig,
    SightingTracker,
    find_blobs,
    locate_blobs,
    rotation_rpy,
)
from coopsim.control import (
    BlimpGuidance,
    BlimpGuidanceConfig,
    CoverageConfig,
    CoverageFlight,
    camera_swath,
    lawnmower,
)
from coopsim.scenario import Scenario, from_dict, load, to_dict

log = logging.getLogger(__name__)

VARIANTS = ("waypoints", "lanes")
ALTITUDE = 20.0
OVERLAP = 0.15
CRUISE = 0.7
#: the down camera's mount in the blimp's body frame (as coopsim.mission.CAMERA_OFFSETS)
DOWN_CAMERA_OFFSET = (0.1, 0.0, -0.085)


@dataclass
class VictimPass:
    name: str
    covered: bool
    nearest_m: float
    frames: int
    found: bool


@dataclass
class CoverageRun:
    scenario: str
    seed: int
    variant: str
    finished: bool
    t_cover_s: float
    d_max_m: float
    d_max_at: tuple[float, float]
    half_width_m: float
    seen_share: float
    out_share: float
    xte_rms_m: float
    lane_spacing_m: float
    n_found: int
    n_victims: int
    victims: list[VictimPass] = field(default_factory=list)


def blimp_only(sc: Scenario) -> Scenario:
    """The scenario with its blimps only. A scenario without one (campus_loop) gets the earthquake
    blimp (160x120 down camera, 60° field of view), starting 12 m up beside the base station (or 6 m
    inside the south-west corner)."""
    d = to_dict(sc)
    d["robots"] = [r for r in d["robots"] if r["kind"] == "blimp"]
    if not d["robots"]:
        sx, sy = (float(v) for v in sc.site.size)
        bx, by = (
            (6.0, 6.0)
            if sc.comms is None
            else (float(sc.comms.base_station[0]), float(sc.comms.base_station[1]))
        )
        bx, by = min(max(bx, 6.0), sx - 6.0), min(max(by, 6.0), sy - 6.0)
        d["robots"] = [
            {
                "kind": "blimp",
                "name": "air",
                "start": {"x": bx, "y": by, "yaw_deg": 0.0, "z": 12.0},
                "sensors": {"down_camera": {"width": 160, "height": 120, "fov_deg": 60.0}},
            }
        ]
    return from_dict(d)


class _RadiusPlanner:
    """The pre-issue-11 waypoint acceptance (kept here to measure the old flight): advance when within
    ``accept_radius`` of the current waypoint."""

    def __init__(self, waypoints: np.ndarray, accept_radius: float) -> None:
        self.waypoints, self.accept_radius, self.index = waypoints, accept_radius, 0

    def target(self, xy: np.ndarray) -> np.ndarray | None:
        while self.index < len(self.waypoints) and (
            np.linalg.norm(self.waypoints[self.index] - xy[:2]) <= self.accept_radius
        ):
            self.index += 1
        return None if self.index >= len(self.waypoints) else self.waypoints[self.index]


def _controller(variant: str, sc: Scenario, fov: float, start_xy: np.ndarray) -> Any:
    sx, sy = (float(v) for v in sc.site.size)
    gcfg = BlimpGuidanceConfig(cruise=CRUISE)
    if variant == "waypoints":
        guidance = BlimpGuidance(gcfg)
        swath = camera_swath(ALTITUDE, fov, OVERLAP)
        pts = lawnmower(0.0, 0.0, sx, sy, swath, margin=min(6.0, 0.25 * min(sx, sy)))
        if np.linalg.norm(pts[-1] - start_xy) < np.linalg.norm(pts[0] - start_xy):
            pts = pts[::-1]
        planner = _RadiusPlanner(pts, 4.0)

        def step(pose, z, vz, dt, rate, velocity=None):
            tgt = planner.target(pose[:2])
            if tgt is None:
                return None
            return guidance.go_to(pose, z, vz, tgt, ALTITUDE, dt, yaw_rate=rate)

        step.lanes = pts  # type: ignore[attr-defined]
        cross = 1 if pts[0, 1] == pts[1, 1] else 0  # lanes along x: they are spaced in y
        step.spacing = float(abs(pts[2, cross] - pts[0, cross])) if len(pts) >= 4 else swath  # type: ignore[attr-defined]
        return step
    if variant == "lanes":
        cfg = CoverageConfig(altitude=ALTITUDE, fov=fov, overlap=OVERLAP)
        flight = CoverageFlight((0.0, 0.0, sx, sy), cfg, start_xy=start_xy, guidance=gcfg)

        def step(pose, z, vz, dt, rate, velocity=None):
            return flight.step(pose, z, vz, dt, yaw_rate=rate, velocity=velocity)

        step.lanes = flight.waypoints  # type: ignore[attr-defined]
        step.spacing = flight.lane_spacing  # type: ignore[attr-defined]
        return step
    raise ValueError(f"--variant: unknown {variant!r}; known: {', '.join(VARIANTS)}")


def _footprint_counts(grid: np.ndarray, frames: list[np.ndarray], cam: CameraGeometry) -> np.ndarray:
    """Number of frames whose footprint contains each grid point (ground z = 0)."""
    counts = np.zeros(len(grid), dtype=int)
    tx = math.tan(0.5 * cam.fov_h)
    ty = tx * cam.height / cam.width
    pts = np.column_stack([grid, np.zeros(len(grid))])
    off = np.asarray(DOWN_CAMERA_OFFSET, float)
    for f in frames:  # f = (x, y, z, roll, pitch, yaw)
        R = rotation_rpy(f[3], f[4], f[5])
        eye = f[:3] + R @ off
        b = (pts - eye) @ R  # body-frame vectors (rows: R^T (q - eye))
        depth = -b[:, 2]
        ok = (depth > 0) & (np.abs(b[:, 1]) <= depth * tx) & (np.abs(b[:, 0]) <= depth * ty)
        counts += ok
    return counts


def fly(
    scenario: str | Path | Scenario,
    seed: int,
    variant: str = "lanes",
    time_limit_s: float = 900.0,
    use_velocity: bool = False,
) -> tuple[CoverageRun, dict[str, np.ndarray]]:
    """Fly one coverage pattern; returns the measures and the true/estimated tracks."""
    from coopsim.env import parallel_env
    from coopsim.eval.metrics import score_victims

    sc = blimp_only(scenario if isinstance(scenario, Scenario) else load(scenario))
    rcfg = sc.robots[0]
    dc = rcfg.sensors.down_camera
    if dc is None or not dc.enabled:
        raise ValueError(f"scenario {sc.name!r}: the blimp has no down camera")
    fov = math.radians(float(dc.fov_deg))
    cam = CameraGeometry(int(dc.width), int(dc.height), fov, "down", DOWN_CAMERA_OFFSET, 0.0, 0.0)
    env = parallel_env(sc, seed=seed)
    obs, infos = env.reset(seed=seed)
    a = env.possible_agents[0]
    dt = float(env.world.dt_control)
    st = rcfg.start
    tracker = PoseTracker("blimp", rcfg.sensors, (st.x, st.y, math.radians(st.yaw_deg), float(st.z or 0)), dt)
    tracker.update(obs[a])
    ctl = _controller(variant, sc, fov, np.array([st.x, st.y]))
    detector, sightings = DetectorConfig(), SightingTracker()
    reports: list[tuple[float, float, float]] = []
    truth, est, frames = [], [], []
    t, finished = 0.0, False
    try:
        while t < time_limit_s:
            o = obs[a]
            rate = float(np.asarray(o["imu"]["rates"]).reshape(-1)[2]) if o.get("imu") else None
            vel = tracker.position.x[2:4].copy() if use_velocity and tracker.position is not None else None
            act = ctl(tracker.pose, tracker.z, tracker.vz, dt, rate, vel)
            if act is None:
                finished = True
                break
            d = o.get("down_camera")
            g = infos[a]["ground_truth"]
            if d and bool(np.asarray(d.get("fresh", 1))):
                frames.append(np.concatenate([np.asarray(g["position"], float), np.asarray(g["rpy"], float)]))
                blobs = find_blobs(d["image"], detector)
                if blobs:
                    roll, pitch = float(tracker.rpy[0]), float(tracker.rpy[1])
                    for xy in locate_blobs(
                        blobs, cam, tracker.pose, tracker.z, roll, pitch, detector.max_range_m
                    ):
                        tr = sightings.add(t, xy)
                        if tr is not None:
                            reports.append((t, float(tr.position[0]), float(tr.position[1])))
            obs, _, term, _, infos = env.step({a: np.asarray(act, dtype=np.float32)})
            if term.get(a) or a not in obs:
                log.warning("%s seed %d: the blimp terminated at t=%.1f s", sc.name, seed, t)
                break
            t = float(env.world.time)
            tracker.update(obs[a])
            gp = infos[a]["ground_truth"]["position"]
            truth.append((t, float(gp[0]), float(gp[1]), float(gp[2])))
            p = tracker.pose
            est.append((t, float(p[0]), float(p[1])))
    finally:
        env.close()
    tr_arr = np.array(truth, float).reshape(-1, 4)
    sx, sy = (float(v) for v in sc.site.size)
    gx, gy = np.meshgrid(np.arange(0.0, sx + 0.5, 1.0), np.arange(0.0, sy + 0.5, 1.0))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    tree = cKDTree(tr_arr[:, 1:3])
    dist, _ = tree.query(grid)
    k = int(np.argmax(dist))
    counts = _footprint_counts(grid, frames, cam)
    inside = (tr_arr[:, 1] >= 0) & (tr_arr[:, 1] <= sx) & (tr_arr[:, 2] >= 0) & (tr_arr[:, 2] <= sy)
    # cross-track error of the true track to the nearest lane line (lane segments only)
    w = np.asarray(ctl.lanes)
    lanes = [
        (w[i], w[i + 1]) for i in range(len(w) - 1) if np.linalg.norm(w[i + 1] - w[i]) > 2.0 * ctl.spacing
    ]
    xte = []
    for q in tr_arr[:, 1:3]:
        best = math.inf
        for p0, p1 in lanes:
            u = p1 - p0
            s = float(np.clip((q - p0) @ u / (u @ u), 0.0, 1.0))
            if 0.0 < s < 1.0:
                best = min(best, float(np.linalg.norm(q - (p0 + s * u))))
        if best < 0.5 * ctl.spacing:
            xte.append(best)
    victims = np.array([v.position for v in sc.victims], float).reshape(-1, 2)
    radius = sc.mission.found_radius_m
    n_found = score_victims(reports, victims, radius).n_found if len(victims) else 0
    found_mask = np.array(
        [any(math.hypot(r[1] - v[0], r[2] - v[1]) <= radius for r in reports) for v in victims], bool
    )
    vc = _footprint_counts(victims, frames, cam) if len(victims) else np.zeros(0, int)
    passes = [
        VictimPass(
            v.name,
            bool(v.covered),
            round(float(tree.query(victims[j])[0]), 2),
            int(vc[j]),
            bool(found_mask[j]),
        )
        for j, v in enumerate(sc.victims)
    ]
    run = CoverageRun(
        scenario=sc.name,
        seed=seed,
        variant=variant,
        finished=finished,
        t_cover_s=round(t, 1),
        d_max_m=round(float(dist[k]), 2),
        d_max_at=(float(grid[k, 0]), float(grid[k, 1])),
        half_width_m=round(ALTITUDE * math.tan(0.5 * fov), 2),
        seen_share=round(float(np.mean(counts >= 2)), 4),
        out_share=round(float(1.0 - inside.mean()), 4),
        xte_rms_m=round(float(np.sqrt(np.mean(np.square(xte)))) if xte else math.nan, 2),
        lane_spacing_m=round(float(ctl.spacing), 2),
        n_found=int(n_found),
        n_victims=len(victims),
        victims=passes,
    )
    tracks = {
        "truth": tr_arr,
        "estimate": np.array(est, float).reshape(-1, 3),
        "lanes": np.asarray(ctl.lanes),
    }
    return run, tracks


def _table(runs: list[CoverageRun]) -> str:
    head = (
        "| scenario | variant | seed | finished | t_cover (s) | d_max (m) | half-width (m) | seen ≥2 frames "
        "| outside site | lane RMS xte (m) | victims found |\n|---|---|---|---|---|---|---|---|---|---|---|"
    )
    rows = [
        f"| {r.scenario} | {r.variant} | {r.seed} | {'yes' if r.finished else 'no'} | {r.t_cover_s:.0f} "
        f"| {r.d_max_m:.1f} | {r.half_width_m:.1f} | {100 * r.seen_share:.1f} % | {100 * r.out_share:.1f} % "
        f"| {r.xte_rms_m:.2f} | {r.n_found}/{r.n_victims} |"
        for r in runs
    ]
    return "\n".join([head, *rows])


def _plot(results: list[tuple[CoverageRun, dict[str, np.ndarray]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6.5 * len(results), 5.2), squeeze=False)
    for ax, (run, tracks) in zip(axes[0], results, strict=True):
        sc = load(run.scenario)
        sx, sy = sc.site.size
        ax.add_patch(plt.Rectangle((0, 0), sx, sy, fill=False, color="0.4", lw=1.2))
        ln = tracks["lanes"]
        ax.plot(ln[:, 0], ln[:, 1], "--", color="0.6", lw=0.8, label="pattern")
        tr = tracks["truth"]
        ax.plot(tr[:, 1], tr[:, 2], color="tab:blue", lw=1.0, label="blimp (truth)")
        for v, vp in zip(sc.victims, run.victims, strict=True):
            ax.plot(*v.position, "o", ms=7, mfc="tab:green" if vp.found else "tab:red", mec="k")
        ax.plot(*run.d_max_at, "x", color="tab:red", ms=9, mew=2, label=f"d_max {run.d_max_m:.1f} m")
        ax.set_title(
            f"{run.scenario} seed {run.seed}, {run.variant}: found {run.n_found}/{run.n_victims}, "
            f"outside {100 * run.out_share:.0f} %"
        )
        ax.set_aspect("equal")
        ax.set_xlim(-12, sx + 12)
        ax.set_ylim(-12, sy + 12)
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--scenario", action="append", help="scenario name or file (repeatable; default earthquake)"
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--variant", action="append", choices=VARIANTS, help="repeatable; default both")
    ap.add_argument("--time-limit", type=float, default=900.0, help="sim seconds per flight (default 900)")
    ap.add_argument("--out", type=Path, help="write the runs as JSON here")
    ap.add_argument("--plot", type=Path, help="PNG of the first seed's tracks, one panel per variant")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    scenarios = args.scenario or ["earthquake"]
    variants = args.variant or list(VARIANTS)
    runs, first = [], []
    for name in scenarios:
        for var in variants:
            for s in args.seeds:
                run, tracks = fly(name, s, var, args.time_limit)
                runs.append(run)
                if s == args.seeds[0] and name == scenarios[0]:
                    first.append((run, tracks))
                print(_table([run]).splitlines()[-1], flush=True)
    print()
    print(_table(runs))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cmd = "python -m coopsim.experiments.coverage " + " ".join(sys.argv[1:] if argv is None else argv)
        args.out.write_text(json.dumps({"command": cmd, "runs": [asdict(r) for r in runs]}, indent=1) + "\n")
    if args.plot is not None and first:
        _plot(first, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
