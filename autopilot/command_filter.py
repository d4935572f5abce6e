"""Second-order command filter for the desired attitude of the inner loop.

The outer loop (companion, 50 Hz) sends phi_d, theta_d, psi_d as a staircase; Eq. (38)-(40)
need phi_d_dot and phi_d_ddot as well (docs/notation.md §Corrected inner law: a 2nd-order
command filter, omega_n in 20-30 rad/s with zeta = 1). The filter is

    x_ddot = omega_n^2 (r - x) - 2 zeta omega_n x_dot

with the target r held constant over each step (zero-order hold). :func:`filter_step` advances
it by the exact solution of that linear ODE (no discretisation error, unconditionally stable
for any dt), and returns x_ddot at the end of the step from the same ODE, so (x, x_dot, x_ddot)
are mutually consistent. Critically damped step response from rest, r = 1:

    x(t) = 1 - (1 + w t) e^(-w t),  x_dot = w^2 t e^(-w t),  x_ddot = w^2 (1 - w t) e^(-w t).

Angles: :func:`filter_step_angle` is the wrap-aware variant for yaw. The target is first
unwrapped to the branch nearest the filter's x (so a target that crosses +-pi does not make the
filter run the long way round), and x is re-wrapped to [-pi, pi) after the step. The ODE is
shift-invariant, so this is exact; x_dot and x_ddot are unaffected.

Acceleration-limited variant (:func:`filter_step_limited`): a step of the linear filter asks
for x_ddot = omega_n^2 x step at once (25^2 x 0.05 rad = 31 rad/s^2 for a 0.05 rad step), which
the 0.025 N m torque limit (0.6 rad/s^2 in roll) cannot follow: fed forward, the saturated
acceleration phase is followed by a saturated deceleration phase and the vehicle first moves the
wrong way. The limited filter shapes the command so |x_ddot| <= accel_max: velocity command
v_cmd = sqrt_shape(r - x) (linear k e with k = omega_n / (2 zeta) near the target, the
square-root braking curve sqrt(2 a (|e| - a / (2 k^2))) farther away, the shape of ArduPilot's
``sqrt_controller`` input shaping) and x_ddot = clip(2 zeta omega_n (v_cmd - x_dot), +-accel_max).
Inside the linear region and below the limit this is exactly the linear filter, and then the
exact step is used; otherwise it is integrated in LIMITED_SUBSTEPS semi-implicit Euler substeps.

Units: whatever x is in (rad for attitude); omega_n [rad/s]; dt [s]; accel_max [units/s^2].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.frames import wrap_angle

_CRITICAL_BAND = 1e-6  # |zeta - 1| below this uses the critically damped closed form
LIMITED_SUBSTEPS = 10  # substeps of filter_step_limited while shaping or limiting


@dataclass(frozen=True, slots=True)
class FilterState:
    """State of one filter channel: x (filtered command) and x_dot (its rate, units/s)."""

    x: float
    x_dot: float


def _free_response(y0: float, v0: float, omega_n: float, zeta: float, dt: float) -> tuple[float, float]:
    """Exact solution of y'' + 2 zeta w y' + w^2 y = 0 after dt from (y0, v0): (y, y_dot)."""
    w = omega_n
    if abs(zeta - 1.0) < _CRITICAL_BAND:
        e = math.exp(-w * dt)
        c = v0 + w * y0
        return e * (y0 + c * dt), e * (v0 - w * c * dt)
    if zeta < 1.0:
        wd = w * math.sqrt(1.0 - zeta * zeta)
        e = math.exp(-zeta * w * dt)
        cs, sn = math.cos(wd * dt), math.sin(wd * dt)
        b = (v0 + zeta * w * y0) / wd
        y = e * (y0 * cs + b * sn)
        y_dot = e * ((b * wd - zeta * w * y0) * cs - (y0 * wd + zeta * w * b) * sn)
        return y, y_dot
    root = w * math.sqrt(zeta * zeta - 1.0)
    s1, s2 = -zeta * w + root, -zeta * w - root  # s2 < s1 < 0
    c1 = (v0 - s2 * y0) / (s1 - s2)
    c2 = y0 - c1
    e1, e2 = math.exp(s1 * dt), math.exp(s2 * dt)
    return c1 * e1 + c2 * e2, s1 * c1 * e1 + s2 * c2 * e2


