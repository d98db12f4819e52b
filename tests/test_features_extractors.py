"""Extractors on inputs with known answers (issue 5 part B)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from coopsim.features import (
    AngleConfig,
    AngleFeature,
    FeatureError,
    FeatureSpace,
    FreeArea,
    FreeAreaConfig,
    GPSPosition,
    HS2DConfig,
    HSRegions,
    HueHistogram,
    SaturationHistogram,
    ScalarFeature,
    VerticalEdges,
    VerticalEdgesConfig,
    heading_extractor,
    inertial_extractors,
)


def rect_scan(x0: float, y0: float, half_x: float, half_y: float, angles: np.ndarray) -> np.ndarray:
    """Ranges from (x0, y0), facing +x, to the walls of the rectangle |x| <= half_x, |y| <= half_y."""
    dx, dy = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(dx > 0, (half_x - x0) / dx, np.where(dx < 0, (-half_x - x0) / dx, np.inf))
        ty = np.where(dy > 0, (half_y - y0) / dy, np.where(dy < 0, (-half_y - y0) / dy, np.inf))
    return np.minimum(tx, ty)


def hsv_image(hue_deg: float | np.ndarray, sat: float = 1.0, val: float = 1.0, shape=(40, 50)) -> np.ndarray:
    hsv = np.zeros((*shape, 3), np.float32)
    hsv[..., 0] = hue_deg
    hsv[..., 1] = sat
    hsv[..., 2] = val
    return (cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255 + 0.5).astype(np.uint8)


def hue_means_deg(v: np.ndarray, k: int = 3) -> np.ndarray:
    sc = v[k : 3 * k].reshape(k, 2)
    return np.rad2deg(np.arctan2(sc[:, 0], sc[:, 1])) % 360.0


def circ_diff(a, b):
    return np.abs((np.asarray(a) - b + 180.0) % 360.0 - 180.0)


# -- free area (6.1) ----------------------------------------------------------------------------------
def test_free_area_of_known_room_front_half():
    fa = FreeArea()
    angles = np.deg2rad(np.linspace(-90, 90, 181))  # SICK LMS-200, 1 deg steps
    r = rect_scan(0.0, 0.0, 2.0, 3.0, angles)  # 4 m x 6 m room, robot at centre facing +x
    area, mean, var = fa((r, angles))
    assert area == pytest.approx(12.0, rel=2e-3)  # front half of the room
    assert mean == pytest.approx(r.mean())
    assert var == pytest.approx(r.var())


def test_free_area_full_ring_is_room_area_off_centre():
    angles = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    r = rect_scan(0.5, -1.0, 2.0, 3.0, angles)
    area = FreeArea(prefix="sonar")({"ranges": r, "angles": angles})[0]
    assert area == pytest.approx(24.0, rel=2e-3)


def test_free_area_bigger_room_bigger_area_and_names():
    angles = np.deg2rad(np.linspace(-90, 90, 181))
    small = FreeArea()((rect_scan(0, 0, 2, 3, angles), angles))
    big = FreeArea()((rect_scan(0, 0, 4, 6, angles), angles))
    assert big[0] > 3.5 * small[0] and big[1] > small[1]
    assert FreeArea().dim_names == ("laser.free_area.area", "laser.free_area.mean", "laser.free_area.var")
    assert FreeArea(prefix="sonar").name == "sonar.free_area"


def test_free_area_inf_is_max_range_nan_beams_dropped():
    angles = np.deg2rad(np.linspace(-90, 90, 181))
    r = np.full(181, np.inf)
    out = FreeArea(FreeAreaConfig(max_range=5.0))((r, angles))
    assert out[0] == pytest.approx(0.5 * np.pi * 25.0, rel=1e-3)  # half disc of radius max_range
    assert out[1] == pytest.approx(5.0) and out[2] == pytest.approx(0.0)
    r2 = np.full(181, 2.0)
    r2[::10] = np.nan
    out2 = FreeArea()((r2, angles))
    assert out2[1] == pytest.approx(2.0)
    assert np.all(np.isnan(FreeArea()((np.full(181, np.nan), angles))))


@pytest.mark.parametrize(
    "raw",
    [
        (np.ones(5), np.ones(4)),
        (np.ones((2, 3)), np.ones((2, 3))),
        (np.array([]), np.array([])),
        (np.array([1.0, -1.0]), np.array([0.0, 0.1])),
        "not a scan",
    ],
)
def test_free_area_bad_input_raises(raw):
    with pytest.raises(FeatureError, match="laser.free_area"):  # a CoopsimError naming the group
        FreeArea()(raw)


def test_none_gives_nan_for_every_extractor():
    exts = (
        FreeArea(),
        VerticalEdges(),
        HueHistogram(),
        SaturationHistogram(),
        HSRegions(),
        GPSPosition(),
        *inertial_extractors(),
        heading_extractor(),
        ScalarFeature("baro", "altitude"),
    )
    for ext in exts:
        out = ext(None)
        assert out.shape == (len(ext.dim_names),) and np.all(np.isnan(out)), ext.name


# -- vertical edges (5.18) ----------------------------------------------------------------------------
def test_vertical_bar_gives_edges_at_its_columns():
    img = np.zeros((60, 80, 3), np.uint8)
    img[:, 30:40] = 255
    ext = VerticalEdges(VerticalEdgesConfig(k_edges=4, pad="nan"))
    v = dict(zip(ext.dim_names, ext(img), strict=True))
    assert v["cam.edges.count"] == 2
    assert v["cam.edges.x1"] * 79 == pytest.approx(29.5, abs=1.0)
    assert v["cam.edges.x2"] * 79 == pytest.approx(39.5, abs=1.0)
    assert v["cam.edges.s1"] > 0.8 and v["cam.edges.s2"] > 0.8  # spans the image height
    assert abs(v["cam.edges.tilt1"]) < np.deg2rad(1.0)
    assert np.isnan(v["cam.edges.x3"]) and np.isnan(v["cam.edges.s4"])  # padding rule "nan"


def test_step_edge_is_one_edge_that_moves_with_its_column():
    for col in (10, 50, 70):
        img = np.full((60, 80, 3), 20, np.uint8)
        img[:, col:] = 230
        v = VerticalEdges(VerticalEdgesConfig(k_edges=2))(img)
        assert v[0] == 1 and v[1] * 79 == pytest.approx(col - 0.5, abs=1.0)


def test_horizontal_and_diagonal_lines_are_not_vertical_edges():
    img = np.zeros((60, 80, 3), np.uint8)
    img[28:34, :] = 255
    cv2.line(img, (0, 0), (79, 59), (255, 255, 255), 3)
    assert VerticalEdges()(img)[0] == 0


def test_strongest_edges_kept_and_gap_representation_and_value_padding():
    img = np.zeros((60, 80, 3), np.uint8)
    img[:, 10:20] = 255  # full-height bar: 2 strong edges
    img[40:, 50:60] = 255  # short bar: weaker edges (1/3 of the height)
    v = VerticalEdges(VerticalEdgesConfig(k_edges=2))(img)
    assert v[0] == 2 and v[1] * 79 < 25 and v[2] * 79 < 25
    g = VerticalEdges(VerticalEdgesConfig(k_edges=3, representation="gaps", pad="value", min_votes_frac=0.9))
    out = dict(zip(g.dim_names, g(img), strict=True))
    assert out["cam.edges.count"] == 2
    assert out["cam.edges.d1"] * 79 == pytest.approx(10.0, abs=1.5)
    assert out["cam.edges.d2"] == 0.0 and out["cam.edges.s3"] == 0.0  # padding rule "value"
    assert not any(np.isnan(list(out.values())))


def test_image_inputs_validated():
    ext = VerticalEdges()
    for bad in (
        np.zeros((10, 10)),
        np.zeros((0, 10, 3)),
        np.full((8, 8, 3), np.nan),
        np.full((8, 8, 3), 2.0),
        np.zeros((8, 8, 2)),
    ):
        with pytest.raises(FeatureError, match="cam.edges"):
            ext(bad)
    # float [0,1] and uint8 give the same answer
    img = np.zeros((60, 80, 3), np.uint8)
    img[:, 30:40] = 255
    np.testing.assert_allclose(ext(img), ext(img.astype(np.float32) / 255), equal_nan=True)


# -- hue / saturation (5.19) --------------------------------------------------------------------------
@pytest.mark.parametrize("hue", [0.0, 2.0, 120.0, 240.0, 358.0])
def test_single_hue_image_gives_that_hue(hue):
    v = HueHistogram()(hsv_image(hue))
    assert circ_diff(hue_means_deg(v)[0], hue) < 0.5
    np.testing.assert_allclose(v[:3], [1.0, 0.0, 0.0])  # one mode; the other components are empty
    assert np.all(np.isnan(v[5:9])) and np.all(np.isnan(v[10:]))  # empty components: no mean/var
    assert v[9] < np.deg2rad(5.0) ** 2  # narrow


def test_red_across_the_wrap_is_one_mode_near_zero():
    hues = np.zeros((40, 50), np.float32)
    hues[:, :25] = 354.0
    hues[:, 25:] = 6.0
    v = HueHistogram()(hsv_image(hues))
    means = hue_means_deg(v)
    live = v[:3] > 0
    assert live.sum() >= 1 and np.all(circ_diff(means[live], 0.0) < 8.0)  # none near 180 (linear average)
    c = v[:3][live]
    sc = v[3:9].reshape(3, 2)[live]
    circ_mean = np.rad2deg(np.arctan2((c * sc[:, 0]).sum(), (c * sc[:, 1]).sum()))
    assert circ_diff(circ_mean, 0.0) < 1.0
    assert HueHistogram(prefix="down_cam").dim_names[3] == "down_cam.hue.mu1.sin"


def test_two_hues_two_components_with_their_weights():
    hues = np.full((40, 50), 60.0, np.float32)
    hues[:, :35] = 200.0  # 70 % blue-ish, 30 % yellow
    v = HueHistogram()(hsv_image(hues))
    means = hue_means_deg(v)
    assert circ_diff(means[0], 200.0) < 1.0 and v[0] == pytest.approx(0.7, abs=0.01)
    assert circ_diff(means[1], 60.0) < 1.0 and v[1] == pytest.approx(0.3, abs=0.01)
    assert v[2] == 0.0


def test_grey_image_has_no_hue_but_has_saturation():
    grey = np.full((30, 30, 3), 128, np.uint8)
    assert np.all(np.isnan(HueHistogram()(grey)))
    s = SaturationHistogram()(grey)
    assert s[0] == 1.0 and abs(s[3]) < 0.02  # one mode at saturation 0


def test_saturation_means_match_two_levels():
    img = np.concatenate(
        [hsv_image(100.0, sat=0.2, shape=(30, 40)), hsv_image(100.0, sat=0.8, shape=(10, 40))]
    )
    s = SaturationHistogram()(img)
    assert s[0] == pytest.approx(0.75, abs=0.01) and s[3] == pytest.approx(0.2, abs=0.01)
    assert s[1] == pytest.approx(0.25, abs=0.01) and s[4] == pytest.approx(0.8, abs=0.01)
    assert s[2] == 0.0 and np.isnan(s[5])  # only two modes: the third component is empty


# -- 2-D H-S regions (5.20) ---------------------------------------------------------------------------
def test_hs_regions_boxes_of_known_colour_patches():
    img = hsv_image(0.0, sat=0.0, val=0.02, shape=(60, 80))  # dark background (left out)
    img[10:30, 5:25] = hsv_image(120.0, shape=(20, 20))  # green 20x20 box
    img[40:50, 20:80] = hsv_image(240.0, shape=(10, 60))  # blue 10x60 box (more pixels)
    ext = HSRegions(HS2DConfig(k_2dhist=3))
    v = dict(zip(ext.dim_names, ext(img), strict=True))
    assert v["cam.hs2d.b1.width"] == pytest.approx(60 / 80)
    assert v["cam.hs2d.b1.height"] == pytest.approx(10 / 60)
    assert v["cam.hs2d.b1.pixels"] == pytest.approx(600 / 4800)
    hue1 = np.rad2deg(np.arctan2(v["cam.hs2d.b1.hue.sin"], v["cam.hs2d.b1.hue.cos"])) % 360
    assert circ_diff(hue1, 240.0) <= 10.0
    assert v["cam.hs2d.b2.width"] == pytest.approx(20 / 80)
    assert v["cam.hs2d.b2.height"] == pytest.approx(20 / 60)
    assert np.all(np.isnan([v[f"cam.hs2d.b3.{d}"] for d in ("width", "pixels", "sat")]))


# -- angles, GPS ----------------------------------------------------------------------------------------
def test_inertial_angles_as_sin_cos_and_wrap():
    roll, pitch, yaw = inertial_extractors()
    assert pitch.dim_names == ("imu.pitch.sin", "imu.pitch.cos")
    reading = np.array([0.1, -0.3, np.pi - 0.01])
    np.testing.assert_allclose(pitch(reading), [np.sin(-0.3), np.cos(-0.3)])
    # +179 deg and -181 deg are the same heading (the thesis's 6.2 wrap problem)
    a = yaw(np.array([0, 0, np.deg2rad(179.0)]))
    b = yaw(np.array([0, 0, np.deg2rad(-181.0)]))
    np.testing.assert_allclose(a, b, atol=1e-12)
    h = heading_extractor(degrees=True)
    np.testing.assert_allclose(h(90.0), [1.0, 0.0], atol=1e-12)
    assert np.all(np.isnan(h(np.nan)))
    with pytest.raises(ValueError):
        h(np.inf)
    with pytest.raises(ValueError):
        yaw(np.array([0.0, 1.0]))  # too short for index 2
    with pytest.raises(ValueError):
        AngleFeature("heading", AngleConfig())(np.array([1.0, 2.0]))


def test_gps_position_and_dropout():
    g = GPSPosition()
    assert g.dim_names == ("gps.x", "gps.y")
    np.testing.assert_allclose(g(np.array([3.0, -4.0, 1.0])), [3.0, -4.0])
    assert np.all(np.isnan(g(np.array([np.nan, np.nan]))))
    with pytest.raises(ValueError):
        g(np.array([1.0]))
    with pytest.raises(ValueError):
        g(np.array([np.inf, 0.0]))


# -- feature space ----------------------------------------------------------------------------------------
def test_feature_space_missing_groups_are_nan_not_zero():
    space = FeatureSpace(
        [
            FreeArea(),
            FreeArea(prefix="sonar"),
            HueHistogram(),
            HueHistogram(prefix="down_cam"),
            GPSPosition(),
            *inertial_extractors(),
        ]
    )
    assert len(space.names) == len(set(space.names)) == 3 + 3 + 12 + 12 + 2 + 6
    angles = np.deg2rad(np.linspace(-90, 90, 181))
    raw = {
        "laser": (rect_scan(0, 0, 2, 3, angles), angles),
        "gps": np.array([1.0, 2.0]),
        "imu": np.array([0.0, 0.1, 0.2]),
    }
    v = space.extract(raw)  # a ground robot: no downward camera, no camera image this tick
    parts = space.split(v)
    assert np.all(np.isnan(parts["down_cam.hue"])) and np.all(np.isnan(parts["cam.hue"]))
    assert np.all(np.isfinite(parts["laser.free_area"])) and np.all(np.isfinite(parts["imu.pitch"]))
    assert v[space.index("gps.y")] == 2.0
    v2 = space.assemble({"gps": np.array([1.0, 2.0])})
    assert np.isfinite(v2).sum() == 2
    with pytest.raises(ValueError):
        space.assemble({"gps": np.array([1.0, 2.0, 3.0])})
    with pytest.raises(KeyError):
        space.assemble({"nope": np.array([1.0])})
    with pytest.raises(ValueError):
        FeatureSpace([GPSPosition(), GPSPosition()])
    sub = space.subspace(["gps", "imu.yaw"])
    assert sub.names == ("gps.x", "gps.y", "imu.yaw.sin", "imu.yaw.cos")
    assert FreeArea().with_prefix("sonar").name == "sonar.free_area"
