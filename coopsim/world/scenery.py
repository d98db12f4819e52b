"""Static scene, movers and victims of a scenario, built for speed (DESIGN.md §10).

What gets built (one PyBullet client):

* **Ground**: an infinite collision plane (``site.ground_friction``) plus a site-sized visual quad.
* **Terrain patches**: a triangle-mesh prism per patch (top 1 cm above the ground for flat patches, a
  sloped surface for ramps, a raised block for platforms), merged into **one static body per distinct
  friction value**, so each patch keeps its own friction (contact friction = wheel × terrain).
* **Water patches** (``kind = "water"``): a flat visual prism in the water colour (no collision: nothing
  drives on it) and a **quay wall** along every edge, inside the polygon (``bank_height``,
  ``bank_thickness``, :func:`coopsim.scenario.checks.bank_walls`), which stops the ATRV-Jr and returns its
  laser and sonar beams; a bridge is a gap of dry land between two water patches.
* **Site fence** (``site.fence_height > 0``): four walls just outside the site's edges.
* **Obstacles** (buildings, collapsed rubble, walls, blocking debris, trees, parked cars, the enclosures
  around covered victims, quay walls, the fence): all collision primitives triangulated into **one**
  static concave mesh body (PyBullet compounds hold few children; one mesh has no such limit and
  ray-tests fast).
* Collision bodies are invisible to the cameras (see :meth:`Scenery._collision_body`).
* **Visuals**: every static primitive is triangulated and merged into **one mesh body per colour**
  (visual only, no collision): rendering cost follows the number of shapes, not their size.
* **Victims**: one small body each (distinct colour), so a segmentation mask or ray hit can name them.
  A ``covered`` victim lies inside a ring of rubble walls (1.2 m high, open top): the walls hide it
  from ground-level sensors (the ATRV-Jr camera is at ≈ 0.6 m) but it is visible from above.
* **Movers** (people, cars): one kinematic (mass 0) body each, moved along their waypoints at constant
  speed by :meth:`Scenery.update_movers` once per control tick.

``Scenery.static_geometry`` lists every static primitive as :class:`Shape` (shape, pose, size, colour)
for the recorder. Collapsed-building rubble is laid out by a generator seeded from the building name,
so the geometry depends only on the scenario, never on the run seed.
"""

from __future__ import annotations

import logging
import math
import zlib
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from coopsim.world.sensors import quat_matrix

log = logging.getLogger(__name__)

TERRAIN_LIFT = 0.01
"""Flat terrain patches stand this much above the ground plane (m) so they win the contact."""

COVER_WALL_HEIGHT = 1.2
COVER_WALL_THICKNESS = 0.3
COVER_HALF = (1.2, 0.8)  # inner half-sizes of a covered victim's enclosure (m), along its length / width

VICTIM_SIZE = (1.7, 0.5, 0.25)  # a person lying down (m)
PERSON_RADIUS = 0.25
PERSON_HEIGHT = 1.75

OBSTACLE_FRICTION = 0.7
"""Friction coefficient of buildings, rubble, walls, debris, trees, cars, quay walls, the fence."""

FENCE_THICKNESS = 0.2
"""Thickness of the site fence (m); it stands outside the site, from the edge outwards."""
FENCE_COLOR = (0.45, 0.47, 0.45, 1.0)

_MAX_MESH_VERTS = 60000

_BACKGROUND_RANK = {"terrain": 1, "water": 1, "ground": 2}
"""Visual meshes are created (and drawn) in increasing rank: obstacles, terrain, ground."""


# --------------------------------------------------------------------------------------------- records


@dataclass(frozen=True)
class Shape:
    """One static primitive of the scene, for recording and tests.

    ``shape``: "box" (size = full extents x, y, z), "cylinder" (size = (radius, radius, height)), "sphere"
    (size = (r, r, r)) or "mesh" (size = bounding-box extents, ``vertices``/``indices`` set).
    ``position`` is the centre, ``orientation`` a quaternion (x, y, z, w); ``role`` says what it is part of
    ("ground", "terrain", "water", "building", "rubble", "wall", "debris", "tree", "car", "cover", "bank",
    "fence").
    """

    shape: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    size: tuple[float, float, float]
    color: tuple[float, float, float, float]
    role: str
    name: str = ""
    collides: bool = True
    vertices: np.ndarray | None = field(default=None, compare=False, repr=False)
    indices: np.ndarray | None = field(default=None, compare=False, repr=False)


