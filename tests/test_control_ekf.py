"""Pose EKF (B.12)-(B.17), delayed compass, RTS smoother, and the blimp's altitude filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coopsim.control.ekf import AltitudeFilter, AltitudeFilterConfig, PoseEKF, PoseEKFConfig
from coopsim.control.geometry import wrap_angle

DT = 0.125  # the thesis's control period


@given(st.floats(-50.0, 50.0))
def test_wrap_angle_range_and_identity(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_angle_edges() -> None:
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    np.testing.assert_allclose(wrap_angle(np.array([0.1, 2 * math.pi + 0.1])), [0.1, 0.1])


def test_wrap_angle_float_path_is_the_array_path_bit_for_bit() -> None:
    """A float (Python or NumPy) takes the plain-float path: the same value as the 1-element array
    path, bit for bit (the mission's trajectories depend on it), edges around every multiple of π."""
    rng = np.random.default_rng(3)
    edges = [k * math.pi + d for k in range(-40, 41) for d in (0.0, 1e-15, -1e-15)]
    edges += [float(np.nextafter(k * math.pi, s)) for k in range(-40, 41) for s in (-np.inf, np.inf)]
    vals = np.concatenate(
        [rng.normal(0, 4, 20000), rng.normal(0, 1e4, 5000), rng.uniform(-7, 7, 20000), edges, [0.0, -0.0]]
    )
    arr = np.asarray(wrap_angle(vals[:, None])).reshape(-1)  # (n, 1): the array path
    for v, want in zip(vals.tolist(), arr.tolist(), strict=True):
        for x in (v, np.float64(v)):
            got = wrap_angle(x)
            assert type(got) is float
            assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want), (x, got, want)
    assert math.isnan(wrap_angle(math.nan)) and math.isnan(float(wrap_angle(np.array(math.nan))))


def _run(
    seed: int,
    steps: int = 480,
    omega_true=lambda k: 0.2 * math.sin(0.02 * k),
    start_th: float = 0.3,
    compass_delay_steps: int = 2,
    cfg: PoseEKFConfig | None = None,
    gps_every: int = 8,
    gps_sigma: float = 2.0,
    slip: float = 0.05,
    w_bias: float = 0.03,
):
    """Drive a unicycle; feed odometry (biased/noisy), a delayed compass and 1 Hz GPS. Returns arrays."""
    rng = np.random.default_rng(seed)
    cfg = cfg if cfg is not None else PoseEKFConfig(compass_delay_s=compass_delay_steps * DT)
    truth = np.array([0.0, 0.0, start_th])
    ekf = PoseEKF(cfg, x0=truth, P0=np.diag([1.0, 1.0, 0.05]))
    dr = truth.copy()
    hist = [truth.copy()]
    est, dead, tru, gps_err = [], [], [], []
    v = 0.8
    for k in range(steps):
        w = omega_true(k)
        truth = truth + DT * np.array([v * math.cos(truth[2]), v * math.sin(truth[2]), w])
        truth[2] = wrap_angle(truth[2])
        hist.append(truth.copy())
        v_odo = v * (1.0 + slip) + rng.normal(0, 0.03)
        w_odo = w + w_bias + rng.normal(0, 0.03)  # turn-rate bias from wheel slip
        ekf.predict(v_odo, w_odo, DT)
        dr = dr + DT * np.array([v_odo * math.cos(dr[2]), v_odo * math.sin(dr[2]), w_odo])
        if k >= compass_delay_steps:
            th_old = hist[-1 - compass_delay_steps][2]
            ekf.update_compass(wrap_angle(th_old + rng.normal(0, cfg.sigma_compass)))
        if k % gps_every == gps_every - 1:
            fix = truth[:2] + rng.normal(0, gps_sigma, 2)
            gps_err.append(np.linalg.norm(fix - truth[:2]))
            ekf.update_gps(fix)
        est.append(ekf.state)
        dead.append(dr.copy())
        tru.append(truth.copy())
    return ekf, np.array(est), np.array(dead), np.array(tru), np.array(gps_err)


