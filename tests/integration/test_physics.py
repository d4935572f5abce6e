"""Oracles for the PyBullet rigid body (sim/physics.py): analytic motions, invariants, the
numpy RK4 reference, frames (docs/architecture.md §Frames and units) and ground contact."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from flightcore.config import InitialState, VehicleParams
from flightcore.frames import quat_from_euler, quat_to_matrix
from sim.physics import (COLLISION_HALF_EXTENTS, RigidBodySim, omega_body_from_world,
                         omega_world_from_body, quat_from_bullet, quat_to_bullet, tilt_of)
from sim.rigid_body import OMEGA, POS, QUAT, VEL, integrate, quat_multiply, state_vector

pytestmark = pytest.mark.integration

VEH = VehicleParams()
M, G = VEH.mass, VEH.gravity
J = np.array(VEH.inertia)
DT = 1.0 / 400.0
ZERO3 = (0.0, 0.0, 0.0)
H = DT / 4  # Bullet's internal step (SUBSTEPS = 4)


def make(pos=(0.0, 0.0, -4.0), rpy=ZERO3, vel=ZERO3, **kw) -> RigidBodySim:
    return RigidBodySim(VEH, InitialState(position=pos, velocity=vel, attitude=rpy), DT, **kw)


def run(sim: RigidBodySim, n: int, thrust: float, torque=ZERO3, force=ZERO3) -> None:
    for _ in range(n):
        sim.step(thrust, torque, force)


def random_quat(rng) -> tuple[float, float, float, float]:
    q = rng.normal(size=4)
    return tuple(q / np.linalg.norm(q))


def angular_momentum(sim: RigidBodySim) -> np.ndarray:
    s = sim.state()
    return quat_to_matrix(s.q_NB) @ (J * np.array(s.omega_B))


# -------------------------------------------------------------------------- boundary conversions


def test_quaternion_conversion_round_trips_and_matches_bullet_matrix(rng):
    for _ in range(50):
        q = random_quat(rng)
        assert quat_from_bullet(quat_to_bullet(q)) == pytest.approx(q, abs=0.0)
        # Same rotation on both sides of the boundary: Bullet's matrix of the converted
        # quaternion is our R_NB (body FRD -> NED).
        R_bullet = np.array(p.getMatrixFromQuaternion(quat_to_bullet(q))).reshape(3, 3)
        assert R_bullet == pytest.approx(quat_to_matrix(q), abs=1e-12)


def test_omega_conversion_round_trips(rng):
    for _ in range(50):
        q = random_quat(rng)
        w = tuple(rng.uniform(-3.0, 3.0, 3))
        w_world = omega_world_from_body(q, w)
        assert np.array(w_world) == pytest.approx(quat_to_matrix(q) @ np.array(w), abs=1e-12)
        assert omega_body_from_world(q, w_world) == pytest.approx(w, abs=1e-12)


def test_state_reads_back_what_was_set(rng):
    with make() as sim:
        for _ in range(10):
            q = random_quat(rng)
            w = tuple(rng.uniform(-2.0, 2.0, 3))
            sim.set_state((1.0, -2.0, -3.0), (0.3, 0.2, -0.1), q, w)
            s = sim.state()
            sign = 1.0 if s.q_NB[0] * q[0] >= 0 else -1.0
            assert np.array(s.q_NB) == pytest.approx(sign * np.array(q), abs=1e-12)
            assert s.omega_B == pytest.approx(w, abs=1e-12)
            assert s.pos == pytest.approx((1.0, -2.0, -3.0), abs=1e-12)
            assert s.vel == pytest.approx((0.3, 0.2, -0.1), abs=1e-12)
        # Physical reading of PyBullet's stored angular velocity: at yaw 90° body x points east.
        sim.set_state((0.0, 0.0, -3.0), ZERO3, quat_from_euler(0.0, 0.0, math.pi / 2), (1.0, 0.0, 0.0))
        _, w_world = p.getBaseVelocity(sim.body_id, physicsClientId=sim.client_id)
        assert w_world == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)


# -------------------------------------------------------------------------- analytic motions


def test_hover_at_mg_holds_position_for_10_s_and_still_responds():
    with make(rpy=(0.0, 0.0, 0.7)) as sim:
        start = np.array(sim.state().pos)
        run(sim, 4000, M * G)
        s = sim.state()
        assert s.t == 10.0  # 4000 * dt exactly
        assert np.max(np.abs(np.array(s.pos) - start)) < 1e-3
        # Not put to sleep: 10 % above hover thrust for 0.5 s climbs by 0.1 g t²/2.
        run(sim, 200, 1.1 * M * G)
        climb = start[2] - sim.state().pos[2]
        assert climb == pytest.approx(0.5 * 0.1 * G * 0.25, rel=0.01)


def test_free_fall_accelerates_at_g_without_damping():
    with make() as sim:
        run(sim, 200, 0.0)
        s = sim.state()
        t = 0.5
        assert s.vel[2] == pytest.approx(G * t, rel=1e-9)   # semi-implicit Euler: v exact
        # positions lead by ½ g t h (first order in Bullet's step h)
        assert s.pos[2] - (-4.0 + 0.5 * G * t * t) == pytest.approx(0.5 * G * t * H, rel=1e-6)
        assert s.pos[:2] == pytest.approx((0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize("rpy", [ZERO3, (math.radians(30.0), 0.0, math.radians(90.0)),
                                 (math.radians(-20.0), math.radians(15.0), math.radians(-135.0))],
                         ids=["level", "roll30_yaw90", "mixed"])
@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
def test_torque_step_gives_tau_over_J_on_each_body_axis(rpy, axis):
    tau = [0.0, 0.0, 0.0]
    tau[axis] = VEH.torque_max
    with make(rpy=rpy) as sim:
        n = 80
        run(sim, n, M * G, tuple(tau))
        w = np.array(sim.state().omega_B)
    alpha = w / (n * DT)
    expected = VEH.torque_max / J[axis]
    assert alpha[axis] == pytest.approx(expected, rel=0.01)
    assert np.max(np.abs(np.delete(alpha, axis))) < 0.01 * expected


@pytest.mark.parametrize("omega0", [(0.5, 3.0, 1.0), (1.0, 0.5, 2.0)])
def test_torque_free_spin_conserves_inertial_angular_momentum(omega0):
    with make(pos=(0.0, 0.0, -50.0)) as sim:
        sim.set_state((0.0, 0.0, -50.0), ZERO3, quat_from_euler(0.3, -0.2, 1.1), omega0)
        H0 = angular_momentum(sim)
        rates = []
        for _ in range(4000):
            sim.step(0.0, ZERO3, (0.0, 0.0, -M * G))  # weight cancelled at the centre of mass
            rates.append(sim.state().omega_B)
        H1 = angular_momentum(sim)
    assert np.linalg.norm(H1 - H0) / np.linalg.norm(H0) < 1e-3
    # The body rates do change (gyroscopic coupling present); without it H would not be conserved.
    assert np.max(np.ptp(np.array(rates), axis=0)) > 0.1 * np.linalg.norm(omega0)


@pytest.mark.parametrize("yaw", [0.0, math.radians(90.0), math.radians(-60.0)])
def test_frame_checks_at_any_heading(yaw):
    """docs/architecture.md §Frames and units: pitch −5° => ahead, roll +5° => right, thrust above
    hover => z decreases."""
    n = 200
    t = n * DT
    a = G * math.sin(math.radians(5.0))
    ahead = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([-math.sin(yaw), math.cos(yaw)])
    with make(rpy=(0.0, math.radians(-5.0), yaw)) as sim:
        run(sim, n, M * G)
        assert np.array(sim.state().vel[:2]) == pytest.approx(a * t * ahead, abs=1e-3 * a * t)
    with make(rpy=(math.radians(5.0), 0.0, yaw)) as sim:
        run(sim, n, M * G)
        assert np.array(sim.state().vel[:2]) == pytest.approx(a * t * right, abs=1e-3 * a * t)
    with make(rpy=(0.0, 0.0, yaw)) as sim:
        run(sim, n, 1.1 * M * G)
        s = sim.state()
        assert s.vel[2] == pytest.approx(-0.1 * G * t, rel=1e-9)
        assert s.pos[2] < -4.0 - 0.1


def test_drag_force_is_applied_in_ned_at_the_centre_of_mass():
    force = (0.45, -0.45, 0.18)
    with make(rpy=(0.3, -0.2, 2.0)) as sim:
        run(sim, 200, 0.0, ZERO3, force)
        s = sim.state()
    t = 0.5
    assert s.vel == pytest.approx((force[0] / M * t, force[1] / M * t, (G + force[2] / M) * t), rel=1e-9)
    assert s.omega_B == pytest.approx(ZERO3, abs=1e-12)   # no lever arm


# -------------------------------------------------------------------------- reference model


def _history(k: int):
    t = k * DT
    return (M * G * (1.0 + 0.15 * math.sin(1.5 * t)),
            (0.02 * math.sin(2.0 * t), 0.025 * math.sin(1.3 * t), 0.015 * math.sin(0.7 * t + 1.0)),
            (0.45 * math.cos(0.5 * t), -0.3, 0.2 * math.sin(t)))


def _max_errors(substeps: int, ref: np.ndarray, x0: np.ndarray, n: int) -> np.ndarray:
    err = np.zeros(4)
    with make(pos=tuple(x0[POS]), substeps=substeps) as sim:
        sim.set_state(tuple(x0[POS]), tuple(x0[VEL]), tuple(x0[QUAT]), tuple(x0[OMEGA]))
        for k in range(n):
            sim.step(*_history(k))
            s, r = sim.state(), ref[k + 1]
            dq = quat_multiply(r[QUAT] * np.array([1.0, -1.0, -1.0, -1.0]), np.array(s.q_NB))
            err = np.maximum(err, [np.max(np.abs(np.array(s.pos) - r[POS])),
                                   np.max(np.abs(np.array(s.vel) - r[VEL])),
                                   2.0 * math.asin(min(1.0, float(np.linalg.norm(dq[1:])))),
                                   np.max(np.abs(np.array(s.omega_B) - r[OMEGA]))])
    return err


def test_pybullet_matches_the_rk4_reference_within_first_order_error():
    """Same thrust/torque/force history, 4 s of free flight with 0.3 rad attitude swings.

    PyBullet is first order in h = dt/4, RK4 at dt is exact to ~1e-10 here, so the difference
    is Bullet's integration error: at h = 1/1600 s it is 4.4 mm, 0.85 mm/s, 0.31 mrad and
    0.074 mrad/s (max over the run; measured), and it halves when h halves.
    """
    x0 = state_vector((0.1, 0.0, -30.0), (0.5, -0.2, 0.1), quat_from_euler(0.1, -0.05, 0.8), (0.2, -0.1, 0.3))
    n = round(4.0 / DT)
    ref = integrate(x0, DT, n, _history, VEH)
    assert np.linalg.norm(ref[-1, POS] - ref[0, POS]) > 10.0  # a real trajectory, not a hover
    e4 = _max_errors(4, ref, x0, n)
    assert np.all(e4 < [6e-3, 1.2e-3, 4.5e-4, 1.0e-4]), e4
    e8 = _max_errors(8, ref, x0, n)
    ratio = e4 / e8
    assert np.all((ratio > 1.8) & (ratio < 2.2)), ratio


# -------------------------------------------------------------------------- ground contact


def test_hard_drop_is_measured_at_its_impact_speed():
    with make(pos=(0.0, 0.0, -4.0)) as sim:
        contact = None
        for _ in range(600):
            sim.step(0.0, ZERO3, ZERO3)
            contact = contact or sim.ground_contact()
        fall = 4.0 - COLLISION_HALF_EXTENTS[2]
        assert contact is not None
        assert contact.normal_speed == pytest.approx(math.sqrt(2.0 * G * fall), abs=0.05)
        assert contact.t == pytest.approx(math.sqrt(2.0 * fall / G), abs=2 * DT)
        assert contact.tilt < 0.02
        # Resting on the plane, not falling through it.
        s = sim.state()
        assert s.pos[2] == pytest.approx(-COLLISION_HALF_EXTENTS[2], abs=2e-3)
        assert sim.ground_contact() is contact


def test_gentle_touchdown_reports_its_descent_speed_and_tilt():
    with make(pos=(0.0, 0.0, -1.0), vel=(0.0, 0.0, 0.5), rpy=(0.1, 0.0, 0.4)) as sim:
        for _ in range(1000):
            sim.step(M * G / math.cos(0.1), ZERO3, ZERO3)  # vertical balance: coasts down at 0.5 m/s
            if sim.ground_contact() is not None:
                break
        c = sim.ground_contact()
        assert c is not None
        assert c.normal_speed == pytest.approx(0.5, abs=0.01)
        assert c.tilt == pytest.approx(0.1, abs=1e-3)
        # Lift off again: contact cleared.
        run(sim, 200, 1.5 * M * G)
        assert sim.ground_contact() is None


def test_tilt_of_matches_body_z_angle(rng):
    for _ in range(20):
        q = random_quat(rng)
        z_body = quat_to_matrix(q)[:, 2]
        assert tilt_of(q) == pytest.approx(math.acos(np.clip(z_body[2], -1.0, 1.0)), abs=1e-9)


# -------------------------------------------------------------------------- lifecycle and input


def test_time_counts_steps_and_reset_reproduces_the_run():
    init = InitialState(position=(0.0, 0.0, -5.0), attitude=(0.05, 0.02, 0.3))
    with RigidBodySim(VEH, init, 1.0 / 400) as sim:
        run(sim, 1000, 1.05 * M * G, (0.001, -0.002, 0.003), (0.1, 0.0, 0.0))
        first = sim.state()
        assert first.t == 1000 / 400
        sim.reset(init)
        assert sim.state().t == 0.0
        run(sim, 1000, 1.05 * M * G, (0.001, -0.002, 0.003), (0.1, 0.0, 0.0))
        assert sim.state() == first


def test_separate_instances_use_separate_clients():
    with make() as a, make(pos=(0.0, 0.0, -2.0)) as b:
        assert a.client_id != b.client_id
        run(a, 100, 0.0)
        assert b.state().pos == pytest.approx((0.0, 0.0, -2.0), abs=0.0)


@pytest.mark.parametrize("bad", [(math.nan, ZERO3, ZERO3), (0.0, (0.0, math.inf, 0.0), ZERO3),
                                 (0.0, ZERO3, (0.0, 0.0, -math.inf))])
def test_non_finite_input_is_rejected_naming_the_value(bad):
    with make() as sim:
        with pytest.raises(ValueError, match="non-finite"):
            sim.step(*bad)
        assert sim.state().t == 0.0


def test_bad_construction_arguments_are_rejected():
    with pytest.raises(ValueError, match="dt"):
        RigidBodySim(VEH, InitialState(), 0.0)
    with pytest.raises(ValueError, match="substeps"):
        RigidBodySim(VEH, InitialState(), DT, substeps=0)
