"""Physics acceptance of issue 3 (robots): ATRV-Jr limits and (B.4) kinematics, ramps and friction, blimp
altitude hold and drift in wind, independence of worlds, determinism."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pybullet as p
import pytest

from coopsim.scenario import from_dict, load, to_dict
from coopsim.world import ATRV_JR, BLIMP, World


def flat(robots: list[dict[str, Any]], **extra: Any) -> Any:
    data = {
        "name": "flat",
        "site": {"size": [60.0, 60.0], "ground_friction": 0.8},
        "robots": robots,
        "mission": {"time_limit_s": 100.0},
    }
    data.update(extra)
    return from_dict(data)


ATRV_AT_CENTRE = [{"kind": "atrv_jr", "start": {"x": 30.0, "y": 30.0, "yaw_deg": 30.0}}]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _drive(w: World, cmd: tuple[float, float], seconds: float) -> tuple[float, float]:
    """Drive for `seconds`; returns the mean forward speed and yaw rate over the second half."""
    n = int(round(seconds / w.dt_control))
    vs, yaw, turn, prev = [], None, 0.0, None
    for k in range(n):
        w.step({"atrvjr_0": np.array(cmd)})
        g = w.ground_truth("atrvjr_0")
        if k >= n // 2:
            vs.append(g["body_velocity"][0])
            if prev is not None:
                turn += _wrap(g["rpy"][2] - prev)
            prev = g["rpy"][2]
            yaw = yaw or w.time
    return float(np.mean(vs)), turn / (w.time - yaw)


@pytest.fixture(scope="module")
def atrv_world() -> World:
    w = World(flat(ATRV_AT_CENTRE), seed=0)
    yield w
    w.close()


def test_atrv_top_speed_and_turn_rate(atrv_world: World) -> None:
    w = atrv_world
    v, om = _drive(w, (1.0, 0.0), 3.0)
    assert v == pytest.approx(ATRV_JR.v_max, rel=0.05)
    assert abs(om) < 0.05
    v, _ = _drive(w, (3.0, 0.0), 2.0)  # clipped: no faster than full command
    assert v == pytest.approx(ATRV_JR.v_max, rel=0.05)
    v, _ = _drive(w, (-1.0, 0.0), 3.0)
    assert v == pytest.approx(-ATRV_JR.v_max, rel=0.05)
    for sign in (1.0, -1.0):
        v, om = _drive(w, (0.0, sign * 2.0), 3.0)
        assert abs(v) < 0.05
        assert om == pytest.approx(sign * ATRV_JR.omega_max, rel=0.10)  # ≈ 120 deg/s, counter-clockwise +
        assert abs(om) <= ATRV_JR.omega_max * 1.05


@pytest.mark.parametrize("cmd", [(0.5, 0.3), (0.8, -0.2), (0.3, 0.6)])
def test_atrv_follows_unicycle_kinematics(atrv_world: World, cmd: tuple[float, float]) -> None:
    """Integrate (B.4) with the commanded V, Ω from the true start pose; compare with the true pose."""
    w = atrv_world
    w.step({"atrvjr_0": np.array(cmd)})  # get up to speed
    w.step({"atrvjr_0": np.array(cmd)})
    g = w.ground_truth("atrvjr_0")
    x, y = g["position"][:2]
    th = g["rpy"][2]
    v, om = cmd[0] * ATRV_JR.v_max, cmd[1] * ATRV_JR.omega_max
    seconds = 4.0
    true_turn, prev, path = 0.0, th, 0.0
    for _ in range(int(seconds / w.dt_control)):
        w.step({"atrvjr_0": np.array(cmd)})
        for _ in range(10):  # fine integration of (B.4)
            dt = w.dt_control / 10
            x += v * math.cos(th) * dt
            y += v * math.sin(th) * dt
            th += om * dt
            path += abs(v) * dt
        g = w.ground_truth("atrvjr_0")
        true_turn += _wrap(g["rpy"][2] - prev)
        prev = g["rpy"][2]
    err = np.hypot(g["position"][0] - x, g["position"][1] - y)
    assert err < 0.10 * path
    assert true_turn == pytest.approx(om * seconds, rel=0.10)


def test_atrv_climbs_garden_ramps() -> None:
    """garden_ramp: up the long 5° ramp onto the 4 m platform, down the 16° ramp, onto the sand."""
    w = World(load("garden_ramp"), seed=0)
    try:
        pitches = []
        while w.time < 110.0:
            w.step({"atrvjr_0": np.array([1.0, 0.0])})
            g = w.ground_truth("atrvjr_0")
            pitches.append(math.degrees(g["rpy"][1]))
            if 30 < g["position"][0] < 40:
                assert g["position"][2] == pytest.approx(
                    w.scenery.ground_height(*g["position"][:2]) + 0.1, abs=0.03
                )
            if 60 < g["position"][0] < 85:
                assert g["position"][2] == pytest.approx(4.0 + 0.01 + 0.1, abs=0.03)  # on the platform
        assert g["position"][0] > 105  # reached the sand
        assert g["position"][2] < 0.2
        assert min(pitches) == pytest.approx(-5.0, abs=0.5)  # nose up climbing (REP 103: pitch < 0)
        assert max(pitches) == pytest.approx(16.0, abs=1.0)  # nose down on the steep ramp
        assert w.contacts("atrvjr_0") == 0
    finally:
        w.close()


def _ramp_scenario(friction: float, slope: float) -> Any:
    terrain = [
        {
            "name": "ramp",
            "polygon": [[12.0, 20.0], [30.0, 20.0], [30.0, 40.0], [12.0, 40.0]],
            "friction": friction,
            "slope_deg": slope,
            "height": 3.0,
        },
        {
            "name": "apron",
            "polygon": [[2.0, 20.0], [12.0, 20.0], [12.0, 40.0], [2.0, 40.0]],
            "friction": friction,
        },
    ]
    return flat([{"kind": "atrv_jr", "start": {"x": 6.0, "y": 30.0}}], terrain=terrain)


@pytest.mark.parametrize(("friction", "climbs"), [(0.9, True), (0.35, False)])
def test_terrain_friction_decides_a_steep_climb(friction: float, climbs: bool) -> None:
    """A 25° ramp (tan = 0.47): climbable on concrete-like friction, the wheels slip on sand-like friction."""
    w = World(_ramp_scenario(friction, 25.0), seed=0)
    try:
        for _ in range(int(16 / w.dt_control)):
            w.step({"atrvjr_0": np.array([1.0, 0.0])})
        z = w.ground_truth("atrvjr_0")["position"][2]
        assert (z > 2.5) == climbs, z
    finally:
        w.close()


def test_debris_blocks_the_ground_robot() -> None:
    debris = [{"name": "wall", "center": [36.0, 30.0], "size": [1.0, 10.0], "height": 1.0}]
    w = World(flat([{"kind": "atrv_jr", "start": {"x": 30.0, "y": 30.0}}], debris=debris), seed=0)
    try:
        touched = 0
        for _ in range(int(10 / w.dt_control)):
            w.step({"atrvjr_0": np.array([1.0, 0.0])})
            touched += w.contacts("atrvjr_0") > 0
        x = w.ground_truth("atrvjr_0")["position"][0]
        assert x < 35.5 - 0.3  # stopped in front of the block (front of chassis ~0.3 m ahead)
        assert touched > 10
    finally:
        w.close()


# ---------------------------------------------------------------------------------------------- blimp


def _blimp_scenario(**wind: Any) -> Any:
    sc = to_dict(load("earthquake"))
    sc["robots"] = [r for r in sc["robots"] if r["kind"] == "blimp"]
    if wind:
        sc["site"]["wind"] = wind
    return from_dict(sc)


def _fly(
    w: World, seconds: float, z_ref: float | None, cmd_xy: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    out = []
    for _ in range(int(seconds / w.dt_control)):
        g = w.ground_truth("blimp_0")
        if z_ref is None:
            u = 0.0
        else:  # PD on true altitude with a small feed-forward for the heaviness
            u = float(np.clip(0.8 * (z_ref - g["position"][2]) - 1.5 * g["linear_velocity"][2] + 0.18, -1, 1))
        w.step({"blimp_0": np.array([cmd_xy[0], cmd_xy[1], u])})
        out.append(w.ground_truth("blimp_0")["pose"])
    return np.array(out)


def test_blimp_holds_altitude_in_wind_and_drifts_without_control() -> None:
    sc = _blimp_scenario()  # earthquake wind: mean (0.5, 0.2) m/s, gusts 0.3 m/s
    z0 = sc.robots[0].start.z
    w = World(sc, seed=4)
    try:
        held = _fly(w, 60.0, z0, (0.4, 0.1))
        assert np.all(np.abs(held[16:, 2] - z0) < 0.5)
        assert np.all(np.abs(held[:, 3:5]) < math.radians(10))  # roll/pitch stay small (righting moment)
    finally:
        w.close()
    w = World(sc, seed=4)
    try:
        free = _fly(w, 60.0, None)
        assert free[-1, 2] < z0 - 2.0  # slightly heavy: sinks
        drift = free[-1, :2] - free[0, :2]
        assert drift @ np.array([0.5, 0.2]) / np.hypot(0.5, 0.2) > 5.0  # carried downwind
    finally:
        w.close()


def test_blimp_speed_and_yaw_direction() -> None:
    w = World(_blimp_scenario(mean=[0.0, 0.0], gust_sigma=0.0), seed=0)
    try:
        _fly(w, 25.0, 12.0, (1.0, 0.0))
        g = w.ground_truth("blimp_0")
        assert 1.0 < g["body_velocity"][0] < 3.0
        _fly(w, 10.0, 12.0, (0.0, 1.0))
        g = w.ground_truth("blimp_0")
        assert g["body_angular_velocity"][2] > 0.1  # +yaw command turns counter-clockwise
    finally:
        w.close()


def _quat_matrix(q) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)


def test_blimp_aero_wrench_matches_the_model() -> None:
    """BlimpAero.apply (plain floats, merged body) against the documented model written with numpy:
    drag on the envelope centre's airspeed, rotational drag, thrust moments about the envelope centre,
    buoyancy up at the envelope centre."""
    w = World(_blimp_scenario(), seed=0)
    try:
        r = w.robots["blimp_0"]
        aero, spec, cid = r.aero, BLIMP, w.client
        q = p.getQuaternionFromEuler([0.2, -0.1, 1.0])
        p.resetBasePositionAndOrientation(r.body_id, [10.0, 20.0, 12.0], q, physicsClientId=cid)
        v, om = np.array([0.8, -0.3, 0.2]), np.array([0.05, -0.1, 0.3])
        p.resetBaseVelocity(r.body_id, v.tolist(), om.tolist(), physicsClientId=cid)
        aero.set_action(np.array([0.5, -0.4, 0.3]))
        wind = (0.5, 0.2, 0.0)
        aero.apply(wind)
        R = _quat_matrix(q)
        c = R @ -np.asarray(p.getDynamicsInfo(r.body_id, -1, physicsClientId=cid)[3])  # COM → centre
        u = R.T @ (v + np.cross(om, c) - np.asarray(wind))
        wb = R.T @ om
        tl, tr, tv = aero.thrust
        assert (tl, tr, tv) == pytest.approx(
            (0.9 * spec.side_thrust_max, 0.1 * spec.side_thrust_max, 0.3 * spec.vertical_thrust_max)
        )
        f_thr = {"thruster_left": [tl, 0, 0], "thruster_right": [tr, 0, 0], "thruster_vertical": [0, 0, tv]}
        m_thr = sum(np.cross(aero.r_thr[k], f) for k, f in f_thr.items())
        f_body = np.sum(list(f_thr.values()), axis=0) - spec.drag_k() * np.abs(u) * u
        m_body = m_thr - np.asarray(spec.rot_drag) * np.abs(wb) * wb - spec.rot_damping * wb
        assert np.allclose(aero.last_force, R @ f_body + [0, 0, spec.buoyancy], atol=1e-9)
        assert np.allclose(aero.last_torque, R @ m_body, atol=1e-9)
        assert c[2] > 0.3  # the envelope centre (centre of buoyancy) is well above the centre of mass
    finally:
        w.close()


def test_blimp_rights_itself() -> None:
    """Tilted 25° and released in still air, buoyancy above the centre of mass brings it back upright."""
    w = World(_blimp_scenario(mean=[0.0, 0.0], gust_sigma=0.0), seed=0)
    try:
        r = w.robots["blimp_0"]
        pos, _ = p.getBasePositionAndOrientation(r.body_id, physicsClientId=w.client)
        q = p.getQuaternionFromEuler([math.radians(25), math.radians(-15), 0.0])
        p.resetBasePositionAndOrientation(r.body_id, pos, q, physicsClientId=w.client)
        tilt = []
        for _ in range(int(20 / w.dt_control)):
            w.step({"blimp_0": np.array([0.0, 0.0, 0.18])})
            rpy = w.ground_truth("blimp_0")["rpy"]
            tilt.append(math.degrees(math.hypot(rpy[0], rpy[1])))
        assert max(tilt[:4]) > 15 and max(tilt[-16:]) < 3.0, (tilt[:4], tilt[-16:])
    finally:
        w.close()


# ------------------------------------------------------------------------------------ worlds and seeds


def _both(w: World, k: int) -> dict[str, np.ndarray]:
    return {"atrvjr_0": np.array([0.6, 0.4 * math.sin(0.1 * k)]), "blimp_0": np.array([0.5, 0.2, 0.1])}


def test_two_worlds_do_not_interfere_and_runs_are_deterministic() -> None:
    sc = load("earthquake")
    a, b, c = World(sc, seed=7), World(sc, seed=7), World(sc, seed=8)
    try:
        assert len({a.client, b.client, c.client}) == 3
        still = b.ground_truth("atrvjr_0")["pose"]
        for k in range(40):
            a.step(_both(a, k))
            c.step(_both(c, k))
        assert np.allclose(b.ground_truth("atrvjr_0")["pose"], still, atol=1e-6)  # b never stepped
        for k in range(40):
            b.step(_both(b, k))
        for name in a.robots:
            assert np.array_equal(a.ground_truth(name)["pose"], b.ground_truth(name)["pose"])
        # another seed: other gusts, so the blimp ends elsewhere; the ground robot is seed-independent
        assert not np.allclose(a.ground_truth("blimp_0")["pose"], c.ground_truth("blimp_0")["pose"])
    finally:
        for w in (a, b, c):
            w.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.step({})


def test_solver_iterations_setting() -> None:
    """The world runs SOLVER_ITERATIONS constraint-solver iterations per step (docs/world.md, "Physics
    settings"), or the ``solver_iterations`` it is given; the fixed step follows physics_hz."""
    from coopsim.world.world import SOLVER_ITERATIONS

    sc = flat(ATRV_AT_CENTRE)
    with World(sc, seed=0) as w, World(sc, seed=0, solver_iterations=50, physics_hz=120.0) as v:
        got = p.getPhysicsEngineParameters(physicsClientId=w.client)
        assert got["numSolverIterations"] == SOLVER_ITERATIONS == 10
        assert got["fixedTimeStep"] == pytest.approx(1 / 240) and w.n_substeps == 30
        got = p.getPhysicsEngineParameters(physicsClientId=v.client)
        assert got["numSolverIterations"] == 50 and v.n_substeps == 15
