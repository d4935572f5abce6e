"""Oracles for the numpy Newton–Euler reference model (sim/rigid_body.py), Eq. (1)–(5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore.config import VehicleParams
from flightcore.frames import euler_from_quat, euler_rates, quat_from_euler, rotation_matrix
from sim.rigid_body import (OMEGA, POS, QUAT, VEL, angular_momentum_ned, derivative, integrate,
                            state_vector)

VEH = VehicleParams()
M, G = VEH.mass, VEH.gravity
J = np.array(VEH.inertia)
DT = 1.0 / 400.0
ZERO3 = (0.0, 0.0, 0.0)


def at_rest(pos=(0.0, 0.0, -4.0), rpy=(0.0, 0.0, 0.0), vel=ZERO3, omega=ZERO3) -> np.ndarray:
    return state_vector(pos, vel, quat_from_euler(*rpy), omega)


def const(thrust, torque=ZERO3, force=ZERO3):
    return lambda k: (thrust, torque, force)


def test_hover_at_mg_has_zero_acceleration_and_holds_position():
    x0 = at_rest(rpy=(0.0, 0.0, 1.0))
    assert np.all(derivative(x0, M * G, ZERO3, ZERO3, VEH) == 0.0)
    traj = integrate(x0, DT, 4000, const(M * G), VEH)
    assert np.max(np.abs(traj[:, POS] - x0[POS])) < 1e-12


def test_free_fall_matches_half_g_t_squared():
    x0 = at_rest()
    traj = integrate(x0, DT, 400, const(0.0), VEH)
    t = 400 * DT
    # RK4 is exact for a quadratic in t.
    assert traj[-1, POS][2] == pytest.approx(-4.0 + 0.5 * G * t * t, abs=1e-12)
    assert traj[-1, VEL][2] == pytest.approx(G * t, abs=1e-12)
    assert np.all(traj[-1, POS][:2] == 0.0)


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (math.radians(30.0), 0.0, math.radians(90.0)),
                                 (math.radians(-20.0), math.radians(15.0), math.radians(-135.0))])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_torque_step_gives_tau_over_J_in_body_axes(rpy, axis):
    tau = [0.0, 0.0, 0.0]
    tau[axis] = VEH.torque_max
    x0 = at_rest(rpy=rpy)
    n = 80  # 0.2 s
    traj = integrate(x0, DT, n, const(M * G, tuple(tau)), VEH)
    omega = traj[-1, OMEGA]
    expected = VEH.torque_max / J[axis] * n * DT
    # Spin about one principal axis: omega x J omega = 0, so omega grows exactly linearly.
    assert omega[axis] == pytest.approx(expected, rel=1e-9)
    assert np.max(np.abs(np.delete(omega, axis))) < 1e-12


@pytest.mark.parametrize("omega0", [(0.5, 3.0, 1.0), (1.0, 0.5, 2.0)])
def test_torque_free_spin_conserves_inertial_angular_momentum_and_energy(omega0):
    x0 = at_rest(rpy=(0.3, -0.2, 1.1), omega=omega0)
    traj = integrate(x0, DT, 4000, const(0.0), VEH)
    H0 = angular_momentum_ned(x0, VEH)
    H1 = angular_momentum_ned(traj[-1], VEH)
    assert np.linalg.norm(H1 - H0) / np.linalg.norm(H0) < 1e-6
    E = lambda x: 0.5 * np.dot(x[OMEGA], J * x[OMEGA])  # noqa: E731
    assert E(traj[-1]) == pytest.approx(E(x0), rel=1e-6)
    # The gyroscopic term really acts: body rates wander although no torque is applied.
    span = np.ptp(traj[:, OMEGA], axis=0)
    assert np.max(span) > 0.1 * np.linalg.norm(omega0)


def test_rk4_converges_at_fourth_order():
    vehicle = VEH

    def controls(dt):
        def fn(k):
            t = k * dt
            return (M * G * (1.0 + 0.2 * math.sin(2.0 * t)),
                    (0.02 * math.sin(3.0 * t), 0.015 * math.cos(2.0 * t), 0.01),
                    (0.3 * math.cos(t), -0.2, 0.1))
        return fn

    # Piecewise-constant inputs would limit the order, so hold them over 0.1 s blocks.
    def blocked(dt):
        per = round(0.1 / dt)
        fn = controls(0.1)
        return lambda k: fn(k // per)

    x0 = at_rest(omega=(0.3, -0.5, 0.8))
    ref = integrate(x0, 0.1 / 64, 64 * 20, blocked(0.1 / 64), vehicle)[-1]
    errs = []
    for div in (4, 8):
        dt = 0.1 / div
        xe = integrate(x0, dt, div * 20, blocked(dt), vehicle)[-1]
        errs.append(np.max(np.abs(xe - ref)))
    assert 11.0 < errs[0] / errs[1] < 22.0


@pytest.mark.parametrize("yaw", [0.0, math.radians(90.0), math.radians(-60.0)])
def test_frame_checks_at_any_heading(yaw):
    """docs/architecture.md §Frames and units: pitch −5° => ahead, roll +5° => right, thrust above
    hover => up (z decreases)."""
    t = 0.5
    n = round(t / DT)
    a = G * math.sin(math.radians(5.0))  # horizontal acceleration at T = m g
    ahead = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([-math.sin(yaw), math.cos(yaw)])
    v_pitch = integrate(at_rest(rpy=(0.0, math.radians(-5.0), yaw)), DT, n, const(M * G), VEH)[-1, VEL]
    assert v_pitch[:2] == pytest.approx(a * t * ahead, abs=1e-9)
    v_roll = integrate(at_rest(rpy=(math.radians(5.0), 0.0, yaw)), DT, n, const(M * G), VEH)[-1, VEL]
    assert v_roll[:2] == pytest.approx(a * t * right, abs=1e-9)
    x_up = integrate(at_rest(rpy=(0.0, 0.0, yaw)), DT, n, const(1.1 * M * G), VEH)[-1]
    assert x_up[POS][2] == pytest.approx(-4.0 - 0.5 * 0.1 * G * t * t, abs=1e-9)


def test_quaternion_kinematics_agree_with_euler_rates_eq6(rng):
    """q' = ½ q ⊗ (0, ω) and Θ' = R2 ω (Eq. (4)/(6)) describe the same motion."""
    for _ in range(20):
        rpy = (rng.uniform(-1.0, 1.0), rng.uniform(-1.2, 1.2), rng.uniform(-3.0, 3.0))
        w = rng.uniform(-2.0, 2.0, 3)
        x = at_rest(rpy=rpy, omega=w)
        dq = derivative(x, 0.0, ZERO3, ZERO3, VEH)[QUAT]
        h = 1e-6
        e_plus = np.array(euler_from_quat(x[QUAT] + h * dq))
        e_minus = np.array(euler_from_quat(x[QUAT] - h * dq))
        numeric = (e_plus - e_minus) / (2 * h)
        assert numeric == pytest.approx(euler_rates(rpy[0], rpy[1], *w), abs=1e-6)


def test_thrust_and_external_force_directions():
    rpy = (0.2, -0.3, 0.7)
    x = at_rest(rpy=rpy)
    f = (0.45, -0.3, 0.2)
    acc = derivative(x, 15.0, ZERO3, f, VEH)[VEL]
    R = rotation_matrix(*rpy)
    expected = (-15.0 * R[:, 2] + M * G * np.array([0.0, 0.0, 1.0]) + np.array(f)) / M
    assert acc == pytest.approx(expected, abs=1e-12)


def test_integrate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="dt"):
        integrate(at_rest(), 0.0, 10, const(0.0), VEH)
    with pytest.raises(ValueError, match="shape"):
        integrate(np.zeros(12), DT, 10, const(0.0), VEH)
    with pytest.raises(ValueError, match="n_steps"):
        integrate(at_rest(), DT, -1, const(0.0), VEH)
