"""Blimp guidance: altitude hold, go-to-point, formation following, coverage pattern.

The closed-loop tests use a small point-mass blimp model with the numbers of coopsim's blimp spec
(≈3.7 kg, side thrusters 2×0.6 N at ±0.45 m, vertical 1 N, quadratic drag, 0.5 % heavy) plus
added mass, so they exercise the guidance against realistic time constants without pybullet.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.control.blimp_guidance import (
    AltitudeHold,
    AltitudeHoldConfig,
    BlimpGuidance,
    CoveragePlanner,
    FormationConfig,
    camera_swath,
    formation_target,
    lawnmower,
)
from coopsim.control.geometry import wrap_angle

DT = 0.125


class PointBlimp:
    M, I_Z = 3.7 * 1.3, 3.2 * 1.3  # with added mass
    KX, KY, KZ, KYAW = 0.21, 0.56, 1.85, 5.0

    def __init__(self, x=0.0, y=0.0, th=0.0, z=10.0, wind=(0.0, 0.0)):
        self.p = np.array([x, y], float)
        self.th, self.z = th, z
        self.u = np.zeros(2)  # body-frame airspeed (forward, lateral)
        self.r = 0.0
        self.vz = 0.0
        self.wind = np.asarray(wind, float)

    def step(self, a, dt=DT, n=5):
        f, y, v = np.clip(a, -1, 1)
        left, right = np.clip(f - y, -1, 1) * 0.6, np.clip(f + y, -1, 1) * 0.6
        h = dt / n
        for _ in range(n):
            fx = left + right - self.KX * self.u[0] * abs(self.u[0])
            fy = -self.KY * self.u[1] * abs(self.u[1])
            tau = (right - left) * 0.45 - self.KYAW * self.r * abs(self.r) - 0.05 * self.r
            fz = v * 1.0 - 0.005 * 3.7 * 9.81 - self.KZ * self.vz * abs(self.vz)
            self.u += h * np.array([fx, fy]) / self.M
            self.r += h * tau / self.I_Z
            self.vz += h * fz / self.M
            c, s = math.cos(self.th), math.sin(self.th)
            v_world = np.array([c * self.u[0] - s * self.u[1], s * self.u[0] + c * self.u[1]])
            self.p += h * (v_world + self.wind)
            self.th = wrap_angle(self.th + h * self.r)
            self.z += h * self.vz

    @property
    def pose(self):
        return np.array([self.p[0], self.p[1], self.th])


def test_altitude_hold_removes_heaviness_offset() -> None:
    b = PointBlimp(z=5.0)
    hold = AltitudeHold(AltitudeHoldConfig())
    zs = []
    for _ in range(int(240 / DT)):
        b.step([0.0, 0.0, hold.command(b.z, b.vz, 20.0, DT)])
        zs.append(b.z)
    zs = np.array(zs)
    assert abs(zs[-1] - 20.0) < 0.1  # integral removes the steady-state error of the 0.18 N heaviness
    assert zs.max() < 20.0 + 3.0  # bounded overshoot
    assert abs(zs[-80:].mean() - 20.0) < 0.1


def test_altitude_hold_without_integral_has_offset() -> None:
    b = PointBlimp(z=20.0)
    hold = AltitudeHold(AltitudeHoldConfig(ki=0.0))
    for _ in range(int(120 / DT)):
        b.step([0.0, 0.0, hold.command(b.z, b.vz, 20.0, DT)])
    offset = 0.005 * 3.7 * 9.81 / AltitudeHoldConfig().kp  # heaviness / kp
    assert b.z == pytest.approx(20.0 - offset, abs=0.05)


@pytest.mark.parametrize("th0", [0.0, 2.0, -2.8])
def test_go_to_point_from_any_heading(th0: float) -> None:
    b = PointBlimp(th=th0, z=15.0, wind=(0.1, -0.05))
    g = BlimpGuidance()
    target = np.array([40.0, 25.0])
    d = []
    for _ in range(int(150 / DT)):
        a = g.go_to(b.pose, b.z, b.vz, target, 20.0, DT, yaw_rate=b.r, v_forward=b.u[0])
        assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)
        assert abs(a[0]) + abs(a[1]) <= 1.0 + 1e-12  # yaw priority: thrusters never clip
        b.step(a)
        d.append(np.linalg.norm(b.p - target))
    assert min(d) < 2.5
    assert np.mean(d[-200:]) < 5.0  # holds station near the point despite the wind
    assert abs(b.z - 20.0) < 0.5


def test_formation_target_geometry() -> None:
    cfg = FormationConfig(offset_xy=(-6.0, 2.0), altitude_above=12)
    p, z = formation_target((10.0, 5.0, math.pi / 2), cfg)
    np.testing.assert_allclose(p, [10.0 - 2.0, 5.0 - 6.0], atol=1e-12)  # behind = -y when facing north
    assert z == 12.0
    cfg = FormationConfig(relay_weight=1.0, relay_distance=10.0)
    p, _ = formation_target((50.0, 0.0, 0.0), cfg, base_xy=(0.0, 0.0))
    np.testing.assert_allclose(p, [40.0, 0.0])
    with pytest.raises(ValueError):
        FormationConfig(relay_weight=2.0)


def test_formation_following_keeps_up_with_the_robot() -> None:
    b = PointBlimp(x=-10.0, y=5.0, th=0.0, z=15.0)
    g = BlimpGuidance()
    robot = np.array([0.0, 0.0, 0.3])
    f = FormationConfig()
    errs = []
    for k in range(int(200 / DT)):
        robot = robot + DT * np.array([0.5 * math.cos(robot[2]), 0.5 * math.sin(robot[2]), 0.01])
        a = g.follow(b.pose, b.z, b.vz, robot, DT, formation=f, yaw_rate=b.r, v_forward=b.u[0])
        b.step(a)
        if k * DT > 80:
            tgt, _ = formation_target(robot, f)
            errs.append(np.linalg.norm(b.p - tgt))
    assert np.mean(errs) < 6.0 and max(errs) < 12.0
    assert abs(b.z - 15.0) < 0.5


def test_camera_swath() -> None:
    assert camera_swath(20.0, math.radians(90), overlap=0.0) == pytest.approx(40.0)
    expected = 2 * 20 * math.tan(math.radians(30)) * 0.75
    assert camera_swath(20.0, math.radians(60), overlap=0.25) == pytest.approx(expected)
    with pytest.raises(ValueError):
        camera_swath(-1.0, 1.0)


@pytest.mark.parametrize("along", ["x", "y", "auto"])
def test_lawnmower_covers_rectangle(along: str) -> None:
    swath = 7.0
    wp = lawnmower(0.0, 0.0, 60.0, 40.0, swath, margin=0.0, along=along)
    assert len(wp) % 2 == 0
    lanes = wp.reshape(-1, 2, 2)
    # alternating directions
    lane_axis = 0 if (along == "x" or along == "auto") else 1
    dirs = np.sign(lanes[:, 1, lane_axis] - lanes[:, 0, lane_axis])
    assert np.all(dirs[:-1] == -dirs[1:])
    # every point of the rectangle is within swath/2 of some lane (cross-track distance)
    gx, gy = np.meshgrid(np.linspace(0, 60, 61), np.linspace(0, 40, 41))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    cross = lanes[:, 0, 1 - lane_axis]
    dist = np.abs(pts[:, 1 - lane_axis][:, None] - cross[None, :]).min(axis=1)
    assert dist.max() <= swath / 2 + 1e-9
    n_expected = math.ceil((40.0 if lane_axis == 0 else 60.0) / swath)
    assert len(lanes) == n_expected


def test_coverage_planner_advances_and_finishes() -> None:
    wp = lawnmower(0, 0, 30, 20, 10.0)
    cp = CoveragePlanner(wp, accept_radius=1.0)
    assert np.allclose(cp.target((100, 100)), wp[0])
    seen = []
    for p in wp:
        t = cp.target(p)
        seen.append(None if t is None else tuple(t))
    assert cp.done and cp.progress == 1.0 and seen[-1] is None
    assert seen[0] == tuple(wp[1])


# ------------------------------------------------------------------ footprint-aware coverage flight
from coopsim.control.blimp_guidance import CoverageConfig, CoverageFlight, coverage_lanes  # noqa: E402


@pytest.mark.parametrize("start", [(2.0, 2.0), (58.0, 38.0), (3.0, 39.0)])
def test_coverage_lanes_inside_with_half_spacing_at_the_edges(start) -> None:
    wp = coverage_lanes((0.0, 0.0, 60.0, 40.0), 9.0, end_inset=4.0, start_xy=start)
    lanes = wp.reshape(-1, 2, 2)
    ys = np.sort(lanes[:, 0, 1])
    n = math.ceil(40.0 / 9.0)
    assert len(lanes) == n
    np.testing.assert_allclose(ys, (np.arange(n) + 0.5) * 40.0 / n)  # half a spacing from each side
    assert np.all(np.isin(np.round(wp[:, 0], 9), [4.0, 56.0]))  # lane ends end_inset from the ends
    corners = [(4.0, ys[0]), (4.0, ys[-1]), (56.0, ys[0]), (56.0, ys[-1])]
    nearest = min(corners, key=lambda c: math.dist(c, start))
    np.testing.assert_allclose(wp[0], nearest)
    # every site point within half a spacing across-track of a lane
    assert np.max(np.abs(np.linspace(0, 40, 81)[:, None] - ys[None, :]).min(axis=1)) <= 20.0 / n + 1e-9


def _fly(wind, track_line: bool = True, seconds: float = 900.0):
    site = (0.0, 0.0, 100.0, 80.0)  # the earthquake site, flown at its 20 m
    cfg = CoverageConfig(altitude=20.0, fov=math.radians(60.0), overlap=0.15)
    if not track_line:  # line of sight without the integral
        cfg = CoverageConfig(altitude=20.0, fov=math.radians(60.0), overlap=0.15, integral_gain=0.0)
    b = PointBlimp(x=6.0, y=30.0, th=0.0, z=20.0, wind=wind)
    f = CoverageFlight(site, cfg, start_xy=b.p)
    path, xte = [], []
    for _ in range(int(seconds / DT)):
        a = f.step(b.pose, b.z, b.vz, DT, yaw_rate=b.r)
        if a is None:
            break
        assert np.all(np.abs(a) <= 1.0) and abs(a[0]) + abs(a[1]) <= 1.0 + 1e-9
        b.step(a)
        path.append(b.p.copy())
        legs = f.leg_points()
        # the steady part of each lane (lookahead from its ends); lanes run along x: + = north of it
        if legs is not None and np.linalg.norm(legs[1] - legs[0]) > 40 and 15 < f.along_track < 75:
            xte.append(b.p[1] - legs[0][1])
    return f, np.array(path), np.array(xte)


def test_coverage_flight_tracks_the_lanes_in_a_cross_wind_and_stays_inside() -> None:
    f, path, xte = _fly(wind=(0.25, 0.3))
    assert f.done
    # inside the site, turns included (the lee-side turns graze the edge by less than a metre)
    assert path[:, 0].min() > -1.0 and path[:, 0].max() < 101.0
    assert path[:, 1].min() > -1.0 and path[:, 1].max() < 81.0
    assert np.sqrt(np.mean(xte**2)) < 1.5  # on the lane line
    assert abs(np.mean(xte)) < 0.5  # crabs into the 0.3 m/s north wind: no drift to the lee side
    # every site point within the footprint's half-width (11.5 m at 20 m) of the true track
    gx, gy = np.meshgrid(np.arange(0, 101, 2.0), np.arange(0, 81, 2.0))
    g = np.column_stack([gx.ravel(), gy.ravel()])
    d = np.min(np.linalg.norm(g[:, None, :] - path[None, ::4, :], axis=2), axis=1)
    assert d.max() <= 20.0 * math.tan(math.radians(30.0))


def test_coverage_flight_without_the_integral_drifts_to_the_lee_side() -> None:
    # plain line of sight leaves a steady offset downwind (Δ·tan of the crab angle it needs); the
    # integral removes it
    _, _, xte_ilos = _fly(wind=(0.0, 0.3), seconds=250.0)
    _, _, xte_los = _fly(wind=(0.0, 0.3), track_line=False, seconds=250.0)
    assert np.mean(xte_los) > 1.0 and abs(np.mean(xte_ilos)) < 0.4 * np.mean(xte_los)


def test_coverage_flight_accepts_a_waypoint_when_passed_along_the_lane() -> None:
    f = CoverageFlight(
        (0.0, 0.0, 60.0, 40.0), CoverageConfig(altitude=10.0, overlap=0.0), start_xy=(5.0, 5.0)
    )
    p0 = f.waypoints[0].copy()
    f.step((p0[0] - 3.0, p0[1] - 3.0, 0.0), 10.0, 0.0, DT)  # leg 0: from here to the first waypoint
    assert f.leg == 0
    f.step((p0[0] + 0.1, p0[1] + 0.1, 0.0), 10.0, 0.0, DT)  # passed it: leg 1 is the first lane
    assert f.leg == 1
    p1 = f.waypoints[1]
    side = p1 + np.array([0.0, 5.0])  # 5 m off the lane, past its end along the lane
    f.step((side[0] + 0.6 * np.sign(p1[0] - p0[0]), side[1], 0.0), 10.0, 0.0, DT)
    assert f.leg == 2
    mid = 0.5 * (p0 + p1)  # in the middle of lane 1 (a radius acceptance would be far from it)
    g = CoverageFlight(
        (0.0, 0.0, 60.0, 40.0), CoverageConfig(altitude=10.0, overlap=0.0), start_xy=(5.0, 5.0)
    )
    g.step((p0[0] - 3.0, p0[1] - 3.0, 0.0), 10.0, 0.0, DT)
    g.step((p0[0] + 0.1, p0[1] + 0.1, 0.0), 10.0, 0.0, DT)
    g.step((mid[0], mid[1] + 8.0, 0.0), 10.0, 0.0, DT)
    assert g.leg == 1 and g.progress < 1.0
