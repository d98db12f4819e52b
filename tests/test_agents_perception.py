"""Victim perception: colour blobs, pixel rays, ground projection, dedupe; on synthetic images with known
answers and on images rendered in the earthquake scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.agents.perception import (
    CameraGeometry,
    DetectorConfig,
    SightingTracker,
    find_blobs,
    ground_point,
    locate_blobs,
    pixel_ray_body,
    rotation_rpy,
)


def _image(w: int = 160, h: int = 120) -> np.ndarray:
    img = np.full((h, w, 3), (120, 110, 100), dtype=np.uint8)  # grey-brown rubble
    return img


def test_blob_of_victim_colour_found_and_dark_red_rejected() -> None:
    img = _image()
    img[40:50, 100:120] = (255, 77, 0)  # orange clothing, lit
    img[80:100, 10:40] = (140, 25, 25)  # dark red car: saturated but never bright
    img[5:8, 5:8] = (255, 77, 0)  # 9 px speck, above the default min area
    blobs = find_blobs(img)
    assert len(blobs) == 2
    b = blobs[0]
    assert b.area == 200
    assert b.u == pytest.approx(109.5) and b.v == pytest.approx(44.5)
    assert b.v_bottom == 49 and b.u_bottom == pytest.approx(109.5)
    assert find_blobs(img, DetectorConfig(min_area_px=10)) == [b]


def test_hue_bands_wrap_and_bad_input() -> None:
    img = _image()
    img[10:20, 10:20] = (230, 20, 40)  # red with hue ~ 354 deg (OpenCV ~177)
    img[60:70, 60:70] = (40, 200, 40)  # green: no victim
    blobs = find_blobs(img)
    assert len(blobs) == 1 and blobs[0].u == pytest.approx(14.5)
    with pytest.raises(ValueError, match="uint8"):
        find_blobs(img.astype(np.float32))
    with pytest.raises(ValueError, match="hue_bands"):
        DetectorConfig(hue_bands=((20, 10),))


def test_down_camera_rays_and_ground_projection() -> None:
    cam = CameraGeometry(160, 120, math.radians(60.0), "down", (0.0, 0.0, 0.0))
    cx, cy = 79.5, 59.5
    np.testing.assert_allclose(pixel_ray_body(cam, cx, cy), [0.0, 0.0, -1.0], atol=1e-12)
    # image top is the body's forward axis, image right its right side (-y)
    assert pixel_ray_body(cam, cx, 0.0)[0] > 0 and pixel_ray_body(cam, 159.0, cy)[1] < 0
    h = 20.0
    xy, d = ground_point(cam, cx, cy, (10.0, 5.0, 0.7), h, target_z=0.0)
    np.testing.assert_allclose(xy, [10.0, 5.0], atol=1e-9)
    assert d == pytest.approx(0.0, abs=1e-9)
    # right edge of the image at yaw 0: lateral offset h * (W/2 - 0.5) / f to the right
    f = cam.focal_px
    xy, d = ground_point(cam, 159.0, cy, (0.0, 0.0, 0.0), h, target_z=0.0)
    np.testing.assert_allclose(xy, [0.0, -h * (159.0 - cx) / f], atol=1e-9)
    # yaw 90 deg: forward is +y, right is +x
    xy, _ = ground_point(cam, 159.0, cy, (0.0, 0.0, math.pi / 2), h, target_z=0.0)
    np.testing.assert_allclose(xy, [h * (159.0 - cx) / f, 0.0], atol=1e-9)


def test_forward_camera_range_from_the_ground_plane() -> None:
    cam = CameraGeometry(160, 120, math.radians(48.8), "forward", (0.12, 0.0, 0.49))
    f = cam.focal_px
    body_z = 0.11
    eye = body_z + 0.49
    for dist in (3.0, 6.0, 10.0):
        v = 59.5 + f * eye / dist  # row where the ground at that distance is seen
        xy, d = ground_point(cam, 79.5, v, (1.0, 2.0, 0.0), body_z, target_z=0.0)
        assert d == pytest.approx(dist, rel=1e-9)
        np.testing.assert_allclose(xy, [1.0 + 0.12 + dist, 2.0], atol=1e-9)
    assert ground_point(cam, 79.5, 30.0, (0, 0, 0), body_z) is None  # above the horizon
    # panning the camera 90 deg to the left looks along +y
    left = CameraGeometry(160, 120, math.radians(48.8), "forward", (0.0, 0.0, 0.49), pan=math.pi / 2)
    xy, _ = ground_point(left, 79.5, 59.5 + f * eye / 5.0, (0.0, 0.0, 0.0), body_z)
    np.testing.assert_allclose(xy, [0.0, 5.0], atol=1e-9)


def test_projection_round_trip_with_roll_and_pitch() -> None:
    """Project a world point into the down camera of a tilted blimp, then back to the ground."""
    cam = CameraGeometry(160, 120, math.radians(60.0), "down", (0.1, 0.0, -0.085))
    pose, z, roll, pitch = (30.0, 40.0, 0.4), 18.0, 0.05, -0.08
    target = np.array([33.0, 37.5, 0.15])
    R = rotation_rpy(roll, pitch, pose[2])
    eye = np.array([pose[0], pose[1], z]) + R @ np.asarray(cam.offset)
    d_body = R.T @ (target - eye)
    # camera frame (forward, left, up) of the down camera: forward=-z, left=+y, up=+x
    fwd, left, up = -d_body[2], d_body[1], d_body[0]
    f = cam.focal_px
    u, v = 79.5 - f * left / fwd, 59.5 - f * up / fwd
    xy, _ = ground_point(cam, u, v, pose, z, roll, pitch, target_z=0.15)
    np.testing.assert_allclose(xy, target[:2], atol=1e-9)


def test_tracker_merges_and_reports_once() -> None:
    tr = SightingTracker(merge_radius=3.0, min_hits=2)
    assert tr.add(0.0, (10.0, 10.0)) is None
    got = tr.add(1.0, (11.0, 10.0))
    assert got is not None and got.hits == 2
    np.testing.assert_allclose(got.position, [10.5, 10.0])
    assert tr.add(2.0, (10.0, 11.0)) is None  # already reported
    assert tr.add(3.0, (30.0, 10.0)) is None  # a second candidate
    assert len(tr.tracks) == 2 and len(tr.reported()) == 1


# ---------------------------------------------------------------------------------------- rendered


@pytest.fixture(scope="module")
def scene():
    import pybullet as p

    from coopsim.env import parallel_env

    env = parallel_env("earthquake", seed=0)
    env.reset()
    w = env.world

    def look(agent: str, x: float, y: float, z: float, yaw: float, key: str):
        body = w.robots[agent].body_id
        q = p.getQuaternionFromEuler([0.0, 0.0, yaw])
        p.resetBasePositionAndOrientation(body, [x, y, z], q, physicsClientId=w.client)
        p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=w.client)
        for _ in range(9):  # cameras run at 1-2 Hz: step until a fresh frame
            obs, *_, infos = env.step({})
        g = infos[agent]["ground_truth"]
        return obs[agent][key]["image"], g

    yield look
    env.close()


def test_rendered_covered_victim_located_from_the_air(scene) -> None:
    cam = CameraGeometry(160, 120, math.radians(60.0), "down", (0.1, 0.0, -0.085))
    for x, y, yaw in ((30.5, 14.0, 0.0), (25.0, 10.0, 0.7)):  # v_apartments, covered, at (30.5, 14)
        img, g = scene("blimp_0", x, y, 20.0, yaw, "down_camera")
        pose = (g["position"][0], g["position"][1], g["rpy"][2])
        pts = locate_blobs(find_blobs(img), cam, pose, g["position"][2], g["rpy"][0], g["rpy"][1])
        assert len(pts) == 1
        assert np.linalg.norm(pts[0] - [30.5, 14.0]) < 1.0


def test_rendered_victim_located_from_the_ground(scene) -> None:
    cam = CameraGeometry(160, 120, math.radians(48.8), "forward", (0.12, 0.0, 0.49))
    scene("blimp_0", 6.0, 70.0, 12.0, 0.0, "down_camera")  # out of the way
    # v_west_street at (10, 32), v_school_yard at (22, 48): seen from 4-7 m
    for x, y, yaw, truth in ((4.0, 34.0, -0.6, (10.0, 32.0)), (22.0, 42.0, 1.57, (22.0, 48.0))):
        img, g = scene("atrvjr_0", x, y, 0.12, yaw, "camera")
        pose = (g["position"][0], g["position"][1], g["rpy"][2])
        pts = locate_blobs(find_blobs(img), cam, pose, 0.11, g["rpy"][0], g["rpy"][1], max_range_m=12.0)
        assert len(pts) == 1
        assert np.linalg.norm(pts[0] - np.asarray(truth)) < 1.5
    img, _ = scene("atrvjr_0", 56.0, 33.8, 0.12, 0.0, "camera")  # facing the parked red car
    assert find_blobs(img) == []
