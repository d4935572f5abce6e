"""Newton–Euler reference model of the quadrotor, pure numpy (cross-check for the PyBullet plant).

Implements the paper's rigid-body model, Eq. (1)–(5), in the inertial form of the
docs/notation.md §Rigid body and drag:

* (1)+(2)+(3), inertial form [derived]:  m d'' = −T R e3 + m g e3 + δ
* (4), quaternion form [derived]:          q' = ½ q ⊗ (0, ω_B)   (equivalent to Θ' = R2 ω of (4)/(6),
  without the pitch singularity)
* (5):                                     ω_B' = J⁻¹ (τ − ω_B × J ω_B)

State vector ``x`` (shape (13,)), in this order (use the named slices, not raw indices):

* ``x[POS]``   d, NED [m]
* ``x[VEL]``   d', NED [m/s]
* ``x[QUAT]``  attitude, scalar-first (w, x, y, z), rotation body FRD -> NED
* ``x[OMEGA]`` ω_B = (p, q, r), FRD [rad/s]

Inputs: ``thrust`` T [N] along −z body; ``torque_B`` τ [N m] in FRD; ``force_ned`` δ [N]
(drag, inertial frame, supplied by the caller). There is no ground here: this model is for
free flight only. :func:`integrate` is classical RK4 with the inputs held constant over each
step (zero-order hold, as the plant applies them) and the quaternion renormalised after
every step.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from flightcore.config import VehicleParams

POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
OMEGA = slice(10, 13)
STATE_SIZE = 13

Controls = tuple[float, tuple[float, float, float], tuple[float, float, float]]


def state_vector(pos, vel, q_NB, omega_B) -> np.ndarray:
    """Pack d [m], d' [m/s], q_NB (w, x, y, z; body FRD -> NED) and ω_B [rad/s] into a state vector, shape (13,)."""
    x = np.empty(STATE_SIZE)
    x[POS] = pos
    x[VEL] = vel
    x[QUAT] = q_NB
    x[OMEGA] = omega_B
    return x


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of scalar-first quaternions, shape (4,)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def rotation_from_quat(q: np.ndarray) -> np.ndarray:
    """R_NB (body FRD -> NED) of a scalar-first quaternion q_NB, not assumed unit (normalised here), (3, 3)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def derivative(x: np.ndarray, thrust: float, torque_B, force_ned, vehicle: VehicleParams) -> np.ndarray:
    """State derivative x' of the rigid body, shape (13,).

    Parameters
    ----------
    x : state vector (see module docstring), shape (13,)
    thrust : collective thrust T [N], acting along −z body
    torque_B : τ [N m], body FRD, shape (3,)
    force_ned : δ [N], inertial NED (drag), shape (3,)
    vehicle : mass m [kg], inertia J = diag(...) [kg m^2], gravity g [m/s^2]
    """
    x = np.asarray(x, dtype=float)
    m, g = vehicle.mass, vehicle.gravity
    J = np.asarray(vehicle.inertia, dtype=float)
    q_NB = x[QUAT]
    w = x[OMEGA]
    R_NB = rotation_from_quat(q_NB)
    e3 = np.array([0.0, 0.0, 1.0])
    dx = np.empty(STATE_SIZE)
    dx[POS] = x[VEL]                                                   # Eq. (1), inertial velocity
    dx[VEL] = (-thrust * (R_NB @ e3) + m * g * e3 + np.asarray(force_ned, float)) / m  # Eq. (2)-(3), inertial form
    dx[QUAT] = 0.5 * quat_multiply(q_NB, np.array([0.0, w[0], w[1], w[2]]))  # Eq. (4), quaternion form
    dx[OMEGA] = (np.asarray(torque_B, float) - np.cross(w, J * w)) / J     # Eq. (5)
    return dx


def rk4_step(x: np.ndarray, dt: float, controls: Controls, vehicle: VehicleParams) -> np.ndarray:
    """One classical RK4 step of :func:`derivative` with the controls held; quaternion renormalised."""
    thrust, torque_B, force_ned = controls
    k1 = derivative(x, thrust, torque_B, force_ned, vehicle)
    k2 = derivative(x + 0.5 * dt * k1, thrust, torque_B, force_ned, vehicle)
    k3 = derivative(x + 0.5 * dt * k2, thrust, torque_B, force_ned, vehicle)
    k4 = derivative(x + dt * k3, thrust, torque_B, force_ned, vehicle)
    out = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[QUAT] /= np.linalg.norm(out[QUAT])
    return out


def integrate(x0: np.ndarray, dt: float, n_steps: int, controls_fn: Callable[[int], Controls],
              vehicle: VehicleParams) -> np.ndarray:
    """Integrate from ``x0`` for ``n_steps`` RK4 steps of ``dt`` [s].

    ``controls_fn(k)`` returns ``(thrust [N], torque_B [N m], force_ned [N])`` held over step k,
    i.e. over [k dt, (k+1) dt). Returns the trajectory, shape (n_steps + 1, 13); row k is the
    state at t = k dt (row 0 is ``x0``).
    """
    if not (dt > 0.0 and np.isfinite(dt)):
        raise ValueError(f"dt = {dt!r} must be a positive finite time step [s]")
    if n_steps < 0:
        raise ValueError(f"n_steps = {n_steps!r} must be >= 0")
    x = np.asarray(x0, dtype=float)
    if x.shape != (STATE_SIZE,):
        raise ValueError(f"x0 has shape {x.shape}, expected ({STATE_SIZE},)")
    traj = np.empty((n_steps + 1, STATE_SIZE))
    traj[0] = x
    for k in range(n_steps):
        x = rk4_step(x, dt, controls_fn(k), vehicle)
        traj[k + 1] = x
    return traj


def angular_momentum_ned(x: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """Inertial angular momentum H = R J ω_B about the centre of mass, NED [kg m^2/s], shape (3,)."""
    J = np.asarray(vehicle.inertia, dtype=float)
    return rotation_from_quat(x[QUAT]) @ (J * x[OMEGA])
