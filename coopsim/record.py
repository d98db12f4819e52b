"""Rerun recording of a run (DESIGN.md §8, docs/mission.md "The recording").

One :class:`Recorder` per run owns one ``rr.RecordingStream`` (never the global ``rr.init``) that is
saved to a ``.rrd`` file with a default blueprint. Two timelines: ``step`` (control tick, a sequence)
and ``sim_time`` (a duration). The wall-clock ``log_time`` timeline is disabled, and the SDK's batcher
flushes by size and row count only (:data:`BATCHER`, never by wall time), so that the same seed writes
the same file and the recorder's memory stays bounded by one batch. Every row is timed: the recorder
sets ``step = 0, sim_time = 0`` before anything else, so nothing but the scenery and the robot models
(which never change) is static — a static row would hide every timed row of its entity.

Entity layout (read back by :mod:`coopsim.review`; keep the two in step). ``<r>`` is an agent name
(``atrvjr_0``), ``<kind>`` a robot kind (``atrv_jr``, ``blimp``), ``<cam>`` ``camera`` or ``down_camera``.

========================================  ==================================================================
``/coopsim``                              static ``TextDocument``: the schema (:data:`SCHEMA`)
``/world``                                static ``ViewCoordinates`` (x east, y north, z up)
``/world/static/<role>``                  scenery: ``Boxes3D`` / ``Cylinders3D`` / ``Mesh3D`` (static)
``/world/plan/<layer>``                   2-D site plan as ``LineStrips3D`` polygons with names (static):
                                          layers ``site``, ``terrain``, ``water``, ``building``,
                                          ``rubble``, ``wall``, ``debris``, ``tree``, ``car``,
                                          ``gps_denied``, ``place``, ``base``
``/world/victims``                        victims: ``Points3D`` labelled ``name: status``, re-logged when a
                                          status changes (``unfound``, ``found by R at T s``, ``reached``)
``/world/reports``                        every victim report so far, ``Points3D`` markers (timed)
``/world/robots/<r>``                     true pose, ``Transform3D`` at every control tick
``/world/robots/<r>/model/...``           the robot's URDF (Rerun's URDF loader, visual geometry; frames
                                          prefixed ``<r>/``), attached to the pose by a static transform
``/world/robots/<r>/laser``               laser hits in the body frame, ``Points3D``
``/world/robots/<r>/sonar``               sonar returns in the body frame, ``Points3D``
``/world/robots/<r>/<cam>``               camera mount ``Transform3D`` + ``Pinhole`` (static) and the
                                          frames as JPEG ``EncodedImage`` (one in ``image_every``)
``/world/estimates/<r>``                  estimated pose (EKF), ``Transform3D`` each control tick, with a
                                          translucent ghost box and heading arrow (static) below it
``/world/trails/<r>``                     true path of the last :data:`TRAIL_S` s, ``LineStrips3D`` (1 Hz)
``/world/plans/<r>``                      planned sequence of places, ``LineStrips3D`` labelled by ids
``/world/map/states``                     map states at their mean positions, ``Points3D`` labelled ``s<id>``
``/world/map/links/<kind>``               that kind's links a_ij ≥ 0.05, ``LineStrips3D``, one colour per
                                          kind, width by probability
``/robots/<r>/keyframes/<cam>``           the full-resolution PNG frame of every victim detection
``/robots/<r>/state``                     ``Scalars``: id of the most probable state (membership)
``/robots/<r>/lost``                      ``Scalars``: 1 when localization says "outside the map"
``/posterior/<r>``                        ``BarChart`` of P(q_t = s | o) over the state ids (abscissa)
``/map/n_states``, ``/map/version``       ``Scalars``: number of states (figure 5.9), map version
``/map/<kind>/graph``                     ``GraphNodes`` + ``GraphEdges`` per robot kind (positions scaled)
``/map/<kind>/A``, ``theta``, ``state_ids``  ``Tensor`` of A, θ_ij (degrees, NaN unknown) and the ids
``/score/found``, ``/score/reached``      ``Scalars``: victims found / reached so far (the scoreboard)
``/events``                               ``TextLog`` of events (timed); text starts with ``[<kind>]``
========================================  ==================================================================
"""

from __future__ import annotations

