"""The mission's Rerun recording: one role of the mission loop (:mod:`coopsim.mission`), split from it.

:class:`MissionRecording` owns the :class:`~coopsim.record.Recorder` of a ``coopsim run --record`` and
what it remembers between ticks (the last estimate logged, the victims' status, the radio links). The
loop calls :meth:`~MissionRecording.tick` once a tick, before the env steps, and
:meth:`~MissionRecording.map`, :meth:`~MissionRecording.keyframe` and :meth:`~MissionRecording.event`
as those happen; it reads the running mission (poses, observations, policies, reports) and never
changes it. What is logged and when: docs/mission.md "The recording (`.rrd`)".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


class MissionRecording:
    """Everything the mission writes to its recording (module docstring)."""

    def __init__(self, path: str | Path, run: Any, static_shapes: list[dict]) -> None:
        from coopsim.record import CameraMount, Recorder, site_plan

        sc = run.sc
        self.recorder = Recorder(
            path, robots=run.kinds, run_id=f"coopsim-{sc.name}-{run.opts.seed}", site_size=sc.site.size
        )
        self.recorder.log_static_world(
            static_shapes, site_plan(sc), [(v.name, (*v.position, 0.3)) for v in sc.victims]
        )
        for a, r in run.robots.items():
            self.recorder.log_cameras(a, {k: CameraMount(**vars(c)) for k, c in r.cameras.items()})
        self._logged_estimate: dict[str, Any] = {}
        self._victims_logged = (0, 0)
        self._score = (0, 0)
        self._link_up: dict[str, bool] = {}

    def close(self) -> None:
        self.recorder.close()

    # ---- as things happen -----------------------------------------------------------------------------

    def event(self, run: Any, kind: str, text: str) -> None:
        """An event of the mission (a ``failure`` at level WARN)."""
        level = "WARN" if kind == "failure" else "INFO"
        self.recorder.set_time(run.steps, run.t)
        self.recorder.log_event(kind, f"t={run.t:.1f}s {text}", level=level)

    def keyframe(self, run: Any, robot: str, camera: str, image: np.ndarray, position: Any) -> None:
        """A victim report: the detection's frame at full resolution and the reported position."""
        self.recorder.set_time(run.steps, run.t)
        self.recorder.log_keyframe(robot, camera, image)
        self.recorder.log_report(robot, *position)

    def map(self, run: Any, m: Any, version: int) -> None:
        """A new map version: its states at their plotting positions and each robot kind's links."""
        from coopsim.agents.topological import state_positions

        pos = state_positions(m, run.sc)
        pos = np.where(np.isfinite(pos), pos, 0.0)
        xyz = np.c_[pos, np.full(len(pos), 1.0)]
        links = {}
        for kind in sorted(set(run.kinds.values())):
            L = m.get_links(f"kind:{kind}")
            links[kind] = (L.A, L.theta)
        self.recorder.set_time(run.steps, run.t)
        self.recorder.log_map(version, m.state_ids, xyz, links)

    # ---- every tick -----------------------------------------------------------------------------------

    def tick(self, run: Any) -> None:
        """Poses every ``record_every`` ticks (default: every tick), laser and sonar scans every 4 (in the
        body frame), fresh camera frames (the recorder keeps one in ``image_every``), new localization
        estimates and plans as they come, the victims' status and the scoreboard when they change."""
        rec = self.recorder
        every = max(1, int(run.opts.record_every))
        rec.set_time(run.steps, run.t)
        for a in run.env.agents:
            g = run.infos[a]["ground_truth"]
            pos, rpy = g["position"], g["rpy"]
            r = run.robots[a]
            obs = run.obs[a]
            if run.steps % every == 0:
                p = r.tracker.pose
                rec.log_pose(a, (*pos[:3], *rpy[:3]), (p[0], p[1], r.tracker.z or pos[2], p[2]))
            if run.steps % 4 == 0:
                self._scans(run, a, obs)
            for key in ("camera", "down_camera"):
                d = obs.get(key)
                if d and bool(np.asarray(d.get("fresh", 0))):
                    rec.log_image(a, key, np.asarray(d["image"]))
            d = obs.get("pano_camera")
            if d and bool(np.asarray(d.get("fresh", 0))) and int(d["sector"]) == 0:  # once a sweep
                rec.log_image(a, "pano_camera", np.asarray(d["image"]))
            est = getattr(r.policy, "estimate", None)
            if est is not None and self._logged_estimate.get(a) is not est:
                self._logged_estimate[a] = est
                ids = list(est.posterior)
                rec.log_posterior(a, ids, np.array([est.posterior[i] for i in ids]), lost=bool(est.outside))
            nav = getattr(r.policy, "navigator", None)
            m = getattr(r.policy, "map", None)
            if nav is not None and m is not None and nav.sequence and run.steps % 16 == 0:
                from coopsim.agents.topological import state_positions

                sp = state_positions(m, run.sc)
                idx = [m.state_ids.index(s) for s in nav.sequence if s in m.state_ids]
                if idx:
                    rec.log_plan(a, [m.state_ids[i] for i in idx], np.c_[sp[idx], np.full(len(idx), 0.5)])
        if run.steps % 8 == 0:
            self._links(run)
        self._victims(run)

    def _links(self, run: Any) -> None:
        """Each robot's route to the base station (direct or relayed), checked once a second: a
        ``link_lost`` / ``link_restored`` event in the recording when it changes (comms outages)."""
        for a in run.env.agents:
            up = run.radio.route_up(a)
            if self._link_up.get(a, True) != up:
                self._link_up[a] = up
                kind = "link_restored" if up else "link_lost"
                self.recorder.log_event(
                    kind, f"t={run.t:.1f}s {a} {'back in' if up else 'out of'} radio contact"
                )

    def _scans(self, run: Any, a: str, obs: Mapping[str, Any]) -> None:
        """Laser hits and sonar returns in the body frame (mounts from the robot spec)."""
        from coopsim.world.specs import atrv_sonar_ring

        sensors = run.sc.robots[run.names.index(a)].sensors
        if obs.get("laser"):
            rng = np.asarray(obs["laser"]["ranges"], dtype=float)
            ang = np.linspace(-math.pi / 2, math.pi / 2, len(rng))
            ok = rng < 0.98 * float(sensors.laser.max_range)
            self.recorder.log_scan(
                a, np.c_[0.33 + rng[ok] * np.cos(ang[ok]), rng[ok] * np.sin(ang[ok]), np.full(ok.sum(), 0.29)]
            )
        if obs.get("sonar"):
            rng = np.asarray(obs["sonar"]["ranges"], dtype=float)
            ring = atrv_sonar_ring()[: len(rng)]
            top = float(sensors.sonar.max_range)
            pts = [
                (m.xyz[0] + d * math.cos(m.yaw), m.xyz[1] + d * math.sin(m.yaw), m.xyz[2])
                for m, d in zip(ring, rng, strict=True)
                if d < 0.98 * top
            ]
            self.recorder.log_scan(a, np.array(pts).reshape(-1, 3), sensor="sonar")

    def _victims(self, run: Any) -> None:
        """Each victim's status (unfound / found by whom / reached) and the scoreboard, when they change."""
        from coopsim.eval.metrics import score_victims

        sc = run.sc
        if not sc.victims:
            return
        reached = dict(run.rescue.reached_by) if run.rescue is not None else {}
        key = (len(run.reports), len(reached))
        if key == self._victims_logged:
            if run.steps % 8 == 0:  # the scoreboard once a second, so any time window of the plot has it
                self.recorder.log_score(*self._score)
            return
        self._victims_logged = key
        v = np.array([x.position for x in sc.victims], dtype=float)
        score = score_victims([r[:3] for r in run.reports], v, sc.mission.found_radius_m)
        found = dict(zip(score.found, score.found_times, strict=True))
        status = []
        for k, vic in enumerate(sc.victims):
            if k in reached:
                st = f"reached by {reached[k]}"
            elif k in found:
                by = next(
                    (
                        who
                        for t, x, y, who in run.reports
                        if t == found[k]
                        and math.hypot(x - vic.position[0], y - vic.position[1]) <= sc.mission.found_radius_m
                    ),
                    "?",
                )
                st = f"found by {by} at {found[k]:.0f} s"
            else:
                st = "unfound"
            status.append((vic.name, (*vic.position, 0.3), st))
        self.recorder.log_victims(status)
        self._score = (score.n_found, len(reached))
        self.recorder.log_score(*self._score)
