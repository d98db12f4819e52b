"""Pose estimation: planar EKF on odometry + compass + GPS with an RTS smoother, (B.3)-(B.17).

State and models (appendix B.2-B.3)
-----------------------------------
State x = [x, y, θ] in the world frame (east-north-up, θ counter-clockwise from east, REP 103; the
thesis uses x north / y west, which is the same right-handed plane rotated, so nothing changes in the
equations). Prediction is the discrete unicycle kinematics (B.5)-(B.6) driven by the odometry velocities
(V̂, Ω̂) of (B.1)-(B.2)::

    x(k+1) = x(k) + T·V·cos θ(k),   y(k+1) = y(k) + T·V·sin θ(k),   θ(k+1) = θ(k) + T·Ω      (B.6)

with the Jacobian F(k) of (B.12). Ω is REP 103 (counter-clockwise positive): Ω = r_w/d·(Ω_R − Ω_L);
the thesis prints (B.2) with the opposite sign (clockwise positive), see :mod:`coopsim.control.geometry`.

Process noise (B.8): the thesis uses an additive white Q estimated from runs. We build Q(k) from two
parts so that it scales with the sampling interval T and with the commanded motion::

    Q(k) = diag(q_xy, q_xy, q_θ)·T + B·diag(σ_V², σ_Ω²)·Bᵀ,   B = [[T cos θ, 0], [T sin θ, 0], [0, T]]

Observations (B.9)-(B.11): g is the identity on the pose, so H (B.13) is the identity; we apply the two
sensors as separate partial updates with the corresponding rows of H — compass H = [0 0 1], GPS
H = [[1 0 0], [0 1 0]] — because they arrive at different rates (compass at the control rate, GPS at
~1 Hz with drop-outs). The GPS fix is taken already converted to local metres (B.10) by the sensor.

Filtering step (B.15): standard EKF gain K = P Hᵀ (H P Hᵀ + R)⁻¹. The heading innovation is wrapped to
(−π, π] (a compass reading of +179° against an estimate of −179° is a 2° error, not 358°), and θ is
kept wrapped. The covariance update is printed as P(k+1|k)·[I − K H]; that product is not symmetric in
general (it equals the correct (I − K H)·P only when P and R commute); we use the Joseph form
(I − KH) P (I − KH)ᵀ + K R Kᵀ, which is the same quantity for the optimal gain and stays symmetric and
positive definite in floating point.

Delayed compass: the compass reading of time t − τ (τ = ``compass_delay_s``) is applied at the filter
step nearest to t − τ, and the filter is then re-run forward from there with the stored odometry and
the measurements already applied after it ("buffer and re-apply"). The history kept for this (and for
the smoother) covers ``history_s`` seconds. GPS may be given a delay the same way (default 0).

Smoothing step (B.16): the Rauch-Tung-Striebel smoother over the steps since the last
``smooth_gps_fixes`` GPS fixes (three in the thesis)::

    G(k)   = P(k|k) F(k)ᵀ P(k+1|k)⁻¹
    x(k|T) = x(k|k) + G(k) [x(k+1|T) − x(k+1|k)]
    P(k|T) = P(k|k) + G(k) [P(k+1|T) − P(k+1|k)] G(k)ᵀ

(B.16) prints the last line with G⁻¹(k); the RTS covariance recursion uses the transpose Gᵀ (it is a
congruence, P(k|T) must stay symmetric; with G⁻¹ it is neither symmetric nor bounded by P(k|k)). We
implement Gᵀ. Heading differences inside the smoother are wrapped too.

Initialisation (B.17): x(0|0) = 0 and P(0|0) = α·I unless given.

The blimp uses the same planar filter (``PoseEKFConfig.blimp()``: larger position process noise for
wind drift; V from the airspeed/thrust model or IMU integration, Ω from the yaw-rate gyro) plus the
1-D :class:`AltitudeFilter` on the barometer.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coopsim.control.geometry import wrap_angle

__all__ = [
    "PoseEKFConfig",
    "PoseEKF",
    "SmoothedTrack",
    "AltitudeFilterConfig",
    "AltitudeFilter",
]

log = logging.getLogger(__name__)

_H_COMPASS = np.array([[0.0, 0.0, 1.0]])
_H_GPS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class PoseEKFConfig:
    """Parameters of the pose EKF (B.8), (B.11), (B.15)-(B.17). SI units, angles in radians.

    q_xy, q_theta: additive process-noise densities (m²/s, rad²/s) — the Q of (B.8).
    sigma_v, sigma_omega: odometry velocity noise (m/s, rad/s), mapped through B into Q (wheel slip).
    sigma_compass: compass noise (rad); compass_delay_s: its delay τ (s).
    sigma_gps: GPS noise per axis (m); gps_delay_s: its delay (s), 0 by default.
    gps_gate / compass_gate: Mahalanobis χ² gates on the innovation (None = accept all). The GPS
    default 13.8 is the 0.999 quantile of χ²(2): multipath outliers near buildings are rejected.
    gps_max_rejects, gps_window: divergence test — when ``gps_max_rejects`` of the last ``gps_window``
    fixes were gated out and the new one is too, the filter is taken as diverged (its P overconfident,
    its estimate away from where GPS keeps putting it): that fix re-initialises the position — x, y :=
    the fix, their variance := the fix's σ², their correlations with θ cleared, θ and its variance kept —
    and is counted in ``n_reinit``. Not "in a row" only: near buildings the fixes are noisy enough that
    one in a few lands inside the gate of a wrong estimate, and each of those would restart a count of
    consecutive rejections (measured: an estimate held 11.6 m off for a minute that way). A lone
    multipath outlier is one rejected fix in the window.
    max_sigma_xy, max_sigma_theta: bounds on the standard deviations of the position (m) and heading
    (rad) in P. A long GPS outage (a robot wedged beside a building with its wheels slipping) grows P
    without limit otherwise; each bound is applied by scaling that row and column of P (a congruence,
    so P stays symmetric positive definite) after every prediction.
    history_s: how far back the buffered history reaches (delay handling and smoothing).
    smooth_gps_fixes: the smoother window, in GPS fixes (B.3: "three different acquisitions").
    alpha: P(0|0) = α·I when no P0 is given (B.17).
    """

    q_xy: float = 0.005
    q_theta: float = 0.0005
    sigma_v: float = 0.05
    sigma_omega: float = 0.05
    sigma_compass: float = math.radians(3.0)
    compass_delay_s: float = 0.25
    sigma_gps: float = 2.0
    gps_delay_s: float = 0.0
    gps_gate: float | None = 13.8
    compass_gate: float | None = None
    gps_max_rejects: int = 3
    gps_window: int = 6
    max_sigma_xy: float = 100.0
    max_sigma_theta: float = math.pi
    history_s: float = 10.0
    smooth_gps_fixes: int = 3
    alpha: float = 1.0

    def __post_init__(self) -> None:
        for name in ("q_xy", "q_theta", "sigma_v", "sigma_omega", "compass_delay_s", "gps_delay_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"PoseEKFConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("sigma_compass", "sigma_gps", "history_s", "alpha", "max_sigma_xy", "max_sigma_theta"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PoseEKFConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 1 <= self.gps_max_rejects < self.gps_window:
            raise ValueError("PoseEKFConfig: 1 <= gps_max_rejects < gps_window required")
        if self.smooth_gps_fixes < 1:
            raise ValueError("PoseEKFConfig.smooth_gps_fixes must be >= 1")

    @classmethod
    def from_sensors(cls, sensors: Any, kind: str = "atrv_jr", **overrides: Any) -> PoseEKFConfig:
        """Config from a scenario robot's ``sensors`` (``gps.sigma`` m, ``compass.sigma_deg``,
        ``compass.delay_s``); ``kind="blimp"`` starts from :meth:`blimp`. Missing sensors keep defaults."""
        values: dict[str, Any] = {}
        gps = getattr(sensors, "gps", None)
        if gps is not None and getattr(gps, "sigma", None) is not None:
            values["sigma_gps"] = max(float(gps.sigma), 1e-3)
        compass = getattr(sensors, "compass", None)
        if compass is not None:
            if getattr(compass, "sigma_deg", None) is not None:
                values["sigma_compass"] = math.radians(max(float(compass.sigma_deg), 0.05))
            if getattr(compass, "delay_s", None) is not None:
                values["compass_delay_s"] = float(compass.delay_s)
        values.update(overrides)
        return cls.blimp(**values) if kind == "blimp" else cls(**values)

    @classmethod
    def blimp(cls, **overrides: float) -> PoseEKFConfig:
        """Preset for the blimp's planar filter: V is a poor airspeed estimate and the wind drifts the
        envelope sideways, so position process noise is much larger; the yaw-rate gyro is good."""
        base = dict(q_xy=0.1, q_theta=0.001, sigma_v=0.3, sigma_omega=0.02, compass_delay_s=0.1)
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]


@dataclass
class _Step:
    """One filter step: prior from the previous step's posterior with input u, then measurements."""

    t: float
    u: tuple[float, float, float]  # (V, Ω, T) that produced this step's prior; T = 0 for the first step
    F: NDArray[np.float64]
    x_prior: NDArray[np.float64]
    P_prior: NDArray[np.float64]
    x_post: NDArray[np.float64]
    P_post: NDArray[np.float64]
    meas: list[tuple[str, NDArray[np.float64]]] = field(default_factory=list)

    @property
    def has_gps(self) -> bool:
        return any(kind == "gps" for kind, _ in self.meas)