def filter_step(state: FilterState, target: float, omega_n: float, zeta: float,
                dt: float) -> tuple[FilterState, float]:
    """Advance the filter by dt [s] towards a target held constant over the step.

    Parameters
    ----------
    state : filter state at the start of the step.
    target : r, the command (same units as x).
    omega_n : natural frequency [rad/s], > 0.
    zeta : damping ratio [-], > 0.
    dt : step [s], >= 0.

    Returns
    -------
    (new_state, x_ddot) with x_ddot = omega_n^2 (r - x) - 2 zeta omega_n x_dot at the end of the step.
    """
    if not (omega_n > 0.0 and zeta > 0.0 and dt >= 0.0):
        raise ValueError(f"command filter needs omega_n > 0, zeta > 0, dt >= 0; "
                         f"got omega_n={omega_n!r}, zeta={zeta!r}, dt={dt!r}")
    if not math.isfinite(target):
        raise ValueError(f"command filter target {target!r} is not finite")
    y, y_dot = _free_response(state.x - target, state.x_dot, omega_n, zeta, dt)
    x_ddot = -omega_n * omega_n * y - 2.0 * zeta * omega_n * y_dot
    return FilterState(target + y, y_dot), x_ddot


def _shaped_velocity(e: float, k: float, accel_max: float) -> float:
    """Velocity command towards an error e: k e near 0, square-root braking curve beyond a / k^2."""
    linear = accel_max / (k * k)
    if abs(e) <= linear:
        return k * e
    return math.copysign(math.sqrt(2.0 * accel_max * (abs(e) - 0.5 * linear)), e)


def filter_step_limited(state: FilterState, target: float, omega_n: float, zeta: float, dt: float,
                        accel_max: float) -> tuple[FilterState, float]:
    """:func:`filter_step` with |x_ddot| <= accel_max (see the module docstring); same returns.

    accel_max = inf gives exactly :func:`filter_step`.
    """
    if not accel_max > 0.0:
        raise ValueError(f"command filter accel_max = {accel_max!r} must be > 0")
    k = omega_n / (2.0 * zeta)
    linear = accel_max / (k * k)
    new, acc = filter_step(state, target, omega_n, zeta, dt)
    acc0 = omega_n * omega_n * (target - state.x) - 2.0 * zeta * omega_n * state.x_dot
    if (abs(acc0) <= accel_max and abs(acc) <= accel_max and abs(target - state.x) <= linear
            and abs(target - new.x) <= linear):
        return new, acc
    h = dt / LIMITED_SUBSTEPS
    x, v = state.x, state.x_dot
    c = 2.0 * zeta * omega_n
    a = 0.0
    for _ in range(LIMITED_SUBSTEPS):
        a = min(max(c * (_shaped_velocity(target - x, k, accel_max) - v), -accel_max), accel_max)
        v += a * h
        x += v * h
    a = min(max(c * (_shaped_velocity(target - x, k, accel_max) - v), -accel_max), accel_max)
    return FilterState(x, v), a


def filter_step_angle_limited(state: FilterState, target: float, omega_n: float, zeta: float,
                              dt: float, accel_max: float) -> tuple[FilterState, float]:
    """Wrap-aware :func:`filter_step_limited` for an angle [rad] (yaw), x kept in [-pi, pi)."""
    new, x_ddot = filter_step_limited(state, unwrap_near(target, state.x), omega_n, zeta, dt, accel_max)
    return FilterState(wrap_angle(new.x), new.x_dot), x_ddot


def unwrap_near(angle: float, reference: float) -> float:
    """The representative of ``angle`` (mod 2 pi) nearest ``reference`` [rad]."""
    return reference + wrap_angle(angle - reference)


def filter_step_angle(state: FilterState, target: float, omega_n: float, zeta: float,
                      dt: float) -> tuple[FilterState, float]:
    """Wrap-aware :func:`filter_step` for an angle [rad] (yaw): shortest way, x kept in [-pi, pi)."""
    new, x_ddot = filter_step(state, unwrap_near(target, state.x), omega_n, zeta, dt)
    return FilterState(wrap_angle(new.x), new.x_dot), x_ddot
