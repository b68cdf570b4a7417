"""The product filter: an EKF constrained to the hinge, in the leaf frame (docs/mounting.md).

State (SI units, rad):

    theta   leaf angle, 0 closed                      omega   dtheta/dt      alpha   domega/dt
    b       gyro z bias left after calibration        k       gyro z scale error
    o_x,o_y accelerometer offsets (g) that do not turn with the leaf
    s_r     relative error of r (tape measure) and of the y accelerometer scale
    s_x     x accelerometer scale relative to y
    mu      non-orthogonality of the accelerometer's y axis toward x (rad)
    d       lever arm (m): the board's offset along the leaf normal x from the hinge axis, plus
            what an in-plane rotation beta of the board does (R(-beta) p = (d - beta r, ...))

Process (constant angular acceleration, white jerk of density q_j; bias random walk q_b; offsets
random walk q_o; k, s_r, s_x constant):

    theta' = theta + omega dt + alpha dt²/2,  omega' = omega + alpha dt,  alpha' = alpha

Measurements, every sample (gyro offset-corrected, rad/s; accelerometer in g):

    gyro_z = (1 + k) omega + b
    f      = M (kin + Rz(theta)ᵀ c_true) + o,   M = [[1 + s_x, 0], [mu, 1]]
    kin    = [rho alpha - delta omega²,  rho omega² + delta alpha]     (rigid body, p = (d, -r, 0))
    rho    = r (1 + s_r) / g,  delta = d / g,  c_true = M⁻¹ (u0_xy - o)  (the part of u0 that turns)

(the y scale and a common in-plane rotation of the accelerometer are already in the measured u0, so
M needs only the x scale relative to y and the skew between the axes).

u0 is the calibrated rest specific force (thesis §5.4). For a window c ≈ (0, ∓1 g): gravity gives
theta absolutely and, through the gyro's integral, k; o is the zero-g offset, learned as the leaf
turns. For a door c is the hinge tilt, a few mg (prior: the plumb tolerance), which turns with the
leaf; treating it as white noise instead lets a slow opening read a 5 mg tilt as a centripetal term
and a 4 % gyro scale error. (`rotating=False` keeps the older non-turning model: the whole of u0_xy
as offsets and the tilt as extra variance (tilt_sd · 2 sin(theta/2))².)

The lever arm d is what makes the centripetal term usable for the gyro scale on a door: without
it, d·alpha (±5 cm × 5 rad/s² = ±25 mg at a push) is read as a scale error or rejected by the gate.
An in-plane rotation beta of the board is the same as a lever arm -beta·r (R(-beta) p), so d also
absorbs the mounting and the accelerometer's common in-plane misalignment.

Both sensors are read through the chip's low-pass filters, which delay them by tau_g and tau_a:
the gyro measures (1 + k) omega(t - tau_g) ≈ (1 + k)(omega - tau_g alpha) + b, the accelerometer the
state at theta - tau_a omega, omega - tau_a alpha (left out, that lag reads as a scale error).

Pseudo-measurements: zero velocity (omega = 0, alpha = 0) while the stillness detector says still,
which makes b observable; for a door, the mean accelerometer over the start of a rest
(`update_rest`: where the turning tilt has gone, theta's own lever through it counted as noise);
the frame (theta >= 0: the leaf cannot pass its stop) when at rest below
0; and `rezero` for a confirmed latched closing. The accelerometer update is gated by its
innovation (chi-square, 2 dof) so an impact's ringing cannot drag the angle; a gyro innovation
beyond its gate is a real jolt the jerk model cannot follow, so the rate variance is opened to it.
The EKF equations are written out with numpy (filterpy's recursion, eq. 3.21, without its per-call
overhead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.estimation.noise import G0

TH, OM, AL, BG, KG, OX, OY, SR, SX, MU, LD = range(11)
DIM = 11
STATE_NAMES = ("theta", "omega", "alpha", "b", "k", "o_x", "o_y", "s_r", "s_x", "mu", "d")
CALIBRATION = np.array([KG, OX, OY, SR, SX, MU, LD])  # constant or slow: learned over many samples
LEARNED = np.array([BG, KG, OX, OY, SR, SX, MU, LD])  # all but the leaf's motion (theta, omega, alpha)


@dataclass(frozen=True, slots=True)
class ProcessNoise:
    """Continuous-time densities, each from physics or the datasheet (derivations in docs/estimation.md)."""

    jerk: float  # rad²/s⁵: a push changes alpha by up to ~20 rad/s² within ~0.1 s -> 20²/0.1
    bias: float  # rad²/s³: 0.05 dps/°C × 3 °C per 10 min, as a random walk matched at 600 s
    offset: float  # g²/s: 0.5 mg/°C × the same temperature swing

    @classmethod
    def physical(cls) -> ProcessNoise:
        alpha_max, rise = 20.0, 0.1
        drift_dps = 0.05 * 3.0  # over the matching time
        t_match = 600.0
        return cls(
            jerk=alpha_max**2 / rise,
            bias=(math.radians(drift_dps)) ** 2 / t_match,
            offset=(0.5e-3 * 3.0) ** 2 / t_match,
        )


@dataclass(frozen=True, slots=True)
class Prior:
    """Initial mean and standard deviation of the states that are not zero at a calibrated rest."""

    theta_sd: float  # rad
    bias_sd: float  # rad/s: standard error of the calibrated offset
    k_sd: float  # gyro sensitivity tolerance (±2 % uniform -> 2 %/sqrt(3))
    o_mean: tuple[float, float]
    o_sd: tuple[float, float]
    s_r_sd: float
    s_x_sd: float
    mu_sd: float
    d_sd: float  # m: lever arm (installation) and in-plane board rotation times r


class HingeEKF:
    """Eleven-state hinge EKF; `step` runs one sample, the pseudo-measurements are separate calls."""

    def __init__(self, radius_m: float, rest_xy: tuple[float, float], r_acc: tuple[float, float],
                 r_gyro: float, prior: Prior, q: ProcessNoise, acc_gate: float, gyro_gate: float,
                 kin_rel_sd: float, rotating: bool = True, tilt_sd: float = 0.0,
                 tau_gyro: float = 0.0, tau_acc: float = 0.0, acc_informs_angle: bool = True,
                 kinematic_ratio: float = math.inf) -> None:
        if not radius_m > 0:
            raise ValueError(f"hinge EKF: radius must be positive, not {radius_m}")
        self.r = float(radius_m)
        self.u0 = np.array(rest_xy, dtype=float)
        self.r_acc = np.array(r_acc, dtype=float)
        self.r_gyro = float(r_gyro)
        self.q = q
        self.acc_gate = acc_gate
        self.gyro_gate = gyro_gate
        self.rotating = rotating
        self.acc_informs_angle = acc_informs_angle
        self._eye = np.eye(DIM)
        self.tau_gyro, self.tau_acc = tau_gyro, tau_acc
        self.tilt_sd = tilt_sd
        self.kin_rel_sd = kin_rel_sd  # leaf flex / vibration: model error as a fraction of r alpha, r omega²
        self.x = np.zeros(DIM)
        self.x[OX], self.x[OY] = prior.o_mean
        sd = np.array([prior.theta_sd, 1e-4, 1e-3, prior.bias_sd, prior.k_sd,
                       prior.o_sd[0], prior.o_sd[1], prior.s_r_sd, prior.s_x_sd, prior.mu_sd, prior.d_sd])
        self.P = np.diag(sd**2)
        self._f = np.eye(DIM)
        self._walk = np.array([BG, OX, OY])  # random-walk states and their densities
        self._walk_q = np.array([q.bias, q.offset, q.offset])
        self.acc_nis = 0.0
        self.gyro_nis = 0.0
        self.motion_var = 0.0  # g²: what a moving leaf adds to the accelerometer (set by the caller)
        # innovation variance above this many times the noise: the sample is about the motion
        self.kinematic_ratio = kinematic_ratio
        self.acc_rejected = False
        self.acc_probe_ok = False  # the last accelerometer sample passed the gate on both axes
        # False after a collision until the leaf has been still again: its modes still ring and the
        # gyro aliases their surface rotation, which the rigid-body model would read as scale,
        # skew and lever arm (set by the caller)
        self.learn_calibration = True

    # -- time update ---------------------------------------------------------------------------
    def predict(self, dt: float, at_rest: bool = False) -> None:
        """Constant-alpha transition over dt (board clock) with jerk noise."""
        x, f = self.x, self._f
        dt2 = dt * dt
        x[TH] += x[OM] * dt + 0.5 * x[AL] * dt2
        x[OM] += x[AL] * dt
        f[TH, OM], f[TH, AL], f[OM, AL] = dt, 0.5 * dt2, dt
        p = f @ self.P @ f.T
        qj = self.q.jerk
        dt3 = dt2 * dt
        if at_rest:
            # From rest a push starts smoothly (band-limited far below the sample rate): jerk
            # constant over the step, so theta cannot wander between samples on its own while
            # omega and alpha keep the full density to follow a push that begins now.
            g = np.array([dt3 / 6.0, dt2 / 2.0, dt])
            p[:3, :3] += (qj / dt) * np.outer(g, g)
        else:
            # white jerk of density q_j integrated over dt (the constant-acceleration model's Q)
            p[:3, :3] += qj * np.array([[dt3 * dt2 / 20.0, dt3 * dt / 8.0, dt3 / 6.0],
                                        [dt3 * dt / 8.0, dt3 / 3.0, dt2 / 2.0],
                                        [dt3 / 6.0, dt2 / 2.0, dt]])
        self.P = p
        self._random_walks(dt)

    def _random_walks(self, dt: float) -> None:
        """The bias and offsets' random walks over dt (q_b, q_o)."""
        self.P[self._walk, self._walk] += self._walk_q * dt

    # -- measurement updates -------------------------------------------------------------------
    def _update(self, ph: np.ndarray, s: float, innovation: float) -> None:
        """Kalman update with one scalar measurement (eq. 3.21a-e), given P hᵀ and its variance."""
        k = ph / s
        self.x += k * innovation
        self.P -= np.outer(k, ph)

    def _unit_update(self, j: int, innovation: float, r: float) -> float:
        """Scalar measurement of state j itself (h = e_j); returns the NIS."""
        ph = self.P[:, j].copy()
        s = ph[j] + r
        self._update(ph, s, innovation)
        return innovation * innovation / s

    def update_gyro(self, gz: float) -> None:
        """gyro_z = (1 + k) (omega - tau_g alpha) + b: the chip's low-pass delays the rate by tau_g."""
        x, p, tau = self.x, self.P, self.tau_gyro
        h_om = 1.0 + x[KG]
        w_d = x[OM] - tau * x[AL]
        nu = gz - (h_om * w_d + x[BG])
        h = np.zeros(DIM)
        h[OM], h[AL], h[BG], h[KG] = h_om, -h_om * tau, 1.0, w_d
        ph = p @ h
        s = float(h @ ph) + self.r_gyro
        self.gyro_nis = nu * nu / s
        if self.gyro_nis > self.gyro_gate:
            # A jolt (hard shove) outruns the jerk model: open the rate variance to what the
            # innovation says, then follow the gyro.
            p[OM, OM] += (nu * nu - s) / h_om**2
            ph = p @ h
            s = float(h @ ph) + self.r_gyro
        self._update(ph, s, nu)

    def measure_acc(self) -> tuple[np.ndarray, np.ndarray]:
        """Predicted (f_x, f_y) and their 2×DIM Jacobian at the current state."""
        x = self.x
        tau = self.tau_acc  # the accelerometer chain's delay: f is f(t - tau)
        th, om, al = x[TH] - tau * x[OM], x[OM] - tau * x[AL], x[AL]
        sx1 = 1.0 + x[SX]
        rho = self.r * (1.0 + x[SR]) / G0
        delta = x[LD] / G0
        om2 = om * om
        # rigid-body acceleration of the point p = (d, -r, 0): alpha ẑ×p - omega² p (docs/mounting.md)
        k_t = rho * al - delta * om2  # tangential (leaf normal x)
        k_c = rho * om2 + delta * al  # centripetal (toward the hinge, y)
        hm = np.zeros((2, DIM))
        mu = x[MU]
        # d(k_t)/d(alpha, omega, s_r, d) and d(k_c)/d(...)
        dkt = {AL: rho, OM: -2.0 * delta * om, SR: self.r * al / G0, LD: -om2 / G0}
        dkc = {AL: delta, OM: 2.0 * rho * om, SR: self.r * om2 / G0, LD: al / G0}
        if not self.rotating:  # door: the rest x-y does not turn (see module doc)
            fx = sx1 * k_t + self.u0[0] + x[OX]
            fy = mu * k_t + k_c + self.u0[1] + x[OY]
            for j in (AL, OM, SR, LD):
                hm[0, j] = sx1 * dkt[j]
                hm[1, j] = mu * dkt[j] + dkc[j]
            hm[0, OX] = 1.0
            hm[0, SX] = k_t
            hm[1, OY] = 1.0
            hm[1, MU] = k_t
            return np.array([fx, fy]), self._delay_chain(hm)
        c_x, c_y = self.u0[0] - x[OX], self.u0[1] - x[OY]
        cxt = c_x / sx1  # c_true = M⁻¹ c
        cyt = c_y - mu * cxt
        ct, st = math.cos(th), math.sin(th)
        gx = ct * cxt + st * cyt
        gy = -st * cxt + ct * cyt
        a_t = k_t + gx
        fx = sx1 * a_t + x[OX]
        fy = mu * a_t + k_c + gy + x[OY]
        # partials of (cxt, cyt) by o_x, o_y, s_x, mu, then of (gx, gy) by the chain rule
        d_cxt = {OX: -1.0 / sx1, OY: 0.0, SX: -cxt / sx1, MU: 0.0}
        d_cyt = {OX: mu / sx1, OY: -1.0, SX: mu * cxt / sx1, MU: -cxt}
        for j in (OX, OY, SX, MU):
            dgx = ct * d_cxt[j] + st * d_cyt[j]
            dgy = -st * d_cxt[j] + ct * d_cyt[j]
            hm[0, j] = sx1 * dgx
            hm[1, j] = mu * dgx + dgy
        hm[0, OX] += 1.0
        hm[1, OY] += 1.0
        hm[0, SX] += a_t
        hm[1, MU] += a_t
        hm[0, TH] = sx1 * gy
        hm[1, TH] = mu * gy - gx
        for j in (AL, OM, SR, LD):
            hm[0, j] = sx1 * dkt[j]
            hm[1, j] = mu * dkt[j] + dkc[j]
        return np.array([fx, fy]), self._delay_chain(hm)

    def _delay_chain(self, hm: np.ndarray) -> np.ndarray:
        """Columns for theta_d = theta - tau omega, omega_d = omega - tau alpha back to the states."""
        tau = self.tau_acc
        if tau:
            hm[:, AL] -= tau * hm[:, OM]
            hm[:, OM] -= tau * hm[:, TH]
        return hm

    def _acc_var(self) -> tuple[float, float]:
        """Accelerometer variances: calibrated noise, the rigid-body model's residual, a door's tilt."""
        x = self.x
        kin = self.kin_rel_sd * self.r / G0
        r0 = self.r_acc[0] + self.motion_var + (kin * x[AL]) ** 2
        r1 = self.r_acc[1] + self.motion_var + (kin * x[OM] ** 2) ** 2
        if not self.rotating:
            tilt = (self.tilt_sd * 2.0 * math.sin(0.5 * x[TH])) ** 2
            r0 += tilt
            r1 += tilt
        return r0, r1

    def update_acc(self, fx: float, fy: float, mode: str = "gate") -> bool:
        """Accelerometer update; returns whether any of it was applied.

        The two axes are applied one after the other, f_x first, each linearised at the state the
        previous one left: f_x carries r·alpha and so fixes alpha, and f_y's d·alpha and
        rho·omega² are products of uncertain states that a joint linearisation at a lagging alpha
        (a push just starting) would misjudge by tens of mg and reject (a one-pass iterated EKF).
        mode "gate": each axis is applied unless its NIS exceeds the 1-dof gate; "force": applied
        regardless (the stillness detector vouches for the sample); "probe": only the NIS is computed.
        """
        z = (fx, fy)
        self.acc_nis = 0.0
        self.acc_rejected = False
        self.acc_probe_ok = True
        applied = False
        for axis in (0, 1):
            pred, hm = self.measure_acc()
            h = hm[axis]
            nu = z[axis] - pred[axis]
            r = self._acc_var()[axis]
            ph = self.P @ h
            s = float(h @ ph) + r
            nis = nu * nu / s
            self.acc_nis += nis
            self.acc_probe_ok = self.acc_probe_ok and nis <= self.acc_gate
            if mode == "probe" or (mode == "gate" and nis > self.acc_gate):
                self.acc_rejected = True
                continue
            applied = True
            k = ph / s
            consider = s > self.kinematic_ratio * r or not self.learn_calibration
            if consider:
                # The sample's innovation is mostly the leaf's own motion (alpha is uncertain: a
                # push starts, a hand strikes, a stop is hit): it informs the kinematic states only.
                # Handing it to the slowly learned calibration states too would let the jerk
                # model's linearisation error pass for a scale, skew or lever arm.
                k[CALIBRATION] = 0.0
            if not self.acc_informs_angle:
                # Schmidt "consider" update: theta is not corrected by this measurement.
                k[TH] = 0.0
            if consider or not self.acc_informs_angle:
                # the Joseph form keeps P consistent with the suboptimal gain
                ikh = self._eye - np.outer(k, h)
                self.x += k * nu
                self.P = ikh @ self.P @ ikh.T + r * np.outer(k, k)
                continue
            self.x += k * nu
            self.P -= np.outer(k, ph)
        return applied

    def update_rest(self, fx: float, fy: float, var: tuple[float, float]) -> bool:
        """A door's mean accelerometer over the start of a rest (variances `var` of that mean).

        At rest f = M Rz(theta)ᵀ c_true + o: it pins where the turning hinge tilt has gone, which
        the swing's samples confuse with the centripetal term (a few mg of tilt against the
        sub-mg that a scale error makes of rho omega²): through the swing's correlations it
        corrects o, k, s_r, s_x and so the angle. The direct lever of theta, |c| ≈ a few mg per
        radian, is left out of h and its present uncertainty is counted as noise instead: read
        through it, a hundredth of a mg of offset drift would move the angle by a tenth of a
        degree. Each axis is gated (1 dof); returns whether any of it was applied.
        """
        applied = False
        for axis, z in ((0, fx), (1, fy)):
            pred, hm = self.measure_acc()
            h = hm[axis].copy()
            r = var[axis] + h[TH] ** 2 * self.P[TH, TH]
            h[TH] = 0.0
            nu = z - pred[axis]
            ph = self.P @ h
            s = float(h @ ph) + r
            if nu * nu / s > self.acc_gate:
                continue
            applied = True
            self._update(ph, s, nu)
        return applied

    def rest_block(self, duration_s: float, gz_mean: float, samples: int) -> None:
        """`samples` still samples over `duration_s` at once: what their steps would do, collapsed.

        At rest omega = alpha = 0 (the ZUPT after each sample pins them to the detector's
        resolution), so theta does not move and the jerk noise the steps would add is taken back by
        each ZUPT; what is left is the random walks over the whole span and the gyro, which then
        reads its bias alone: mean(gyro_z) = b + noise of variance r_gyro / samples (m independent
        samples of b). The bias update reaches theta through their correlation (what the swing
        integrated with the old bias), exactly as the per-sample updates do. A mean beyond the gate
        is not a rest (the caller's detector would have ended it) and is left out.
        """
        if samples < 1 or not duration_s > 0:
            return
        self._random_walks(duration_s)
        nu = gz_mean - self.x[BG]
        r = self.r_gyro / samples
        self.gyro_nis = nu * nu / (self.P[BG, BG] + r)
        if self.gyro_nis <= self.gyro_gate:
            self._unit_update(BG, nu, r)

    def zero_velocity(self, omega_sd: float, alpha_sd: float, learn: bool = True) -> None:
        """ZUPT: the leaf is still, omega = 0 and alpha = 0 within the detector's resolution.

        With `learn` False it is a consider update for the calibration states (the gyro bias still
        learns): a door at rest shows no scale, lever or misalignment, and what its ZUPT corrects is
        the motion the filter last integrated. On a closed door shaken on its seals (the soak's air
        pressure, ~0.07 deg/s at 12 Hz) that is a leaf mode the stillness test keeps interrupting;
        through omega's correlation with k each ZUPT moved k the same way (+0.9 % in 5 minutes on a
        synthetic leaf).
        """
        update = self._unit_update if learn else self._unit_consider
        update(OM, -self.x[OM], omega_sd**2)
        update(AL, -self.x[AL], alpha_sd**2)

    def _unit_consider(self, j: int, innovation: float, r: float) -> None:
        """`_unit_update` with the calibration states' gain held at 0 (Schmidt), Joseph form for
        h = e_j: P - k phᵀ - ph kᵀ + s k kᵀ."""
        ph = self.P[:, j].copy()
        s = ph[j] + r
        k = ph / s
        k[CALIBRATION] = 0.0
        self.x += k * innovation
        self.P += s * np.outer(k, k) - np.outer(k, ph) - np.outer(ph, k)

    def set_angle(self, angle_rad: float, sd_rad: float) -> None:
        """theta = angle_rad within sd_rad: the frame stop, or a confirmed latched closing."""
        self._unit_update(TH, angle_rad - self.x[TH], sd_rad**2)

    def reset_angle(self, angle_rad: float, sd_rad: float) -> None:
        """theta := angle_rad with variance sd_rad², uncorrelated with the other states."""
        self.x[TH] = angle_rad
        self.P[TH, :] = 0.0
        self.P[:, TH] = 0.0
        self.P[TH, TH] = sd_rad * sd_rad

    def learned(self) -> tuple[np.ndarray, np.ndarray]:
        """The bias and calibration states and their covariance (copies): what outlives a track."""
        j = LEARNED
        return self.x[j].copy(), self.P[np.ix_(j, j)].copy()

    def adopt(self, learned: tuple[np.ndarray, np.ndarray]) -> None:
        """Take another filter's `learned` states at this instant; angle, rate and acceleration stay
        this filter's, uncorrelated with them."""
        x, p = learned
        j = LEARNED
        self.x[j] = x
        self.P[j, :] = 0.0
        self.P[:, j] = 0.0
        self.P[np.ix_(j, j)] = p

    def hold(self, duration_s: float, omega_sd: float, alpha_sd: float) -> None:
        """The leaf held where it is for `duration_s` (a gap in the samples on an unmoved leaf): the
        random walks go on, omega = alpha = 0 within the given resolution."""
        self._random_walks(duration_s)
        self.stop(omega_sd, alpha_sd)

    def stop(self, omega_sd: float, alpha_sd: float) -> None:
        """A collision: the leaf's rate is gone (0 within the rebound), decorrelated from the rest."""
        for j, sd in ((OM, omega_sd), (AL, alpha_sd)):
            self.x[j] = 0.0
            self.P[j, :] = 0.0
            self.P[:, j] = 0.0
            self.P[j, j] = sd * sd

    def symmetrize(self) -> None:
        self.P = 0.5 * (self.P + self.P.T)

    def step(self, dt: float, gz: float | None, acc: tuple[float, float] | None,
             acc_mode: str = "gate", at_rest: bool = False) -> None:
        """Predict over dt, then the gyro (None: unusable) and accelerometer (None: unusable) updates.

        at_rest: the leaf was still up to the last sample (see `predict`).
        """
        if dt > 0:
            self.predict(dt, at_rest)
        if gz is not None:
            self.update_gyro(gz)
        if acc is not None:
            self.update_acc(acc[0], acc[1], acc_mode)
        else:
            self.acc_rejected = True
            self.acc_probe_ok = False
        self.symmetrize()
