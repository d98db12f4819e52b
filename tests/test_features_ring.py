"""Panoramic range ring and local scan memory (issue 10 point 7): orientation-invariant free area.

Synthetic scenes only (a 2-D ray caster over wall segments, the ATRV-Jr's laser and sonar layout);
the simulated 6.1 experiment is in tests/test_sim_experiments.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.features import (
    FeatureError,
    FeatureSpace,
    FreeArea,
    FreeAreaConfig,
    LocalScanMemory,
    RingConfig,
    RingFreeArea,
    RingShape,
    ScanMemoryConfig,
    extractor_from_dict,
    extractor_to_dict,
    panoramic_profile,
    ring_bearings,
)
from coopsim.world.specs import atrv_sonar_ring

# -- a synthetic 6.1 site: lab [2,14]x[3,17], door at x=14 (y 8.8..11.2), entrance [14,18]x[7,13],
#    corridor [18,29]x[9,11] (as scenarios/indoor_lab.toml, without furniture and people)
SITE = [
    ((2, 3), (14, 3)),
    ((2, 17), (14, 17)),
    ((2, 3), (2, 17)),
    ((14, 3), (14, 8.8)),
    ((14, 11.2), (14, 17)),
    ((14, 7), (18, 7)),
    ((14, 13), (18, 13)),
    ((18, 7), (18, 9)),
    ((18, 11), (18, 13)),
    ((18, 9), (29, 9)),
    ((18, 11), (29, 11)),
    ((29, 9), (29, 11)),
]
MOUNTS = atrv_sonar_ring()
LASER_XY = (0.33, 0.0)  # robots/atrv_jr.urdf laser_joint
SONAR_XY = tuple((m.xyz[0], m.xyz[1]) for m in MOUNTS)
BEAMS = np.deg2rad(np.linspace(-90.0, 90.0, 181))
SONAR_YAW = np.array([m.yaw for m in MOUNTS])


def cast(ox: float, oy: float, ang: np.ndarray, walls=SITE, rmax: float = 8.0) -> np.ndarray:
    """Range from (ox, oy) along world angles ``ang`` to the nearest wall segment, at most rmax."""
    d = np.stack([np.cos(ang), np.sin(ang)], 1)
    a = np.array([w[0] for w in walls], float)
    e = np.array([w[1] for w in walls], float) - a
    w = a[None] - np.array([ox, oy])
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    ok = (den != 0) & (t > 1e-9) & (u >= 0) & (u <= 1)
    return np.minimum(np.where(ok, t, np.inf).min(1), rmax)


def sense(x: float, y: float, th: float, walls=SITE) -> tuple[tuple, tuple]:
    """Ideal laser (181 beams, 8 m, at LASER_XY) and sonar ring (17 axes, 5 m) of a robot at (x, y, th)."""
    c, s = math.cos(th), math.sin(th)
    laser = (cast(x + c * LASER_XY[0], y + s * LASER_XY[0], BEAMS + th, walls, 8.0), BEAMS)
    sonar = [
        cast(
            x + c * m.xyz[0] - s * m.xyz[1],
            y + s * m.xyz[0] + c * m.xyz[1],
            np.array([m.yaw + th]),
            walls,
            5.0,
        )[0]
        for m in MOUNTS
    ]
    return laser, (np.array(sonar), SONAR_YAW)


RING = RingConfig(max_range=5.0, laser_origin=LASER_XY, sonar_origins=SONAR_XY)
MEMORY = ScanMemoryConfig(max_range=5.0, laser_max_range=8.0, laser_origin=LASER_XY)


def drive(x0: float, x1: float, th: float, step: float = 0.125, walls=SITE) -> tuple[np.ndarray, dict]:
    """Drive along y = 10 from x0 to x1 with heading th (perfect odometry): per step the old laser free
    area (6.1), the ring of one tick's scans and the ring with the scan memory."""
    old, ring = FreeArea(FreeAreaConfig(max_range=8.0)), RingFreeArea(RING)
    memory = LocalScanMemory(MEMORY)
    xs = np.arange(x0, x1, step * np.sign(x1 - x0))
    out: dict[str, list] = {"old": [], "ring_scan": [], "ring": []}
    for k, x in enumerate(xs):
        laser, sonar = sense(x, 10.0, th, walls)
        mem = memory.update(laser, [k * step, 0.0, 0.0], th)
        out["old"].append(old(laser))
        out["ring_scan"].append(ring(ring.read({"laser": laser, "sonar": sonar})))
        out["ring"].append(ring(ring.read({"laser": laser, "sonar": sonar, "ring_memory": mem})))
    return xs, {k: np.array(v) for k, v in out.items()}


def place_of(xs: np.ndarray) -> np.ndarray:
    return np.where(xs < 14.0, 0, np.where(xs < 18.0, 1, 2))  # lab, entrance, corridor