@dataclass
class Mover:
    """A kinematic mover: polyline path at constant speed, looping or back and forth."""

    name: str
    kind: str
    body_id: int
    waypoints: np.ndarray  # (n, 2)
    speed: float
    loop: bool
    z: float  # height of the body centre

    def __post_init__(self) -> None:
        pts = self.waypoints
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        seg = np.diff(pts, axis=0)
        self._pts = pts
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length = float(self._cum[-1])

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """(x, y, yaw) at time t."""
        s = self.speed * t
        if self.loop:
            s = s % self.length
            forward = True
        else:
            period = 2 * self.length
            s = s % period
            forward = s <= self.length
            if not forward:
                s = period - s
        i = int(np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._seg_len) - 1))
        f = (s - self._cum[i]) / max(self._seg_len[i], 1e-12)
        a, b = self._pts[i], self._pts[i + 1]
        xy = a + f * (b - a)
        d = (b - a) if forward else (a - b)
        return float(xy[0]), float(xy[1]), math.atan2(d[1], d[0])


# ------------------------------------------------------------------------------------ mesh primitives


def _quat_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _box_mesh(size: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    hx, hy, hz = (s / 2 for s in size)
    verts, norms, idx = [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            v = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v[(axis + 2) % 3] = 1.0
            if sign < 0:
                u, v = v, u
            h = np.array([hx, hy, hz])
            c = n * h
            du, dv = u * h, v * h
            base = len(verts)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(c + a * du + b * dv)
                norms.append(n)
            idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return np.array(verts), np.array(norms), np.array(idx, dtype=np.int64)


def _cylinder_mesh(r: float, h: float, n: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    verts, norms, idx = [], [], []
    for k in range(n):  # side
        k2 = (k + 1) % n
        base = len(verts)
        for j, z in ((k, -h / 2), (k2, -h / 2), (k2, h / 2), (k, h / 2)):
            verts.append([ring[j, 0], ring[j, 1], z])
            norms.append([math.cos(ang[j]), math.sin(ang[j]), 0.0])
        idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    for z, s in ((h / 2, 1.0), (-h / 2, -1.0)):  # caps
        base = len(verts)
        verts.append([0.0, 0.0, z])
        norms.append([0.0, 0.0, s])
        for k in range(n):
            verts.append([ring[k, 0], ring[k, 1], z])
            norms.append([0.0, 0.0, s])
        for k in range(n):
            a, b = base + 1 + k, base + 1 + (k + 1) % n
            idx += [base, a, b] if s > 0 else [base, b, a]
    return np.array(verts, float), np.array(norms, float), np.array(idx, dtype=np.int64)


def _sphere_mesh(r: float, n_lat: int = 6, n_lon: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    verts, idx = [], []
    for i in range(n_lat + 1):
        th = math.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * math.pi * j / n_lon
            verts.append([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])
    for i in range(n_lat):
        for j in range(n_lon):
            a = i * n_lon + j
            b = i * n_lon + (j + 1) % n_lon
            c, d = a + n_lon, b + n_lon
            idx += [a, c, d, a, d, b]
    v = np.array(verts, float)
    return r * v, v, np.array(idx, dtype=np.int64)


def triangulate_polygon(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple polygon (any orientation); triangles are CCW."""
    pts = np.asarray(poly, float)
    n = len(pts)
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    order = list(range(n)) if area > 0 else list(range(n))[::-1]
    tris: list[tuple[int, int, int]] = []

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    guard = 0
    while len(order) > 3 and guard < 10 * n * n:
        guard += 1
        m = len(order)
        for k in range(m):
            i0, i1, i2 = order[(k - 1) % m], order[k], order[(k + 1) % m]
            a, b, c = pts[i0], pts[i1], pts[i2]
            if cross(a, b, c) <= 1e-12:
                continue
            inside = False
            for j in order:
                if j in (i0, i1, i2):
                    continue
                q = pts[j]
                if cross(a, b, q) >= -1e-12 and cross(b, c, q) >= -1e-12 and cross(c, a, q) >= -1e-12:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                order.pop(k)
                break
        else:  # numerically degenerate: fan the rest
            break
    for k in range(1, len(order) - 1):
        tris.append((order[0], order[k], order[k + 1]))
    return tris


def _clip_halfplane(poly: list[np.ndarray], n: np.ndarray, c: float, keep_below: bool) -> list[np.ndarray]:
    """Sutherland-Hodgman clip of a convex polygon to n·x <= c (keep_below) or n·x >= c."""
    out: list[np.ndarray] = []
    sgn = 1.0 if keep_below else -1.0
    m = len(poly)
    for i in range(m):
        a, b = poly[i], poly[(i + 1) % m]
        da, db = sgn * (float(n @ a) - c), sgn * (float(n @ b) - c)
        if da <= 0:
            out.append(a)
        if (da < 0 < db) or (db < 0 < da):
            t = da / (da - db)
            out.append(a + t * (b - a))
    return out


@dataclass(frozen=True)
class TerrainSurface:
    """Height model of one terrain patch: top z(x, y) over its polygon."""

    polygon: np.ndarray  # (n, 2), CCW
    slope: float  # rad
    heading: np.ndarray  # unit (2,)
    s0: float  # min projection of the polygon on the heading
    height: float  # top height of a ramp/platform (0 = flat patch)
    lift: float = TERRAIN_LIFT  # the patch's base above the ground plane (m)

    def top(self, xy: np.ndarray) -> np.ndarray:
        xy = np.atleast_2d(xy)
        if self.slope > 0:
            s = xy @ self.heading - self.s0
            z = np.minimum(self.height, np.tan(self.slope) * np.maximum(s, 0.0))
        else:
            z = np.full(len(xy), self.height)
        return self.lift + z

    def contains(self, x: float, y: float) -> bool:
        from coopsim.scenario.checks import point_in_polygon

        return point_in_polygon((x, y), [tuple(q) for q in self.polygon])


def terrain_mesh(surf: TerrainSurface) -> tuple[np.ndarray, np.ndarray]:
    """Closed prism mesh (vertices (m,3), indices (k,)) of a terrain patch: top surface + vertical sides."""
    poly = surf.polygon
    verts: list[list[float]] = []
    idx: list[int] = []
    crease = None
    if surf.slope > 0 and surf.height > 0:
        crease = surf.s0 + surf.height / math.tan(surf.slope)
    n = np.asarray(surf.heading, float)
    for tri in triangulate_polygon(poly):
        pieces = [[poly[i].astype(float) for i in tri]]
        if crease is not None:
            t = pieces[0]
            pieces = [_clip_halfplane(t, n, crease, True), _clip_halfplane(t, n, crease, False)]
        for piece in pieces:
            if len(piece) < 3:
                continue
            pts = np.array(piece)
            z = surf.top(pts)
            base = len(verts)
            verts += [[pt[0], pt[1], zz] for pt, zz in zip(pts, z, strict=True)]
            for k in range(1, len(piece) - 1):
                idx += [base, base + k, base + k + 1]
    # sides: split each edge at the crease so the side top follows the surface
    m = len(poly)
    for i in range(m):
        a, b = poly[i].astype(float), poly[(i + 1) % m].astype(float)
        pts = [a]
        if crease is not None:
            da, db = float(n @ a) - crease, float(n @ b) - crease
            if da * db < 0:
                pts.append(a + da / (da - db) * (b - a))
        pts.append(b)
        for q0, q1 in zip(pts[:-1], pts[1:], strict=True):
            z0, z1 = surf.top(np.array([q0, q1]))
            base = len(verts)
            verts += [[q0[0], q0[1], 0.0], [q1[0], q1[1], 0.0], [q1[0], q1[1], z1], [q0[0], q0[1], z0]]
            idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return np.array(verts, float), np.array(idx, dtype=np.int64)


def water_mesh(surf: TerrainSurface) -> tuple[np.ndarray, np.ndarray]:
    """The flat top face (vertices (m,3), indices (k,)) of a water patch at its lift: no side faces, which
    would coincide with the quay walls' outer faces and flicker (z-fighting) in camera images."""
    poly = surf.polygon
    z = float(surf.top(poly[:1])[0])
    verts = np.column_stack([poly, np.full(len(poly), z)])
    return verts, np.array(triangulate_polygon(poly), dtype=np.int64).reshape(-1)


def _face_normals(verts: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Per-vertex normals for a mesh whose faces do not share vertices across creases."""
    tri = idx.reshape(-1, 3)
    fn = np.cross(verts[tri[:, 1]] - verts[tri[:, 0]], verts[tri[:, 2]] - verts[tri[:, 0]])
    vn = np.zeros_like(verts)
    for k in range(3):
        np.add.at(vn, tri[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(norm > 0, norm, 1.0)


# ------------------------------------------------------------------------------------------- builder


_PB_LISTS: dict[tuple, list] = {}


def _pb_list(arr: np.ndarray) -> list:
    """``arr.tolist()`` for PyBullet's mesh arguments, the same list object for the same content.

    PyBullet 3.2.7's ``createCollisionShape`` / ``createVisualShape`` keep a reference to every element
    (each vertex's inner list, each index) of the ``vertices`` / ``indices`` / ``normals`` sequences
    and never release it: a fresh list per call leaked ~1.5 MB per earthquake world, at every env
    ``reset`` (issue 12 case 8). Rebuilding the same scenery passes the same objects, so the leaked
    references land on lists that are alive anyway and memory stays flat; the cache holds one list per
    distinct mesh, what the leak kept alive after a single build.
    """
    a = np.ascontiguousarray(arr)
    key = (a.shape, a.dtype.str, a.tobytes())
    out = _PB_LISTS.get(key)
    if out is None:
        out = _PB_LISTS[key] = a.tolist()
    return out


def _rgba(c: Sequence[float], a: float = 1.0) -> tuple[float, float, float, float]:
    return (float(c[0]), float(c[1]), float(c[2]), a)


class Scenery:
    """Builds and owns the scene bodies of a scenario in one PyBullet client."""

    def __init__(self, client: int, scenario: object) -> None:
        self.client = client
        self.scenario = scenario
        self.static_geometry: list[Shape] = []
        self.terrain_surfaces: list[TerrainSurface] = []
        self.water_polygons: list[np.ndarray] = []
        self.terrain_bodies: list[int] = []
        self.obstacle_bodies: list[int] = []
        self.visual_bodies: list[int] = []
        self.victim_bodies: dict[str, int] = {}
        self.movers: list[Mover] = []
        self._invisible = -1  # the transparent visual shape of the collision-only bodies
        #: (body, rgba, (vertices, normals, indices)) of the ground visual (the plane z = 0 over the site)
        #: when it is a body of its own, so that cameras may leave it out of their renders; else None
        self.ground_visual: tuple[int, tuple[float, ...], tuple[np.ndarray, ...]] | None = None
        self._build()

    # -- public -------------------------------------------------------------------------------------

    @property
    def static_bodies(self) -> list[int]:
        """Collision bodies of the static scene: ground + terrain bodies, then the obstacle body."""
        return [self.ground_body, *self.terrain_bodies, *self.obstacle_bodies]

    def ground_height(self, x: float, y: float) -> float:
        """Top of the ground/terrain (not obstacles) at (x, y) (m)."""
        h = 0.0
        for s in self.terrain_surfaces:
            if s.contains(x, y):
                h = max(h, float(s.top(np.array([x, y]))[0]))
        return h

    def in_water(self, x: float, y: float) -> bool:
        """True if (x, y) is inside a water patch (its quay wall included)."""
        from coopsim.scenario.checks import point_in_polygon

        return any(point_in_polygon((x, y), [tuple(q) for q in w]) for w in self.water_polygons)

    def update_movers(self, t: float) -> None:
        """Put every mover at its pose for time t (kinematic)."""
        for m in self.movers:
            x, y, yaw = m.pose_at(t)
            p.resetBasePositionAndOrientation(
                m.body_id, (x, y, m.z), _quat_yaw(yaw), physicsClientId=self.client
            )

    # -- build --------------------------------------------------------------------------------------

    def _collision_body(self, col: int, friction: float) -> int:
        """A static collision-only body. PyBullet gives a body without a visual shape an automatic one
        drawn from its collision shape (the ground plane as a blue checkerboard, the obstacle mesh in
        white): cameras would see those over the coloured visual meshes, z-fighting, at extra cost. It gets
        a fully transparent 2-mm box instead, which the renderers skip (images identical to removing the
        body; recolouring the automatic shape instead crashes PyBullet's EGL renderer)."""
        cid = self.client
        if self._invisible < 0:
            self._invisible = p.createVisualShape(
                p.GEOM_BOX, halfExtents=[1e-3] * 3, rgbaColor=[1.0, 1.0, 1.0, 0.0], physicsClientId=cid
            )
        body = p.createMultiBody(0, col, self._invisible, physicsClientId=cid)
        p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=cid)
        return body

    def _mesh_collision_body(self, parts: list[tuple[np.ndarray, np.ndarray]], friction: float) -> int:
        """One static concave triangle-mesh collision body of the (vertices, indices) ``parts``."""
        verts, idx = _concat(parts)
        col = p.createCollisionShape(
            p.GEOM_MESH,
            vertices=_pb_list(verts),
            indices=_pb_list(idx),
            flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
            physicsClientId=self.client,
        )
        return self._collision_body(col, friction)

    def _add(self, shape: Shape) -> None:
        self.static_geometry.append(shape)

    def _build(self) -> None:
        sc = self.scenario
        cid = self.client
        site = sc.site
        sx, sy = site.size
        # ground: infinite collision plane + site-sized visual quad
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.ground_body = self._collision_body(plane, site.ground_friction)
        # the visual is the top face only: two triangles (TinyRenderer's cost follows the pixels filled)
        self._add(
            Shape(
                "mesh",
                (sx / 2, sy / 2, 0.0),
                (0, 0, 0, 1),
                (sx, sy, 0.0),
                _rgba(site.ground_color),
                "ground",
                "ground",
                collides=False,
                vertices=np.array([[0.0, 0.0, 0.0], [sx, 0.0, 0.0], [sx, sy, 0.0], [0.0, sy, 0.0]]),
                indices=np.array([0, 1, 2, 0, 2, 3], dtype=np.int64),
            )
        )
        self._build_terrain()
        self._build_obstacles()
        self._build_visuals()
        self._build_victims()
        self._build_movers()
        log.info(
            "scenery %s: %d static shapes, %d terrain bodies, %d visual bodies, %d victims, %d movers",
            sc.name,
            len(self.static_geometry),
            len(self.terrain_bodies),
            len(self.visual_bodies),
            len(self.victim_bodies),
            len(self.movers),
        )

    def _build_terrain(self) -> None:
        groups: dict[float, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
        for i, t in enumerate(self.scenario.terrain):
            poly = np.asarray(t.polygon, float)
            area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
            if area < 0:
                poly = poly[::-1].copy()
            hd = math.radians(t.slope_heading_deg)
            heading = np.array([math.cos(hd), math.sin(hd)])
            # each later patch 1 mm higher: overlapping patches do not z-fight and the later one wins
            surf = TerrainSurface(
                poly,
                math.radians(t.slope_deg),
                heading,
                float((poly @ heading).min()),
                t.height,
                TERRAIN_LIFT + 0.001 * i,
            )
            if t.is_water:  # visual only, the top face: the quay walls (obstacles) keep ground robots out
                v, idx = water_mesh(surf)
                self.water_polygons.append(poly)
            else:
                v, idx = terrain_mesh(surf)
                self.terrain_surfaces.append(surf)
                groups[float(t.friction)].append((v, idx))
            lo, hi = v.min(axis=0), v.max(axis=0)
            self._add(
                Shape(
                    "mesh",
                    tuple((lo + hi) / 2),
                    (0, 0, 0, 1),
                    tuple(hi - lo),
                    _rgba(t.color),
                    "water" if t.is_water else "terrain",
                    t.name,
                    collides=not t.is_water,
                    vertices=v,
                    indices=idx,
                )
            )
        for mu, parts in groups.items():
            self.terrain_bodies += [self._mesh_collision_body(chunk, mu) for chunk in _chunks(parts)]

    def _obstacle_shapes(self) -> list[Shape]:
        sc = self.scenario
        out: list[Shape] = []
        for b in sc.buildings:
            yaw = math.radians(b.yaw_deg)
            if b.state == "intact":
                out.append(
                    Shape(
                        "box",
                        (b.center[0], b.center[1], b.height / 2),
                        _quat_yaw(yaw),
                        (b.size[0], b.size[1], b.height),
                        _rgba(b.color),
                        "building",
                        b.name,
                    )
                )
            else:
                out += _rubble(b)
        for i, w in enumerate(sc.walls):
            (x0, y0), (x1, y1) = w.start, w.end
            length = math.hypot(x1 - x0, y1 - y0)
            out.append(
                Shape(
                    "box",
                    ((x0 + x1) / 2, (y0 + y1) / 2, w.height / 2),
                    _quat_yaw(math.atan2(y1 - y0, x1 - x0)),
                    (length + w.thickness, w.thickness, w.height),
                    _rgba(w.color),
                    "wall",
                    w.name or f"wall_{i}",
                )
            )
        for d in sc.debris:
            out.append(
                Shape(
                    "box",
                    (d.center[0], d.center[1], d.height / 2),
                    _quat_yaw(math.radians(d.yaw_deg)),
                    (d.size[0], d.size[1], d.height),
                    _rgba(d.color),
                    "debris",
                    d.name,
                    collides=bool(d.blocks_ground),
                )
            )
        for i, t in enumerate(sc.trees):
            trunk_h = max(t.height - 1.5 * t.crown_radius, 0.5 * t.height)
            out.append(
                Shape(
                    "cylinder",
                    (t.position[0], t.position[1], trunk_h / 2),
                    (0, 0, 0, 1),
                    (t.trunk_radius, t.trunk_radius, trunk_h),
                    (0.40, 0.26, 0.13, 1.0),
                    "tree",
                    f"tree_{i}",
                )
            )
            cz = max(t.height - t.crown_radius, trunk_h)
            out.append(
                Shape(
                    "sphere",
                    (t.position[0], t.position[1], cz),
                    (0, 0, 0, 1),
                    (t.crown_radius,) * 3,
                    (0.16, 0.45, 0.14, 1.0),
                    "tree",
                    f"tree_{i}",
                )
            )
        for i, c in enumerate(sc.cars):
            yaw = math.radians(c.yaw_deg)
            body_h = 0.6 * c.height
            out.append(
                Shape(
                    "box",
                    (c.position[0], c.position[1], 0.15 + body_h / 2),
                    _quat_yaw(yaw),
                    (c.size[0], c.size[1], body_h),
                    _rgba(c.color),
                    "car",
                    f"car_{i}",
                )
            )
            cab = (0.55 * c.size[0], 0.9 * c.size[1], c.height - 0.15 - body_h)
            off = -0.08 * c.size[0]
            out.append(
                Shape(
                    "box",
                    (
                        c.position[0] + off * math.cos(yaw),
                        c.position[1] + off * math.sin(yaw),
                        0.15 + body_h + cab[2] / 2,
                    ),
                    _quat_yaw(yaw),
                    cab,
                    (0.20, 0.25, 0.30, 1.0),
                    "car",
                    f"car_{i}",
                )
            )
        for v in sc.victims:
            if v.covered:
                out += _cover(v)
        for t in sc.terrain:
            if t.is_water:
                out += _banks(t)
        if sc.site.fence_height > 0:
            out += _fence(sc.site.size, sc.site.fence_height)
        return out

    def _build_obstacles(self) -> None:
        shapes = self._obstacle_shapes()
        for s in shapes:
            self._add(s)
        solid = [_primitive_mesh(s)[::2] for s in shapes if s.collides]
        # one static concave triangle mesh (PyBullet compounds hold only 16 children; a mesh has no such
        # limit and ray-tests fast); chunked only if it exceeds the vertex cap of one shape
        self.obstacle_bodies += [
            self._mesh_collision_body(chunk, OBSTACLE_FRICTION) for chunk in _chunks(solid)
        ]

    def _build_visuals(self) -> None:
        by_color: dict[tuple[float, ...], list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = defaultdict(list)
        rank: dict[tuple[float, ...], int] = defaultdict(int)
        for s in self.static_geometry:
            rank[s.color] = max(rank[s.color], _BACKGROUND_RANK.get(s.role, 0))
            if s.shape == "mesh":
                v, idx = s.vertices, s.indices
                n = _face_normals(v, idx)
                by_color[s.color].append((v, n, idx))
                continue
            by_color[s.color].append(_primitive_mesh(s))
        # TinyRenderer draws bodies in creation order and skips shading a pixel that fails the depth test:
        # the big background meshes (terrain, then the ground) go last, so the obstacles standing on them
        # are drawn first and the background fills only what stays visible (-25 % per image from above)
        bodies: dict[tuple[float, ...], list[int]] = defaultdict(list)
        for color in sorted(by_color, key=lambda c: rank[c]):
            for chunk in _chunks(by_color[color]):  # big groups: PyBullet caps the vertices of one shape
                bodies[color].append(self._visual_body(chunk, color))
        # the ground visual, when it is a body of its own (no other shape has its colour): cameras may
        # leave it out of a render and fill what it would show (sensors.GroundFill)
        ground = [s for s in self.static_geometry if s.role == "ground"]
        same = [s for s in self.static_geometry if ground and s.color == ground[0].color]
        if len(ground) == 1 and len(same) == 1 and len(bodies[ground[0].color]) == 1:
            g = ground[0]
            self.ground_visual = (bodies[g.color][0], g.color, by_color[g.color][0])

    def _visual_body(self, parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]], color: tuple) -> int:
        verts, norms, idx = [], [], []
        off = 0
        for v, n, i in parts:
            verts.append(v)
            norms.append(n)
            idx.append(i + off)
            off += len(v)
        v = np.concatenate(verts)
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=_pb_list(v),
            indices=_pb_list(np.concatenate(idx)),
            normals=_pb_list(np.concatenate(norms)),
            rgbaColor=list(color),
            physicsClientId=self.client,
        )
        self.visual_bodies.append(p.createMultiBody(0, -1, vis, physicsClientId=self.client))
        return self.visual_bodies[-1]

    def _build_victims(self) -> None:
        for v in self.scenario.victims:
            g = _name_rng(v.name)
            yaw = float(g.uniform(-math.pi, math.pi)) if not v.covered else 0.0
            lx, ly, lz = VICTIM_SIZE
            z0 = self.ground_height(*v.position)
            types = [p.GEOM_BOX, p.GEOM_SPHERE]
            col = p.createCollisionShapeArray(
                shapeTypes=types,
                halfExtents=[[lx * 0.4, ly / 2, lz / 2], [0, 0, 0]],
                radii=[0, 0.13],
                collisionFramePositions=[[-0.1 * lx, 0, 0], [0.4 * lx, 0, 0.0]],
                physicsClientId=self.client,
            )
            vis = p.createVisualShapeArray(
                shapeTypes=types,
                halfExtents=[[lx * 0.4, ly / 2, lz / 2], [0, 0, 0]],
                radii=[0, 0.13],
                visualFramePositions=[[-0.1 * lx, 0, 0], [0.4 * lx, 0, 0.0]],
                physicsClientId=self.client,
            )
            body = p.createMultiBody(
                0,
                col,
                vis,
                [v.position[0], v.position[1], z0 + lz / 2],
                _quat_yaw(yaw),
                physicsClientId=self.client,
            )
            for k in range(2):
                p.changeVisualShape(
                    body, -1, shapeIndex=k, rgbaColor=_rgba(v.color), physicsClientId=self.client
                )
            self.victim_bodies[v.name] = body

    def _build_movers(self) -> None:
        for m in self.scenario.movers:
            if m.kind == "person":
                color = _rgba(m.color or (0.2, 0.3, 0.7))
                col = p.createCollisionShape(
                    p.GEOM_CYLINDER, radius=PERSON_RADIUS, height=PERSON_HEIGHT, physicsClientId=self.client
                )
                vis = p.createVisualShape(
                    p.GEOM_CYLINDER,
                    radius=PERSON_RADIUS,
                    length=PERSON_HEIGHT,
                    rgbaColor=color,
                    physicsClientId=self.client,
                )
                z = PERSON_HEIGHT / 2
            else:
                color = _rgba(m.color or (0.7, 0.7, 0.1))
                he = [2.1, 0.9, 0.7]
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=self.client)
                vis = p.createVisualShape(
                    p.GEOM_BOX, halfExtents=he, rgbaColor=color, physicsClientId=self.client
                )
                z = he[2] + 0.05
            wp = np.asarray(m.waypoints, float)
            body = p.createMultiBody(0, col, vis, [wp[0, 0], wp[0, 1], z], physicsClientId=self.client)
            self.movers.append(Mover(m.name, m.kind, body, wp, float(m.speed), bool(m.loop), z))
        self.update_movers(0.0)


def _primitive_mesh(s: Shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-frame (vertices, normals, indices) of a box/cylinder/sphere primitive."""
    if s.shape == "box":
        v, n, idx = _box_mesh(s.size)
    elif s.shape == "cylinder":
        v, n, idx = _cylinder_mesh(s.size[0], s.size[2])
    else:
        v, n, idx = _sphere_mesh(s.size[0])
    r = quat_matrix(s.orientation)
    return v @ r.T + np.asarray(s.position), n @ r.T, idx


def _chunks(parts: Sequence[tuple[np.ndarray, ...]]) -> list[list[tuple[np.ndarray, ...]]]:
    """``parts`` (meshes whose first array is the vertices) in consecutive groups of at most
    ``_MAX_MESH_VERTS`` vertices each (a single bigger part is a group of its own)."""
    out: list[list[tuple[np.ndarray, ...]]] = []
    count = 0
    for part in parts:
        if not out or count + len(part[0]) > _MAX_MESH_VERTS:
            out.append([])
            count = 0
        out[-1].append(part)
        count += len(part[0])
    return out


def _concat(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, idx, off = [], [], 0
    for v, i in parts:
        verts.append(v)
        idx.append(i + off)
        off += len(v)
    return np.concatenate(verts), np.concatenate(idx)


def _name_rng(name: str) -> np.random.Generator:
    """Generator seeded from a name: scenery layout depends on the scenario only, not on the run seed."""
    return np.random.default_rng(zlib.crc32(name.encode()))


def _rubble(b: object) -> list[Shape]:
    """A collapsed building: a rubble base, a few tilted slabs and broken wall stubs, within the footprint."""
    g = _name_rng(b.name)
    yaw = math.radians(b.yaw_deg)
    w, d = b.size
    h = b.height
    c, s = math.cos(yaw), math.sin(yaw)
    col = _rgba(b.color)
    dark = _rgba([0.8 * v for v in b.color])

    def world(lx: float, ly: float) -> tuple[float, float]:
        return b.center[0] + c * lx - s * ly, b.center[1] + s * lx + c * ly

    out: list[Shape] = []
    base_h = 0.35 * h
    cx, cy = world(0, 0)
    out.append(
        Shape("box", (cx, cy, base_h / 2), _quat_yaw(yaw), (0.9 * w, 0.9 * d, base_h), dark, "rubble", b.name)
    )
    n_slabs = 3 + int(g.integers(0, 3))
    for _ in range(n_slabs):
        sw, sd = float(g.uniform(0.3, 0.5)) * w, float(g.uniform(0.3, 0.5)) * d
        lx = float(g.uniform(-(w - sw) / 2, (w - sw) / 2))
        ly = float(g.uniform(-(d - sd) / 2, (d - sd) / 2))
        tilt = math.radians(float(g.uniform(10, 30)))
        reach = 0.5 * max(sw, sd) * math.sin(tilt)
        z = min(base_h + reach, max(h - reach, base_h))
        a_yaw = yaw + float(g.uniform(-0.4, 0.4))
        q = p.getQuaternionFromEuler(
            [float(g.choice([-1, 1])) * tilt, float(g.uniform(-0.5, 0.5)) * tilt, a_yaw]
        )
        x, y = world(lx, ly)
        out.append(Shape("box", (x, y, z), tuple(q), (sw, sd, 0.25), col, "rubble", b.name))
    # wall stubs on two or three sides, full (collapsed) height
    for side in range(4):
        if g.random() < 0.3:
            continue
        along = w if side % 2 == 0 else d
        frac = float(g.uniform(0.25, 0.6))
        off = float(g.uniform(-(1 - frac) / 2, (1 - frac) / 2)) * along
        sh = h * float(g.uniform(0.7, 1.0))
        if side % 2 == 0:
            lx, ly = off, (d / 2 - 0.15) * (1 if side == 0 else -1)
            size = (frac * w, 0.3, sh)
        else:
            lx, ly = (w / 2 - 0.15) * (1 if side == 1 else -1), off
            size = (0.3, frac * d, sh)
        x, y = world(lx, ly)
        out.append(Shape("box", (x, y, sh / 2), _quat_yaw(yaw), size, col, "rubble", b.name))
    return out


def _cover(v: object) -> list[Shape]:
    """Four rubble walls (open top) around a covered victim, lying along x."""
    hx, hy = COVER_HALF
    t, h = COVER_WALL_THICKNESS, COVER_WALL_HEIGHT
    x, y = v.position
    col = (0.42, 0.38, 0.34, 1.0)
    q = (0.0, 0.0, 0.0, 1.0)
    name = f"{v.name}_cover"
    return [
        Shape("box", (x, y + hy + t / 2, h / 2), q, (2 * hx + 2 * t, t, h), col, "cover", name),
        Shape("box", (x, y - hy - t / 2, h / 2), q, (2 * hx + 2 * t, t, h), col, "cover", name),
        Shape("box", (x + hx + t / 2, y, h / 2), q, (t, 2 * hy, h), col, "cover", name),
        Shape("box", (x - hx - t / 2, y, h / 2), q, (t, 2 * hy, h), col, "cover", name),
    ]


def _banks(t: object) -> list[Shape]:
    """The quay walls of a water patch (one box per edge, inside the polygon)."""
    from coopsim.scenario.checks import bank_walls

    h = t.bank_height
    return [
        Shape(
            "box",
            (c[0], c[1], h / 2),
            _quat_yaw(math.radians(yaw)),
            (size[0], size[1], h),
            _rgba(t.bank_color),
            "bank",
            t.name,
        )
        for c, size, yaw in bank_walls(t.polygon, t.bank_thickness)
    ]


def _fence(size: Sequence[float], h: float) -> list[Shape]:
    """Four walls just outside the site rectangle [0, sx] x [0, sy]."""
    sx, sy = size
    t = FENCE_THICKNESS
    q = (0.0, 0.0, 0.0, 1.0)
    return [
        Shape("box", (sx / 2, -t / 2, h / 2), q, (sx + 2 * t, t, h), FENCE_COLOR, "fence", "fence_south"),
        Shape("box", (sx / 2, sy + t / 2, h / 2), q, (sx + 2 * t, t, h), FENCE_COLOR, "fence", "fence_north"),
        Shape("box", (-t / 2, sy / 2, h / 2), q, (t, sy, h), FENCE_COLOR, "fence", "fence_west"),
        Shape("box", (sx + t / 2, sy / 2, h / 2), q, (t, sy, h), FENCE_COLOR, "fence", "fence_east"),
    ]
