"""Random exploration of the learning phase: seeded, collision-free in a cluttered box, covers the site."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_control_behaviors import LASER_ANGLES, _cast

from coopsim.control.exploration import ExplorationConfig, RandomExplorer
from coopsim.control.geometry import wrap_angle

BOX = (0.0, 0.0, 30.0, 20.0)
WALLS = [((0, 0), (30, 0)), ((30, 0), (30, 20)), ((30, 20), (0, 20)), ((0, 20), (0, 0))]
CIRCLES = [(10.0, 8.0, 1.5), (20.0, 13.0, 2.0), (22.0, 5.0, 1.0)]
DT = 0.125


def _explore(seed: int, steps: int = 2400, bounds=BOX, walls=WALLS):
    ex = RandomExplorer(ExplorationConfig(bounds=bounds), np.random.default_rng(seed))
    x, y, th = 5.0, 5.0, 0.0
    path, clearance = [], math.inf
    for _ in range(steps):
        r = _cast(x, y, th, CIRCLES, walls)
        clearance = min(clearance, float(r.min()))
        v, w = ex.step((x, y, th), r, LASER_ANGLES, DT)
        x += DT * v * math.cos(th)
        y += DT * v * math.sin(th)
        th = wrap_angle(th + DT * w)
        path.append((x, y))
    return ex, np.array(path), clearance


def test_explores_cluttered_box_without_collision() -> None:
    ex, path, clearance = _explore(3)
    assert clearance > 0.2
    assert np.all((path > 0.2).all(axis=1) & (path[:, 0] < 29.8) & (path[:, 1] < 19.8))
    cells = {(int(px // 5), int(py // 5)) for px, py in path}
    assert len(cells) >= 12  # of 24 5x5 m cells in 300 s at 0.5 m/s
    assert ex.n_headings >= 10


def test_deterministic_per_seed() -> None:
    _, a, _ = _explore(7, steps=400)
    _, b, _ = _explore(7, steps=400)
    _, c, _ = _explore(8, steps=400)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_bounds_bring_it_back_without_walls() -> None:
    ex, path, _ = _explore(11, steps=2400, walls=[])
    # no walls: only the soft bounds keep it on site (a margin's worth of overshoot at most)
    assert path[:, 0].min() > -3.0 and path[:, 0].max() < 33.0
    assert path[:, 1].min() > -3.0 and path[:, 1].max() < 23.0


def test_escapes_a_dead_end() -> None:
    # a U-shaped dead end around the start, opening to the west; the first heading points into it
    walls = [((4, 3), (7, 3)), ((7, 3), (7, 7)), ((7, 7), (4, 7))]
    cfg = ExplorationConfig(hold_min_s=60.0, hold_max_s=60.0, turn_sigma=0.0)
    ex = RandomExplorer(cfg, np.random.default_rng(0), theta0=0.0)
    # turn_sigma = 0 and a 60 s hold: the heading stays "east" (into the dead end) unless an escape fires
    x, y, th = 5.0, 5.0, 0.0
    for _ in range(800):
        r = _cast(x, y, th, [], walls)
        v, w = ex.step((x, y, th), r, LASER_ANGLES, DT)
        x += DT * v * math.cos(th)
        y += DT * v * math.sin(th)
        th = wrap_angle(th + DT * w)
    assert x < 3.5  # left the dead end through its opening
    assert ex.n_escapes >= 1


def test_bad_config() -> None:
    with pytest.raises(ValueError):
        ExplorationConfig(hold_min_s=5.0, hold_max_s=1.0)
    with pytest.raises(TypeError):
        RandomExplorer(None, 1)  # type: ignore[arg-type]