# -- invariance -----------------------------------------------------------------------------------------
def test_a_profile_rolled_over_bearing_gives_the_same_ring_features():
    """A 360 deg scan on the bin grid, rolled by k bins (the robot turned by k * 5 deg): identical."""
    rng = np.random.default_rng(3)
    phi = ring_bearings(72)
    base = np.clip(2.5 + np.cos(2 * phi) + 0.6 * np.cos(phi) + rng.normal(0, 0.2, 72), 0.3, 5.0)
    cfg = RingConfig(harmonics=(1, 2, 3))
    fa, sh = RingFreeArea(cfg), RingShape(cfg)
    ref = np.concatenate([fa({"laser": (base, phi)}), sh({"laser": (base, phi)})])
    for k in (1, 7, 36, 50):
        rolled = np.roll(base, k)
        got = np.concatenate([fa({"laser": (rolled, phi)}), sh({"laser": (rolled, phi)})])
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    # ... while the front-only free area of the same robot changes with the roll
    front = np.abs(np.angle(np.exp(1j * phi))) <= np.pi / 2
    old = FreeArea(FreeAreaConfig(max_range=5.0))
    means = [old((np.roll(base, k)[front], np.angle(np.exp(1j * phi))[front]))[1] for k in (0, 36)]
    assert abs(means[0] - means[1]) > 0.5


@pytest.mark.parametrize("turn_deg", [2.5, 37.0, 90.0, 180.0, 253.0])
def test_a_room_seen_turned_by_any_angle_gives_nearly_the_same_ring(turn_deg):
    """A dense 360 deg scan of a rectangular room from an off-centre point, the robot turned by an
    arbitrary angle: the ring free area and shape agree within the bin discretisation (2 %)."""
    beams = np.deg2rad(np.arange(-180.0, 180.0, 0.5))
    room = [((0, 0), (6, 0)), ((6, 0), (6, 4)), ((6, 4), (0, 4)), ((0, 4), (0, 0))]
    cfg = RingConfig(max_range=8.0)
    fa, sh = RingFreeArea(cfg), RingShape(cfg)

    def feats(th: float) -> np.ndarray:
        raw = {"laser": (cast(2.0, 1.5, beams + th, room, 8.0), beams)}
        return np.concatenate([fa(raw), sh(raw)])

    ref, got = feats(0.0), feats(math.radians(turn_deg))
    np.testing.assert_allclose(got, ref, rtol=0.02, atol=0.03)


def test_driving_back_old_front_free_area_fails_the_ring_recognises_the_places():
    """Thesis 6.1 at the feature level: place centroids from the eastbound drive, the westbound drive
    classified by its nearest centroid (standardised). The 180 deg laser's free area puts the way back
    in the wrong places (facing west from the entrance it sees the lab); the ring does not."""
    xe, east = drive(4.0, 28.0, 0.0)
    xw, west = drive(28.0, 4.0, math.pi)
    pe, pw = place_of(xe), place_of(xw)
    acc = {}
    for name in east:
        mu, sd = east[name].mean(0), east[name].std(0)
        ze, zw = (east[name] - mu) / sd, (west[name] - mu) / sd
        cent = np.stack([ze[pe == p].mean(0) for p in range(3)])
        nearest = np.argmin(((zw[:, None, :] - cent[None]) ** 2).sum(-1), axis=1)
        acc[name] = float(np.mean(nearest == pw))
    assert acc["old"] < 0.7
    assert acc["ring_scan"] >= 0.9
    assert acc["ring"] >= 0.9
    # the same place seen both ways: in the corridor the ring with memory is the same to 2 %
    i, j = np.argmin(np.abs(xe - 22.0)), np.argmin(np.abs(xw - 22.0))
    np.testing.assert_allclose(west["ring"][j], east["ring"][i], rtol=0.02)
    assert abs(west["old"][j][1] - east["old"][i][1]) > 0.2  # laser mean: down the corridor vs its end


# -- the profile's rules --------------------------------------------------------------------------------
def test_layers_laser_over_sonar_over_memory_and_linear_gap_filling():
    phi = ring_bearings(8)  # 45 deg bins
    cfg = RingConfig(n_bins=8, max_range=5.0, min_filled=2)
    memory = (np.full(8, 4.0), phi)
    sonar = (np.array([1.0, 3.0]), np.array([0.0, np.pi / 2]))
    laser = (np.array([2.0]), np.array([0.0]))
    prof = panoramic_profile(laser, sonar, cfg, memory)
    assert prof[0] == 2.0  # the laser wins over the sonar in bin 0
    assert prof[2] == 3.0  # the sonar over the memory
    assert prof[4] == 4.0  # the memory where nothing else
    # without memory: bins 3..7 interpolated between 3.0 (bin 2) and 2.0 (bin 0, i.e. 8) around the circle
    prof = panoramic_profile(laser, sonar, cfg)
    np.testing.assert_allclose(prof, [2.0, 2.5, 3.0, 2.8333, 2.6667, 2.5, 2.3333, 2.1667], atol=1e-4)
    # NaN memory cells (unknown) do not count as readings
    prof = panoramic_profile(None, sonar, cfg, (np.full(8, np.nan), phi))
    assert prof[0] == 1.0 and prof[2] == 3.0