import hashlib
import logging
import math
import uuid
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from coopsim.control.geometry import rot_y, rot_z
from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)

APPLICATION_ID = "coopsim"
#: the recording schema; :func:`coopsim.review.read_recording` refuses any other
SCHEMA = "coopsim.recording/2"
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
#: links with a_ij below this are not drawn (the (3.4) prior leaves ~0.02-0.05 on every pair of a small map)
LINK_MIN = 0.05
#: the SDK batcher: flush every 64 KiB or 64 rows, never on wall time (same run → same file, and the
#: pending rows — each holds far more memory than its payload — stay few). Measured with
#: benchmarks/bench_recorder_memory.py (a mission's logging mix, 12 simulated minutes): RSS +0.27 MB
#: per simulated minute at 64 KiB / 64 rows, +2.6 at 128 KiB / 128, +3.7 at 256 KiB / 512 (the growth
#: goes on for as long as measured, 40 minutes), for 2.3x the chunks of 256 KiB / 512 and 1.4x the size
BATCHER = rr.ChunkBatcherConfig(flush_tick=timedelta(days=365), flush_num_bytes=64 * 1024, flush_num_rows=64)
#: the dense per-tick series (poses, membership, lost flag) go out as one ``send_columns`` chunk per
#: entity every this many rows, outside the batcher
COLUMN_ROWS = 512
#: seconds of true path drawn behind each robot
TRAIL_S = 60.0
#: graph-view units per metre (the graph view's node positions; metres would pile into one clump)
GRAPH_SCALE = 12.0
#: one colour per robot kind (links, trails, graph nodes)
KIND_COLORS = {"atrv_jr": (30, 110, 230), "blimp": (200, 40, 200)}
_OTHER_COLOR = (120, 120, 120)
#: the height above the ground at which each kind's links are drawn (so the two never overlap)
KIND_LINK_Z = {"atrv_jr": 1.0, "blimp": 3.0}
#: URDF file name per robot kind (robots/*.urdf)
URDF_NAMES = {"atrv_jr": "atrv_jr", "blimp": "blimp"}
#: the 2-D plan layers, in drawing order
PLAN_LAYERS = (
    "site",
    "terrain",
    "water",
    "gps_denied",
    "place",
    "building",
    "rubble",
    "wall",
    "debris",
    "tree",
    "car",
    "base",
)


class RecordError(CoopsimError):
    """The recording cannot be written (a bad ``--record`` path); the CLI reports it as exit 2."""


# --------------------------------------------------------------------------------------- site plan


@dataclass
class Footprint:
    """One item of the 2-D site plan: a closed polygon (n, 2) in the world frame, its layer
    (:data:`PLAN_LAYERS`), name and RGB colour (0–1)."""

    layer: str
    name: str
    polygon: np.ndarray
    color: tuple[float, float, float]


@dataclass
class SitePlan:
    """The scenery seen from above, for the report/review plots and the recording (``/world/plan``)."""

    size: tuple[float, float]
    items: list[Footprint] = field(default_factory=list)

    def layer(self, name: str) -> list[Footprint]:
        return [f for f in self.items if f.layer == name]


def _rect(center: Sequence[float], size: Sequence[float], yaw_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    hx, hy = 0.5 * float(size[0]), 0.5 * float(size[1])
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center[:2], dtype=float)


def _circle(center: Sequence[float], radius: float, n: int = 16) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.c_[center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)]


