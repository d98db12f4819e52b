"""Tilt guard (coopsim.control.tilt): edge escape, fall-line cone, raised-ground memory, and the
random explorer on a kinematic ramp with unguarded side edges (garden_ramp's geometry)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.control.exploration import ExplorationConfig, RandomExplorer
from coopsim.control.geometry import wrap_angle
from coopsim.control.tilt import TiltGuard, TiltGuardConfig, plane_rpy

DT = 0.125


def _normal(slope_deg: float, downhill: float) -> np.ndarray:
    a = math.radians(slope_deg)
    return np.array([math.sin(a) * math.cos(downhill), math.sin(a) * math.sin(downhill), math.cos(a)])


def _law(record: list[float]):
    def law(theta_d: float) -> tuple[float, float]:
        record.append(theta_d)
        return 0.5, 0.0

    return law


def test_plane_rpy_signs() -> None:
    n = _normal(5.0, 0.0)  # a plane falling toward +x (east)
    r, p = plane_rpy(n, 0.0)  # facing downhill: nose down = positive pitch (REP 103)
    assert p == pytest.approx(math.radians(5.0), abs=1e-9) and r == pytest.approx(0.0, abs=1e-9)
    r, p = plane_rpy(n, math.pi / 2)  # facing north: downhill on the right = right side down = roll > 0
    assert r == pytest.approx(math.radians(5.0), abs=1e-6) and abs(p) < 1e-9


def test_turning_on_a_slope_is_not_an_edge() -> None:
    g = TiltGuard()
    n = _normal(16.0, 0.3)  # garden_ramp's steep ramp
    seen: list[float] = []
    for k in range(int(20 / DT)):
        th = float(wrap_angle(0.6 * k * DT))  # a full turn every ~10 s
        r, p = plane_rpy(n, th)
        g.apply((r, p, 0.0), th, th, DT, _law(seen))
    assert g.n_escapes == 0
    assert g.axis is not None and abs(float(wrap_angle(g.axis - 0.3))) < math.radians(1.0)


def test_cone_keeps_the_heading_on_the_fall_line() -> None:
    cfg = TiltGuardConfig()
    g = TiltGuard(cfg)
    n = _normal(5.0, 0.0)
    th = 0.0
    seen: list[float] = []
    for _ in range(40):  # on the slope facing uphill, a goal square across it (north)
        r, p = plane_rpy(n, th)
        g.apply((r, p, 0.0), th, math.pi / 2, DT, _law(seen))
    dev = [min(abs(float(wrap_angle(t))), abs(float(wrap_angle(t - math.pi)))) for t in seen[-20:]]
    assert max(dev) <= cfg.cone + 1e-6  # never more than the cone off the fall line
    assert not g.allowed(math.pi / 2) and g.allowed(0.0)
    # on flat ground at the start level the same goal is allowed
    flat = TiltGuard(cfg)
    seen.clear()
    for _ in range(20):
        flat.apply((0.0, 0.0, 0.0), 0.0, math.pi / 2, DT, _law(seen))
    assert seen[-1] == pytest.approx(math.pi / 2)


def test_raised_ground_keeps_the_axis_after_the_climb() -> None:
    g = TiltGuard()
    n = _normal(5.0, math.pi)  # rising toward +x: climbing east
    seen: list[float] = []
    for _ in range(int(60 / DT)):  # 60 s up at 0.5 m/s: 2.6 m of height
        r, p = plane_rpy(n, 0.0)
        g.apply((r, p, 0.0), 0.0, 0.0, DT, _law(seen))
    assert g.height == pytest.approx(0.5 * 60 * math.sin(math.radians(5.0)), rel=0.05)
    for _ in range(20):  # on the flat platform: still no heading across the axis
        g.apply((0.0, 0.0, 0.0), 0.0, -math.pi / 2, DT, _law(seen))
    assert g.constrained and not g.allowed(-math.pi / 2)
    assert abs(float(wrap_angle(seen[-1]))) <= g.config.cone + 1e-6


def test_edge_escape_backs_up_turns_away_and_remembers_the_drop() -> None:
    cfg = TiltGuardConfig()
    g = TiltGuard(cfg)
    g.height = 2.0  # on a platform (as integrated on the way up): drops are remembered there
    th = math.radians(-20.0)  # 20° toward an edge on the right (south)
    seen: list[float] = []
    for _ in range(16):
        g.apply((0.0, 0.0, 0.0), th, th, DT, _law(seen))
    assert g.mode == "drive"
    # the right wheels go over: right side down = positive roll
    cmds = [g.apply((math.radians(10.0), math.radians(3.0), 0.0), th, th, DT, _law(seen))]
    assert g.mode == "backup" and g.n_escapes == 1 and cmds[0][0] < 0
    drop = g.drops[-1]
    assert abs(float(wrap_angle(drop - (th - math.pi / 2)))) < 1e-9  # on the robot's right
    for _ in range(int(cfg.backup_m / cfg.backup_speed / DT) + 1):
        cmds.append(g.apply((0.0, 0.0, 0.0), th, th, DT, _law(seen)))
    assert sum(1 for v, _ in cmds if v < 0) * DT * cfg.backup_speed == pytest.approx(cfg.backup_m, abs=0.1)
    turns = []
    while g.mode == "turn":
        v, w = g.apply((0.0, 0.0, 0.0), th, th, DT, _law(seen))
        turns.append(w)
        th = float(wrap_angle(th + w * DT))
        assert len(turns) < 100
    assert len(turns) > 1 and all(
        w > 0 for w in turns[:-1]
    )  # counter-clockwise: away from the drop on the right
    # it ends pointing escape_angle away from the edge's line, then refuses headings toward the drop
    assert float(wrap_angle(th - (drop + math.pi))) == pytest.approx(
        -(math.pi / 2 - cfg.escape_angle), abs=0.06
    )
    assert g.mode == "recover"
    assert not g.allowed(drop) and not g.allowed(drop + 0.3) and g.allowed(drop + math.pi)


def test_a_crease_crossed_head_on_is_not_an_edge() -> None:
    g = TiltGuard()
    seen: list[float] = []
    for k in range(40):  # the top of garden_ramp's steep ramp: pitch 0 -> 16° nose down in 0.5 s
        p = math.radians(min(16.0, max(0.0, (k - 10) * 4.0)))
        g.apply((0.0, p, 0.0), 0.0, 0.0, DT, _law(seen))
    assert g.n_escapes == 0


# ---------------------------------------------------------------------- explorer on a kinematic ramp
RAMP_X0, RAMP_X1, RAMP_Y0, RAMP_Y1, SLOPE = 10.0, 90.0, 10.0, 30.0, math.radians(5.0)
TOP = 4.0


def _height(x: float) -> float:
    return min(TOP, max(0.0, (x - RAMP_X0) * math.tan(SLOPE)))


def _ramp_rpy(x: float, y: float, th: float) -> tuple[float, float] | None:
    """IMU roll/pitch on the ramp world; None = fell off a side edge higher than 0.3 m. A wheel over
    the side edge (centre within 0.25 m of it) tips the robot 12° toward the drop."""
    on = RAMP_X0 <= x <= RAMP_X1 + 30 and RAMP_Y0 <= y <= RAMP_Y1
    h = _height(x) if x <= RAMP_X1 else 0.0
    if not on:
        return (0.0, 0.0)
    n = _normal(5.0, math.pi) if RAMP_X0 <= x < RAMP_X0 + TOP / math.tan(SLOPE) else np.array([0.0, 0, 1])
    r, p = plane_rpy(n, th)
    edge = min(y - RAMP_Y0, RAMP_Y1 - y)
    if edge < 0.25 and h > 0.3:
        down = -math.pi / 2 if y - RAMP_Y0 < RAMP_Y1 - y else math.pi / 2  # world direction of the drop
        side = math.sin(float(wrap_angle(down - th)))  # > 0: drop on the left
        r += -side * math.radians(12.0)
    return r, p


def _drive(guard: bool, seed: int, steps: int = int(400 / DT)) -> tuple[bool, float]:
    cfg = ExplorationConfig(hold_min_s=8.0, hold_max_s=25.0, bounds=(0.0, 0.0, 140.0, 60.0))
    ex = RandomExplorer(cfg, np.random.default_rng(seed), theta0=0.0)
    x, y, th = 12.0, 20.0, 0.0
    top = 0.0
    h_prev = 0.0
    for _ in range(steps):
        rpy = _ramp_rpy(x, y, th)
        on = RAMP_X0 <= x <= RAMP_X1 and RAMP_Y0 <= y <= RAMP_Y1
        if h_prev > 0.3 and not on and RAMP_X0 < x < RAMP_X1:
            return False, top  # drove off a side edge
        h_prev = _height(x) if on else 0.0
        top = max(top, h_prev)
        v, w = ex.step((x, y, th), None, None, DT, rpy=(*rpy, th) if guard else None)
        x += DT * v * math.cos(th)
        y += DT * v * math.sin(th)
        th = float(wrap_angle(th + DT * w))
    return True, top


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_explorer_with_the_guard_stays_on_the_ramp(seed: int) -> None:
    ok, top = _drive(True, seed)
    assert ok and top > 1.0  # it did climb, and never went over a side edge


def test_explorer_without_the_guard_drives_off() -> None:
    assert not all(_drive(False, s)[0] for s in (0, 1, 2))


def test_bad_config() -> None:
    with pytest.raises(ValueError):
        TiltGuardConfig(cone=0.0)
    with pytest.raises(ValueError):
        TiltGuardConfig(backup_speed=0.0)
