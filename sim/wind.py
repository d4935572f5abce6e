r"""Wind disturbance of the paper: drag (7), mean wind plus Von Karman turbulence (8).

Pure numpy/scipy (no PyBullet, no I/O). Everything is in the inertial NED frame, SI units.

Equation index
--------------
* Eq. (7)  drag, per inertial axis i in {x, y, z}:
  delta_i = -1/2 rho c_i eps_i (d_dot_i - v_w,i)^2 sign(d_dot_i - v_w,i)   (:func:`drag_force`)
* Eq. (8)  wind v_w,i = v_bar_w,i + gamma_i: mean wind plus turbulence gamma    (:class:`WindModel`)
* MIL-HDBK-1797 low-altitude (h < 1000 ft) scale lengths and intensities, h in feet:
  L_u = h / (0.177 + 0.000823 h)^1.2, 2 L_v = L_u, 2 L_w = h, sigma_w = 0.1 W20,
  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4                        (:func:`mil_low_altitude`)
* MIL-HDBK-1797 Von Karman rational forming filters (Campbell's approximations), tau_u = L_u/V,
  tau_v = 2 L_v/V, tau_w = 2 L_w/V:
  H_u(s) = sigma_u sqrt(2 L_u/(pi V)) (1 + 0.25 tau_u s) / (1 + 1.357 tau_u s + 0.1987 tau_u^2 s^2)
  H_v(s) = sigma_v sqrt(2 L_v/(pi V)) (1 + 2.7478 tau_v s + 0.3398 tau_v^2 s^2)
           / (1 + 2.9958 tau_v s + 1.9754 tau_v^2 s^2 + 0.1539 tau_v^3 s^3), H_w likewise
                                                                                 (:func:`von_karman_tf`)
* Dryden filters for comparison (same notation): H_u = sigma_u sqrt(2 L_u/(pi V)) / (1 + tau_u s),
  H_v = sigma_v sqrt(2 L_v/(pi V)) (1 + sqrt(3) tau_v s) / (1 + tau_v s)^2       (:func:`dryden_tf`)
* Exact discretisation (Van Loan): Phi = e^{A T}, Q_d = int_0^T e^{A s} B S B^T e^{A^T s} ds,
  stationary covariance A P + P A^T + S B B^T = 0, x_{k+1} = Phi x_k + L_d eta_k, y_k = C x_k,
  sampled one-sided PSD G(f) = 2T C (zI - Phi)^{-1} Q_d (z*I - Phi^T)^{-1} C^T, z = e^{j 2 pi f T}
                                                                                 (:func:`discretise`)

Modelling choices (the same text as docs/reproduction.md §1 Wind)
-----------------------------------------------------------------
* **Airspeed V.** The frozen turbulence field is carried past the hovering vehicle by the mean
  wind, so V = max(|mu|, wind.airspeed_floor) with mu = wind.mean the nominal mean-wind vector
  (paper: (5, 5, 2) m/s, so V = 7.348 m/s; the 1 m/s floor keeps the filters defined in calm
  scenarios). V is fixed for the whole run: neither the 1 Hz mean-wind redraws nor the vehicle's
  own motion (about 0.03 m/s) retune the filters, so the turbulence is a stationary process.
  V sets only the bandwidth (tau_u = L_u/V = 3.14 s, tau_w = 2 L_w/V = 0.41 s), not the variance.
* **Altitude for the scale lengths.** h = wind.altitude (default 2.5 m = z_d, the hover height
  above the target plane), clipped from below at wind.altitude_floor = 3.048 m = 10 ft as JSBSim
  does (the MIL low-altitude curves start at 10 ft). The formulas are evaluated in feet and the
  lengths returned in metres. Paper values (W20 = 15 m/s, h clipped to 10 ft): L_u = 23.06 m,
  L_v = 11.53 m, L_w = 1.524 m (MIL-HDBK-1797 notation: 2 L_v = L_u, 2 L_w = h; identical
  filters to MIL-F-8785C), sigma_u = sigma_v = 2.944 m/s, sigma_w = 1.50 m/s; each sigma is
  multiplied by wind.turbulence_scale.
* **Noise normalisation.** The filters are driven by white noise of two-sided PSD pi
  (:data:`NOISE_PSD`), which makes the output variance what the one-sided MIL spectrum
  integrates to: sigma^2 for Dryden, and 0.9687 sigma_u^2 / 0.9623 sigma_{v,w}^2 for the Von
  Karman rational approximations (independent of V, L and sigma).
* **Discretisation and start.** Exact (Van Loan) on the sample grid dt, so the sampled process has
  exactly the covariance of the continuous one at the sample instants. Each filter starts in
  stationarity, x_0 ~ N(0, P), and runs from t = 0, so there is no start-up transient when the
  wind window opens.
* **u/v/w -> x/y/z.** wind.gust_axes = "wind_aligned" (default): u along the nominal mean-wind
  azimuth psi_w = atan2(mu_E, mu_N) (45 deg for the paper), v horizontal and 90 deg to the right
  of it, w down: gamma = R_z(psi_w) [u, v, 0]^T + [0, 0, w]^T (psi_w = 0 if mu has no horizontal
  part). "ned" maps u, v, w -> N, E, D directly.
* **Mean wind.** v_bar = mu + mean_std * n_j, n_j ~ N(0, I) drawn at wind.mean_rate_hz (1 Hz) from
  seeds[3], draw j for t in [j/rate, (j+1)/rate). wind.mean_interp = "hold" (default, the paper's
  "sampled at 1 Hz"): each draw is held for its whole interval (piecewise constant, ZOH);
  "linear": linear interpolation between draw j at j/rate and draw j+1 at (j+1)/rate.
* **Gate.** mean and gust are the processes themselves, ungated; the wind that blows is
  wind = gate * (mean + gust) with gate = 1 for wind.start <= t <= wind.end (20-60 s), else 0.
  wind.enabled = false makes mean, gust, gate and wind all zero.
* **Time grid.** Everything is precomputed on t_k = k dt for [0, duration]; WindModel.sample(t)
  holds sample k = floor(t/dt + 1e-9) (clamped to the last sample past the end).
* **Determinism.** One np.random.default_rng(seed) per channel (u, v, w: seeds[0..2]; mean wind:
  seeds[3]). A shorter run is an exact prefix of a longer one with the same seeds and dt.
* **Vectorised generation.** x_{k+1} = Phi x_k + L_d eta_k is split into one SISO filter per noise
  input plus the free response of x_0 (all sharing the denominator det(zI - Phi)); the numerators
  come from the Markov parameters C Phi^k L_d, the common denominator runs as second-order
  sections (scipy.signal.sosfilt) built from the eigenvalues of Phi. This is exactly the state
  recursion (to ~1e-10 relative) at C speed.

References
----------
[P] Non-singular Fast Terminal Adaptive Visual Tracking Control with Reduced Tuning Parameters for
an Aerial Vehicle Under Perturbations, Eq. (7)-(8). MIL-HDBK-1797 / MIL-F-8785C turbulence models;
C. F. Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal

from flightcore.config import VehicleParams, WindParams
from flightcore.state import WindSample

log = logging.getLogger(__name__)

FT = 0.3048
"""One foot in metres."""
NOISE_PSD = math.pi
"""Two-sided PSD of the white noise driving the forming filters (gives var y = integral of Phi)."""
MIL_LOW_ALTITUDE_MAX = 1000.0 * FT
"""Upper end of the MIL low-altitude model [m]."""
AXES = ("u", "v", "w")
_GRID_EPS = 1e-9  # tolerance of floor(t/dt) and of the gate comparison on the sample grid


# --------------------------------------------------------------------------------------------
# Drag, Eq. (7)


def drag_force(vel_ned, wind_ned, vehicle: VehicleParams, rho: float) -> tuple[float, float, float]:
    """Aerodynamic drag on the vehicle, Eq. (7), inertial NED.

    Parameters
    ----------
    vel_ned : 3 floats, vehicle velocity d_dot, NED [m/s]
    wind_ned : 3 floats, wind velocity v_w, NED [m/s]
    vehicle : drag coefficients c_i [-] and areas eps_i [m^2] per inertial axis
    rho : air density [kg/m^3]

    Returns
    -------
    (delta_x, delta_y, delta_z) [N], NED, opposite in sign to the relative velocity d_dot - v_w.
    """
    c, e = vehicle.drag_coefficients, vehicle.drag_areas
    # -(r^2 sign r) = w_rel |w_rel| with the air's velocity relative to the vehicle w_rel = -r
    # (written this way so that still air gives +0.0 rather than -0.0)
    ax = wind_ned[0] - vel_ned[0]
    ay = wind_ned[1] - vel_ned[1]
    az = wind_ned[2] - vel_ned[2]
    return (0.5 * rho * c[0] * e[0] * ax * abs(ax),  # Eq. (7), x
            0.5 * rho * c[1] * e[1] * ay * abs(ay),  # Eq. (7), y
            0.5 * rho * c[2] * e[2] * az * abs(az))  # Eq. (7), z


def drag_force_array(vel_ned: np.ndarray, wind_ned: np.ndarray, vehicle: VehicleParams,
                     rho: float) -> np.ndarray:
    """Vectorised :func:`drag_force`: (N, 3) velocities and winds, NED [m/s] -> (N, 3) drag [N]."""
    k = 0.5 * rho * np.asarray(vehicle.drag_coefficients) * np.asarray(vehicle.drag_areas)
    air = np.asarray(wind_ned, dtype=float) - np.asarray(vel_ned, dtype=float)  # = -(d_dot - v_w)
    return k * air * np.abs(air)  # Eq. (7)


# --------------------------------------------------------------------------------------------
# MIL-HDBK-1797 low-altitude turbulence


def mil_low_altitude(altitude_m: float, w20: float, altitude_floor_m: float
                     ) -> tuple[float, float, float, float, float, float]:
    """Low-altitude scale lengths and intensities, MIL-HDBK-1797 form.

    Parameters
    ----------
    altitude_m : height above ground h [m]; clipped to >= altitude_floor_m, must stay below 1000 ft
    w20 : wind speed at 20 ft [m/s] (any unit: the sigmas come out in it)
    altitude_floor_m : lower clip of h [m] (10 ft = 3.048 m as JSBSim)

    Returns
    -------
    (L_u, L_v, L_w, sigma_u, sigma_v, sigma_w): lengths [m] in MIL-HDBK-1797 notation
    (2 L_v = L_u, 2 L_w = h), intensities in the unit of w20.
    """
    if not (math.isfinite(altitude_m) and altitude_m > 0.0):
        raise ValueError(f"altitude_m = {altitude_m!r} must be a positive finite height")
    if not (math.isfinite(altitude_floor_m) and altitude_floor_m >= 0.0):
        raise ValueError(f"altitude_floor_m = {altitude_floor_m!r} must be >= 0")
    if not (math.isfinite(w20) and w20 >= 0.0):
        raise ValueError(f"w20 = {w20!r} must be >= 0")
    h_m = max(altitude_m, altitude_floor_m)
    if h_m >= MIL_LOW_ALTITUDE_MAX:
        raise ValueError(f"altitude {h_m!r} m is not below 1000 ft: outside the low-altitude model")
    h = h_m / FT  # the MIL formulas take feet
    base = 0.177 + 0.000823 * h
    L_u = h / base ** 1.2 * FT
    L_v = 0.5 * L_u
    L_w = 0.5 * h * FT
    sigma_w = 0.1 * w20
    sigma_u = sigma_w / base ** 0.4
    return L_u, L_v, L_w, sigma_u, sigma_u, sigma_w


# --------------------------------------------------------------------------------------------
# Forming filters and exact spectra


def _check_filter_args(axis: str, sigma: float, L: float, V: float) -> None:
    if axis not in AXES:
        raise ValueError(f"axis = {axis!r} must be one of {', '.join(AXES)}")
    if not (math.isfinite(sigma) and sigma >= 0.0):
        raise ValueError(f"sigma = {sigma!r} must be >= 0")
    if not (math.isfinite(L) and L > 0.0):
        raise ValueError(f"L = {L!r} must be > 0")
    if not (math.isfinite(V) and V > 0.0):
        raise ValueError(f"V = {V!r} must be > 0")


def _time_constant(axis: str, L: float, V: float) -> float:
    """tau = L_u/V for u, 2L/V for v and w (MIL-HDBK-1797 notation) [s]."""
    return L / V if axis == "u" else 2.0 * L / V


def von_karman_tf(axis: str, sigma: float, L: float, V: float) -> tuple[np.ndarray, np.ndarray]:
    """Von Karman rational forming filter H(s) of one gust axis (MIL-HDBK-1797).

    Parameters
    ----------
    axis : "u", "v" or "w"
    sigma : intensity [m/s]; L : scale length of that axis, MIL-HDBK-1797 notation [m];
    V : airspeed [m/s]

    Returns
    -------
    (num, den) : polynomial coefficients in s, highest power first (scipy convention);
    |H(j omega)|^2 approximates the one-sided Von Karman PSD [m^2/s^2 per rad/s].
    """
    _check_filter_args(axis, sigma, L, V)
    tau = _time_constant(axis, L, V)
    gain = sigma * math.sqrt(2.0 * L / (math.pi * V))
    if axis == "u":
        num = gain * np.array([0.25 * tau, 1.0])
        den = np.array([0.1987 * tau**2, 1.357 * tau, 1.0])
    else:
        num = gain * np.array([0.3398 * tau**2, 2.7478 * tau, 1.0])
        den = np.array([0.1539 * tau**3, 1.9754 * tau**2, 2.9958 * tau, 1.0])
    return num, den


def dryden_tf(axis: str, sigma: float, L: float, V: float) -> tuple[np.ndarray, np.ndarray]:
    """Dryden forming filter H(s) of one gust axis; same arguments as :func:`von_karman_tf`.

    |H(j omega)|^2 equals the one-sided Dryden PSD exactly.
    """
    _check_filter_args(axis, sigma, L, V)
    tau = _time_constant(axis, L, V)
    gain = sigma * math.sqrt(2.0 * L / (math.pi * V))
    if axis == "u":
        return gain * np.array([1.0]), np.array([tau, 1.0])
    return gain * np.array([math.sqrt(3.0) * tau, 1.0]), np.array([tau**2, 2.0 * tau, 1.0])


def von_karman_psd(axis: str, sigma: float, L: float, V: float, omega) -> np.ndarray:
    """Exact one-sided Von Karman PSD Phi(omega) [m^2/s^2 per rad/s], MIL-HDBK-1797 notation.

    omega : temporal frequency [rad/s], scalar or array. Integrates to sigma^2 over [0, inf).
    """
    _check_filter_args(axis, sigma, L, V)
    omega = np.asarray(omega, dtype=float)
    scale = 2.0 * sigma**2 * L / (math.pi * V)
    if axis == "u":
        return scale / (1.0 + (1.339 * L * omega / V) ** 2) ** (5.0 / 6.0)
    x2 = (2.678 * L * omega / V) ** 2
    return scale * (1.0 + 8.0 / 3.0 * x2) / (1.0 + x2) ** (11.0 / 6.0)


def dryden_psd(axis: str, sigma: float, L: float, V: float, omega) -> np.ndarray:
    """Exact one-sided Dryden PSD Phi(omega) [m^2/s^2 per rad/s], MIL-HDBK-1797 notation."""
    _check_filter_args(axis, sigma, L, V)
    omega = np.asarray(omega, dtype=float)
    scale = 2.0 * sigma**2 * L / (math.pi * V)
    if axis == "u":
        return scale / (1.0 + (L * omega / V) ** 2)
    x2 = (2.0 * L * omega / V) ** 2
    return scale * (1.0 + 3.0 * x2) / (1.0 + x2) ** 2


# --------------------------------------------------------------------------------------------
# Exact discretisation


def _psd_factor(m: np.ndarray) -> np.ndarray:
    """F with F F^T = m for a symmetric positive semi-definite m (Cholesky, eigen fallback)."""
    try:
        return np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        w, u = np.linalg.eigh(m)
        return u * np.sqrt(np.clip(w, 0.0, None))


@dataclass(frozen=True, eq=False)
class DiscreteFilter:
    """A forming filter discretised exactly on a grid of step dt, driven by noise of PSD noise_psd.

    A (n, n), B (n, 1), C (1, n): continuous controllable-canonical state space (D = 0).
    Phi (n, n) = e^{A dt}; Q_d (n, n) process-noise covariance; L_d (n, n) with L_d L_d^T = Q_d;
    P (n, n) stationary state covariance; P_factor with P_factor P_factor^T = P.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Phi: np.ndarray
    Q_d: np.ndarray
    L_d: np.ndarray
    P: np.ndarray
    P_factor: np.ndarray
    dt: float
    noise_psd: float

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def variance(self) -> float:
        """Stationary output variance C P C^T [m^2/s^2]."""
        return float((self.C @ self.P @ self.C.T)[0, 0])

    def autocovariance(self, lags) -> np.ndarray:
        """R[k] = C Phi^k P C^T for integer lags k >= 0 [m^2/s^2]."""
        lags = np.atleast_1d(np.asarray(lags, dtype=int))
        if np.any(lags < 0):
            raise ValueError(f"lags must be >= 0, got {lags.min()}")
        return np.array([float((self.C @ np.linalg.matrix_power(self.Phi, int(k)) @ self.P @ self.C.T)[0, 0])
                         for k in lags])

    def psd(self, f) -> np.ndarray:
        """Exact one-sided PSD of the sampled output G(f) [m^2/s^2 per Hz], 0 <= f <= 1/(2 dt).

        G(f) = 2 dt |C (zI - Phi)^{-1} L_d|^2, z = exp(j 2 pi f dt): includes the aliasing, so it is
        what scipy.signal.welch estimates from the samples.
        """
        f = np.atleast_1d(np.asarray(f, dtype=float))
        z = np.exp(2j * math.pi * f * self.dt)
        m = z[:, None, None] * np.eye(self.order) - self.Phi[None, :, :]
        g = self.C[None, :, :] @ np.linalg.solve(m, np.broadcast_to(self.L_d, m.shape).astype(complex))
        return 2.0 * self.dt * np.sum(np.abs(g) ** 2, axis=(1, 2))