def site_plan(sc: Any) -> SitePlan:
    """The :class:`SitePlan` of a scenario: site edge, terrain (ramps, platforms, water), GPS-denied
    zones, ground-truth places, buildings (intact / rubble), walls, debris, trees, parked cars and the
    base station."""
    sx, sy = (float(v) for v in sc.site.size)
    plan = SitePlan((sx, sy))
    add = plan.items.append
    add(Footprint("site", "site", _rect((sx / 2, sy / 2), (sx, sy), 0.0), (0.4, 0.4, 0.4)))
    for t in sc.terrain:
        add(Footprint("water" if t.is_water else "terrain", t.name, np.asarray(t.polygon, float), t.color))
    for z in getattr(sc, "gps_denied", ()):
        add(Footprint("gps_denied", z.name, np.asarray(z.polygon, float), (0.55, 0.55, 0.55)))
    for p in getattr(sc, "places", ()):
        add(Footprint("place", p.name, np.asarray(p.polygon, float), (0.3, 0.6, 0.3)))
    for b in sc.buildings:
        layer = "building" if b.state == "intact" else "rubble"
        add(Footprint(layer, b.name, _rect(b.center, b.size, b.yaw_deg), b.color))
    for k, w in enumerate(sc.walls):
        d = np.subtract(w.end, w.start)
        length = float(np.hypot(*d))
        mid = np.add(w.start, w.end) / 2
        yaw = math.degrees(math.atan2(d[1], d[0]))
        add(Footprint("wall", w.name or f"wall{k}", _rect(mid, (length, w.thickness), yaw), w.color))
    for d in sc.debris:
        add(Footprint("debris", d.name, _rect(d.center, d.size, d.yaw_deg), d.color))
    for k, t in enumerate(sc.trees):
        add(Footprint("tree", f"tree{k}", _circle(t.position, t.crown_radius), (0.2, 0.55, 0.2)))
    for k, c in enumerate(sc.cars):
        add(Footprint("car", f"car{k}", _rect(c.position, c.size, c.yaw_deg), c.color))
    if sc.comms is not None:
        b = sc.comms.base_station
        w = 0.02 * max(sx, sy)
        add(Footprint("base", "base station", _rect(b[:2], (w, w), 45.0), (0.9, 0.75, 0.1)))
    return plan


# --------------------------------------------------------------------------------------- blueprint


def default_blueprint(
    robots: Sequence[str], kinds: Sequence[str], site_size: Sequence[float] | None = None
) -> rrb.Blueprint:
    """The reviewer's layout: the 3-D site (time line on ``sim_time``, looking at the whole site) with
    the events below it; the map graph per kind, the posterior over state ids per robot and the
    scoreboard; the cameras and the detection keyframes."""
    sx, sy = (float(v) for v in (site_size or (100.0, 100.0)))
    bounds = rrb.VisualBounds2D(
        x_range=[-5.0, GRAPH_SCALE * (sx + 5)], y_range=[-GRAPH_SCALE * (sy + 5), 5.0]
    )
    graphs = [
        rrb.GraphView(name=f"map graph ({k})", origin=f"/map/{k}/graph", visual_bounds=bounds) for k in kinds
    ]
    posteriors = [rrb.BarChartView(name=f"posterior {r}", origin=f"/posterior/{r}") for r in robots]
    cams = [
        rrb.Spatial2DView(name=f"{r} {cam}", origin=f"/world/robots/{r}/{cam}")
        for r in robots
        for cam in ("camera", "down_camera")
    ]
    keyframes = rrb.Spatial2DView(name="detections (keyframes)", origin="/robots")
    whole = rrb.VisibleTimeRange(
        "sim_time", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )  # the whole run, not a window around the time cursor
    score = rrb.TimeSeriesView(
        name="scoreboard (victims found / reached)", origin="/score", time_ranges=whole
    )
    states = rrb.TimeSeriesView(name="map states", origin="/map/n_states", time_ranges=whole)
    eye = rrb.EyeControls3D(
        position=[0.5 * sx, -0.35 * sy, 0.8 * max(sx, sy)],
        look_target=[0.5 * sx, 0.45 * sy, 0.0],
        eye_up=[0, 0, 1],
    )
    bp = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="site", origin="/world", eye_controls=eye),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Tabs(*graphs, states) if graphs else states,
                rrb.Tabs(*posteriors, score, active_tab=len(posteriors)) if posteriors else score,
                rrb.Tabs(*cams, keyframes),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
    )
    _fixed_ids(bp.root_container, "coopsim")
    return bp


def _fixed_ids(node: Any, path: str) -> None:
    """Give every container and view of a blueprint an id derived from its place in the tree (the SDK
    draws uuid4s, which are entity paths of the blueprint store: two runs of one seed would differ)."""
    node.id = uuid.UUID(bytes=hashlib.sha256(path.encode()).digest()[:16], version=4)
    for k, sub in enumerate(getattr(node, "contents", None) or ()):
        if hasattr(sub, "id"):
            _fixed_ids(sub, f"{path}/{k}")


