"""Geometric and cross-reference checks of a scenario (pure Python and numpy, no pybullet).

:func:`check_scenario` returns a list of problems, each ``"<field path>: <what is wrong>"``; the
scenario model runs it as its last validation step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from coopsim.scenario.model import Scenario, Terrain

Point = tuple[float, float]

_EPS = 1e-9

#: footprint [x, y] (m, axis-aligned, centred on the victim) and height (m) reserved for the cover of a
#: covered victim (the world builds a ring of rubble walls about 2.8 x 2.0 m, 1.2 m high)
COVER_SIZE = (3.0, 2.2)
COVER_HEIGHT = 1.2


# -------------------------------------------------------------------------------------------- geometry


def polygon_area(poly: Sequence[Point]) -> float:
    """Signed area (positive when counter-clockwise)."""
    s = 0.0
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        s += x0 * y1 - x1 * y0
    return 0.5 * s


def _orient(a: Point, b: Point, c: Point) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _on_segment(a: Point, b: Point, p: Point) -> bool:
    return (
        min(a[0], b[0]) - _EPS <= p[0] <= max(a[0], b[0]) + _EPS
        and min(a[1], b[1]) - _EPS <= p[1] <= max(a[1], b[1]) + _EPS
    )


def segments_intersect(a: Point, b: Point, c: Point, d: Point) -> bool:
    """True if the closed segments ab and cd share a point."""
    o1, o2, o3, o4 = _orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)
    if ((o1 > _EPS and o2 < -_EPS) or (o1 < -_EPS and o2 > _EPS)) and (
        (o3 > _EPS and o4 < -_EPS) or (o3 < -_EPS and o4 > _EPS)
    ):
        return True
    if abs(o1) <= _EPS and _on_segment(a, b, c):
        return True
    if abs(o2) <= _EPS and _on_segment(a, b, d):
        return True
    if abs(o3) <= _EPS and _on_segment(c, d, a):
        return True
    if abs(o4) <= _EPS and _on_segment(c, d, b):
        return True
    return False


def polygon_problem(poly: Sequence[Point]) -> str | None:
    """Why ``poly`` is not a simple polygon with positive area, or None if it is one."""
    n = len(poly)
    if n < 3:
        return f"a polygon needs at least 3 points, got {n}"
    for i in range(n):
        if math.dist(poly[i], poly[(i + 1) % n]) < 1e-6:
            return f"points {i} and {(i + 1) % n} coincide (repeat the first point is not needed)"
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue  # adjacent edges share a vertex
            c, d = poly[j], poly[(j + 1) % n]
            if segments_intersect(a, b, c, d):
                return f"self-intersecting polygon (edge {i}-{(i + 1) % n} crosses edge {j}-{(j + 1) % n})"
    if abs(polygon_area(poly)) < 1e-6:
        return "degenerate polygon (zero area: points are collinear)"
    return None


def point_in_polygon(p: Point, poly: Sequence[Point]) -> bool:
    """Even-odd rule (points on the boundary may go either way)."""
    x, y = p
    inside = False
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        if (y0 > y) != (y1 > y):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if x < xc:
                inside = not inside
    return inside


def circle_hits_box(p: Point, r: float, center: Point, size: Point, yaw_deg: float) -> bool:
    """True if a disc of radius r at p overlaps the oriented rectangle (center, size [w, d], yaw)."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    dx, dy = p[0] - center[0], p[1] - center[1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    qx = max(abs(lx) - size[0] / 2, 0.0)
    qy = max(abs(ly) - size[1] / 2, 0.0)
    return qx * qx + qy * qy < r * r


def point_segment_distance(p: Point, a: Point, b: Point) -> float:
    ax, ay = b[0] - a[0], b[1] - a[1]
    L2 = ax * ax + ay * ay
    if L2 < _EPS:
        return math.dist(p, a)
    t = max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / L2))
    return math.dist(p, (a[0] + t * ax, a[1] + t * ay))