def discretise(num, den, dt: float, noise_psd: float = NOISE_PSD) -> DiscreteFilter:
    """Exact (Van Loan) discretisation of the strictly proper filter num/den for white-noise input.

    Parameters
    ----------
    num, den : polynomial coefficients in s, highest power first; deg num < deg den
    dt : sample step [s], > 0
    noise_psd : two-sided PSD S of the continuous white noise (pi: output variance = spectrum area)

    Returns
    -------
    DiscreteFilter with Phi = e^{A dt}, Q_d = int_0^dt e^{As} B S B^T e^{A^T s} ds and the
    stationary covariance P (A P + P A^T + S B B^T = 0, equal to Phi P Phi^T + Q_d).
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt = {dt!r} must be a positive finite step")
    if not (math.isfinite(noise_psd) and noise_psd > 0.0):
        raise ValueError(f"noise_psd = {noise_psd!r} must be > 0")
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    num = np.trim_zeros(num, "f") if np.any(num) else np.zeros(1)
    if len(num) >= len(den):
        raise ValueError(f"filter {num.tolist()}/{den.tolist()} is not strictly proper")
    A, B, C, _ = signal.tf2ss(num, den)
    n = A.shape[0]
    if np.any(np.linalg.eigvals(A).real >= 0.0):
        raise ValueError(f"filter denominator {den.tolist()} is not stable")
    sbb = noise_psd * (B @ B.T)
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -A
    m[:n, n:] = sbb
    m[n:, n:] = A.T
    e = linalg.expm(m * dt)  # Van Loan
    phi = e[n:, n:].T
    q_d = phi @ e[:n, n:]
    q_d = 0.5 * (q_d + q_d.T)
    p = linalg.solve_continuous_lyapunov(A, -sbb)
    p = 0.5 * (p + p.T)
    return DiscreteFilter(A=A, B=B, C=C, Phi=phi, Q_d=q_d, L_d=_psd_factor(q_d), P=p,
                          P_factor=_psd_factor(p), dt=float(dt), noise_psd=float(noise_psd))


def filter_response(filt: DiscreteFilter, x0: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Output y_k = C x_k, k = 0..N-1, of x_{k+1} = Phi x_k + L_d eta_k, without a Python loop.

    Parameters
    ----------
    x0 : (n,) initial state; eta : (N-1, n) standard-normal innovations.

    Exactly the state recursion: a(q) y = sum_j b_j(q) eta_j + e_0 with a(z) = det(zI - Phi),
    b_j from the Markov parameters C Phi^k L_d[:, j] and e_0 the free response of x0 over the
    first n samples; the FIR parts run through lfilter, the common IIR part as second-order
    sections from the eigenvalues of Phi (well conditioned for poles near z = 1).
    """
    n = filt.order
    eta = np.asarray(eta, dtype=float)
    count = eta.shape[0] + 1
    c = filt.C[0]
    poles = np.linalg.eigvals(filt.Phi)
    a = np.real(np.poly(poles))

    def markov(v: np.ndarray, m: int) -> np.ndarray:
        out = np.empty(m)
        for i in range(m):
            out[i] = c @ v
            v = filt.Phi @ v
        return out

    rhs = np.zeros(count)
    eta_padded = np.vstack([eta.reshape(count - 1, n), np.zeros((1, n))])  # eta_{N-1} is never used
    for j in range(n):
        h = np.concatenate(([0.0], markov(filt.L_d[:, j], n)))  # h[k] = C Phi^(k-1) L_j
        b = np.array([np.dot(a[: m + 1], h[m::-1]) for m in range(n + 1)])
        rhs += signal.lfilter(b, [1.0], eta_padded[:, j])
    y_free = markov(np.asarray(x0, dtype=float), n)  # C Phi^k x0
    e0 = np.array([np.dot(a[: m + 1], y_free[m::-1]) for m in range(n)])
    rhs[: min(n, count)] += e0[: min(n, count)]
    sos = signal.zpk2sos(np.zeros(n), poles, 1.0)
    return signal.sosfilt(sos, rhs)