def test_clipping_median_and_origins_from_the_robot_centre():
    cfg = RingConfig(n_bins=4, max_range=5.0, min_filled=1, harmonics=(1,))
    # inf and far readings read max_range; one lost echo among three sonars in a bin does not move it
    prof = panoramic_profile(None, (np.array([2.0, 2.1, 5.0]), np.zeros(3)), cfg)
    assert prof[0] == pytest.approx(2.1)
    assert panoramic_profile((np.array([np.inf]), np.zeros(1)), None, cfg)[0] == 5.0
    # a rear sonar 0.3 m behind the centre reading 1.0 m: 1.3 m from the centre
    back = RingConfig(n_bins=4, max_range=5.0, min_filled=1, harmonics=(1,), sonar_origins=((-0.3, 0.0),))
    assert panoramic_profile(None, (np.array([1.0]), np.array([np.pi])), back)[2] == pytest.approx(1.3)


def test_known_answers_circle_and_harmonics():
    phi = ring_bearings(72)
    circle = {"laser": (np.full(72, 3.0), phi)}
    area, mean, var = RingFreeArea()(circle)
    assert area == pytest.approx(0.5 * 72 * 9.0 * math.sin(2 * math.pi / 72))  # inscribed 72-gon
    assert (mean, var) == (pytest.approx(3.0), pytest.approx(0.0))
    # r = 3 + cos(2 phi): h1 = 0, h2 = 1 m; quantiles of 3 + cos over the circle
    sh = RingShape(RingConfig(quantiles=(0.5,), harmonics=(1, 2)))
    q50, h1, h2 = sh({"laser": (3.0 + np.cos(2 * phi), phi)})
    assert (h1, h2) == (pytest.approx(0.0, abs=1e-12), pytest.approx(1.0))
    assert q50 == pytest.approx(3.0, abs=0.05)


def test_names_missing_sensors_and_round_trip():
    fa, sh = RingFreeArea(RING), RingShape(RING)
    assert fa.dim_names == ("ring.free_area.area", "ring.free_area.mean", "ring.free_area.var")
    assert sh.dim_names == tuple(f"ring.shape.{d}" for d in ("q10", "q25", "q50", "q75", "q90", "h1", "h2"))
    space = FeatureSpace([fa, sh])
    assert np.isnan(space.extract({"imu": np.zeros(3)})).all()  # no range sensor: missing, not zero
    laser, sonar = sense(16.0, 10.0, 0.0)
    assert np.isfinite(space.extract({"laser": laser})).all()  # the laser alone still makes a ring
    for ext in (fa, sh):
        back = extractor_from_dict(extractor_to_dict(ext))
        assert type(back) is type(ext) and back.config == ext.config
        raw = {"laser": laser, "sonar": sonar}
        np.testing.assert_array_equal(back(back.read(raw)), ext(ext.read(raw)))
    assert (
        RingFreeArea(RingConfig(memory_source=None)).read({"laser": laser, "ring_memory": "x"})["memory"]
        is None
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_bins": 7}, "n_bins"),
        ({"max_range": 0.0}, "max_range"),
        ({"quantiles": (0.5, 1.2)}, "quantiles"),
        ({"quantiles": (0.501, 0.499)}, "percent names"),
        ({"harmonics": (36,)}, "harmonics"),
        ({"laser_origin": (0.0, math.nan)}, "laser_origin"),
        ({"sonar_source": "laser"}, "distinct keys"),
    ],
)
def test_bad_ring_config_is_refused(kwargs, match):
    with pytest.raises(FeatureError, match=match):
        RingConfig(**kwargs)


def test_bad_scans_are_refused_naming_the_group():
    fa = RingFreeArea(RingConfig(sonar_origins=SONAR_XY))
    with pytest.raises(FeatureError, match=r"ring.free_area \(laser\): negative ranges"):
        fa({"laser": (np.array([-1.0, 1.0]), np.zeros(2))})
    with pytest.raises(FeatureError, match="must be equal-length"):
        fa({"sonar": (np.ones(3), np.zeros(2))})
    with pytest.raises(FeatureError, match="17 sonar readings"):
        RingFreeArea(RingConfig(sonar_origins=SONAR_XY[:5]))({"sonar": (np.ones(17), SONAR_YAW)})
    with pytest.raises(FeatureError, match="want a mapping"):
        fa((np.ones(3), np.zeros(3)))