def points_in_polygon(x: np.ndarray, y: np.ndarray, poly: Sequence[Point]) -> np.ndarray:
    """Vectorised :func:`point_in_polygon` (even-odd rule) on arrays of coordinates of one shape."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    inside = np.zeros(np.broadcast(x, y).shape, dtype=bool)
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        if y0 == y1:
            continue
        crosses = (y0 > y) != (y1 > y)
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < xc)
    return inside


Box = tuple[Point, tuple[float, float], float]
"""An oriented rectangle: (centre [x, y], size [length, width], yaw_deg)."""


def bank_walls(polygon: Sequence[Point], thickness: float) -> list[Box]:
    """The quay walls of a water polygon: one box per edge, ``thickness`` wide, lying inside the polygon
    with its outer face on the edge (so the dry land around the water keeps its full width, and the
    gap between two water patches — a bridge — keeps its full span)."""
    ccw = polygon_area(polygon) > 0
    out: list[Box] = []
    n = len(polygon)
    for i in range(n):
        (x0, y0), (x1, y1) = polygon[i], polygon[(i + 1) % n]
        length = math.hypot(x1 - x0, y1 - y0)
        ux, uy = (x1 - x0) / length, (y1 - y0) / length
        nx, ny = (-uy, ux) if ccw else (uy, -ux)  # unit normal towards the inside
        h = thickness / 2
        center = ((x0 + x1) / 2 + nx * h, (y0 + y1) / 2 + ny * h)
        out.append((center, (length, thickness), math.degrees(math.atan2(uy, ux))))
    return out


def water_at(p: Point, terrain: Iterable[Terrain], margin: float = 0.0) -> int | None:
    """Index (in ``terrain``) of the water patch that ``p`` is in, or within ``margin`` m of; else None."""
    for k, t in enumerate(terrain):
        if not t.is_water:
            continue
        if point_in_polygon(p, t.polygon):
            return k
        if margin > 0:
            m = len(t.polygon)
            if any(
                point_segment_distance(p, t.polygon[i], t.polygon[(i + 1) % m]) < margin for i in range(m)
            ):
                return k
    return None


def polygons_overlap(a: Sequence[Point], b: Sequence[Point]) -> bool:
    """True if two simple polygons share interior area or cross (touching along an edge counts too)."""
    na, nb = len(a), len(b)
    for i in range(na):
        for j in range(nb):
            if segments_intersect(a[i], a[(i + 1) % na], b[j], b[(j + 1) % nb]):
                return True
    return point_in_polygon(a[0], b) or point_in_polygon(b[0], a)


def box_corners(center: Point, size: Point, yaw_deg: float) -> list[Point]:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    out = []
    for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        lx, ly = sx * size[0] / 2, sy * size[1] / 2
        out.append((center[0] + c * lx - s * ly, center[1] + s * lx + c * ly))
    return out


# ---------------------------------------------------------------------------------------------- checks


def _inside_site(p: Point, size: Point, margin: float = 0.0) -> bool:
    return (
        -margin - _EPS <= p[0] <= size[0] + margin + _EPS
        and -margin - _EPS <= p[1] <= size[1] + margin + _EPS
    )


def _fmt(p: Iterable[float]) -> str:
    return "[" + ", ".join(f"{v:g}" for v in p) + "]"


def _duplicates(names: Iterable[tuple[int, str | None]], what: str) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for i, name in names:
        if name is None:
            continue
        if name in seen:
            out.append(f"{what}[{i}].name: duplicate name {name!r} (already used by {what}[{seen[name]}])")
        else:
            seen[name] = i
    return out


def check_scenario(sc: Scenario) -> list[str]:  # noqa: C901  (a flat list of checks)
    problems: list[str] = []
    size = sc.site.size
    site_txt = f"the site [0, {size[0]:g}] x [0, {size[1]:g}] m"

    if not sc.robots:
        problems.append("robots: at least 1 robot is required ([[robots]])")

    # duplicate names
    for field in (
        "terrain",
        "buildings",
        "walls",
        "debris",
        "movers",
        "victims",
        "places",
        "gps_denied",
        "robots",
    ):
        problems += _duplicates(
            ((i, getattr(o, "name", None)) for i, o in enumerate(getattr(sc, field))), field
        )

    # polygons
    for field in ("terrain", "places", "gps_denied"):
        for i, obj in enumerate(getattr(sc, field)):
            why = polygon_problem(obj.polygon)
            if why:
                problems.append(f"{field}[{i}].polygon: {why}")
            for k, p in enumerate(obj.polygon):
                if not _inside_site(p, size):
                    problems.append(f"{field}[{i}].polygon[{k}]: point {_fmt(p)} is outside {site_txt}")
                    break

    for i, t in enumerate(sc.terrain):
        if t.slope_deg > 0 and t.height <= 0 and not t.is_water:
            problems.append(f"terrain[{i}].height: a ramp (slope_deg > 0) needs its top height > 0")
        if t.is_water:
            for key in ("slope_deg", "height"):
                if getattr(t, key) != 0:
                    problems.append(f'terrain[{i}].{key}: a water patch (kind = "water") is flat; use 0')
    water = [(i, t) for i, t in enumerate(sc.terrain) if t.is_water]
    for a in range(len(water)):
        for b in range(a):
            (i, ti), (j, tj) = water[a], water[b]
            if polygons_overlap(ti.polygon, tj.polygon):
                problems.append(
                    f"terrain[{i}].polygon: water patch {ti.name!r} overlaps or touches water patch "
                    f"terrain[{j}] {tj.name!r} (a quay wall would stand in the water; merge them into one "
                    "polygon, or leave a gap of dry land as a bridge)"
                )

    # objects inside the site
    for field, attr in (
        ("buildings", "center"),
        ("debris", "center"),
        ("trees", "position"),
        ("cars", "position"),
        ("victims", "position"),
    ):
        for i, obj in enumerate(getattr(sc, field)):
            p = getattr(obj, attr)
            if not _inside_site(p, size):
                problems.append(f"{field}[{i}].{attr}: {_fmt(p)} is outside {site_txt}")
    for i, w in enumerate(sc.walls):
        for attr in ("start", "end"):
            p = getattr(w, attr)
            if not _inside_site(p, size):
                problems.append(f"walls[{i}].{attr}: {_fmt(p)} is outside {site_txt}")
        if math.dist(w.start, w.end) < 1e-3:
            problems.append(f"walls[{i}].end: a wall needs distinct start and end points")
    for i, m in enumerate(sc.movers):
        for k, p in enumerate(m.waypoints):
            if not _inside_site(p, size):
                problems.append(f"movers[{i}].waypoints[{k}]: {_fmt(p)} is outside {site_txt}")
        for k in range(len(m.waypoints) - 1):
            if math.dist(m.waypoints[k], m.waypoints[k + 1]) < 1e-6:
                problems.append(f"movers[{i}].waypoints[{k + 1}]: repeats the previous waypoint")
    if sc.comms is not None and not _inside_site(sc.comms.base_station[:2], size):
        problems.append(f"comms.base_station: {_fmt(sc.comms.base_station)} is outside {site_txt}")

    # robots: inside the site, not inside obstacles, not on top of each other
    from coopsim.scenario.model import KIND_RADIUS

    starts = []
    for i, r in enumerate(sc.robots):
        p = (r.start.x, r.start.y)
        rad = KIND_RADIUS[r.kind]
        starts.append((p, rad, r.start.z))
        if not (rad <= p[0] <= size[0] - rad and rad <= p[1] <= size[1] - rad):
            problems.append(
                f"robots[{i}].start: ({p[0]:g}, {p[1]:g}) is outside {site_txt} "
                f"(a robot of kind {r.kind} needs {rad:g} m clearance from the edge)"
            )
            continue
        z = r.start.z

        def below(height: float, z: float = z) -> bool:
            return z < height + 0.5

        for field in ("buildings", "debris"):
            for k, o in enumerate(getattr(sc, field)):
                if field == "debris" and not o.blocks_ground and r.kind == "atrv_jr":
                    continue
                if below(o.height) and circle_hits_box(p, rad, o.center, o.size, o.yaw_deg):
                    problems.append(
                        f"robots[{i}].start: ({p[0]:g}, {p[1]:g}) is inside {field}[{k}] {o.name!r}"
                    )
        for k, c in enumerate(sc.cars):
            if below(c.height) and circle_hits_box(p, rad, c.position, c.size, c.yaw_deg):
                problems.append(f"robots[{i}].start: ({p[0]:g}, {p[1]:g}) is inside cars[{k}]")
        for k, w in enumerate(sc.walls):
            if below(w.height) and point_segment_distance(p, w.start, w.end) < w.thickness / 2 + rad:
                problems.append(f"robots[{i}].start: ({p[0]:g}, {p[1]:g}) is inside walls[{k}]")
        for k, t in enumerate(sc.trees):
            if below(t.height) and math.dist(p, t.position) < t.trunk_radius + rad:
                problems.append(f"robots[{i}].start: ({p[0]:g}, {p[1]:g}) is inside trees[{k}] (trunk)")
        for k, t in enumerate(sc.terrain):
            if not t.is_water or not below(t.bank_height):
                continue
            if point_in_polygon(p, t.polygon) or any(
                circle_hits_box(p, rad, c, s, yaw) for c, s, yaw in bank_walls(t.polygon, t.bank_thickness)
            ):
                problems.append(
                    f"robots[{i}].start: ({p[0]:g}, {p[1]:g}) is in the water or on the bank of "
                    f"terrain[{k}] {t.name!r}"
                )
        for k, v in enumerate(sc.victims):
            if v.covered and below(COVER_HEIGHT) and circle_hits_box(p, rad, v.position, COVER_SIZE, 0.0):
                problems.append(
                    f"robots[{i}].start: ({p[0]:g}, {p[1]:g}) is inside the cover of victims[{k}] {v.name!r}"
                )
    for i in range(len(starts)):
        for j in range(i):
            (pi, ri, zi), (pj, rj, zj) = starts[i], starts[j]
            if abs(zi - zj) < 1.0 and math.dist(pi, pj) < ri + rj:
                problems.append(f"robots[{i}].start: overlaps robots[{j}].start")

    # victims lie on open ground (or on low rubble), not inside solid obstacles
    for i, v in enumerate(sc.victims):
        p = v.position
        for k, b in enumerate(sc.buildings):
            if circle_hits_box(p, 0.3, b.center, b.size, b.yaw_deg):
                problems.append(f"victims[{i}].position: {_fmt(p)} is inside buildings[{k}] {b.name!r}")
        for k, d in enumerate(sc.debris):
            if d.blocks_ground and circle_hits_box(p, 0.3, d.center, d.size, d.yaw_deg):
                problems.append(
                    f"victims[{i}].position: {_fmt(p)} is inside debris[{k}] {d.name!r} "
                    "(put victims on open ground or on debris with blocks_ground = false)"
                )
        for k, c in enumerate(sc.cars):
            if circle_hits_box(p, 0.3, c.position, c.size, c.yaw_deg):
                problems.append(f"victims[{i}].position: {_fmt(p)} is inside cars[{k}]")
        for k, w in enumerate(sc.walls):
            if point_segment_distance(p, w.start, w.end) < w.thickness / 2 + 0.3:
                problems.append(f"victims[{i}].position: {_fmt(p)} is inside walls[{k}]")
        for k, t in enumerate(sc.terrain):
            if t.is_water and (
                point_in_polygon(p, t.polygon)
                or any(
                    circle_hits_box(p, 0.3, c, s, yaw)
                    for c, s, yaw in bank_walls(t.polygon, t.bank_thickness)
                )
            ):
                problems.append(
                    f"victims[{i}].position: {_fmt(p)} is in the water or on the bank of "
                    f"terrain[{k}] {t.name!r}"
                )
    for i, m in enumerate(sc.movers):
        for q, wp in enumerate(m.waypoints):
            k = water_at(wp, sc.terrain)
            if k is not None:
                problems.append(
                    f"movers[{i}].waypoints[{q}]: {_fmt(wp)} is in water patch "
                    f"terrain[{k}] {sc.terrain[k].name!r}"
                )
                continue
            if q == 0:
                continue
            a = m.waypoints[q - 1]
            for k, t in enumerate(sc.terrain):
                n = len(t.polygon)
                if t.is_water and any(
                    segments_intersect(a, wp, t.polygon[e], t.polygon[(e + 1) % n]) for e in range(n)
                ):
                    problems.append(
                        f"movers[{i}].waypoints[{q}]: the path from {_fmt(a)} to {_fmt(wp)} crosses water "
                        f"patch terrain[{k}] {t.name!r} (movers walk on dry land; route it over a bridge)"
                    )

    # mission
    ms = sc.mission
    if ms.start == "warm" and not ms.map_file:
        problems.append('mission.map_file: required when mission.start = "warm"')
    place_names = [p.name for p in sc.places]
    if ms.goal == "reach_place" and ms.goal_place is None:
        problems.append('mission.goal_place: required when mission.goal = "reach_place"')
    if ms.goal_place is not None and ms.goal_place not in place_names:
        problems.append(
            f"mission.goal_place: {ms.goal_place!r} is not a place; "
            f"expected one of {place_names or 'none defined'}"
        )
    if ms.goal == "find_victims" and not sc.victims:
        problems.append('victims: mission.goal = "find_victims" needs at least one [[victims]] entry')
    if ms.physics_hz < ms.control_hz:
        problems.append(f"mission.physics_hz: must be >= control_hz ({ms.control_hz:g})")
    else:
        ratio = ms.physics_hz / ms.control_hz
        if abs(ratio - round(ratio)) > 1e-6:
            problems.append(
                f"mission.physics_hz: must be an integer multiple of control_hz ({ms.control_hz:g}), "
                f"got ratio {ratio:g}"
            )
    if ms.features is not None:
        if len(ms.features) == 0:
            problems.append("mission.features: empty list (omit the key to use all features)")
        if len(set(ms.features)) != len(ms.features):
            problems.append("mission.features: duplicate feature group names")
    return problems