def simulate_filter(filt: DiscreteFilter, count: int, rng: np.random.Generator) -> np.ndarray:
    """count samples of the stationary sampled process: x0 = P_factor eta_0, then eta_1.. per step.

    Draw order (x0 first, then (count-1, n) innovations row by row) makes a shorter run an exact
    prefix of a longer one with the same generator state.
    """
    if count < 1:
        raise ValueError(f"count = {count!r} must be >= 1")
    x0 = filt.P_factor @ rng.standard_normal(filt.order)
    eta = rng.standard_normal((count - 1, filt.order))
    return filter_response(filt, x0, eta)


# --------------------------------------------------------------------------------------------
# Mean wind, gate and the whole Eq. (8) wind


def mean_wind(times: np.ndarray, draws: np.ndarray, rate_hz: float, interp: str) -> np.ndarray:
    """Mean wind v_bar(t) [m/s], NED, from draws (M, 3) taken at t_j = j / rate_hz.

    interp "hold": draw j for t in [t_j, t_{j+1}); "linear": straight line from draw j to draw j+1.
    """
    pos = np.asarray(times, dtype=float) * rate_hz
    j = np.floor(pos + _GRID_EPS).astype(int)
    if interp == "hold":
        return draws[j]
    if interp == "linear":
        frac = np.clip(pos - j, 0.0, 1.0)[:, None]
        return draws[j] + frac * (draws[j + 1] - draws[j])
    raise ValueError(f"interp = {interp!r} must be hold or linear")