def test_ekf_beats_gps_and_dead_reckoning() -> None:
    ekf, est, dead, tru, gps_err = _run(1)
    pos_err = np.linalg.norm(est[80:, :2] - tru[80:, :2], axis=1)
    dr_err = np.linalg.norm(dead[:, :2] - tru[:, :2], axis=1)
    head_err = np.abs(wrap_angle(est[:, 2] - tru[:, 2]))
    assert np.sqrt(np.mean(pos_err**2)) < 0.8 * np.sqrt(np.mean(gps_err**2))
    assert pos_err[-1] < dr_err[-1]
    assert np.degrees(np.max(head_err[10:])) < 6.0
    P = ekf.cov
    np.testing.assert_allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_covariance_consistent_nees() -> None:
    """Average normalised estimation error squared ≈ 3 (state dim) over seeds: the filter is not
    overconfident (bias-free odometry so that the model matches)."""
    nees = []
    for seed in range(6):
        rng_free = PoseEKFConfig(compass_delay_s=2 * DT, sigma_v=0.05, sigma_omega=0.05)
        ekf, est, _, tru, _ = _run(seed, steps=240, cfg=rng_free, slip=0.0)
        e = est[-1] - tru[-1]
        e[2] = wrap_angle(e[2])
        nees.append(e @ np.linalg.solve(ekf.cov, e))
    assert 0.3 < np.mean(nees) < 9.0


def test_heading_wrap_across_pi() -> None:
    # start at 179 deg turning left: the heading crosses +180 -> -180 many times
    ekf, est, _, tru, _ = _run(2, steps=400, omega_true=lambda k: 0.25, start_th=math.radians(179))
    head_err = np.abs(wrap_angle(est[:, 2] - tru[:, 2]))
    assert np.all(est[:, 2] <= math.pi) and np.all(est[:, 2] > -math.pi)
    assert np.degrees(head_err[5:].max()) < 6.0


def test_compass_delay_compensation_helps() -> None:
    """Turning at 0.4 rad/s with a 0.5 s compass delay: treating the reading as current lags by ~11°."""
    delay_steps = 4
    errs = {}
    for assumed in (delay_steps * DT, 0.0):
        e = []
        for seed in range(3):
            cfg = PoseEKFConfig(compass_delay_s=assumed, sigma_compass=math.radians(2))
            _, est, _, tru, _ = _run(
                seed, steps=300, omega_true=lambda k: 0.4, compass_delay_steps=delay_steps, cfg=cfg
            )
            e.append(np.abs(wrap_angle(est[50:, 2] - tru[50:, 2])).mean())
        errs[assumed] = np.mean(e)
    assert errs[delay_steps * DT] < 0.5 * errs[0.0]


def test_gps_dropout_and_outlier() -> None:
    ekf = PoseEKF(PoseEKFConfig(), x0=[0, 0, 0], P0=np.eye(3) * 0.1)
    for _ in range(8):
        ekf.predict(1.0, 0.0, DT)
    s0, tr0 = ekf.state, np.trace(ekf.cov)
    assert ekf.update_gps(None) is False
    assert ekf.update_gps([np.nan, 1.0]) is False
    np.testing.assert_array_equal(ekf.state, s0)
    assert ekf.update_gps([60.0, -40.0]) is False  # multipath outlier, rejected by the chi2 gate
    assert ekf.n_rejected == 1
    np.testing.assert_array_equal(ekf.state, s0)
    for _ in range(40):  # 5 s without GPS: position uncertainty grows
        ekf.predict(1.0, 0.0, DT)
    assert np.trace(ekf.cov[:2, :2]) > tr0
    assert ekf.update_gps([6.0, 0.3]) is True
    assert ekf.state[0] == pytest.approx(6.0, abs=0.5)