def _rgb8(color: Sequence[float]) -> list[int]:
    return [int(round(255 * float(c))) for c in color[:3]]


def _quat_rpy(roll: float, pitch: float, yaw: float) -> list[float]:
    """xyzw quaternion of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]


#: camera (forward, left, up) → body of the down camera (as coopsim.agents.perception)
_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class CameraMount:
    """A camera for the recording: image size, horizontal field of view (rad), position in the body
    frame, and pan/tilt (rad) for a forward camera; ``kind`` ``"forward"`` or ``"down"``."""

    width: int
    height: int
    fov_h: float
    kind: str
    offset: tuple[float, float, float]
    pan: float = 0.0
    tilt: float = 0.0

    def rotation(self) -> np.ndarray:
        """Camera (forward, left, up) axes in the body frame."""
        return _DOWN if self.kind == "down" else rot_z(self.pan) @ rot_y(-self.tilt)


class Recorder:
    """Writes one run to ``path`` as a Rerun recording.

    Parameters
    ----------
    path:
        the ``.rrd`` file to write (parent folders are created).
    robots:
        agent name → robot kind (``{"atrvjr_0": "atrv_jr"}``): each robot's URDF is logged once.
    site_size:
        (x, y) extent of the site (m), for the blueprint's 3-D eye and graph bounds.
    run_id:
        recording id (deterministic ids make two runs with one seed comparable).
    image_every:
        keep one camera frame in ``image_every`` per camera (the detection keyframes are always kept).
    jpeg_quality:
        quality of the encoded frames (0–100).
    canonical:
        on :meth:`close`, re-encode the file so that its bytes depend only on its content
        (:func:`coopsim.record_canon.canonicalize`: the SDK's random row, chunk and store ids replaced by
        ones derived from the log order; two runs of one seed write the same file).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        robots: Mapping[str, str],
        run_id: str = "coopsim-run",
        site_size: Sequence[float] | None = None,
        image_every: int = 4,
        jpeg_quality: int = 80,
        canonical: bool = True,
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
        self.robots = dict(robots)
        kinds = sorted(set(self.robots.values()))
        self.rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=run_id, send_properties=False, batcher_config=BATCHER
        )
        self.rec.set_log_time_enabled(False)
        self.rec.save(self.path, default_blueprint=default_blueprint(list(self.robots), kinds, site_size))
        self.image_every = image_every
        self.jpeg_quality = int(jpeg_quality)
        self.canonical = bool(canonical)
        self._image_count: dict[str, int] = {}
        self._trails: dict[str, deque] = {r: deque() for r in self.robots}
        self._last_trail: dict[str, float] = {}
        self._reports: list[list[float]] = []
        self._report_labels: list[str] = []
        self._columns: dict[str, dict[str, list]] = {}
        self._step = 0
        self._closed = False
        self.rec.log("/coopsim", rr.TextDocument(SCHEMA), static=True)
        self.rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.set_time(0, 0.0)
        for r, kind in self.robots.items():
            self._log_model(r, kind)

    # -- time -------------------------------------------------------------------------------------
    def set_time(self, step: int, sim_time: float) -> None:
        self._t = float(sim_time)
        self._step = int(step)
        self.rec.set_time("step", sequence=int(step))
        self.rec.set_time("sim_time", duration=float(sim_time))

    # -- world ------------------------------------------------------------------------------------
    def _log_model(self, robot: str, kind: str) -> None:
        """The robot's URDF (visual geometry and joints, frames prefixed ``<robot>/``) under its pose
        entity, and the estimate's ghost."""
        from rerun.urdf import UrdfTree

        from coopsim.resources import robot_urdf

        base = f"/world/robots/{robot}"
        color = KIND_COLORS.get(kind, _OTHER_COLOR)
        if kind in URDF_NAMES:
            tree = UrdfTree.from_file_path(
                robot_urdf(URDF_NAMES[kind]), frame_prefix=f"{robot}/", static_transform_entity_path="/joints"
            )
            # rerun 0.41 escapes the slashes of an ``entity_path_prefix`` (one odd top-level entity), so
            # the tree is loaded at the root and each chunk moved under the robot's entity
            chunks = [
                c.with_entity_path(f"{base}/model{c.entity_path}")
                for c in tree.stream().to_chunks()
                if "/collision_geometries/" not in c.entity_path
            ]
            self.rec.send_chunks(chunks)
            root = f"{robot}/{tree.root_link().name}"
            self.rec.log(
                f"{base}/model/root",
                rr.Transform3D(parent_frame=f"tf#{base}", child_frame=root),
                static=True,
            )
        else:  # pragma: no cover - every shipped kind has a URDF
            self.rec.log(
                f"{base}/body", rr.Boxes3D(half_sizes=[[0.4, 0.3, 0.2]], colors=[color]), static=True
            )
        self.rec.log(  # a name tag above the robot, so a 1-m robot can be found on a 100-m site
            f"{base}/tag",
            rr.Points3D([[0.0, 0.0, 2.5]], radii=0.5, colors=[color], labels=[robot], show_labels=True),
            rr.Arrows3D(origins=[[0.0, 0.0, 2.0]], vectors=[[0.0, 0.0, -1.4]], colors=[color], radii=0.08),
            static=True,
        )
        size = [0.45, 0.3, 0.2] if kind == "atrv_jr" else [1.6, 0.6, 0.6]
        ghost = f"/world/estimates/{robot}"
        self.rec.log(
            f"{ghost}/ghost",
            rr.Boxes3D(
                half_sizes=[size], colors=[[*color, 70]], fill_mode="solid", labels=[f"{robot} (EKF)"]
            ),
            rr.Arrows3D(vectors=[[2 * size[0] + 0.6, 0, 0]], colors=[[*color, 160]], radii=0.05),
            static=True,
        )

    def log_cameras(self, robot: str, cameras: Mapping[str, CameraMount]) -> None:
        """Each camera's mount (a static ``Transform3D`` under the robot's pose) and ``Pinhole``, so the
        viewer draws the frustum with the frames in it."""
        for key, cam in cameras.items():
            f = 0.5 * cam.width / math.tan(0.5 * cam.fov_h)
            self.rec.log(
                f"/world/robots/{robot}/{key}",
                rr.Transform3D(translation=list(cam.offset), mat3x3=cam.rotation()),
                rr.Pinhole(
                    focal_length=f,
                    width=cam.width,
                    height=cam.height,
                    camera_xyz=rr.ViewCoordinates.FLU,
                    image_plane_distance=1.5 if cam.kind == "forward" else 4.0,
                ),
                static=True,
            )

    def log_static_world(
        self,
        shapes: Sequence[Mapping],
        plan: SitePlan | None = None,
        victims: Sequence[tuple[str, Sequence[float]]] = (),
    ) -> None:
        """The scenery and the victims at the start.

        ``shapes`` are dicts with ``shape`` (``box``, ``cylinder``, ``sphere``, ``mesh``), ``center``
        (3), ``half_size`` (3), ``quaternion`` (xyzw), ``color`` (rgb 0–1), ``role`` (entity name) and,
        for meshes, ``vertices`` (n, 3, world frame) and ``indices`` (m, 3); ``plan`` is the 2-D
        site plan; ``victims`` are (name, (x, y[, z])) of the true victims (all drawn ``unfound``)."""
        groups: dict[tuple[str, str], list[Mapping]] = {}
        for s in shapes:
            shape = str(s.get("shape", "box"))
            groups.setdefault((str(s.get("role", "scenery")), shape), []).append(s)
        for (role, shape), items in sorted(groups.items()):
            path = f"/world/static/{role}" + ("" if shape == "box" else f"/{shape}")
            quats = [rr.Quaternion(xyzw=list(b.get("quaternion", (0, 0, 0, 1)))) for b in items]
            colors = [_rgb8(b.get("color", (0.6, 0.6, 0.6))) for b in items]
            if shape == "cylinder":
                self.rec.log(
                    path,
                    rr.Cylinders3D(
                        lengths=[2 * b["half_size"][2] for b in items],
                        radii=[b["half_size"][0] for b in items],
                        centers=[b["center"] for b in items],
                        quaternions=quats,
                        colors=colors,
                        fill_mode="solid",
                    ),
                    static=True,
                )
            elif shape == "sphere":
                self.rec.log(
                    path,
                    rr.Ellipsoids3D(
                        centers=[b["center"] for b in items],
                        half_sizes=[b["half_size"] for b in items],
                        colors=colors,
                        fill_mode="solid",
                    ),
                    static=True,
                )
            elif shape == "mesh":
                verts, tris, vcol, n = [], [], [], 0
                for b, c in zip(items, colors, strict=True):
                    v = np.asarray(b["vertices"], dtype=np.float32).reshape(-1, 3)
                    verts.append(v)
                    tris.append(np.asarray(b["indices"], dtype=np.uint32).reshape(-1, 3) + n)
                    vcol.append(np.tile(c, (len(v), 1)))
                    n += len(v)
                self.rec.log(
                    path,
                    rr.Mesh3D(
                        vertex_positions=np.concatenate(verts),
                        triangle_indices=np.concatenate(tris),
                        vertex_colors=np.concatenate(vcol).astype(np.uint8),
                    ),
                    static=True,
                )
            else:
                self.rec.log(
                    path,
                    rr.Boxes3D(
                        centers=[b["center"] for b in items],
                        half_sizes=[b["half_size"] for b in items],
                        quaternions=quats,
                        colors=colors,
                        fill_mode="solid",
                    ),
                    static=True,
                )
        if plan is not None:
            for layer in PLAN_LAYERS:
                items = plan.layer(layer)
                if not items:
                    continue
                z = 0.05 if layer not in ("gps_denied", "place") else 0.15
                strips = [
                    np.c_[np.vstack([f.polygon, f.polygon[:1]]), np.full(len(f.polygon) + 1, z)]
                    for f in items
                ]
                self.rec.log(
                    f"/world/plan/{layer}",
                    rr.LineStrips3D(
                        strips,
                        labels=[f.name for f in items],
                        colors=[_rgb8(f.color) for f in items],
                        radii=0.12 if layer in ("gps_denied", "place", "site") else 0.05,
                        show_labels=layer in ("gps_denied", "base"),
                    ),
                    static=True,
                )
        if len(victims):
            self.log_victims([(name, pos, "unfound") for name, pos in victims])
            self.log_score(0, 0)

    def log_victims(self, victims: Sequence[tuple[str, Sequence[float], str]]) -> None:
        """Every victim's (name, position, status); status ``unfound``, ``found by R at T s`` or one
        starting ``reached``. Drawn red, orange and green."""
        pts = np.array([[p[0], p[1], p[2] if len(p) > 2 else 0.3] for _, p, _ in victims], dtype=float)
        colors = [
            [40, 200, 60]
            if st.startswith("reached")
            else ([255, 150, 0] if st.startswith("found") else [230, 20, 20])
            for _, _, st in victims
        ]
        self.rec.log(
            "/world/victims",
            rr.Points3D(
                pts.reshape(-1, 3),
                colors=colors,
                radii=0.9,
                labels=[f"{name}: {st}" for name, _, st in victims],
                show_labels=True,
            ),
        )

    def log_score(self, found: int, reached: int) -> None:
        """The scoreboard: victims found and reached so far."""
        self.rec.log("/score/found", rr.Scalars(float(found)))
        self.rec.log("/score/reached", rr.Scalars(float(reached)))

    def log_report(self, robot: str, x: float, y: float) -> None:
        """A victim report at (x, y): a marker that stays from its time on."""
        self._reports.append([float(x), float(y), 0.6])
        self._report_labels.append(f"report by {robot} at {self._t:.0f} s")
        self.rec.log(
            "/world/reports",
            rr.Points3D(
                self._reports, radii=0.5, colors=[255, 230, 0], labels=self._report_labels, show_labels=False
            ),
        )

    def _column_row(self, entity: str, kind: str, **values: Any) -> None:
        """Buffer one row of a dense series (``kind`` ``transform`` or ``scalar``) at the current time."""
        buf = self._columns.setdefault(entity, {"kind": [kind], "step": [], "t": []})
        buf["step"].append(self._step)
        buf["t"].append(self._t)
        for k, v in values.items():
            buf.setdefault(k, []).append(v)
        if len(buf["step"]) >= COLUMN_ROWS:
            self._send_columns(entity)

    def _send_columns(self, entity: str) -> None:
        buf = self._columns.pop(entity, None)
        if not buf or not buf["step"]:
            return
        indexes = [
            rr.TimeColumn("step", sequence=np.asarray(buf["step"], dtype=np.int64)),
            rr.TimeColumn("sim_time", duration=np.asarray(buf["t"], dtype=np.float64)),
        ]
        if buf["kind"][0] == "transform":
            cols = rr.Transform3D.columns(
                translation=np.asarray(buf["translation"], dtype=np.float32),
                quaternion=np.asarray(buf["quaternion"], dtype=np.float32),
            )
        else:
            cols = rr.Scalars.columns(scalars=np.asarray(buf["value"], dtype=np.float64))
        self.rec.send_columns(entity, indexes=indexes, columns=cols)

    def log_pose(
        self,
        robot: str,
        truth: Sequence[float],
        estimate: Sequence[float] | None = None,
    ) -> None:
        """``truth`` = (x, y, z, roll, pitch, yaw), ``estimate`` = (x, y, z, yaw), world frame, radians.
        Call once per control tick."""
        x, y, z, roll, pitch, yaw = (float(v) for v in truth)
        self._column_row(
            f"/world/robots/{robot}",
            "transform",
            translation=[x, y, z],
            quaternion=_quat_rpy(roll, pitch, yaw),
        )
        if estimate is not None:
            ex, ey, ez, eyaw = (float(v) for v in estimate)
            self._column_row(
                f"/world/estimates/{robot}",
                "transform",
                translation=[ex, ey, ez],
                quaternion=_quat_rpy(0, 0, eyaw),
            )
        trail = self._trails.setdefault(robot, deque())
        if self._t - self._last_trail.get(robot, -math.inf) >= 1.0:
            self._last_trail[robot] = self._t
            trail.append((self._t, x, y, z))
            while trail and trail[0][0] < self._t - TRAIL_S:
                trail.popleft()
            if len(trail) >= 2:
                color = KIND_COLORS.get(self.robots.get(robot, ""), _OTHER_COLOR)
                self.rec.log(
                    f"/world/trails/{robot}",
                    rr.LineStrips3D([[p[1:] for p in trail]], radii=0.1, colors=[color]),
                )

    def log_scan(self, robot: str, points: np.ndarray, sensor: str = "laser") -> None:
        """Range returns in the robot's body frame, (n, 3); ``sensor`` ``laser`` or ``sonar``."""
        if sensor not in ("laser", "sonar"):
            raise ValueError(f"sensor must be 'laser' or 'sonar', got {sensor!r}")
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        color = [230, 30, 30] if sensor == "laser" else [30, 200, 230]
        radius = 0.06 if sensor == "laser" else 0.12
        self.rec.log(f"/world/robots/{robot}/{sensor}", rr.Points3D(pts, radii=radius, colors=color))

    @staticmethod
    def _check_frame(rgb: np.ndarray) -> np.ndarray:
        img = np.asarray(rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"camera frame must be H×W×3 uint8, got {img.shape} {img.dtype}")
        return img

    def log_image(self, robot: str, camera: str, rgb: np.ndarray) -> bool:
        """Log one frame (H×W×3 uint8) as JPEG, at 1/``image_every`` of the calls. Returns True if logged."""
        key = f"{robot}/{camera}"
        n = self._image_count.get(key, 0)
        self._image_count[key] = n + 1
        if n % self.image_every:
            return False
        img = self._check_frame(rgb)
        ok, buf = cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:  # pragma: no cover - OpenCV failure
            raise RuntimeError("JPEG encoding failed")
        self.rec.log(
            f"/world/robots/{robot}/{camera}",
            rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"),
        )
        return True

    def log_keyframe(self, robot: str, camera: str, rgb: np.ndarray) -> None:
        """The frame in which a victim was detected, full resolution, lossless (PNG)."""
        img = self._check_frame(rgb)
        ok, buf = cv2.imencode(".png", img[:, :, ::-1])
        if not ok:  # pragma: no cover - OpenCV failure
            raise RuntimeError("PNG encoding failed")
        self.rec.log(
            f"/robots/{robot}/keyframes/{camera}",
            rr.EncodedImage(contents=buf.tobytes(), media_type="image/png"),
        )

    # -- map --------------------------------------------------------------------------------------
    def log_map(
        self,
        version: int,
        state_ids: Sequence[int],
        positions: np.ndarray,
        links: Mapping[str, tuple[np.ndarray, np.ndarray]],
    ) -> None:
        """A map version: ``positions`` (N, 2 or 3) where each state is drawn (the mean position of its
        observations, for display only), ``links`` maps a robot kind to ``(A, theta)`` (N×N, theta in
        radians). States are named ``s<id>`` everywhere."""
        ids = [int(i) for i in state_ids]
        pos = np.asarray(positions, dtype=float).reshape(len(ids), -1)[:, :2]
        self.rec.log("/map/n_states", rr.Scalars(len(ids)))
        self.rec.log("/map/version", rr.Scalars(int(version)))
        labels = [f"s{i}" for i in ids]
        self.rec.log(
            "/world/map/states",
            rr.Points3D(np.c_[pos, np.full(len(ids), 2.0)], labels=labels, radii=0.7, colors=[240, 200, 30])
            if ids
            else rr.Clear(recursive=False),
        )
        for kind, (A, theta) in links.items():
            A = np.asarray(A, dtype=float)
            theta = np.asarray(theta, dtype=float)
            if A.shape != (len(ids), len(ids)) or theta.shape != A.shape:
                raise ValueError(
                    f"links of {kind!r}: A {A.shape} / theta {theta.shape} for {len(ids)} states"
                )
            off = ~np.eye(len(ids), dtype=bool)
            src, dst = np.nonzero((A >= LINK_MIN) & off)
            w = A[src, dst]
            color = KIND_COLORS.get(kind, _OTHER_COLOR)
            z = KIND_LINK_Z.get(kind, 2.0)
            self.rec.log(
                f"/map/{kind}/graph",
                rr.GraphNodes(
                    node_ids=labels,
                    labels=labels,
                    positions=pos * np.array([GRAPH_SCALE, -GRAPH_SCALE]) if ids else None,
                    colors=[color] * len(ids),
                    radii=14.0,
                    show_labels=True,
                ),
                rr.GraphEdges(
                    edges=[(labels[a], labels[b]) for a, b in zip(src, dst, strict=True)],
                    graph_type="directed",
                ),
            )
            self.rec.log(f"/map/{kind}/A", rr.Tensor(A, dim_names=["from", "to"]))
            self.rec.log(f"/map/{kind}/theta", rr.Tensor(np.degrees(theta), dim_names=["from", "to"]))
            self.rec.log(f"/map/{kind}/state_ids", rr.Tensor(np.asarray(ids, dtype=np.int64)))
            strips = [[[*pos[a], z], [*pos[b], z]] for a, b in zip(src, dst, strict=True)]
            self.rec.log(
                f"/world/map/links/{kind}",
                rr.LineStrips3D(
                    strips,
                    radii=(0.04 + 0.4 * w).astype(np.float32),
                    colors=[color],
                    labels=[
                        f"{kind} s{ids[a]}→s{ids[b]} {x:.2f}" for a, b, x in zip(src, dst, w, strict=True)
                    ],
                    show_labels=False,
                ),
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
        self.rec.log(
            f"/posterior/{robot}",
            rr.BarChart(p.astype(np.float32), abscissa=np.asarray(ids, dtype=np.int64)),
        )
        if ids:
            self._column_row(f"/robots/{robot}/state", "scalar", value=float(ids[int(np.argmax(p))]))
        self._column_row(f"/robots/{robot}/lost", "scalar", value=1.0 if lost else 0.0)

    def log_plan(self, robot: str, states: Sequence[int], positions: np.ndarray) -> None:
        """A planned sequence of places, drawn through the states' positions (n, 3)."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        self.rec.log(
            f"/world/plans/{robot}",
            rr.LineStrips3D(
                [pos], radii=0.2, colors=[230, 60, 200], labels=["→".join(f"s{s}" for s in states)]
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
        for entity in sorted(self._columns):
            self._send_columns(entity)
        self.rec.flush()
        self.rec.disconnect()
        self._closed = True
        if self.canonical:
            from coopsim.record_canon import CanonError, canonicalize

            try:
                canonicalize(self.path)
            except CanonError as exc:  # the SDK's file stays: same data, ids drawn at random
                log.warning("recording kept as the SDK wrote it: %s", exc)
        log.info("recording written to %s", self.path)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