def wind_gate(times: np.ndarray, start: float, end: float) -> np.ndarray:
    """1.0 for start <= t <= end (to 1e-9 s), else 0.0: the window in which the wind blows."""
    times = np.asarray(times, dtype=float)
    return ((times >= start - _GRID_EPS) & (times <= end + _GRID_EPS)).astype(float)


def gust_to_ned(gust_uvw: np.ndarray, azimuth: float) -> np.ndarray:
    """Rotate (N, 3) gusts (u along azimuth, v to its right, w down) into NED [m/s]."""
    c, s = math.cos(azimuth), math.sin(azimuth)
    out = np.empty_like(gust_uvw)
    out[:, 0] = c * gust_uvw[:, 0] - s * gust_uvw[:, 1]
    out[:, 1] = s * gust_uvw[:, 0] + c * gust_uvw[:, 1]
    out[:, 2] = gust_uvw[:, 2]
    return out


class WindModel:
    """The Eq. (8) wind of one run, precomputed on t_k = k dt for 0 <= t_k <= duration.

    Arrays (NED, SI): t (N,) [s]; mean (N, 3) and gust (N, 3) [m/s], the ungated processes;
    gate (N,) in {0, 1}; wind (N, 3) = gate * (mean + gust). Also: airspeed V [m/s], azimuth
    psi_w [rad], scale_lengths (L_u, L_v, L_w) [m] and sigmas (sigma_u, sigma_v, sigma_w) [m/s]
    (after turbulence_scale), filters {axis: DiscreteFilter}, mean_draws (M, 3) [m/s],
    gust_uvw (N, 3) [m/s] in the turbulence axes.
    """

    def __init__(self, params: WindParams, dt: float, duration: float):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r} must be a positive finite step [s]")
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"duration = {duration!r} must be a finite non-negative time [s]")
        self.params = params
        self.dt = float(dt)
        self.duration = float(duration)
        n = int(math.floor(duration / dt + _GRID_EPS)) + 1
        self.t = np.arange(n) * self.dt

        mu = np.asarray(params.mean, dtype=float)
        self.airspeed = max(float(np.linalg.norm(mu)), params.airspeed_floor)
        self.azimuth = math.atan2(mu[1], mu[0]) if params.gust_axes == "wind_aligned" else 0.0
        L_u, L_v, L_w, s_u, s_v, s_w = mil_low_altitude(params.altitude, params.w20, params.altitude_floor)
        self.scale_lengths = (L_u, L_v, L_w)
        k = params.turbulence_scale
        self.sigmas = (k * s_u, k * s_v, k * s_w)
        self.filters: dict[str, DiscreteFilter] = {}

        if not params.enabled:
            self.mean_draws = np.zeros((0, 3))
            self.mean = np.zeros((n, 3))
            self.gust_uvw = np.zeros((n, 3))
            self.gust = np.zeros((n, 3))
            self.gate = np.zeros(n)
            self.wind = np.zeros((n, 3))
            return

        m = int(math.floor(self.duration * params.mean_rate_hz + _GRID_EPS)) + 2
        mean_rng = np.random.default_rng(params.seeds[3])
        self.mean_draws = mu + np.asarray(params.mean_std) * mean_rng.standard_normal((m, 3))
        self.mean = mean_wind(self.t, self.mean_draws, params.mean_rate_hz, params.mean_interp)

        self.gust_uvw = np.zeros((n, 3))
        if params.turbulence != "none":
            make_tf = von_karman_tf if params.turbulence == "von_karman" else dryden_tf
            for i, axis in enumerate(AXES):
                if self.sigmas[i] == 0.0:
                    continue
                num, den = make_tf(axis, self.sigmas[i], self.scale_lengths[i], self.airspeed)
                filt = discretise(num, den, self.dt)
                self.filters[axis] = filt
                self.gust_uvw[:, i] = simulate_filter(filt, n, np.random.default_rng(params.seeds[i]))
        self.gust = gust_to_ned(self.gust_uvw, self.azimuth)
        self.gate = wind_gate(self.t, params.start, params.end)
        # Eq. (8), gated: gate * (mean + gust), written as a select so that outside the window
        # it is +0.0 (a product would leave -0.0 where mean + gust < 0)
        self.wind = np.where(self.gate[:, None] > 0.0, self.mean + self.gust, 0.0)
        log.debug("wind: %d samples, dt %.4g s, V %.3f m/s, L %s m, sigma %s m/s, %s",
                  n, self.dt, self.airspeed, np.round(self.scale_lengths, 3), np.round(self.sigmas, 3),
                  params.turbulence)

    def __len__(self) -> int:
        return len(self.t)

    def index(self, t: float) -> int:
        """Sample index held at time t: floor(t/dt + 1e-9), clamped to the last sample."""
        if not (math.isfinite(t) and t >= -_GRID_EPS):
            raise ValueError(f"t = {t!r} must be a finite time >= 0 [s]")
        return min(max(int(math.floor(t / self.dt + _GRID_EPS)), 0), len(self.t) - 1)

    def sample(self, t: float) -> WindSample:
        """The wind at time t [s] (sample-and-hold on the dt grid); WindSample.t is the query time."""
        k = self.index(t)
        mean = self.mean[k].tolist()
        gust = self.gust[k].tolist()
        wind = self.wind[k].tolist()
        return WindSample(t=float(t), mean=(mean[0], mean[1], mean[2]), gust=(gust[0], gust[1], gust[2]),
                          gate=float(self.gate[k]), wind=(wind[0], wind[1], wind[2]))