# -- the local scan memory ------------------------------------------------------------------------------
def test_memory_sees_behind_where_one_tick_has_to_guess():
    """Driving east from the lab into the entrance: the back half of the ring from the memory matches
    the true ranges (a 360 deg ray cast from the centre); one tick's sonars plus interpolation do not."""
    memory = LocalScanMemory(MEMORY)
    xs = np.arange(8.0, 15.0, 0.125)
    for k, x in enumerate(xs):
        laser, sonar = sense(x, 10.0, 0.0)
        got, bearings = memory.update(laser, [k * 0.125, 0.0, 0.0], 0.0)
    truth = cast(xs[-1], 10.0, bearings, rmax=5.0)
    back = np.cos(bearings) < -0.1
    known = back & np.isfinite(got)
    assert known.sum() >= 0.9 * back.sum()
    err_mem = np.abs(got[known] - truth[known])
    assert np.median(err_mem) < 0.05 and np.mean(err_mem < 0.3) > 0.9  # a cell is 0.1 m
    scan = panoramic_profile(laser, sonar, RING)
    err_scan = np.abs(scan[back] - truth[back])
    assert np.median(err_scan) > 0.3  # the interpolated back quadrants are guesses


def test_memory_turning_in_place_keeps_the_walls_and_forgets_what_moved():
    """Turn 180 deg in place in the corridor (heading from the yaw, odometry not moving): the ring
    from the memory turns with the robot. A box seen once and then gone is carved out by later beams."""
    memory = LocalScanMemory(MEMORY)
    for k, x in enumerate(np.arange(20.0, 24.0, 0.125)):  # approach facing east
        laser, _ = sense(x, 10.0, 0.0)
        memory.update(laser, [k * 0.125, 0.0, 0.0], 0.0)
    pose = [k * 0.125, 0.0, 0.0]
    for th in np.linspace(0.0, math.pi, 25):
        laser, _ = sense(x, 10.0, th)
        got, bearings = memory.update(laser, pose, th)
    truth = cast(x, 10.0, bearings + math.pi, rmax=5.0)
    ok = np.isfinite(got)
    assert ok.mean() > 0.9
    assert np.median(np.abs(got[ok] - truth[ok])) < 0.1
    # a person standing 2.2 m ahead for a second, then gone: later beams carve the cells free again
    box = [
        ((x - 2.2, 9.7), (x - 2.2, 10.3)),
        ((x - 2.2, 10.3), (x - 2.6, 10.3)),
        ((x - 2.6, 10.3), (x - 2.6, 9.7)),
    ]
    for _ in range(8):
        laser, _ = sense(x, 10.0, math.pi, SITE + box)
        got, _ = memory.update(laser, pose, math.pi)
    assert got[0] == pytest.approx(2.2, abs=0.1)
    for _ in range(10):
        laser, _ = sense(x, 10.0, math.pi)
        got, _ = memory.update(laser, pose, math.pi)
    assert got[0] == pytest.approx(cast(x, 10.0, np.array([math.pi]), rmax=5.0)[0], abs=0.1)


def test_memory_follows_a_long_drive_in_a_bounded_window():
    memory = LocalScanMemory(MEMORY)
    walls = [((-5, 9), (80, 9)), ((-5, 11), (80, 11))]  # a 85 m corridor: longer than the 20 m window
    for k, x in enumerate(np.arange(0.0, 60.0, 0.25)):
        laser, _ = sense(x, 10.0, 0.0, walls)
        got, bearings = memory.update(laser, [k * 0.25, 0.0, 0.0], 0.0)
    assert memory._grid.shape == (200, 200)
    side = np.abs(np.sin(bearings)) > 0.9
    np.testing.assert_allclose(got[side], 1.0 / np.abs(np.sin(bearings[side])), atol=0.12)


def test_bad_memory_input_and_config_are_refused():
    memory = LocalScanMemory(MEMORY)
    with pytest.raises(FeatureError, match="odometry pose"):
        memory.update(None, [0.0, math.nan, 0.0], 0.0)
    with pytest.raises(FeatureError, match="equal-length"):
        memory.update((np.ones(3), np.zeros(2)), [0.0, 0.0, 0.0], 0.0)
    with pytest.raises(FeatureError, match="window_m"):
        ScanMemoryConfig(window_m=5.0, max_range=5.0)
    with pytest.raises(FeatureError, match="cell_m"):
        ScanMemoryConfig(cell_m=0.0)
    # nothing seen yet: every bearing unknown (NaN), not free
    got, _ = LocalScanMemory(MEMORY).update(None, [0.0, 0.0, 0.0], 0.0)
    assert np.isnan(got).all()