def test_single_update_matches_closed_form() -> None:
    P0 = np.diag([4.0, 1.0, 0.2])
    ekf = PoseEKF(PoseEKFConfig(sigma_gps=2.0, gps_gate=None), x0=[1.0, 2.0, 0.5], P0=P0)
    ekf.update_gps([3.0, 2.0])
    # x: prior var 4, meas var 4 -> halfway, posterior var 2; y unchanged; theta uncorrelated
    np.testing.assert_allclose(ekf.state, [2.0, 2.0, 0.5])
    np.testing.assert_allclose(np.diag(ekf.cov), [2.0, 0.8, 0.2])
    ekf2 = PoseEKF(
        PoseEKFConfig(sigma_compass=0.1, compass_gate=None),
        x0=[0, 0, math.pi - 0.05],
        P0=np.diag([1, 1, 0.01]),
    )
    ekf2.update_compass(-math.pi + 0.05, delay=0.0)  # +0.1 rad innovation across the wrap
    assert wrap_angle(ekf2.state[2] - math.pi) == pytest.approx(0.0, abs=1e-9)


def test_rts_smoother_equals_batch_posterior_with_delayed_compass() -> None:
    """With V = Ω = 0 the model is linear (F = I, constant Q), so the RTS smoother must reproduce the
    exact batch Gaussian posterior of the window — including compass readings that arrived two steps
    late and were re-applied at their own time. (With G⁻¹ in place of Gᵀ, as (B.16) prints, it does not.)"""
    rng = np.random.default_rng(0)
    delay = 2
    cfg = PoseEKFConfig(
        compass_delay_s=delay * DT,
        gps_gate=None,
        history_s=100.0,
        q_xy=0.05,
        q_theta=0.01,
        sigma_v=0.0,
        sigma_omega=0.0,
    )
    ekf = PoseEKF(cfg, x0=[0, 0, 0], P0=np.diag([1.0, 2.0, 0.1]))
    compass_at: dict[int, float] = {}  # filter step index (1-based) -> reading
    gps_at: dict[int, np.ndarray] = {}
    for k in range(1, 31):
        ekf.predict(0.0, 0.0, DT)
        if k % 3 == 0 and k > delay:
            z = float(rng.normal(0, 0.05))
            ekf.update_compass(z)  # refers to step k - delay
            compass_at[k - delay] = z
        if k % 8 == 7:
            gps_at[k] = rng.normal(0, 2, 2)
            ekf.update_gps(gps_at[k])
    tr = ekf.smooth(n_fixes=3)
    f = ekf.filtered_track()
    K = len(tr.t)
    start = len(f.t) - K  # filter step index of the window's first state
    assert start == 7
    Q = np.diag([cfg.q_xy, cfg.q_xy, cfg.q_theta]) * DT
    Qi = np.linalg.inv(Q)
    n = 3 * K
    Lam, eta = np.zeros((n, n)), np.zeros(n)
    Pi = np.linalg.inv(f.P[start])
    Lam[:3, :3] += Pi
    eta[:3] += Pi @ f.x[start]
    for j in range(K - 1):
        a, b = slice(3 * j, 3 * j + 3), slice(3 * j + 3, 3 * j + 6)
        Lam[a, a] += Qi
        Lam[b, b] += Qi
        Lam[a, b] -= Qi
        Lam[b, a] -= Qi
    for j in range(1, K):
        step, o = start + j, 3 * j
        if step in compass_at:
            Lam[o + 2, o + 2] += 1 / cfg.sigma_compass**2
            eta[o + 2] += compass_at[step] / cfg.sigma_compass**2
        if step in gps_at:
            for i in range(2):
                Lam[o + i, o + i] += 1 / cfg.sigma_gps**2
                eta[o + i] += gps_at[step][i] / cfg.sigma_gps**2
    C = np.linalg.inv(Lam)
    np.testing.assert_allclose(tr.x, (C @ eta).reshape(K, 3), atol=1e-9)
    for j in range(K):
        np.testing.assert_allclose(tr.P[j], C[3 * j : 3 * j + 3, 3 * j : 3 * j + 3], atol=1e-9)


