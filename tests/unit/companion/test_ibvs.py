"""Oracles for the IBVS-ANSFT outer loop, Eq. (18)-(33)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from companion.ibvs import (OuterState, RelativeMotion, initial_outer_state, outer_loop,
                            relative_motion_truth, servo_error, servo_error_rate)
from flightcore.config import Scenario
from flightcore.frames import rot_x, rot_y, rot_z

S = Scenario()
OUTER, VEH = S.outer, S.vehicle
DT = 1.0 / S.rates.outer_hz
MG = VEH.mass * VEH.gravity
STILL = RelativeMotion((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)


def with_law(law: str):
    return dataclasses.replace(OUTER, adaptive_law=law)


def adapted(k: float = 0.3) -> OuterState:
    return OuterState(k=(k, k, k, k), psi_d=0.0, psi_d_dot=0.0, initialised=True)


def test_eq18_servo_error_paper_initial_condition():
    np.testing.assert_allclose(servo_error((-0.04, 0.12, 1.6, 0.0)), (0.04, -0.12, -0.6, 0.0), atol=1e-15)


def zeta_of(t, d0, vel, yaw0, yaw_rate, c0, cvel, tyaw0, tyaw_rate, z_d=2.5):
    """zeta_q = R_psi^T (p_t - d) / z_d and zeta_psi = psi_t - psi for uniform motions."""
    d = np.asarray(d0) + t * np.asarray(vel)
    c = np.asarray(c0) + t * np.asarray(cvel) + 0.5 * t * t * np.array([0.01, -0.02, 0.0])
    yaw = yaw0 + yaw_rate * t
    return np.array([*(rot_z(yaw).T @ (c - d) / z_d), (tyaw0 + tyaw_rate * t) - yaw])


def test_eq19_error_rate_matches_differentiated_geometry():
    args = ((0.3, -0.2, -3.0), (0.4, -0.3, 0.2), 0.6, 0.25, (0.1, 0.5, 0.0), (0.05, -0.02, 0.0), 0.2, 0.1)
    t, h = 1.3, 1e-5
    yaw, yaw_rate = 0.6 + 0.25 * t, 0.25
    tvel = np.array(args[5]) + t * np.array([0.01, -0.02, 0.0])
    motion = relative_motion_truth(args[1], yaw, yaw_rate, tvel, (0.01, -0.02, 0.0), 0.1)
    e_dot = servo_error_rate(zeta_of(t, *args), motion, 2.5)
    want = -(zeta_of(t + h, *args) - zeta_of(t - h, *args)) / (2 * h)  # e = zeta_d - zeta
    np.testing.assert_allclose(e_dot, want, atol=1e-8)
    assert np.min(np.abs(want)) > 1e-3  # every channel moves


def test_kappa_dot_is_derivative_of_virtual_target_velocity():
    def kappa(t):
        yaw = 0.4 + 0.3 * t
        vel = np.array([0.03 * math.cos(0.1 * t), -0.03 * math.sin(0.1 * t), 0.01 * t])
        return rot_z(yaw).T @ vel, yaw, vel
    t, h = 2.0, 1e-5
    k0, yaw, vel = kappa(t)
    acc = np.array([-0.003 * math.sin(0.1 * t), -0.003 * math.cos(0.1 * t), 0.01])
    m = relative_motion_truth((0, 0, 0), yaw, 0.3, vel, acc, 0.1)
    np.testing.assert_allclose(m.kappa, k0, atol=1e-15)
    np.testing.assert_allclose(m.kappa_dot, (kappa(t + h)[0] - kappa(t - h)[0]) / (2 * h), atol=1e-9)


@pytest.mark.parametrize("e_dot_sign", [0.0, -1.0, 1.0])
def test_eq20_eq26_finite_at_zero_and_negative_error_rate(e_dot_sign):
    # the vehicle climbs / sinks / hovers: e_dot_z = v_z / z_d of either sign or zero
    v = 0.5 * e_dot_sign
    motion = RelativeMotion((v, v, v), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, e_dot_sign * 0.2, 0.0)
    out, _ = outer_loop((0.1, -0.1, 1.3, 0.05), motion, adapted(), OUTER, VEH, 0.0, 0.0, DT)
    vals = [*out.sigma, *out.iota, *out.u_a, out.thrust, out.roll_d, out.pitch_d]
    assert all(math.isfinite(x) for x in vals)
    g = OUTER.z
    e, ed = out.e[2], out.e_dot[2]
    assert ed == pytest.approx(v / OUTER.z_d)
    r = g.chi / g.xi
    # Eq. (20) and (26) by hand, with sig^p(x) = |x|^p sign(x)
    assert out.sigma[2] == pytest.approx(e + g.lambda1 * abs(e) ** g.phi * np.sign(e)
                                         + g.lambda2 * abs(ed) ** r * np.sign(ed), rel=1e-12)
    assert out.iota[2] == pytest.approx(abs(ed) ** (2 - r) * np.sign(ed)
                                        * (1 + g.lambda1 * g.phi * abs(e) ** (g.phi - 1)) / (g.lambda2 * r),
                                        rel=1e-12, abs=0.0)
    if e_dot_sign == 0.0:
        assert out.iota[2] == 0.0


def test_hover_at_desired_features_is_level_at_mg():
    for reading in ("projection", "norm"):
        for k in (0.0, 0.7):
            state = OuterState(k=(k,) * 4)
            motion = dataclasses.replace(STILL, psi=0.7)
            out, nxt = outer_loop((0.0, 0.0, 1.0, 0.0), motion, state, OUTER, VEH, 0.0, 0.0, DT, reading)
            assert out.thrust == pytest.approx(MG, rel=1e-12)
            assert out.roll_d == 0.0 and out.pitch_d == 0.0
            assert out.yaw_d == 0.7 and nxt.psi_d == 0.7 and nxt.psi_d_dot == 0.0
            assert not out.saturated


def test_sign_target_north_pitches_nose_down():
    out, _ = outer_loop((0.1, 0.0, 1.0, 0.0), STILL, adapted(), OUTER, VEH, 0.0, 0.0, DT)
    assert out.accel_virtual[0] > 0.0 and out.pitch_d < -1e-3
    assert abs(out.roll_d) < 1e-12


def test_sign_target_east_rolls_right():
    out, _ = outer_loop((0.0, 0.1, 1.0, 0.0), STILL, adapted(), OUTER, VEH, 0.0, 0.0, DT)
    assert out.accel_virtual[1] > 0.0 and out.roll_d > 1e-3
    assert abs(out.pitch_d) < 1e-12


def test_sign_target_farther_descends_and_closer_climbs():
    far, _ = outer_loop((0.0, 0.0, 1.3, 0.0), STILL, adapted(), OUTER, VEH, 0.0, 0.0, DT)
    near, _ = outer_loop((0.0, 0.0, 0.8, 0.0), STILL, adapted(), OUTER, VEH, 0.0, 0.0, DT)
    assert far.thrust < MG - 0.1 and near.thrust > MG + 0.1


def test_sign_target_yawed_turns_toward_it():
    state, motion = adapted(), dataclasses.replace(STILL, psi=0.5)
    state = dataclasses.replace(state, psi_d=0.5)
    out, nxt = outer_loop((0.0, 0.0, 1.0, 0.2), motion, state, OUTER, VEH, 0.0, 0.0, DT)
    assert out.yaw_accel_d > 0.0
    out2, _ = outer_loop((0.0, 0.0, 1.0, 0.2), motion, nxt, OUTER, VEH, 0.0, 0.0, DT)
    assert out2.yaw_d > 0.5 and out2.yaw_rate_d > 0.0


def test_thrust_saturates_at_thrust_max():
    out, _ = outer_loop((0.0, 0.0, 0.2, 0.0), STILL, adapted(5.0), OUTER, VEH, 0.0, 0.0, DT)
    assert out.thrust_unsaturated > VEH.thrust_max and out.thrust == VEH.thrust_max == 30.0
    assert out.saturated
    low, _ = outer_loop((0.0, 0.0, 3.0, 0.0), STILL, adapted(5.0), OUTER, VEH, 0.0, 0.0, DT)
    assert low.thrust_unsaturated < 0.0 and low.thrust == 0.0


def test_eq29_to_eq32_thrust_and_angles_reproduce_the_force(rng):
    # m g e3 - f_v = T R_thetaphi e3 with the commanded (T, phi_d, theta_d): the inverse of (30)-(32)
    for _ in range(30):
        zeta = (*rng.uniform(-0.15, 0.15, 2), rng.uniform(0.8, 1.3), rng.uniform(-0.2, 0.2))
        motion = RelativeMotion(tuple(rng.uniform(-0.5, 0.5, 3)), (0.01, 0.02, 0.0), (0.0, 0.0, 0.0),
                                0.1, 0.0, rng.uniform(-0.3, 0.3), rng.uniform(-3, 3))
        st = adapted(rng.uniform(0.1, 1.0))
        out, _ = outer_loop(zeta, motion, st, OUTER, VEH, 0.0, 0.0, DT, "norm")
        axis = rot_y(out.pitch_d) @ rot_x(out.roll_d) @ np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(MG * np.array([0, 0, 1.0]) - out.thrust * axis, out.f_virtual, atol=1e-9)
        # the projection reading on the commanded axis gives the same thrust
        proj, _ = outer_loop(zeta, motion, st, OUTER, VEH, out.roll_d, out.pitch_d, DT, "projection")
        assert proj.thrust == pytest.approx(out.thrust, rel=1e-9)
        assert (proj.roll_d, proj.pitch_d) == (out.roll_d, out.pitch_d)
        # and the projection on a level axis is the vertical component only
        lvl, _ = outer_loop(zeta, motion, st, OUTER, VEH, 0.0, 0.0, DT, "projection")
        assert lvl.thrust == pytest.approx(MG - lvl.f_virtual[2], rel=1e-12)


def test_eq25_psi_row_has_no_spurious_one_over_z_d():
    # target yaw acceleration with zero error: psi_ddot_v = kappa_psi_dot exactly (not kappa_psi_dot / z_d)
    motion = dataclasses.replace(STILL, kappa_psi_dot=0.3, psi=0.2)
    state = initial_outer_state(OUTER)
    n = 50
    for _ in range(n):
        out, state = outer_loop((0.0, 0.0, 1.0, 0.0), motion, state, OUTER, VEH, 0.0, 0.0, DT)
        assert out.yaw_accel_d == pytest.approx(0.3, rel=1e-12)
    # Eq. (33): psi_d(t) = psi(0) + 0.3 t^2 / 2, psi_d_dot(t) = 0.3 t
    T = n * DT
    assert state.psi_d == pytest.approx(0.2 + 0.5 * 0.3 * T * T, rel=1e-12)
    assert state.psi_d_dot == pytest.approx(0.3 * T, rel=1e-12)


@pytest.mark.parametrize("law", ["printed", "proof"])
def test_eq28_gain_follows_the_law_on_constant_sigma(law):
    # constant e, e_dot = 0 -> sigma0 constant; k' = A - B k^2, k(0) = 0 -> k = sqrt(A/B) tanh(sqrt(A B) t)
    g = OUTER.x
    e = -0.3
    sigma0 = e - g.lambda1 * abs(e) ** g.phi
    A, B = ((g.alpha * math.sqrt(-sigma0), 0.5 * g.beta) if law == "printed"
            else (math.sqrt(g.alpha) * math.sqrt(-sigma0), math.sqrt(g.beta)))
    state, dt, ks = initial_outer_state(OUTER), 0.002, []
    for _ in range(5000):
        out, state = outer_loop((-e, 0.0, 1.0, 0.0), STILL, state, with_law(law), VEH, 0.0, 0.0, dt)
        assert out.sigma[0] == pytest.approx(sigma0, rel=1e-12)
        ks.append(state.k[0])
    t = dt * np.arange(1, len(ks) + 1)
    want = math.sqrt(A / B) * np.tanh(math.sqrt(A * B) * t)
    np.testing.assert_allclose(ks, want, rtol=1e-2, atol=1e-6)
    assert ks[-1] > 0.5 * math.sqrt(A / B)


@pytest.mark.parametrize("law", ["printed", "proof"])
def test_eq28_gain_stays_nonnegative_and_tracks_the_ode_on_a_scripted_sigma(law):
    g = OUTER.z
    def e_of(t):
        return 0.2 * math.sin(0.8 * t)
    def sigma_of(t):
        e = e_of(t)
        return e + g.lambda1 * abs(e) ** g.phi * math.copysign(1.0, e)
    def kdot(t, k):
        s = abs(sigma_of(t))
        if law == "printed":
            return [g.alpha * math.sqrt(s) - 0.5 * g.beta * k[0] ** 2]
        return [math.sqrt(g.alpha) * math.sqrt(s) - math.sqrt(g.beta) * k[0] ** 2]
    k0 = 2.0  # start far above equilibrium: the decay must not overshoot below 0
    state = OuterState(k=(0.0, 0.0, k0, 0.0))
    dt, n = 0.001, 15000
    ks = []
    for i in range(n):
        out, state = outer_loop((0.0, 0.0, 1.0 - e_of(i * dt), 0.0), STILL, state, with_law(law), VEH,
                                0.0, 0.0, dt)
        assert state.k[2] >= 0.0
        ks.append(state.k[2])
    t = dt * np.arange(1, n + 1)
    sol = solve_ivp(kdot, (0.0, t[-1]), [k0], t_eval=t, rtol=1e-9, atol=1e-12, max_step=0.01)
    np.testing.assert_allclose(ks, sol.y[0], rtol=2e-2, atol=2e-3)
    # large dt and k: the forward-Euler step would go negative; the law keeps k >= 0
    _, st = outer_loop((0.0, 0.0, 1.0, 0.0), STILL, OuterState(k=(50.0,) * 4), OUTER, VEH, 0.0, 0.0, 0.1)
    assert st.k == (0.0, 0.0, 0.0, 0.0)


def settle_time(channel: int, e0: float, law: str, seconds: float = 45.0) -> tuple[float, float]:
    """Decoupled double integrator e_ddot = -iota + u_a at 50 Hz, k(0) = 0, paper gains.

    Kinematic plant in the virtual frame: the vehicle accelerates exactly as commanded by
    (25), the target is still, no yaw motion (so each channel is decoupled). Returns the 2 %
    settling time [s] and the final |e|.
    """
    outer = with_law(law)
    zeta = [0.0, 0.0, 1.0, 0.0]
    zeta[channel] -= e0
    p = np.array(zeta[:3]) * outer.z_d  # target relative position p_t - d, virtual frame
    v = np.zeros(3)
    psi, r = -zeta[3], 0.0  # target yaw 0
    state, errs = initial_outer_state(outer), []
    for _ in range(int(seconds / DT)):
        z = (*(p / outer.z_d), -psi)
        motion = RelativeMotion(tuple(v), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, r, psi)
        out, state = outer_loop(z, motion, state, outer, VEH, 0.0, 0.0, DT)
        a = np.array(out.accel_virtual)
        p, v = p - v * DT - 0.5 * a * DT * DT, v + a * DT  # exact for a held over DT
        psi, r = psi + r * DT + 0.5 * out.yaw_accel_d * DT * DT, r + out.yaw_accel_d * DT
        errs.append(out.e[channel])
    errs = np.abs(errs)
    outside = np.nonzero(errs > 0.02 * abs(e0))[0]
    return (outside[-1] + 1) * DT if len(outside) else 0.0, errs[-1]


@pytest.mark.parametrize("channel,e0,law,lo,hi", [
    (2, -0.6, "proof", 3.5, 4.5),     # docs/notation.md §Adaptive-law readings: 3.9 s
    (2, -0.6, "printed", 3.9, 4.9),   # 4.3 s
    (0, 0.04, "proof", 6.0, 8.0),     # 6.9 s
    (1, -0.12, "proof", 6.0, 7.5),    # 6.6 s
    (3, -0.05, "proof", 4.0, 5.5),    # 4.7 s
    (3, -0.05, "printed", 8.5, 10.0),  # 9.3 s
])
def test_decoupled_channel_settles_as_in_the_reference(channel, e0, law, lo, hi):
    t_settle, e_final = settle_time(channel, e0, law)
    assert lo < t_settle < hi
    assert e_final < 1e-3 * abs(e0)


def test_decoupled_x_channel_is_slow_with_the_printed_law():
    # docs/notation.md §Adaptive-law readings: > 40 s for e_x(0) = 0.04 with the literal Eq. (28)
    t_settle, _ = settle_time(0, 0.04, "printed", seconds=40.0)
    assert t_settle >= 39.0


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="dt"):
        outer_loop((0, 0, 1, 0), STILL, adapted(), OUTER, VEH, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="zeta"):
        outer_loop((0, 0, float("nan"), 0), STILL, adapted(), OUTER, VEH, 0.0, 0.0, DT)
    with pytest.raises(ValueError, match="thrust_reading"):
        outer_loop((0, 0, 1, 0), STILL, adapted(), OUTER, VEH, 0.0, 0.0, DT, "both")
    with pytest.raises(ValueError, match="k"):
        OuterState(k=(-1.0, 0.0, 0.0, 0.0))


def test_eq33_yaw_acceleration_is_clipped_at_the_torque_limit():
    # A large heading error asks for more yaw acceleration than 0.025 N m can give a 0.0599 kg m^2 body.
    out, _ = outer_loop((0.0, 0.0, 1.0, 2.5), STILL, adapted(3.0), OUTER, VEH, 0.0, 0.0, DT)
    limit = VEH.torque_max / VEH.inertia[2]
    assert limit == pytest.approx(0.41736, rel=1e-4)
    assert out.yaw_accel_d == pytest.approx(limit, rel=1e-12)


def test_eq33_psi_d_does_not_wind_up_when_the_vehicle_cannot_follow():
    # GIVEN a vehicle whose yaw does not move (psi = 0, psi_dot = 0) and a constant 0.9 rad heading
    # error, WHEN the outer loop runs 20 s, THEN psi_d stays within yaw_lead_max of the yaw
    # (without the anti-windup the double integral reaches tens of radians).
    state = adapted(0.3)
    for _ in range(int(20 / DT)):
        out, state = outer_loop((0.0, 0.0, 1.0, 0.9), STILL, state, OUTER, VEH, 0.0, 0.0, DT)
        assert abs(out.yaw_d) <= OUTER.yaw_lead_max + 1e-12
    assert out.yaw_d == pytest.approx(OUTER.yaw_lead_max)
    assert out.yaw_rate_d == 0.0  # re-seeded from the measured rate every step


def test_eq33_lead_clip_follows_the_measured_yaw_across_the_wrap():
    # psi_d is continuous (unwrapped), the measured yaw wraps: the lead is taken modulo 2 pi.
    state = OuterState(k=(0.3,) * 4, psi_d=math.pi - 0.05, psi_d_dot=0.0, initialised=True)
    motion = dataclasses.replace(STILL, psi=-math.pi + 0.05)  # 0.1 rad ahead of psi_d, across +-pi
    out, _ = outer_loop((0.0, 0.0, 1.0, 0.0), motion, state, OUTER, VEH, 0.0, 0.0, DT)
    assert out.yaw_d == pytest.approx(math.pi - 0.05)  # 0.1 rad lead < 0.3 rad: untouched
