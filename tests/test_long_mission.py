"""Long missions that stay healthy (issue 14 point 3): the pose filters gate GPS, bound their covariance
and re-initialise from GPS after a detected divergence; the blimp never follows an estimate that has
left the site; two recordings of one seed hold the same data; the recorder's memory stays flat.
The 2-hour figures come from ``python -m coopsim.experiments.long_mission`` (docs/mission.md)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from coopsim.agents.air import AirConfig, AirRole
from coopsim.agents.base import RobotView
from coopsim.agents.estimation import ConstantVelocityFilter
from coopsim.control.ekf import PoseEKF, PoseEKFConfig
from coopsim.control.geometry import wrap_angle
from coopsim.scenario import load

DT = 0.125


def _drive(ekf: PoseEKF, truth: np.ndarray, seconds: float, rng, v=1.0, w=0.05, compass=True, gps=True):
    """Drive the unicycle ``truth`` (x, y, θ) for ``seconds``; odometry with noise, compass at 2 Hz, GPS
    fixes (σ 2 m) at 1 Hz. Returns the true pose and the list of (error m, heading error rad) per fix."""
    errs = []
    n = int(round(seconds / DT))
    for k in range(n):
        truth = truth + DT * np.array([v * math.cos(truth[2]), v * math.sin(truth[2]), w])
        truth[2] = wrap_angle(truth[2])
        ekf.predict(v + rng.normal(0, 0.03), w + rng.normal(0, 0.02), DT)
        if compass and k % 4 == 0:
            ekf.update_compass(wrap_angle(truth[2] + rng.normal(0, math.radians(3))), delay=0.0)
        if gps and k % 8 == 7:
            ekf.update_gps(truth[:2] + rng.normal(0, 2.0, 2))
            e = ekf.state
            errs.append((float(np.hypot(*(e[:2] - truth[:2]))), abs(wrap_angle(e[2] - truth[2]))))
    return truth, errs


def test_ekf_divergence_is_detected_and_reinitialised_from_gps() -> None:
    """A filter 60 m off with an overconfident P (σ 3 cm) rejects the first fixes, detects the divergence
    after gps_max_rejects of them in a row, re-initialises on the next and then tracks within GPS noise;
    no second re-initialisation follows."""
    rng = np.random.default_rng(0)
    cfg = PoseEKFConfig(gps_max_rejects=3)
    truth = np.array([10.0, 10.0, 0.3])
    ekf = PoseEKF(cfg, x0=[70.0, 10.0, 0.3], P0=np.diag([1e-3, 1e-3, 1e-3]))
    truth, errs = _drive(ekf, truth, 60.0, rng)
    assert ekf.n_reinit == 1
    assert min(e for e, _ in errs[:3]) > 50.0  # the three gated-out fixes did not move it
    assert errs[3][0] < 3 * 2.0 * math.sqrt(2)  # re-initialised on the 4th
    tail = np.array([e for e, _ in errs[10:]])
    assert np.sqrt(np.mean(tail**2)) < 2.0  # then filtered: better than the 2.8 m RMS of a raw fix
    cov = ekf.cov
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_ekf_recovers_position_and_heading_without_compass() -> None:
    """Heading 90° wrong and position 40 m off, overconfident, no compass: the GPS re-initialisation and
    the position-heading correlation the fixes build afterwards bring both back."""
    rng = np.random.default_rng(1)
    truth = np.array([20.0, 20.0, 0.0])
    ekf = PoseEKF(PoseEKFConfig(), x0=[20.0, 60.0, math.pi / 2], P0=np.diag([1e-3, 1e-3, 1e-4]))
    truth, errs = _drive(ekf, truth, 120.0, rng, w=0.0, compass=False)
    assert ekf.n_reinit >= 1
    last = np.array(errs[-20:])
    assert np.sqrt(np.mean(last[:, 0] ** 2)) < 3.0
    assert np.max(last[:, 1]) < math.radians(15)


def test_ekf_gate_rejects_a_lone_outlier_without_reinitialising() -> None:
    rng = np.random.default_rng(2)
    truth = np.array([0.0, 0.0, 0.0])
    ekf = PoseEKF(PoseEKFConfig(), x0=truth, P0=np.diag([1.0, 1.0, 0.01]))
    truth, _ = _drive(ekf, truth, 30.0, rng)
    before = ekf.state
    assert ekf.update_gps(truth[:2] + np.array([40.0, -25.0])) is False  # multipath: 47 m off
    np.testing.assert_array_equal(ekf.state, before)
    truth, errs = _drive(ekf, truth, 30.0, rng)
    assert ekf.n_reinit == 0 and ekf.n_rejected >= 1
    assert max(e for e, _ in errs) < 6.0


def test_ekf_covariance_bounded_through_a_long_outage() -> None:
    """Ten minutes of odometry without GPS (a robot wedged beside a building, wheels spinning): P reaches
    its bounds (10 m, 0.5 rad here; without them σ_xy would pass 17 m) and stays there, symmetric positive
    definite, and the first fix afterwards passes the gate and pulls the estimate to it."""
    rng = np.random.default_rng(3)
    cfg = PoseEKFConfig(q_xy=0.5, max_sigma_xy=10.0, max_sigma_theta=0.5)
    truth = np.array([50.0, 40.0, 0.0])
    ekf = PoseEKF(cfg, x0=truth, P0=np.eye(3) * 0.1)
    for _ in range(int(600 / DT)):
        ekf.predict(1.0, 0.3, DT)  # the wheels spin, the robot does not move
    P = ekf.cov
    assert P[0, 0] == pytest.approx(10.0**2) or P[1, 1] == pytest.approx(10.0**2)
    assert P[0, 0] <= 10.0**2 * (1 + 1e-9) and P[1, 1] <= 10.0**2 * (1 + 1e-9)
    assert P[2, 2] == pytest.approx(0.5**2)
    np.testing.assert_allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    fix = truth[:2] + rng.normal(0, 2.0, 2)
    assert ekf.update_gps(fix) is True and ekf.n_reinit == 0
    assert np.hypot(*(ekf.state[:2] - fix)) < 1.0  # P had grown to its bound: the fix takes over
    with pytest.raises(ValueError, match="max_sigma_xy"):
        PoseEKFConfig(max_sigma_xy=0.0)


def test_blimp_position_filter_reinitialises_after_divergence_and_stays_bounded() -> None:
    f = ConstantVelocityFilter(np.zeros(2), 0.01, 2.0, 0.3)
    f.P *= 1e-4  # overconfident
    res = []
    for _ in range(5):
        f.predict(1.0)
        res.append(f.update(np.array([80.0, 30.0])))
    assert res == [False, False, False, True, True] and f.n_reinit == 1
    np.testing.assert_allclose(f.x[:2], [80.0, 30.0], atol=1.0)
    for _ in range(8 * 600):  # ten minutes without a fix (unbounded: σ_xy ~ 4 km, σ_v ~ 7 m/s)
        f.predict(DT)
    d = np.diag(f.P)
    assert np.all(d[:2] <= 100.0**2 * (1 + 1e-9)) and np.all(d[2:] <= 5.0**2 * (1 + 1e-9))
    assert np.all(np.linalg.eigvalsh(f.P) > 0)


# ------------------------------------------------------------------------------------------ blimp guard


def _air(sc):
    role = AirRole(sc, AirConfig(), DT)
    view = RobotView("blimp_0", "blimp", 0.0, np.array([50.0, 40.0, 0.0]), sc, None, [], 20.0, 0.0, {})
    role.reset(view, np.random.default_rng(0))
    role.covering = False  # the follow phase
    return role


def test_blimp_guard_never_targets_an_estimate_that_left_the_site() -> None:
    sc = load("earthquake")
    sx, sy = sc.site.size
    base = sc.comms.base_station[:2]
    role = _air(sc)
    inset = role.config.site_inset_m
    # a teammate inside the site: the formation target, clamped inside the edge
    t_in = role.guarded_target(np.array([60.0, 40.0, 0.0]), base)
    assert inset <= t_in[0] <= sx - inset and inset <= t_in[1] <= sy - inset
    # on the edge, heading out: the target stays inset inside
    t_edge = role.guarded_target(np.array([sx, 1.0, -math.pi / 2]), base)
    assert inset - 1e-9 <= t_edge[0] <= sx - inset + 1e-9 and t_edge[1] >= inset - 1e-9
    # diverged estimate 1 km away: not followed, the last target is held
    t_out = role.guarded_target(np.array([1099.0, -400.0, 0.0]), base)
    np.testing.assert_array_equal(t_out, t_edge)
    assert role.held == 1
    t_nan = role.guarded_target(np.array([math.nan, 10.0, 0.0]), base)
    np.testing.assert_array_equal(t_nan, t_edge)
    assert role.held == 2


def test_blimp_follow_action_with_a_diverged_teammate_is_the_held_one() -> None:
    """Over the guidance itself: with the teammate's estimate 2 km east of the site, the blimp's action is
    the one it takes toward its last good formation target, not the one toward the diverged estimate."""
    sc = load("earthquake")
    good = np.array([80.0, 40.0, 0.0])
    far = np.array([2000.0, 40.0, 0.0])
    pose = np.array([95.0, 40.0, 0.0])
    imu = {"rates": np.zeros(3, dtype=np.float32)}

    def act(mate, prime=None):
        role = _air(sc)
        if prime is not None:
            role.guarded_target(prime, sc.comms.base_station[:2])
        view = RobotView("blimp_0", "blimp", 100.0, pose, sc, None, [], 15.0, 0.0, {"atrvjr_0": mate})
        return np.asarray(role.act({"imu": imu}, view)), role

    held, role = act(far, prime=good)
    assert role.held == 1
    following_good, _ = act(good)
    np.testing.assert_array_equal(held, following_good)
    unguarded = role.guidance.__class__(role.config.blimp).follow(
        pose, 15.0, 0.0, far, DT, role.config.formation, base_xy=sc.comms.base_station[:2], yaw_rate=0.0
    )
    assert not np.allclose(unguarded, held)


# ------------------------------------------------------------------------------------------ recording


@pytest.mark.slow
def test_two_recordings_of_one_seed_hold_the_same_data(tmp_path: Path) -> None:
    """Two 40-s earthquake missions with seed 3, recorded: every chunk's entity, static flag and columns
    other than the row ids are equal, in the same order (``recording_digest``; ``rerun rrd compare``
    agrees), and their bytes up to the footer are equal once the blueprint store's id is masked (the
    recorder re-encodes the SDK's random ids away on close, coopsim.record_canon; before, the
    LZ4-compressed random ids made the sizes differ by tens of bytes). The footer, the SDK's manifest,
    may still differ in length by tens of bytes (its column order is the SDK's own)."""
    from coopsim.experiments.long_mission import recording_digest
    from coopsim.mission import MissionOptions, run_mission

    digests = []
    for k in range(2):
        rec = tmp_path / f"run{k}.rrd"
        run_mission(
            "earthquake",
            MissionOptions(
                seed=3, record=rec, overrides={"mission.time_limit_s": 40.0}, stop_when_reached=False
            ),
        )
        digests.append(recording_digest(rec))
    a, b = digests
    assert a["chunks"] == b["chunks"] and a["chunks"] > 20
    assert a["content_sha256"] == b["content_sha256"]
    assert a["stream_sha256"] == b["stream_sha256"]  # every message, byte for byte
    assert abs(a["size_bytes"] - b["size_bytes"]) <= 256  # the footer's manifest column order (SDK's own)


@pytest.mark.slow
def test_recorder_memory_flat_over_simulated_minutes(tmp_path: Path) -> None:
    """The recorder alone on a mission's logging mix for 10 simulated minutes (benchmarks/
    bench_recorder_memory.py): RSS grows at most 1.5 MB per simulated minute after minute 5 (the bench
    measured 0.96 over 12 minutes with the shipped 64 KiB / 64-row batcher, the former 256 KiB / 512
    rows several MB a minute; docs/mission.md "Long missions")."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_recorder_memory

    slope, size, chunks = bench_recorder_memory.run(10, str(tmp_path / "mem.rrd"))
    assert slope <= 1.5, f"recorder RSS grows {slope:.2f} MB per simulated minute"
    assert chunks > 100 and size > 1_000_000


def test_mission_rows_behave_like_the_lists_they_replace() -> None:
    """The per-tick series of a mission (:class:`coopsim.mission.Rows`) grow past their buffer and read
    back as the list of tuples did: ``np.asarray``, ``[-1]``, ``len``, truth, iteration."""
    from coopsim.mission import Rows

    xy, t, n = Rows(2), Rows(), Rows(dtype=np.int64)
    assert not xy and len(t) == 0 and np.asarray(xy, dtype=float).reshape(-1, 2).shape == (0, 2)
    ref = [(0.5 * k, -1.0 * k) for k in range(1000)]
    for k, row in enumerate(ref):
        xy.append(row)
        t.append(0.125 * k)
        n.append(k // 8)
    assert len(xy) == 1000 and xy and xy[-1] == ref[-1] and list(xy) == ref
    np.testing.assert_array_equal(np.asarray(xy), np.array(ref))
    np.testing.assert_array_equal(np.asarray(t, dtype=float), 0.125 * np.arange(1000))
    assert t[-1] == 0.125 * 999 and n[-1] == 124 and np.asarray(n).dtype == np.int64
    a = np.asarray(xy)
    a[0, 0] = 99.0  # a copy: the series is not changed through it
    assert xy[0] == ref[0]


def test_blimp_edge_guard_brakes_and_turns_before_the_edge() -> None:
    """Heading east at 1 m/s, 3 m from the east edge: the 10-s look-ahead point is outside the site, so
    the planar action brakes (negative forward thrust) and turns (yaw command) toward the inside; the
    vertical command is the role's own. 15 m from the edge at 2 m/s (a downwind coverage leg) it brakes
    too, rather than flying on toward the look-ahead point. In mid-site at 1 m/s the action is left alone."""
    sc = load("earthquake")
    sx, _ = sc.site.size
    role = _air(sc)
    act = np.array([0.7, 0.0, 0.3], dtype=np.float32)
    out = None
    for k in range(17):  # 2 s of track at 1 m/s east
        pose = np.array([sx - 5.0 + k / 8, 40.0, 0.0])
        view = RobotView("blimp_0", "blimp", k / 8, pose, sc, None, [], 20.0, 0.0, {})
        out = role.edge_guard(view, act, 0.0)
    assert role.edge_guarded >= 1
    assert out[0] < -0.5 and abs(out[1]) > 0.2 and out[2] == pytest.approx(0.3)
    fast = _air(sc)
    for k in range(17):  # 2 m/s east, 15 m from the edge at the end
        view = RobotView("blimp_0", "blimp", k / 8, np.array([sx - 19.0 + k / 4, 8.0, 0.0]), sc, z=20.0)
        out3 = fast.edge_guard(view, act, 0.0)
    assert fast.edge_guarded >= 1 and out3[0] < -0.5
    role2 = _air(sc)
    for k in range(17):
        view = RobotView("blimp_0", "blimp", k / 8, np.array([40.0 + k / 8, 40.0, 0.0]), sc, None, [], 20.0)
        out2 = role2.edge_guard(view, act, 0.0)
    np.testing.assert_array_equal(out2, act)
    assert role2.edge_guarded == 0


def test_blimp_edge_guard_backs_into_the_site_when_stopped_facing_out() -> None:
    """Stopped (no ground speed) 1 m inside the east edge, inside the 3-m margin: facing out (east) the
    guard thrusts in reverse, toward the inside (a guard that only braked forward motion gave 0 thrust
    here, and the wind carried the blimp out while it turned); facing across (north) it turns with more
    than the 0.3 yaw it allows when facing out."""
    sc = load("earthquake")
    sx, _ = sc.site.size
    act = np.array([0.7, 0.0, 0.3], dtype=np.float32)
    for heading, check in ((0.0, "out"), (math.pi / 2, "across")):
        role = _air(sc)
        out = None
        for k in range(17):  # 2 s standing still
            view = RobotView("blimp_0", "blimp", k / 8, np.array([sx - 1.0, 40.0, heading]), sc, z=20.0)
            out = role.edge_guard(view, act, 0.0)
        assert role.edge_guarded == 17
        if check == "out":
            assert out[0] < -0.5 and 0.2 < abs(out[1]) <= 0.3
        else:
            assert out[1] > 0.5  # turn left (counter-clockwise) toward the west, inside
    assert out[2] == pytest.approx(0.3)


def test_long_mission_probe_counts_gps_ticks_and_inside_share() -> None:
    """The measurement of coopsim.experiments.long_mission on a scripted run: the pose RMS counts only
    the ticks within GPS_RECENT_S of a valid fix, the inside share the ticks inside the site."""
    from types import SimpleNamespace as NS

    from coopsim.experiments.long_mission import GPS_RECENT_S, Probe, figures

    probe = Probe((100.0, 80.0))
    tracker = NS(pose=np.zeros(3), n_reinit=0)
    run = NS(names=["blimp_0"], kinds={"blimp_0": "blimp"}, robots={"blimp_0": NS(tracker=tracker)})
    run.n_states_t, run.map_update_cpu = [(0.0, 4)], []
    n = 8 * 120  # two minutes at 8 Hz
    for k in range(n):
        run.t = k / 8
        valid = k < 8 * 30  # GPS for the first 30 s only
        run.obs = {"blimp_0": {"gps": {"fresh": 1, "valid": int(valid)}}}
        x = -5.0 if k >= n - 96 else 50.0  # the last 12 s outside the site (truth at x = -2)
        run.infos = {"blimp_0": {"ground_truth": {"position": np.array([x + 3.0, 4.0, 20.0])}}}
        tracker.pose = np.array([x, 0.0, 0.0])  # 5 m off everywhere
        probe(run)
    fig = figures(probe, [], 120.0)
    r = fig["robots"]["blimp_0"]
    assert r["pose_rms_gps_m"] == pytest.approx(5.0)
    gps_ticks = 8 * 30 + int(GPS_RECENT_S * 8)
    assert r["gps_tick_frac"] == pytest.approx(gps_ticks / n, abs=1.5 / n)
    assert r["inside_site_frac"] == pytest.approx(1.0 - 96 / n)
    assert fig["map_states_per_min"][0] == [0.0, 4]