def test_rts_smoother_removes_gps_jumps_and_uncertainty() -> None:
    for seed in range(3):
        cfg = PoseEKFConfig(compass_delay_s=2 * DT, history_s=30.0)
        ekf, _, _, _, _ = _run(seed + 10, steps=200, cfg=cfg)
        track = ekf.smooth()
        filt = ekf.filtered_track()
        K = len(track.t)
        assert K >= 16  # three GPS fixes at 1 Hz with an 8 Hz filter
        np.testing.assert_allclose(track.x[-1], ekf.state)
        f_x, f_P = filt.x[-K:], filt.P[-K:]
        for Ps, Pf in zip(track.P, f_P, strict=True):
            np.testing.assert_allclose(Ps, Ps.T, atol=1e-12)
            assert np.linalg.eigvalsh(Pf - Ps).min() > -1e-9  # smoothing never adds uncertainty
        assert np.trace(track.P[0]) < np.trace(f_P[0])
        # the thesis's purpose (B.3): remove the peaks of the position at each new GPS fix
        jump_f = np.abs(np.diff(f_x[:, :2], axis=0) - np.diff(track.x[:, :2], axis=0).mean(axis=0)).max()
        jump_s = np.abs(np.diff(track.x[:, :2], axis=0) - np.diff(track.x[:, :2], axis=0).mean(axis=0)).max()
        assert jump_s < 0.5 * jump_f


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError):
        PoseEKFConfig(sigma_gps=0.0)
    with pytest.raises(ValueError):
        PoseEKF(PoseEKFConfig(), P0=-np.eye(3))
    ekf = PoseEKF()
    with pytest.raises(ValueError):
        ekf.predict(1.0, 0.0, -0.1)
    np.testing.assert_array_equal(ekf.state, np.zeros(3))  # (B.17) default x(0|0) = 0
    np.testing.assert_array_equal(ekf.cov, np.eye(3))


def test_altitude_filter_tracks_baro() -> None:
    rng = np.random.default_rng(3)
    af = AltitudeFilter(AltitudeFilterConfig(sigma_baro=0.5, q_accel=0.05), z0=10.0)
    errs = []
    for k in range(800):
        t = k * DT
        z = 20.0 + 3.0 * math.sin(0.05 * t)
        az = -3.0 * 0.05**2 * math.sin(0.05 * t)
        af.predict(DT, az + rng.normal(0, 0.05))
        af.update(z + rng.normal(0, 0.5))
        if k > 200:
            errs.append(af.z - z)
    assert np.sqrt(np.mean(np.square(errs))) < 0.25
    assert af.update(None) is False


def test_gps_gate_recovers_after_consecutive_rejects() -> None:
    # the filter believes it is at the origin with a small P, but the robot was carried 40 m away
    ekf = PoseEKF(PoseEKFConfig(gps_max_rejects=3), x0=[0, 0, 0], P0=np.eye(3) * 0.01)
    results = [ekf.update_gps([40.0, 0.0]) for _ in range(5)]
    assert results == [False, False, False, True, True]
    assert ekf.state[0] > 20.0


def test_config_from_sensors() -> None:
    from types import SimpleNamespace as NS

    sensors = NS(gps=NS(sigma=3.0), compass=NS(sigma_deg=2.0, delay_s=0.5), barometer=NS(sigma=0.8))
    cfg = PoseEKFConfig.from_sensors(sensors)
    assert cfg.sigma_gps == 3.0 and cfg.compass_delay_s == 0.5
    assert cfg.sigma_compass == pytest.approx(math.radians(2.0))
    blimp = PoseEKFConfig.from_sensors(sensors, kind="blimp")
    assert blimp.q_xy == PoseEKFConfig.blimp().q_xy and blimp.sigma_gps == 3.0
    assert AltitudeFilterConfig.from_sensors(sensors).sigma_baro == 0.8
    assert PoseEKFConfig.from_sensors(NS(gps=None, compass=None)) == PoseEKFConfig()
