"""Behaviour law (4.27)-(4.34): shape of the functions, signs, and closed-loop unicycle runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsim.control.behaviors import (
    BehaviorConfig,
    attractive,
    behavior_command,
    behavior_terms,
    blend,
    nearest_obstacle,
    repulsive,
)
from coopsim.control.geometry import bearing, body_velocity, wheel_speeds, wrap_angle

LASER_ANGLES = np.radians(np.linspace(-90.0, 90.0, 181))


@pytest.mark.parametrize("k2", [0.5, 1.0, 2.0, 5.0, 20.0])
def test_repulsive_peak_is_one_at_inverse_sqrt_2k2(k2: float) -> None:
    th = np.linspace(-math.pi, math.pi, 200001)
    f = np.array([repulsive(t, k2) for t in th[::50]])
    assert f.max() == pytest.approx(1.0, abs=1e-4)
    assert th[::50][np.argmax(f)] == pytest.approx(1.0 / math.sqrt(2 * k2), abs=2e-3)
    assert repulsive(1.0 / math.sqrt(2 * k2), k2) == pytest.approx(1.0, abs=1e-12)
    assert BehaviorConfig(k2=k2).k1 == pytest.approx(math.sqrt(2 * k2 * math.e))


@given(st.floats(-3.0, 3.0), st.floats(0.2, 3.0))
def test_behaviours_are_odd(th: float, k: float) -> None:
    assert repulsive(-th, k) == pytest.approx(-repulsive(th, k), abs=1e-12)
    assert attractive(-th, k) == pytest.approx(-attractive(th, k), abs=1e-12)


def test_attractive_saturates_beyond_ninety_degrees() -> None:
    assert attractive(math.radians(30), 1.0) == pytest.approx(-0.5)
    assert attractive(math.radians(120), 1.0) == -1.0
    assert attractive(math.radians(170), 1.0) == -1.0
    assert attractive(math.radians(170), 1.0, saturate=False) == pytest.approx(-math.sin(math.radians(170)))


def test_blend_matches_thesis_example() -> None:
    # k4 = 4, k3 = 2: half weight at 4 m; at 1 m the attractive weight is ~0.05 (text of 4.3.3)
    assert blend(4.0, 2.0, 4.0) == pytest.approx(0.5)
    assert blend(1.0, 2.0, 4.0) == pytest.approx(0.5 + math.atan(-6.0) / math.pi)
    assert blend(1.0, 2.0, 4.0) < 0.06
    assert blend(math.inf, 2.0, 4.0) == 1.0
    d = np.linspace(0, 10, 50)
    assert np.all(np.diff([blend(x, 2.0, 4.0) for x in d]) > 0)


def test_wheel_speed_convention_is_rep103() -> None:
    v, w = body_velocity(omega_l=5.0, omega_r=7.0)
    assert v == pytest.approx(0.6) and w == pytest.approx(0.10 / 0.40 * 2.0)  # right faster -> CCW (+)
    wl, wr = wheel_speeds(0.3, -0.8)
    assert body_velocity(wl, wr) == pytest.approx((0.3, -0.8))


def test_turns_toward_goal_side() -> None:
    cfg = BehaviorConfig()
    _, w_left = behavior_command(math.radians(40), None, None, cfg)  # goal to the left
    _, w_right = behavior_command(math.radians(-40), None, None, cfg)
    assert w_left > 0 > w_right
    assert behavior_command(math.radians(150), None, None, cfg)[1] == pytest.approx(cfg.omega_max)


def test_obstacle_side_sets_turn_direction() -> None:
    cfg = BehaviorConfig()
    # obstacle 0.5 m away, 30 deg to the left; goal straight ahead -> turn right (negative)
    _, w = behavior_command(0.0, [0.5], [math.radians(30)], cfg)
    assert w < -0.5 * cfg.omega_max
    _, w = behavior_command(0.0, [0.5], [math.radians(-30)], cfg)
    assert w > 0.5 * cfg.omega_max
    # far obstacle: nearly pure attraction
    t = behavior_terms(math.radians(20), [30.0], [math.radians(10)], cfg)
    assert t.g > 0.95 and t.omega > 0


def test_nearest_obstacle_ignores_invalid_returns() -> None:
    cfg = BehaviorConfig(max_range=8.0)
    d, th = nearest_obstacle([np.nan, 0.001, 9.0, 3.0, 2.0, np.inf], [0, 0.1, 0.2, 0.3, -0.4, 0.5], cfg)
    assert (d, th) == (2.0, -0.4)
    assert nearest_obstacle([np.inf, 8.0], [0.0, 0.1], cfg) == (math.inf, 0.0)
    with pytest.raises(ValueError):
        nearest_obstacle([1.0, 2.0], [0.0], cfg)


def _simulate(goal, obstacles, cfg, steps=1500, dt=0.05, x0=(0.0, 0.0, 0.0), walls=()):
    """Unicycle + ray-cast laser against circles (cx, cy, r) and segments; returns path, min clearance."""
    x, y, th = x0
    path = [(x, y)]
    clearance = math.inf
    for _ in range(steps):
        ranges = _cast(x, y, th, obstacles, walls)
        clearance = min(clearance, float(np.min(ranges)))
        theta_e = wrap_angle(bearing((x, y), goal) - th)
        v, w = behavior_command(theta_e, ranges, LASER_ANGLES, cfg)
        x += dt * v * math.cos(th)
        y += dt * v * math.sin(th)
        th = wrap_angle(th + dt * w)
        path.append((x, y))
        if math.hypot(goal[0] - x, goal[1] - y) < 0.2:
            break
    return np.array(path), clearance


def _cast(x, y, th, circles, walls, max_r=20.0):
    a = th + LASER_ANGLES
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    r = np.full(len(a), max_r)
    p = np.array([x, y])
    for cx, cy, rad in circles:
        m = p - np.array([cx, cy])
        b = d @ m
        c = m @ m - rad * rad
        disc = b * b - c
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        hit = (disc >= 0) & (t > 0)
        r = np.where(hit, np.minimum(r, t), r)
    for (ax, ay), (bx, by) in walls:
        e = np.array([bx - ax, by - ay])
        den = d[:, 0] * (-e[1]) - d[:, 1] * (-e[0])
        w = np.array([ax - x, ay - y])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[0] * (-e[1]) - w[1] * (-e[0])) / den
            s = (d[:, 0] * w[1] - d[:, 1] * w[0]) / den
        hit = (np.abs(den) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
        r = np.where(hit, np.minimum(r, t), r)
    return r


def test_free_space_heading_converges() -> None:
    cfg = BehaviorConfig()
    th, dt = 0.0, 0.05
    th_d = 2.5
    errs = []
    for _ in range(200):
        _, w = behavior_command(wrap_angle(th_d - th), None, None, cfg)
        th = wrap_angle(th + w * dt)
        errs.append(abs(wrap_angle(th_d - th)))
    assert errs[-1] < 1e-3
    assert np.all(np.diff(errs) <= 1e-12)  # monotone, no overshoot


def test_reaches_goal_point_in_free_space() -> None:
    path, _ = _simulate((6.0, -4.0), [], BehaviorConfig(), x0=(0.0, 0.0, 2.0))
    assert np.hypot(*(path[-1] - np.array([6.0, -4.0]))) < 0.2


def test_wall_ahead_turns_away_without_collision() -> None:
    cfg = BehaviorConfig()
    # wall across the path at x = 3 from y = -1 to y = 6 (slightly asymmetric); goal behind it
    wall = [((3.0, -1.0), (3.0, 6.0))]
    path, clearance = _simulate((8.0, 0.0), [], cfg, walls=wall, steps=2000)
    assert clearance > 0.25
    crossing = (path[:-1, 0] < 3.0) & (path[1:, 0] >= 3.0)
    assert crossing.any() and np.all((path[1:][crossing, 1] < -1.0) | (path[1:][crossing, 1] > 6.0))
    # turned away: left the x axis by going round the short (lower) end of the wall
    assert path[:, 1].min() < -1.0
    assert np.hypot(*(path[-1] - np.array([8.0, 0.0]))) < 0.2


def test_goes_round_a_round_obstacle() -> None:
    cfg = BehaviorConfig()
    path, clearance = _simulate((10.0, 0.2), [(5.0, 0.0, 1.0)], cfg, steps=2000)
    assert np.hypot(*(path[-1] - np.array([10.0, 0.2]))) < 0.2
    assert clearance > 0.3


@settings(max_examples=30, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(0.05, 10.0), st.floats(-math.pi, math.pi))
def test_command_is_bounded(theta_e: float, d: float, a: float) -> None:
    cfg = BehaviorConfig()
    v, w = behavior_command(theta_e, [d], [a], cfg)
    assert 0.0 <= v <= cfg.V
    assert abs(w) <= cfg.omega_max + 1e-12


def test_ground_action_normalisation() -> None:
    from coopsim.control.geometry import ground_action

    a = ground_action(0.5, -math.radians(60), v_max=1.0, omega_max=math.radians(120))
    np.testing.assert_allclose(a, [0.5, -0.5], rtol=1e-6)
    np.testing.assert_allclose(ground_action(3.0, 10.0), [1.0, 1.0])
    assert a.dtype == np.float32


def test_control_layer_does_not_import_pybullet() -> None:
    import subprocess
    import sys

    code = "import sys, coopsim.control; sys.exit('pybullet' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def _run_controller(ctrl, goal, walls, steps=4000, dt=0.05):
    x, y, th = 0.0, 0.0, 0.0
    clearance = math.inf
    for _ in range(steps):
        r = _cast(x, y, th, [], walls)
        clearance = min(clearance, float(np.min(r)))
        v, w = ctrl(wrap_angle(bearing((x, y), goal) - th), r, dt)
        x, y, th = x + dt * v * math.cos(th), y + dt * v * math.sin(th), wrap_angle(th + dt * w)
        if math.hypot(goal[0] - x, goal[1] - y) < 0.3:
            return True, clearance
    return False, clearance


def test_stall_escape_gets_round_a_wide_symmetric_wall() -> None:
    from coopsim.control.behaviors import BehaviorController

    cfg = BehaviorConfig()
    # a 16 m wall squarely across the goal direction: the plain law (4.33) stalls in front of it
    walls = [((4.0, -8.0), (4.0, 8.0))]
    goal = (9.0, 0.0)
    plain, _ = _run_controller(lambda te, r, dt: behavior_command(te, r, LASER_ANGLES, cfg), goal, walls)
    ctrl = BehaviorController(cfg)
    reached, clearance = _run_controller(lambda te, r, dt: ctrl.step(te, r, LASER_ANGLES, dt), goal, walls)
    assert not plain
    assert reached and ctrl.n_detours >= 1
    assert clearance > 0.2