@dataclass(frozen=True)
class SmoothedTrack:
    """Output of :meth:`PoseEKF.smooth`: times (K,), smoothed poses (K, 3) and covariances (K, 3, 3)."""

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    P: NDArray[np.float64]


class PoseEKF:
    """Planar pose EKF (B.12)-(B.17) with delayed-compass re-application and an RTS smoother.

    Typical loop (one call to :meth:`predict` per control tick)::

        ekf = PoseEKF(PoseEKFConfig(), x0=[x, y, th])
        ekf.predict(v_odo, omega_odo, dt)
        ekf.update_compass(theta_compass)      # reading is compass_delay_s old
        if fix is not None: ekf.update_gps(fix)
        x, y, th = ekf.state
    """

    def __init__(
        self,
        config: PoseEKFConfig | None = None,
        x0: ArrayLike | None = None,
        P0: ArrayLike | None = None,
        t0: float = 0.0,
    ) -> None:
        self.config = config if config is not None else PoseEKFConfig()
        self.n_rejected = 0
        #: GPS re-initialisations after a detected divergence (``gps_max_rejects`` fixes gated out in a row)
        self.n_reinit = 0
        self._gps_log: deque[bool] = deque(maxlen=self.config.gps_window)  # True: that fix was gated out
        self.reset(x0, P0, t0)

    # ------------------------------------------------------------------ state
    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None, t0: float = 0.0) -> None:
        """(B.17): x(0|0) = x0 (default 0), P(0|0) = P0 (default α·I). Clears the history."""
        x = np.zeros(3) if x0 is None else np.asarray(x0, dtype=float).reshape(3).copy()
        x[2] = wrap_angle(x[2])
        P = self.config.alpha * np.eye(3) if P0 is None else np.asarray(P0, dtype=float).reshape(3, 3).copy()
        if not np.all(np.isfinite(x)) or not np.all(np.isfinite(P)):
            raise ValueError("PoseEKF: x0 and P0 must be finite")
        P = 0.5 * (P + P.T)
        if np.any(np.linalg.eigvalsh(P) <= 0):
            raise ValueError("PoseEKF: P0 must be positive definite")
        self._hist: deque[_Step] = deque()
        self._hist.append(_Step(t0, (0.0, 0.0, 0.0), np.eye(3), x.copy(), P.copy(), x, P))

    @property
    def state(self) -> NDArray[np.float64]:
        """Current estimate x(k|k) = [x, y, θ] (a copy); θ in (−π, π]."""
        return self._hist[-1].x_post.copy()

    @property
    def cov(self) -> NDArray[np.float64]:
        """Current covariance P(k|k) (a copy)."""
        return self._hist[-1].P_post.copy()

    @property
    def t(self) -> float:
        """Filter time (s): t0 plus the sum of the dt given to :meth:`predict`."""
        return self._hist[-1].t

    # ------------------------------------------------------------- prediction
    def _propagate(
        self, x: NDArray[np.float64], P: NDArray[np.float64], v: float, omega: float, dt: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        c = self.config
        th = x[2]
        ct, st = math.cos(th), math.sin(th)
        x_new = x + np.array([dt * v * ct, dt * v * st, dt * omega])  # (B.6)
        x_new[2] = wrap_angle(x_new[2])
        F = np.array([[1.0, 0.0, -v * st * dt], [0.0, 1.0, v * ct * dt], [0.0, 0.0, 1.0]])  # (B.12)
        B = np.array([[dt * ct, 0.0], [dt * st, 0.0], [0.0, dt]])
        Q = np.diag([c.q_xy, c.q_xy, c.q_theta]) * dt + B @ np.diag([c.sigma_v**2, c.sigma_omega**2]) @ B.T
        P_new = F @ P @ F.T + Q  # (B.15), third line
        return x_new, self._bound(0.5 * (P_new + P_new.T)), F

    def _bound(self, P: NDArray[np.float64]) -> NDArray[np.float64]:
        """P with its position and heading standard deviations capped (``max_sigma_xy``/``_theta``)."""
        c = self.config
        caps = (c.max_sigma_xy**2, c.max_sigma_xy**2, c.max_sigma_theta**2)
        d = np.diag(P)
        if np.all(d <= caps):
            return P
        s = np.sqrt(np.minimum(1.0, np.divide(caps, np.maximum(d, 1e-300))))
        return P * np.outer(s, s)

    def predict(self, v: float, omega: float, dt: float) -> None:
        """Prediction step (B.14) with odometry V (m/s) and Ω (rad/s, CCW positive) over dt seconds."""
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"PoseEKF.predict: dt must be finite and >= 0, got {dt}")
        if not (math.isfinite(v) and math.isfinite(omega)):
            raise ValueError("PoseEKF.predict: v and omega must be finite")
        last = self._hist[-1]
        x, P, F = self._propagate(last.x_post, last.P_post, float(v), float(omega), float(dt))
        u = (float(v), float(omega), float(dt))
        self._hist.append(_Step(last.t + dt, u, F, x, P, x.copy(), P.copy()))
        self._prune()

    def _prune(self) -> None:
        horizon = self._hist[-1].t - self.config.history_s
        while len(self._hist) > 2 and self._hist[1].t < horizon:
            self._hist.popleft()

    # ----------------------------------------------------------------- update
    def _measure(self, kind: str, z: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        c = self.config
        if kind == "compass":
            return _H_COMPASS, np.array([[c.sigma_compass**2]]), z
        if kind == "gps":  # z = (x, y, σ of this fix)
            return _H_GPS, np.eye(2) * float(z[2]) ** 2, z[:2]
        raise ValueError(f"unknown measurement kind {kind!r}")

    def _innovation(self, kind: str, z: NDArray, x: NDArray, H: NDArray) -> NDArray:
        nu = z - H @ x
        if kind == "compass":
            nu = np.array([wrap_angle(nu[0])])
        return nu

    def _apply(self, x: NDArray, P: NDArray, kind: str, z: NDArray) -> tuple[NDArray, NDArray]:
        if kind == "reinit":  # not a measurement: position re-initialised on a GPS fix (gps_max_rejects)
            x, P = x.copy(), P.copy()
            x[:2] = z[:2]
            P[:2, :] = 0.0
            P[:, :2] = 0.0
            P[0, 0] = P[1, 1] = float(z[2]) ** 2
            return x, P
        H, R, z = self._measure(kind, z)
        nu = self._innovation(kind, z, x, H)
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T  # P Hᵀ S⁻¹ (S, P symmetric)
        x_new = x + K @ nu
        x_new[2] = wrap_angle(x_new[2])
        IKH = np.eye(3) - K @ H
        P_new = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form of (B.15), fourth line
        return x_new, 0.5 * (P_new + P_new.T)

    def _gate(self, step: _Step, kind: str, z: NDArray) -> bool:
        gate = self.config.gps_gate if kind == "gps" else self.config.compass_gate
        if gate is None:
            return True
        H, R, z = self._measure(kind, z)
        nu = self._innovation(kind, z, step.x_post, H)
        S = H @ step.P_post @ H.T + R
        d2 = float(nu @ np.linalg.solve(S, nu))
        if d2 > gate:
            log.debug("PoseEKF: %s innovation rejected (d²=%.1f > %.1f)", kind, d2, gate)
            return False
        return True

    def _index_at(self, t_meas: float) -> int:
        """Index of the history step nearest to time t_meas (clamped to the buffered history)."""
        n = len(self._hist)
        if t_meas <= self._hist[0].t:
            if t_meas < self._hist[0].t - 1e-9:
                log.debug(
                    "PoseEKF: measurement at t=%.3f is older than the history; applied at its start", t_meas
                )
            return 0
        best, best_dt = n - 1, math.inf
        for i in range(n - 1, -1, -1):
            d = abs(self._hist[i].t - t_meas)
            if d < best_dt - 1e-12:
                best, best_dt = i, d
            elif self._hist[i].t < t_meas:
                break
        return best

    def _update(self, kind: str, z: NDArray, delay: float) -> bool:
        if delay < 0:
            raise ValueError(f"measurement delay must be >= 0, got {delay}")
        k = self._index_at(self.t - delay)
        step = self._hist[k]
        passed = self._gate(step, kind, z)
        force = not passed and kind == "gps" and sum(self._gps_log) >= self.config.gps_max_rejects
        if not passed and not force:
            self.n_rejected += 1
            if kind == "gps":
                self._gps_log.append(True)
            return False
        if kind == "gps":
            self._gps_log.append(False)
            if force:
                log.info(
                    "PoseEKF: %d of the last %d GPS fixes gated out, this one %.0f m from the estimate: "
                    "diverged, position re-initialised from GPS",
                    sum(self._gps_log),
                    self._gps_log.maxlen,
                    float(np.hypot(*(z[:2] - step.x_post[:2]))),
                )
                self.n_reinit += 1
                self._gps_log.clear()
                kind = "reinit"
        step.meas.append((kind, z))
        step.x_post, step.P_post = self._apply(step.x_post, step.P_post, kind, z)
        # re-run the filter forward from step k with the stored inputs and measurements
        for i in range(k + 1, len(self._hist)):
            prev, cur = self._hist[i - 1], self._hist[i]
            v, omega, dt = cur.u
            cur.x_prior, cur.P_prior, cur.F = self._propagate(prev.x_post, prev.P_post, v, omega, dt)
            x, P = cur.x_prior.copy(), cur.P_prior.copy()
            for mk, mz in cur.meas:
                x, P = self._apply(x, P, mk, mz)
            cur.x_post, cur.P_post = x, P
        return True

    def update_compass(self, theta_meas: float, delay: float | None = None) -> bool:
        """Compass heading (rad, CCW from east) measured ``delay`` s ago (default ``compass_delay_s``).

        Returns False when the reading is rejected by the gate (or is not finite)."""
        if theta_meas is None or not math.isfinite(theta_meas):
            return False
        d = self.config.compass_delay_s if delay is None else float(delay)
        return self._update("compass", np.array([float(theta_meas)]), d)

    def update_gps(
        self, xy: ArrayLike | None, delay: float | None = None, sigma: float | None = None
    ) -> bool:
        """GPS fix in local metres [x, y] (B.10). ``None`` or NaN = drop-out (no update, returns False).
        ``sigma``: this fix's standard deviation per axis (m), e.g. from the receiver's satellite count
        (its HDOP); default ``sigma_gps``.

        Returns True if the fix was applied, False when it was missing or rejected by the χ² gate."""
        if xy is None:
            return False
        z = np.asarray(xy, dtype=float).reshape(-1)[:2]
        if z.shape != (2,) or not np.all(np.isfinite(z)):
            return False
        sg = self.config.sigma_gps if sigma is None else float(sigma)
        if not (math.isfinite(sg) and sg > 0):
            raise ValueError(f"PoseEKF.update_gps: sigma must be finite and > 0, got {sigma}")
        d = self.config.gps_delay_s if delay is None else float(delay)
        return self._update("gps", np.array([z[0], z[1], sg]), d)

    # --------------------------------------------------------------- smoother
    def smooth(self, n_fixes: int | None = None) -> SmoothedTrack:
        """RTS smoother (B.16, with Gᵀ — see the module docstring) from the n-th last GPS fix to now.

        The window starts at the step of the ``n_fixes``-th most recent GPS fix (default
        ``smooth_gps_fixes``), or at the start of the buffered history when there are fewer fixes.
        The last smoothed pose equals the current filtered one; the filter itself is not changed.
        """
        n = self.config.smooth_gps_fixes if n_fixes is None else int(n_fixes)
        if n < 1:
            raise ValueError("n_fixes must be >= 1")
        steps = list(self._hist)
        start, seen = 0, 0
        for i in range(len(steps) - 1, -1, -1):
            if steps[i].has_gps:
                seen += 1
                if seen == n:
                    start = i
                    break
        window = steps[start:]
        K = len(window)
        xs = np.empty((K, 3))
        Ps = np.empty((K, 3, 3))
        xs[-1], Ps[-1] = window[-1].x_post, window[-1].P_post
        for j in range(K - 2, -1, -1):
            cur, nxt = window[j], window[j + 1]
            G = np.linalg.solve(nxt.P_prior, nxt.F @ cur.P_post).T  # P(k|k) Fᵀ P(k+1|k)⁻¹
            dx = xs[j + 1] - nxt.x_prior
            dx[2] = wrap_angle(dx[2])
            xs[j] = cur.x_post + G @ dx
            xs[j, 2] = wrap_angle(xs[j, 2])
            Pj = cur.P_post + G @ (Ps[j + 1] - nxt.P_prior) @ G.T
            Ps[j] = 0.5 * (Pj + Pj.T)
        return SmoothedTrack(np.array([s.t for s in window]), xs, Ps)

    def filtered_track(self) -> SmoothedTrack:
        """The buffered filtered estimates x(k|k), P(k|k) (same layout as :meth:`smooth`)."""
        steps = list(self._hist)
        t = np.array([s.t for s in steps])
        return SmoothedTrack(t, np.array([s.x_post for s in steps]), np.array([s.P_post for s in steps]))


# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AltitudeFilterConfig:
    """1-D constant-velocity Kalman filter on altitude for the blimp.

    sigma_baro: barometric altitude noise (m); q_accel: white-acceleration density (m²/s³), the
    unmodelled vertical acceleration (thermals, buoyancy changes); sigma_accel: noise of the IMU vertical
    acceleration used as input (m/s²), added to the process noise when an acceleration is given;
    baro_gate: χ²(1) gate on the innovation (None = accept all).
    """

    sigma_baro: float = 0.5
    q_accel: float = 0.05
    sigma_accel: float = 0.2
    baro_gate: float | None = None

    def __post_init__(self) -> None:
        if self.sigma_baro <= 0 or self.q_accel < 0 or self.sigma_accel < 0:
            raise ValueError("AltitudeFilterConfig: sigma_baro > 0, q_accel >= 0, sigma_accel >= 0 required")

    @classmethod
    def from_sensors(cls, sensors: Any, **overrides: Any) -> AltitudeFilterConfig:
        """Config from a scenario robot's ``sensors`` (``barometer.sigma`` m)."""
        values: dict[str, Any] = {}
        baro = getattr(sensors, "barometer", None)
        if baro is not None and getattr(baro, "sigma", None) is not None:
            values["sigma_baro"] = max(float(baro.sigma), 1e-3)
        values.update(overrides)
        return cls(**values)


class AltitudeFilter:
    """Kalman filter on [z, ż] fed by the barometer (and optionally the IMU vertical acceleration)."""

    def __init__(
        self,
        config: AltitudeFilterConfig | None = None,
        z0: float = 0.0,
        vz0: float = 0.0,
        P0: ArrayLike | None = None,
    ) -> None:
        self.config = config if config is not None else AltitudeFilterConfig()
        self.x = np.array([float(z0), float(vz0)])
        if P0 is None:
            self.P = np.diag([self.config.sigma_baro**2 * 4.0, 1.0])
        else:
            self.P = np.asarray(P0, dtype=float).reshape(2, 2).copy()

    @property
    def z(self) -> float:
        return float(self.x[0])

    @property
    def vz(self) -> float:
        return float(self.x[1])

    @property
    def cov(self) -> NDArray[np.float64]:
        return self.P.copy()

    def predict(self, dt: float, az: float | None = None) -> None:
        """Propagate dt seconds; ``az`` = IMU vertical acceleration (gravity removed), None = unknown."""
        if dt < 0:
            raise ValueError("AltitudeFilter.predict: dt must be >= 0")
        c = self.config
        F = np.array([[1.0, dt], [0.0, 1.0]])
        a = 0.0 if az is None else float(az)
        self.x = F @ self.x + np.array([0.5 * dt * dt, dt]) * a
        q = c.q_accel + (0.0 if az is None else c.sigma_accel**2)
        Q = q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        self.P = F @ self.P @ F.T + Q

    def update(self, z_meas: float | None) -> bool:
        """Barometric altitude (m). None/NaN = no reading. Returns True if applied."""
        if z_meas is None or not math.isfinite(z_meas):
            return False
        H = np.array([1.0, 0.0])
        S = float(H @ self.P @ H) + self.config.sigma_baro**2
        nu = float(z_meas) - self.x[0]
        if self.config.baro_gate is not None and nu * nu / S > self.config.baro_gate:
            return False
        K = self.P @ H / S
        self.x = self.x + K * nu
        IKH = np.eye(2) - np.outer(K, H)
        self.P = IKH @ self.P @ IKH.T + np.outer(K, K) * self.config.sigma_baro**2
        return True
