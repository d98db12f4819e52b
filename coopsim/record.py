"""Rerun recording of a run (DESIGN.md §8).

One :class:`Recorder` per run owns one ``rr.RecordingStream`` (never the global ``rr.init``) that is
saved to a ``.rrd`` file with a default blueprint. Two timelines: ``step`` (control tick, a sequence)
and ``sim_time`` (a duration). The wall-clock ``log_time`` timeline is disabled so that the same seed
writes the same data.

Entity layout (read back by :mod:`coopsim.review`; keep the two in step):

=====================================  =====================================================
``/world/static/<group>``              static scenery as ``Boxes3D`` (static)
``/world/victims``                     true victim positions (static ``Points3D``)
``/world/robots/<r>/truth``            true position, ``Points3D`` (one point)
``/world/robots/<r>/estimate``         estimated position, ``Points3D`` (one point)
``/world/robots/<r>/laser``            laser hits in the world frame, ``Points3D``
``/world/robots/<r>/sonar``            sonar returns in the world frame, ``Points3D``
``/world/robots/<r>/plan``             planned sequence of places as ``LineStrips3D``
``/world/map/<kind>``                  state positions (``Points3D``) and links (``LineStrips3D``)
``/robots/<r>/pose/<q>``               ``Scalars`` of x, y, yaw (truth) and x_est, y_est, yaw_est
``/robots/<r>/camera/<cam>``           camera frames as JPEG ``EncodedImage`` (reduced rate)
``/robots/<r>/state``                  ``Scalars``: id of the most probable state (membership)
``/robots/<r>/lost``                   ``Scalars``: 1 when localization says "outside the map"
``/posterior/<r>/s<id>``               ``Scalars``: P(q_t = s_id | o) per state (figures 3.9/6.15)
``/map/n_states``                      ``Scalars``: number of states (figure 5.9)
``/map/version``                       ``Scalars``: map version
``/map/<kind>/graph``                  ``GraphNodes`` + ``GraphEdges`` of the map per robot kind
``/map/<kind>/A``                      ``Tensor`` of the transition matrix (rows/cols = state ids)
``/map/<kind>/theta``                  ``Tensor`` of the headings θ_ij in degrees (NaN unknown)
``/map/<kind>/state_ids``              ``Tensor`` (1-D) of the state ids indexing A and theta
``/events``                            ``TextLog`` of events; text starts with ``[<kind>]``
=====================================  =====================================================
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)

APPLICATION_ID = "coopsim"
#: the kinds of event the recorder knows; :meth:`Recorder.log_event` accepts only these
EVENT_KINDS = (
    "victim_found",
    "victim_reported",
    "map_updated",
    "replan",
    "link_lost",
    "link_restored",
    "phase",
    "mission",
    "victim_reached",
    "failure",
)
_LINK_MIN = 0.02  # links with a_ij below this are not drawn


class RecordError(CoopsimError):
    """The recording cannot be written (a bad ``--record`` path); the CLI reports it as exit 2."""


def default_blueprint(robots: Sequence[str], kinds: Sequence[str]) -> rrb.Blueprint:
    """The default layout: 3-D site, map graphs, posteriors, state counts, cameras, events."""
    cams = [rrb.Spatial2DView(name=f"{r} camera", origin=f"/robots/{r}/camera") for r in robots]
    graphs = [rrb.GraphView(name=f"map ({k})", origin=f"/map/{k}/graph") for k in kinds]
    posteriors = [rrb.TimeSeriesView(name=f"posterior {r}", origin=f"/posterior/{r}") for r in robots]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="site", origin="/world"),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Tabs(*graphs) if graphs else rrb.TextLogView(origin="/events"),
                rrb.Tabs(*posteriors, rrb.TimeSeriesView(name="states", origin="/map/n_states")),
                rrb.Tabs(*cams) if cams else rrb.TimeSeriesView(origin="/map/version"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def _rgb8(color: Sequence[float]) -> list[int]:
    return [int(round(255 * float(c))) for c in color[:3]]


class Recorder:
    """Writes one run to ``path`` as a Rerun recording.

    Parameters
    ----------
    path:
        the ``.rrd`` file to write (parent folders are created).
    robots, kinds:
        agent names and robot kinds, for the default blueprint.
    run_id:
        recording id (deterministic ids make two runs with one seed comparable).
    image_every:
        log one camera frame every ``image_every`` calls of :meth:`log_image` per camera.
    jpeg_quality:
        quality of the encoded frames (0–100).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        robots: Sequence[str],
        kinds: Sequence[str],
        run_id: str = "coopsim-run",
        image_every: int = 8,
        jpeg_quality: int = 80,
    ) -> None:
        if image_every < 1:
            raise ValueError("image_every must be >= 1")
        self.path = Path(path)
        if self.path.is_dir():
            raise RecordError(f"{self.path}: cannot write the recording: is a directory")
        try:  # before any stream exists: a stream that cannot save warns at exit about dropped data
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.open("wb").close()
        except OSError as exc:
            raise RecordError(f"{self.path}: cannot write the recording: {exc.strerror or exc}") from None
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=run_id, send_properties=False)
        self.rec.set_log_time_enabled(False)
        self.rec.save(self.path, default_blueprint=default_blueprint(list(robots), list(kinds)))
        self.image_every = image_every
        self.jpeg_quality = int(jpeg_quality)
        self._image_count: dict[str, int] = {}
        self._known_states: dict[str, set[int]] = {}
        self._closed = False

    # -- time -------------------------------------------------------------------------------------
    def set_time(self, step: int, sim_time: float) -> None:
        self.rec.set_time("step", sequence=int(step))
        self.rec.set_time("sim_time", duration=float(sim_time))

    # -- world ------------------------------------------------------------------------------------
    def log_static_world(self, boxes: Sequence[Mapping], victims: Sequence[Sequence[float]] = ()) -> None:
        """Static scenery: ``boxes`` are dicts with ``center`` (3), ``half_size`` (3), ``yaw`` (rad),
        ``color`` (rgb 0–1) and ``group`` (entity name); ``victims`` are true positions (x, y[, z])."""
        groups: dict[str, list[Mapping]] = {}
        for b in boxes:
            groups.setdefault(str(b.get("group", "scenery")), []).append(b)
        for name, items in groups.items():
            quats = []
            for b in items:
                yaw = float(b.get("yaw", 0.0))
                quats.append([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
            self.rec.log(
                f"/world/static/{name}",
                rr.Boxes3D(
                    centers=[b["center"] for b in items],
                    half_sizes=[b["half_size"] for b in items],
                    quaternions=[rr.Quaternion(xyzw=q) for q in quats],
                    colors=[_rgb8(b.get("color", (0.6, 0.6, 0.6))) for b in items],
                    fill_mode="solid",
                ),
                static=True,
            )
        if len(victims):
            pts = np.array([[v[0], v[1], v[2] if len(v) > 2 else 0.3] for v in victims], dtype=float)
            self.rec.log(
                "/world/victims",
                rr.Points3D(pts, colors=[255, 120, 0], radii=0.6, labels=[f"v{i}" for i in range(len(pts))]),
                static=True,
            )

    def log_pose(
        self,
        robot: str,
        truth: Sequence[float],
        estimate: Sequence[float] | None = None,
    ) -> None:
        """``truth``/``estimate`` are (x, y, z, yaw) in the world frame (yaw in radians)."""
        x, y, z, yaw = (float(v) for v in truth)
        self.rec.log(
            f"/world/robots/{robot}/truth", rr.Points3D([[x, y, z]], radii=0.35, colors=[40, 200, 40])
        )
        self.rec.log(f"/robots/{robot}/pose/x", rr.Scalars(x))
        self.rec.log(f"/robots/{robot}/pose/y", rr.Scalars(y))
        self.rec.log(f"/robots/{robot}/pose/yaw", rr.Scalars(yaw))
        if estimate is not None:
            ex, ey, ez, eyaw = (float(v) for v in estimate)
            self.rec.log(
                f"/world/robots/{robot}/estimate",
                rr.Points3D([[ex, ey, ez]], radii=0.3, colors=[40, 40, 220]),
            )
            self.rec.log(f"/robots/{robot}/pose/x_est", rr.Scalars(ex))
            self.rec.log(f"/robots/{robot}/pose/y_est", rr.Scalars(ey))
            self.rec.log(f"/robots/{robot}/pose/yaw_est", rr.Scalars(eyaw))

    def log_scan(self, robot: str, points: np.ndarray, sensor: str = "laser") -> None:
        """Range returns already transformed to world coordinates, (n, 3)."""
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        color = [230, 30, 30] if sensor == "laser" else [30, 160, 230]
        self.rec.log(f"/world/robots/{robot}/{sensor}", rr.Points3D(pts, radii=0.05, colors=color))

    def log_image(self, robot: str, camera: str, rgb: np.ndarray) -> bool:
        """Log one frame (H×W×3 uint8) as JPEG, at 1/``image_every`` of the calls. Returns True if logged."""
        key = f"{robot}/{camera}"
        n = self._image_count.get(key, 0)
        self._image_count[key] = n + 1
        if n % self.image_every:
            return False
        img = np.asarray(rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"camera frame must be H×W×3 uint8, got {img.shape} {img.dtype}")
        ok, buf = cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:  # pragma: no cover - OpenCV failure
            raise RuntimeError("JPEG encoding failed")
        self.rec.log(
            f"/robots/{robot}/camera/{camera}",
            rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"),
        )
        return True

    # -- map --------------------------------------------------------------------------------------
    def log_map(
        self,
        version: int,
        state_ids: Sequence[int],
        positions: np.ndarray,
        links: Mapping[str, tuple[np.ndarray, np.ndarray]],
    ) -> None:
        """A map version: ``positions`` (N, 3) where each state is drawn (e.g. the mean GPS position of
        its observations), ``links`` maps a robot kind to ``(A, theta)`` (N×N, theta in radians)."""
        ids = [int(i) for i in state_ids]
        pos = np.asarray(positions, dtype=float).reshape(len(ids), 3)
        self.rec.log("/map/n_states", rr.Scalars(len(ids)))
        self.rec.log("/map/version", rr.Scalars(int(version)))
        labels = [f"s{i}" for i in ids]
        for kind, (A, theta) in links.items():
            A = np.asarray(A, dtype=float)
            theta = np.asarray(theta, dtype=float)
            if A.shape != (len(ids), len(ids)) or theta.shape != A.shape:
                raise ValueError(
                    f"links of {kind!r}: A {A.shape} / theta {theta.shape} for {len(ids)} states"
                )
            edges, strips = [], []
            for a in range(len(ids)):
                for b in range(len(ids)):
                    if a != b and A[a, b] >= _LINK_MIN:
                        edges.append((labels[a], labels[b]))
                        strips.append([pos[a], pos[b]])
            self.rec.log(
                f"/map/{kind}/graph",
                rr.GraphNodes(node_ids=labels, labels=labels, positions=pos[:, :2] if len(ids) else None),
                rr.GraphEdges(edges=edges, graph_type="directed"),
            )
            self.rec.log(f"/map/{kind}/A", rr.Tensor(A, dim_names=["from", "to"]))
            self.rec.log(f"/map/{kind}/theta", rr.Tensor(np.degrees(theta), dim_names=["from", "to"]))
            self.rec.log(f"/map/{kind}/state_ids", rr.Tensor(np.asarray(ids, dtype=np.int64)))
            self.rec.log(
                f"/world/map/{kind}",
                rr.Points3D(pos, labels=labels, radii=0.8, colors=[200, 200, 40]),
                rr.LineStrips3D(strips, radii=0.08, colors=[200, 200, 40])
                if strips
                else rr.Clear(recursive=False),
            )

    # -- localization and planning ----------------------------------------------------------------
    def log_posterior(
        self, robot: str, state_ids: Sequence[int], probs: np.ndarray, lost: bool = False
    ) -> None:
        """Localization posterior over the states (one value per state id), its argmax and the lost flag."""
        p = np.asarray(probs, dtype=float)
        ids = [int(i) for i in state_ids]
        if p.shape != (len(ids),):
            raise ValueError(f"posterior of {robot}: {p.shape} values for {len(ids)} states")
        known = self._known_states.setdefault(robot, set())
        for sid in known - set(ids):  # a state that disappeared drops to zero rather than holding its value
            self.rec.log(f"/posterior/{robot}/s{sid}", rr.Scalars(0.0))
        known.clear()
        known.update(ids)
        for sid, val in zip(ids, p, strict=True):
            self.rec.log(f"/posterior/{robot}/s{sid}", rr.Scalars(float(val)))
        if ids:
            self.rec.log(f"/robots/{robot}/state", rr.Scalars(ids[int(np.argmax(p))]))
        self.rec.log(f"/robots/{robot}/lost", rr.Scalars(1.0 if lost else 0.0))

    def log_plan(self, robot: str, states: Sequence[int], positions: np.ndarray) -> None:
        """A planned sequence of places, drawn through the states' positions (n, 3)."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        self.rec.log(
            f"/world/robots/{robot}/plan",
            rr.LineStrips3D(
                [pos], radii=0.15, colors=[230, 60, 200], labels=["→".join(f"s{s}" for s in states)]
            ),
        )

    def log_event(self, kind: str, text: str, level: str = "INFO") -> None:
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {kind!r}; expected one of {', '.join(EVENT_KINDS)}")
        self.rec.log("/events", rr.TextLog(f"[{kind}] {text}", level=level))

    # -- end --------------------------------------------------------------------------------------
    def close(self) -> None:
        """Flush everything to disk and finish the file (idempotent)."""
        if self._closed:
            return
        self.rec.flush()
        self.rec.disconnect()
        self._closed = True
        log.info("recording written to %s", self.path)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
