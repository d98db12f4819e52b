"""Sensor models on small hand-built PyBullet scenes (no World needed)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from coopsim.world import sensors as S


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def box(cid: int, half, pos, color=(0.8, 0.8, 0.8, 1), mass=0.0, orn=(0, 0, 0, 1)) -> int:
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=color, physicsClientId=cid)
    return p.createMultiBody(mass, col, vis, pos, orn, physicsClientId=cid)


def robot(cid: int, pos=(0, 0, 0.25), yaw=0.0, mass=0.0) -> int:
    """A 0.6 × 0.4 × 0.3 box standing in for a robot base."""
    orn = p.getQuaternionFromEuler((0, 0, yaw))
    return box(cid, (0.3, 0.2, 0.15), pos, (0.3, 0.3, 0.3, 1), mass=mass, orn=orn)


def run(sensor: S.Sensor, cid: int, t: float = 0.0, dt: float = 0.125) -> dict:
    frames = S.FrameCache(cid)
    sensor.step(t, dt, frames)
    return sensor.observation()


def ring_mounts(body: int) -> list[S.Mount]:
    """8 sonars around the box, every 45°, 1 cm outside its faces."""
    out = []
    for k in range(8):
        a = 2 * math.pi * k / 8
        r = 0.36
        out.append(S.Mount(body, -1, (r * math.cos(a), r * math.sin(a), 0.0), (0.0, 0.0, a)))
    return out


# --------------------------------------------------------------------------------------------- laser


def test_laser_reads_wall_distance_within_noise(client):
    body = robot(client)
    box(client, (0.1, 5, 1), (5.1, 0, 1))  # wall face at x = 5.0
    cfg = S.LaserConfig(beams=181, sigma=0.015, max_range=30.0)
    laser = S.Laser(cfg, np.random.default_rng(1), S.Mount(body, -1, (0.3, 0, 0.1)), client)
    r = run(laser, client)["ranges"]
    assert r.shape == (181,) and r.dtype == np.float32
    ang = laser.angles
    centre = np.abs(ang) < math.radians(30)
    expected = 4.7 / np.cos(ang[centre])
    err = r[centre] - expected
    assert np.all(np.abs(err) < 5 * cfg.sigma)
    assert 0.3 * cfg.sigma < np.std(err) < 2 * cfg.sigma  # noise is there, and about σ
    # beams at ±90° run along the wall and hit nothing: max range exactly
    assert r[0] == pytest.approx(30.0) and r[-1] == pytest.approx(30.0)


def test_laser_beam_order_right_to_left(client):
    body = robot(client)
    box(client, (0.5, 0.5, 1), (0.3, 3.0, 1))  # obstacle on the left (+y)
    laser = S.Laser(
        S.LaserConfig(sigma=0.0), np.random.default_rng(0), S.Mount(body, -1, (0.3, 0, 0.1)), client
    )
    r = run(laser, client)["ranges"]
    left = r[laser.angles > math.radians(80)]
    right = r[laser.angles < -math.radians(80)]
    assert np.all(left < 3.0) and np.all(right == pytest.approx(30.0))


# --------------------------------------------------------------------------------------------- sonar


def test_sonar_sees_wall_behind_that_laser_cannot(client):
    body = robot(client)
    box(client, (0.1, 5, 1), (-2.1, 0, 1))  # wall 2 m behind the centre
    laser = S.Laser(
        S.LaserConfig(sigma=0.0), np.random.default_rng(0), S.Mount(body, -1, (0.3, 0, 0.1)), client
    )
    assert np.all(run(laser, client)["ranges"] == pytest.approx(30.0))
    cfg = S.SonarConfig(specular_prob=0.0, crosstalk_prob=0.0, sigma=0.01)
    sonar = S.SonarRing(cfg, np.random.default_rng(0), ring_mounts(body), client)
    r = run(sonar, client)["ranges"]
    assert r.shape == (8,)
    assert r[4] == pytest.approx(2.0 - 0.36, abs=0.05)  # the rear transducer (yaw 180°)
    assert r[0] == pytest.approx(cfg.max_range)  # nothing in front


def test_sonar_specular_loss_at_grazing_incidence(client):
    body = robot(client)
    # a wall 1.5 m ahead, turned 60° from facing the sonar: incidence 60° > 40° → no echo
    orn = p.getQuaternionFromEuler((0, 0, math.radians(60)))
    box(client, (0.05, 4, 1), (1.9, 0, 1), orn=orn)
    cfg = S.SonarConfig(specular_prob=0.0, crosstalk_prob=0.0, sigma=0.0, cone_half_angle_deg=5.0)
    sonar = S.SonarRing(cfg, np.random.default_rng(0), [S.Mount(body, -1, (0.31, 0, 0))], client)
    assert run(sonar, client)["ranges"][0] == pytest.approx(cfg.max_range)
    # the same wall facing the sonar returns an echo
    p.resetBasePositionAndOrientation(
        body, (0, 0, 0.25), p.getQuaternionFromEuler((0, 0, math.radians(60))), physicsClientId=client
    )
    sonar2 = S.SonarRing(cfg, np.random.default_rng(0), [S.Mount(body, -1, (0.31, 0, 0))], client)
    assert run(sonar2, client)["ranges"][0] < 2.0


def test_sonar_crosstalk_reports_neighbour_echo(client):
    body = robot(client)
    box(client, (0.1, 5, 1), (-1.1, 0, 1))  # near wall behind: only the rear sonar sees it
    cfg = S.SonarConfig(specular_prob=0.0, crosstalk_prob=1.0, sigma=0.0, specular_angle_deg=89.0)
    sonar = S.SonarRing(cfg, np.random.default_rng(3), ring_mounts(body), client)
    r = run(sonar, client)["ranges"]
    # rear = index 4; with certain crosstalk its neighbours 3 / 5 may report its echo
    near = r < 1.5
    assert near[4] or near[3] or near[5]
    assert near.sum() >= 2
    assert not near[0]


# -------------------------------------------------------------------------------------------- camera


def test_camera_facing_red_wall_sees_red(client):
    body = robot(client)
    box(client, (0.1, 5, 3), (3.0, 0, 1), color=(1, 0, 0, 1))
    cfg = S.CameraConfig(width=32, height=24, fov_deg=40.0)
    cam = S.Camera(cfg, np.random.default_rng(0), S.Mount(body, -1, (0.3, 0, 0.3)), client)
    img = run(cam, client)["image"]
    assert img.shape == (24, 32, 3) and img.dtype == np.uint8
    mean = img.reshape(-1, 3).mean(axis=0)
    assert mean[0] > 120 and mean[1] < 60 and mean[2] < 60
    # panned 180° the camera looks away: no red
    cam.set_pan_tilt(math.pi, 0.0)
    img2 = run(cam, client, t=10.0)["image"]
    m2 = img2.reshape(-1, 3).mean(axis=0)
    assert not (m2[0] > 120 and m2[1] < 60)


def test_camera_tilt_down_sees_ground_colour(client):
    ground = box(client, (20, 20, 0.05), (0, 0, -0.05), color=(0, 0, 1, 1))
    assert ground >= 0
    body = robot(client, pos=(0, 0, 5.0))
    cfg = S.CameraConfig(width=16, height=12, fov_deg=30.0, tilt_deg=-90.0, pixel_sigma=0.0)
    cam = S.Camera(cfg, np.random.default_rng(0), S.Mount(body, -1, (0, 0, -0.2)), client)
    m = run(cam, client)["image"].reshape(-1, 3).mean(axis=0)
    assert m[2] > 120 and m[0] < 60


def test_camera_rejects_nan_pan(client):
    body = robot(client)
    cam = S.Camera(S.CameraConfig(width=8, height=8), np.random.default_rng(0), S.Mount(body), client)
    with pytest.raises(ValueError):
        cam.set_pan_tilt(float("nan"), 0.0)


# ----------------------------------------------------------------------------------------------- gps


def test_gps_spread_matches_sigma(client):
    body = robot(client, pos=(10, 20, 0.25))
    cfg = S.GpsConfig(sigma=2.0, dropout_prob=0.0, rate_hz=1.0)
    gps = S.Gps(cfg, np.random.default_rng(7), S.Mount(body, -1, (0, 0, 0.3)))
    frames = S.FrameCache(client)
    xs = []
    for k in range(800):
        gps.step(float(k), 1.0, frames)
        o = gps.observation()
        assert o["valid"] == 1 and o["fresh"] == 1
        xs.append(o["position"])
    xs = np.array(xs)
    assert np.allclose(xs[:, :2].mean(axis=0), [10, 20], atol=0.3)
    sd = xs[:, :2].std(axis=0)
    assert np.all(np.abs(sd - 2.0) < 0.2)
    assert abs(xs[:, 2].std() - 4.0) < 0.4  # vertical σ is twice the horizontal one


def test_gps_no_fix_near_building_and_noisier_nearby(client):
    body = robot(client, pos=(0, 0, 0.25))
    building = S.SkyBlocker(center=(0.0, 6.0), height=10.0, size=(10.0, 6.0))  # south face at y = 3
    cfg = S.GpsConfig(sigma=1.0, dropout_prob=0.0, dropout_near_m=5.0)
    gps = S.Gps(cfg, np.random.default_rng(0), S.Mount(body), blockers=[building])
    o = run(gps, client)
    assert o["valid"] == 0 and o["satellites"] < 4 and np.all(o["position"] == 0)
    # 8 m from the face: a fix, with fewer satellites and more noise than in the open
    p.resetBasePositionAndOrientation(body, (0, -5, 0.25), (0, 0, 0, 1), physicsClientId=client)
    frames = S.FrameCache(client)
    ys = []
    for k in range(1, 300):
        gps.step(float(k), 1.0, frames)
        o = gps.observation()
        assert o["valid"] == 1 and 4 <= o["satellites"] < 12
        ys.append(o["position"][1])
    assert np.std(ys) > 1.5
    # an antenna above the roof is not blocked
    assert math.isinf(gps.sky_distance(np.array([0.0, 4.0, 12.0])))


def test_gps_random_dropout_rate(client):
    body = robot(client)
    gps = S.Gps(S.GpsConfig(dropout_prob=0.2), np.random.default_rng(5), S.Mount(body))
    frames = S.FrameCache(client)
    valid = []
    for k in range(1000):
        gps.step(float(k), 1.0, frames)
        valid.append(int(gps.observation()["valid"]))
    assert abs(1 - np.mean(valid) - 0.2) < 0.04


# ------------------------------------------------------------------------------------- compass / imu


def test_compass_is_delayed(client):
    body = robot(client)
    cfg = S.CompassConfig(sigma_deg=0.0, delay_s=0.5, rate_hz=8.0)
    comp = S.Compass(cfg, np.random.default_rng(0), S.Mount(body))
    frames = S.FrameCache(client)
    dt = 0.125
    yaws = []
    for k in range(20):
        yaw = math.radians(10 * k)
        yaws.append(yaw)
        p.resetBasePositionAndOrientation(
            body, (0, 0, 0.25), p.getQuaternionFromEuler((0, 0, yaw)), physicsClientId=client
        )
        frames.invalidate()
        comp.step(k * dt, dt, frames)
        got = float(comp.observation()["yaw"][0])
        want = yaws[max(0, k - 4)]  # 0.5 s = 4 ticks ago
        assert got == pytest.approx(float(S.wrap_angle(want)), abs=1e-5)


def test_imu_pitch_reads_ramp_slope(client):
    slope = math.radians(15)
    ramp = box(client, (5, 3, 0.1), (0, 0, 0), orn=p.getQuaternionFromEuler((0, -slope, 0)))
    p.changeDynamics(ramp, -1, lateralFriction=1.5, physicsClientId=client)
    # a box facing uphill (+x), dropped onto the ramp
    z = 0.1 / math.cos(slope) + 0.16
    body = box(client, (0.3, 0.2, 0.15), (0, 0, z), mass=10.0, orn=p.getQuaternionFromEuler((0, -slope, 0)))
    p.changeDynamics(body, -1, lateralFriction=1.5, physicsClientId=client)
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    cfg = S.ImuConfig(sigma_deg=0.2, gyro_bias_deg_s=0.0)
    imu = S.Imu(cfg, np.random.default_rng(0), S.Mount(body))
    o = run(imu, client)
    roll, pitch, _ = o["rpy"]
    # REP 103: nose up = negative pitch
    assert pitch == pytest.approx(-slope, abs=math.radians(1.0))
    assert abs(roll) < math.radians(1.0)
    assert np.all(np.abs(o["rates"]) < 0.05)


def test_imu_rates_bias_and_yaw_drift(client):
    body = robot(client, mass=0.0)
    cfg = S.ImuConfig(sigma_deg=0.0, gyro_bias_deg_s=1.0, rate_sigma_deg_s=0.0)
    imu = S.Imu(cfg, np.random.default_rng(11), S.Mount(body))
    frames = S.FrameCache(client)
    for k in range(81):
        imu.step(k * 0.125, 0.125, frames)
    o = imu.observation()
    assert np.allclose(o["rates"], imu.bias, atol=1e-6)  # body at rest: rates are the bias
    # yaw drifted by the integrated z bias over 10 s
    assert float(o["rpy"][2]) == pytest.approx(float(S.wrap_angle(imu.bias[2] * 81 * 0.125)), abs=1e-5)


def test_imu_body_rates_in_body_frame(client):
    body = robot(client, mass=1.0)
    p.setGravity(0, 0, 0, physicsClientId=client)
    p.resetBasePositionAndOrientation(
        body, (0, 0, 2), p.getQuaternionFromEuler((math.pi / 2, 0, 0)), physicsClientId=client
    )
    p.resetBaseVelocity(body, (0, 0, 0), (0, 0, 1.0), physicsClientId=client)  # world z spin
    cfg = S.ImuConfig(sigma_deg=0.0, gyro_bias_deg_s=0.0, rate_sigma_deg_s=0.0)
    o = run(S.Imu(cfg, np.random.default_rng(0), S.Mount(body)), client)
    # rolled 90°: world z is body -y
    assert np.allclose(o["rates"], [0, 1.0, 0], atol=1e-4) or np.allclose(o["rates"], [0, -1.0, 0], atol=1e-4)
    R = S.quat_matrix(p.getBasePositionAndOrientation(body, physicsClientId=client)[1])
    assert np.allclose(o["rates"], R.T @ np.array([0, 0, 1.0]), atol=1e-4)


# ------------------------------------------------------------------------------------------ odometry


def wheeled(cid: int) -> tuple[int, list[int], list[int]]:
    """A fixed base with 4 wheel joints (left: 0, 1; right: 2, 3) spinning in the air."""
    wcol = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.1, height=0.05, physicsClientId=cid)
    n = 4
    body = p.createMultiBody(
        0.0,
        p.createCollisionShape(p.GEOM_BOX, halfExtents=(0.3, 0.15, 0.1), physicsClientId=cid),
        -1,
        (0, 0, 1.0),
        linkMasses=[1.0] * n,
        linkCollisionShapeIndices=[wcol] * n,
        linkVisualShapeIndices=[-1] * n,
        linkPositions=[(0.2, 0.25, 0), (-0.2, 0.25, 0), (0.2, -0.25, 0), (-0.2, -0.25, 0)],
        linkOrientations=[p.getQuaternionFromEuler((math.pi / 2, 0, 0))] * n,
        linkInertialFramePositions=[(0, 0, 0)] * n,
        linkInertialFrameOrientations=[(0, 0, 0, 1)] * n,
        linkParentIndices=[0] * n,
        linkJointTypes=[p.JOINT_REVOLUTE] * n,
        linkJointAxis=[(0, 0, -1)] * n,  # wheel axis along +y after the link rotation
        physicsClientId=cid,
    )
    return body, [0, 1], [2, 3]


def spin(cid, body, joints, speeds, steps=60):
    for j, w in zip(joints, speeds, strict=True):
        p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, targetVelocity=w, force=100, physicsClientId=cid)
    for _ in range(steps):
        p.stepSimulation(physicsClientId=cid)


def test_odometry_kinematics_rep103(client):
    body, left, right = wheeled(client)
    cfg = S.OdometryConfig(slip=0.0)
    odo = S.Odometry(cfg, np.random.default_rng(0), client, body, left, right)
    frames = S.FrameCache(client)
    spin(client, body, left + right, [5, 5, 5, 5])
    for k in range(8):  # 1 s straight at V = r·ω = 0.5 m/s
        odo.step(k * 0.125, 0.125, frames)
    o = odo.observation()
    assert o["velocity"][0] == pytest.approx(0.5, abs=1e-3)
    assert o["velocity"][1] == pytest.approx(0.0, abs=1e-3)
    assert o["pose"][0] == pytest.approx(0.5, abs=0.01) and abs(o["pose"][1]) < 1e-3
    # right wheels forward, left backward: counter-clockwise (positive) turn, Ω = r/d·(ωR − ωL)
    spin(client, body, left + right, [-2, -2, 2, 2])
    odo.step(1.0, 0.125, frames)
    o = odo.observation()
    assert o["velocity"][1] == pytest.approx(0.1 / 0.4 * 4, abs=1e-3)
    assert o["velocity"][0] == pytest.approx(0.0, abs=1e-3)
    assert o["wheel_speeds"] == pytest.approx([-2, 2], abs=1e-3)


def test_odometry_slip_noise(client):
    body, left, right = wheeled(client)
    spin(client, body, left + right, [5, 5, 5, 5])
    odo = S.Odometry(S.OdometryConfig(slip=0.1), np.random.default_rng(0), client, body, left, right)
    frames = S.FrameCache(client)
    vs = []
    for k in range(400):
        odo.step(k * 0.125, 0.125, frames)
        vs.append(float(odo.observation()["velocity"][0]))
    # per-wheel relative σ = 0.1, 4 wheels averaged → σ_V ≈ 0.5 · 0.1 / 2
    assert np.mean(vs) == pytest.approx(0.5, abs=0.01)
    assert np.std(vs) == pytest.approx(0.025, rel=0.2)


# ----------------------------------------------------------------------------- barometer / rates


def test_barometer_altitude(client):
    body = robot(client, pos=(0, 0, 12.0))
    baro = S.Barometer(
        S.BarometerConfig(sigma=0.5, drift_sigma=0.0, rate_hz=4.0), np.random.default_rng(2), S.Mount(body)
    )
    frames = S.FrameCache(client)
    alts = []
    for k in range(400):
        baro.step(k * 0.25, 0.25, frames)
        alts.append(float(baro.observation()["altitude"][0]))
    assert np.mean(alts) == pytest.approx(12.0, abs=0.1)
    assert np.std(alts) == pytest.approx(0.5, rel=0.15)


def test_rate_scheduling_fresh_and_stamp(client):
    body = robot(client)
    laser = S.Laser(
        S.LaserConfig(rate_hz=2.0, beams=181),
        np.random.default_rng(0),
        S.Mount(body, -1, (0.3, 0, 0)),
        client,
    )
    frames = S.FrameCache(client)
    fresh, stamps = [], []
    for k in range(16):  # 8 Hz control, 2 s
        laser.step(k * 0.125, 0.125, frames)
        o = laser.observation()
        fresh.append(int(o["fresh"]))
        stamps.append(float(o["stamp"][0]))
    assert fresh == [1, 0, 0, 0] * 4
    assert stamps == [0.0] * 4 + [0.5] * 4 + [1.0] * 4 + [1.5] * 4
    assert laser.n_measurements == 4
    assert laser.space().contains(o)


def test_rate_faster_than_control(client):
    body = robot(client)
    imu = S.Imu(S.ImuConfig(rate_hz=100.0), np.random.default_rng(0), S.Mount(body))
    frames = S.FrameCache(client)
    for k in range(5):
        assert imu.step(k * 0.125, 0.125, frames)


def test_observations_inside_spaces_and_seeded(client):
    body = robot(client)
    box(client, (0.1, 5, 1), (3, 0, 1))

    def suite(seed):
        s = S.SensorSuite()
        s.add(S.Laser(S.LaserConfig(), S.sensor_rng(seed, 0, 0), S.Mount(body, -1, (0.3, 0, 0.1)), client))
        s.add(S.SonarRing(S.SonarConfig(), S.sensor_rng(seed, 0, 1), ring_mounts(body), client))
        s.add(S.Camera(S.CameraConfig(width=16, height=12), S.sensor_rng(seed, 0, 2), S.Mount(body), client))
        s.add(S.Gps(S.GpsConfig(), S.sensor_rng(seed, 0, 3), S.Mount(body)))
        s.add(S.Compass(S.CompassConfig(), S.sensor_rng(seed, 0, 4), S.Mount(body)))
        s.add(S.Imu(S.ImuConfig(), S.sensor_rng(seed, 0, 5), S.Mount(body)))
        s.add(S.Barometer(S.BarometerConfig(), S.sensor_rng(seed, 0, 6), S.Mount(body)))
        return s

    obs = []
    for seed in (4, 4, 5):
        s = suite(seed)
        s.step(0.0, 0.125, S.FrameCache(client))
        o = s.observation()
        assert s.space().contains(o)
        obs.append(o)
    assert np.array_equal(obs[0]["laser"]["ranges"], obs[1]["laser"]["ranges"])
    assert np.array_equal(obs[0]["camera"]["image"], obs[1]["camera"]["image"])
    assert not np.array_equal(obs[0]["laser"]["ranges"], obs[2]["laser"]["ranges"])
    with pytest.raises(ValueError):
        s.add(S.Imu(S.ImuConfig(), S.sensor_rng(0, 0, 9), S.Mount(body)))


def test_config_from_settings_ignores_unknown_and_keeps_defaults():
    cfg = S.LaserConfig.from_settings({"beams": 361, "sigma": 0.02, "unknown": 3})
    assert cfg.beams == 361 and cfg.sigma == 0.02 and cfg.min_range == 0.05
    cam = S.CameraConfig.from_settings(None, width=40)
    assert cam.width == 40 and cam.height == 60


def test_pixel_noise_is_rounded_gaussian_and_clipped():
    rng = np.random.default_rng(3)
    sigma = 2.0
    img = np.full((200, 200, 3), 128, np.uint8)
    noise = S.add_pixel_noise(img, sigma, rng).astype(int) - 128
    assert abs(noise.mean()) < 0.02
    assert noise.std() == pytest.approx(math.sqrt(sigma**2 + 1 / 12), rel=0.02)  # rounding adds 1/12
    for k in range(-3, 4):  # P(k) = Φ((k + ½)/σ) − Φ((k − ½)/σ)
        pk = 0.5 * (
            math.erf((k + 0.5) / (sigma * math.sqrt(2))) - math.erf((k - 0.5) / (sigma * math.sqrt(2)))
        )
        assert np.mean(noise == k) == pytest.approx(pk, abs=0.004)
    edges = S.add_pixel_noise(np.array([[[0, 255, 1]]] * 4000, np.uint8), sigma, rng)
    assert edges.dtype == np.uint8 and edges[..., 0].max() > 0 and edges[..., 1].min() < 255
    same = [S.add_pixel_noise(img[:4], sigma, np.random.default_rng(9)) for _ in range(2)]
    assert np.array_equal(*same)  # seeded


def test_pixel_noise_equals_the_table_formula_bit_for_bit():
    """add_pixel_noise (np.take, in place) = clip(img + table[u]) on the same uniform draws."""
    img = np.random.default_rng(3).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    for sigma in (0.7, 2.0, 9.0):
        got = S.add_pixel_noise(img, sigma, np.random.default_rng(5))
        u = np.random.default_rng(5).integers(0, 65536, size=img.shape, dtype=np.uint16)
        ref = np.clip(img.astype(np.int16) + S._rounded_normal_table(sigma)[u], 0, 255).astype(np.uint8)
        assert got.dtype == np.uint8 and np.array_equal(got, ref)
