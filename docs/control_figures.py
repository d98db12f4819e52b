"""Figures for docs/control.md: the behaviour functions (thesis figures 4.4, 4.7, 4.8), a closed-loop
behaviour run, the pose EKF with its RTS smoother, and a blimp coverage flight.

Run: ``python docs/control_figures.py`` (writes docs/control_*.png). Pure numpy + matplotlib (Agg).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coopsim.control import (  # noqa: E402
    BehaviorConfig,
    BlimpGuidance,
    CoverageConfig,
    CoverageFlight,
    CoveragePlanner,
    PoseEKF,
    PoseEKFConfig,
    bearing,
    behavior_command,
    camera_swath,
    lawnmower,
    wrap_angle,
)
from coopsim.control.behaviors import attractive, blend, repulsive  # noqa: E402

OUT = Path(__file__).resolve().parent
sys.path.insert(0, str(OUT.parent / "tests"))
from test_control_behaviors import LASER_ANGLES, _cast  # noqa: E402
from test_control_blimp import PointBlimp  # noqa: E402


def fig_behaviours() -> None:
    th = np.linspace(-math.pi, math.pi, 721)
    d = np.linspace(0, 8, 400)
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for k0 in (0.5, 1.0, 2.0):
        ax[0].plot(np.degrees(th), [attractive(t, k0, saturate=False) for t in th], label=f"k0={k0}")
    ax[0].plot(np.degrees(th), [attractive(t, 1.0) for t in th], "k--", label="k0=1, saturated (ours)")
    ax[0].set(title="attractive f_a(θ_e) (4.28)", xlabel="θ_e (deg)")
    for k2 in (0.5, 2.0, 8.0):
        ax[1].plot(np.degrees(th), [repulsive(t, k2) for t in th], label=f"k2={k2}")
    ax[1].set(title="repulsive f_r(θ_o) (4.30), k1=√(2k2e)", xlabel="θ_o (deg)")
    for k3, k4 in ((2.0, 4.0), (2.0, 1.5), (0.5, 1.5)):
        ax[2].plot(d, [blend(x, k3, k4) for x in d], label=f"k3={k3}, k4={k4}")
    ax[2].set(title="blend g(d_o) (4.32)", xlabel="d_o (m)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "control_behaviours.png", dpi=110)
    plt.close(fig)


def fig_behaviour_run() -> None:
    cfg = BehaviorConfig()
    circles = [(5.0, 0.0, 1.0), (9.0, 2.5, 0.8), (12.0, -1.0, 1.2)]
    walls = [((15.0, -3.0), (15.0, 2.0))]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for y0 in (-2.0, 0.0, 2.0):
        x, y, th = 0.0, y0, 0.0
        goal = (19.0, 0.0)
        path = [(x, y)]
        for _ in range(3000):
            r = _cast(x, y, th, circles, walls)
            v, w = behavior_command(wrap_angle(bearing((x, y), goal) - th), r, LASER_ANGLES, cfg)
            x, y, th = x + 0.05 * v * math.cos(th), y + 0.05 * v * math.sin(th), wrap_angle(th + 0.05 * w)
            path.append((x, y))
            if math.hypot(goal[0] - x, goal[1] - y) < 0.2:
                break
        p = np.array(path)
        ax.plot(p[:, 0], p[:, 1], label=f"start y={y0}")
    for cx, cy, rr in circles:
        ax.add_patch(plt.Circle((cx, cy), rr, color="0.6"))
    for (ax0, ay0), (bx, by) in walls:
        ax.plot([ax0, bx], [ay0, by], "k", lw=3)
    ax.plot(19, 0, "r*", ms=14)
    ax.set(aspect="equal", title="behaviour law (4.33)-(4.34) with a 181-beam laser, V ramp near obstacles")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "control_behaviour_run.png", dpi=110)
    plt.close(fig)


def fig_ekf() -> None:
    rng = np.random.default_rng(4)
    dt, delay = 0.125, 4
    cfg = PoseEKFConfig(compass_delay_s=delay * dt, history_s=60.0)
    truth = np.array([0.0, 0.0, 0.5])
    ekf = PoseEKF(cfg, x0=truth, P0=np.diag([1.0, 1.0, 0.05]))
    hist, est, dr, gps = [truth.copy()], [], [], []
    d = truth.copy()
    for k in range(480):
        w = 0.25 * math.sin(0.015 * k)
        truth = truth + dt * np.array([0.8 * math.cos(truth[2]), 0.8 * math.sin(truth[2]), w])
        hist.append(truth.copy())
        vo, wo = 0.8 * 1.05 + rng.normal(0, 0.03), w + 0.03 + rng.normal(0, 0.03)
        ekf.predict(vo, wo, dt)
        d = d + dt * np.array([vo * math.cos(d[2]), vo * math.sin(d[2]), wo])
        if k >= delay:
            ekf.update_compass(wrap_angle(hist[-1 - delay][2] + rng.normal(0, cfg.sigma_compass)))
        if k % 8 == 7 and not (200 <= k < 280):  # 10 s GPS drop-out
            fix = truth[:2] + rng.normal(0, 2.0, 2)
            gps.append(fix)
            ekf.update_gps(fix)
        est.append(ekf.state)
        dr.append(d.copy())
    tru, est, dr, gps = np.array(hist[1:]), np.array(est), np.array(dr), np.array(gps)
    sm = ekf.smooth(n_fixes=3)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    ax[0].plot(tru[:, 0], tru[:, 1], "k", label="truth")
    ax[0].plot(dr[:, 0], dr[:, 1], "0.6", label="dead reckoning (5 % slip, yaw bias)")
    ax[0].plot(gps[:, 0], gps[:, 1], "r.", ms=4, label="GPS 1 Hz, σ = 2 m (10 s drop-out)")
    ax[0].plot(est[:, 0], est[:, 1], "b", label="EKF")
    ax[0].plot(sm.x[:, 0], sm.x[:, 1], "g", lw=2, label="RTS over the last 3 fixes")
    ax[0].set(aspect="equal", title="pose EKF (B.12)-(B.16)")
    ax[0].legend(fontsize=7)
    t = np.arange(1, len(tru) + 1) * dt
    ax[1].plot(t, np.linalg.norm(est[:, :2] - tru[:, :2], axis=1), "b", label="EKF position error (m)")
    ax[1].plot(t, np.degrees(np.abs(wrap_angle(est[:, 2] - tru[:, 2]))), "m", label="EKF heading error (deg)")
    ax[1].axvspan(200 * dt, 280 * dt, color="0.9", label="GPS drop-out")
    ax[1].set(xlabel="t (s)", title=f"compass σ=3°, delay {delay * dt:.1f} s re-applied")
    ax[1].legend(fontsize=7)
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "control_ekf.png", dpi=110)
    plt.close(fig)


def fig_coverage() -> None:
    """CoverageFlight (footprint lanes, integral line of sight) against the old waypoint chase, same
    point-mass blimp, same cross wind, earthquake's 100 x 80 m at 20 m."""
    alt, wind, dt = 20.0, (0.3, 0.3), 0.125
    runs = {}
    # before: lawn-mower in the site shrunk by 6 m, waypoints accepted within 4 m, go_to each one
    swath = camera_swath(alt, math.radians(60), overlap=0.15)
    wp = lawnmower(0, 0, 100, 80, swath, margin=6.0)
    cp = CoveragePlanner(wp, accept_radius=4.0)
    b, g, path = PointBlimp(x=6, y=30, th=0.0, z=12.0, wind=wind), BlimpGuidance(), []
    for _ in range(int(900 / dt)):
        tgt = cp.target(b.p)
        if tgt is None:
            break
        b.step(g.go_to(b.pose, b.z, b.vz, tgt, alt, dt, yaw_rate=b.r, v_forward=b.u[0]))
        path.append((b.p[0], b.p[1], b.z))
    runs["waypoint chase (before)"] = (wp, np.array(path))
    f = CoverageFlight((0, 0, 100, 80), CoverageConfig(altitude=alt, overlap=0.15), start_xy=(6, 30))
    b, path = PointBlimp(x=6, y=30, th=0.0, z=12.0, wind=wind), []
    for _ in range(int(900 / dt)):
        a = f.step(b.pose, b.z, b.vz, dt, yaw_rate=b.r)
        if a is None:
            break
        b.step(a)
        path.append((b.p[0], b.p[1], b.z))
    runs["CoverageFlight"] = (f.waypoints, np.array(path))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for ax, (name, (w, p)) in zip(axes, runs.items(), strict=True):
        ax.plot(w[:, 0], w[:, 1], "k--", lw=0.8, label="pattern")
        ax.plot(p[:, 0], p[:, 1], "b", lw=1.0, label=f"point-mass blimp, wind {wind} m/s")
        ax.add_patch(plt.Rectangle((0, 0), 100, 80, fill=False, color="r"))
        out = np.mean((p[:, 0] < 0) | (p[:, 0] > 100) | (p[:, 1] < 0) | (p[:, 1] > 80))
        ax.set(aspect="equal", xlim=(-15, 115), ylim=(-10, 90))
        ax.set_title(f"{name}: {len(p) * dt:.0f} s, {out:.0%} of it outside", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(OUT / "control_coverage.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    fig_behaviours()
    fig_behaviour_run()
    fig_ekf()
    fig_coverage()
