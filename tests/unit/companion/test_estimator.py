"""Oracles for the feature-only relative-motion estimator (target_motion = "estimate")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimator import EstimatorState, alpha_beta_gains, estimator_step
from companion.features import compute_features, epsilon_desired
from companion.ibvs import servo_error_rate
from flightcore.frames import rot_z, rotation_matrix

F_L, A, B, Z_D = 0.00304, 0.58, 0.45, 2.5
FX, FY, CX, CY = F_L / (0.00368 / 640), F_L / (0.00276 / 480), 320.0, 240.0
INTR = dict(fx=FX, fy=FY, cx=CX, cy=CY, focal_length=F_L, epsilon_d=epsilon_desired(A, B, F_L, Z_D))
DT = 0.02


def board_pixels(centre, target_yaw, d, roll, pitch, yaw) -> np.ndarray:
    """Pinhole pixels of the 4 marker centres (FL, FR, RR, RL), camera = body."""
    local = np.array([[A / 2, -B / 2, 0.0], [A / 2, B / 2, 0.0], [-A / 2, B / 2, 0.0], [-A / 2, -B / 2, 0.0]])
    pois = np.asarray(centre, float) + local @ rot_z(target_yaw).T
    p_B = (pois - np.asarray(d, float)) @ rotation_matrix(roll, pitch, yaw)
    return np.column_stack([CX + FX * p_B[:, 0] / p_B[:, 2], CY + FY * p_B[:, 1] / p_B[:, 2]])


def run(scene, seconds: float, bandwidth: float, model=None):
    """Frames at 50 Hz through compute_features and the estimator; yields (t, estimate, truth)."""
    state, prev, out = EstimatorState(), None, []
    for i in range(int(seconds / DT)):
        t = i * DT
        centre, cvel, tyaw, tyaw_rate, d, vel, yaw, yaw_rate = scene(t)
        feat = compute_features(board_pixels(centre, tyaw, d, 0.02, -0.03, yaw), 0.02, -0.03,
                                **INTR, previous_psi=prev)
        prev = feat.zeta[3]
        a = None if model is None else model(t)
        state, est = estimator_step(state, feat.zeta, yaw_rate, t, bandwidth, z_d=Z_D, psi=yaw,
                                    zeta_ddot_model=a)
        truth = rot_z(yaw).T @ (np.asarray(vel) - np.asarray(cvel)) / Z_D  # (v - kappa) / z_d, virtual
        out.append((t, np.array(est.v_virtual) / Z_D, truth, est, feat.zeta, tyaw_rate))
    return out


def paper_target(t):
    """The paper's target seen from a vehicle hovering 2.5 m above the origin, yaw 0."""
    w = 0.1
    centre = (0.3 * math.sin(w * t), 0.3 * math.cos(w * t), 0.0)
    cvel = (0.3 * w * math.cos(w * t), -0.3 * w * math.sin(w * t), 0.0)
    return centre, cvel, 0.1 * t, 0.1, (0.0, 0.0, -Z_D), (0.0, 0.0, 0.0), 0.0, 0.0


def test_paper_target_from_a_hovering_vehicle():
    res = run(paper_target, 40.0, bandwidth=2.0)
    settled = [r for r in res if r[0] >= 5.0]
    err = max(np.max(np.abs(est - truth)) for _, est, truth, *_ in settled)
    amp = max(np.max(np.abs(truth)) for _, _, truth, *_ in settled)
    # truth amplitude 0.3 * 0.1 / 2.5 = 0.012 1/s; the filter lag 2 w / bandwidth = 0.1 rad gives ~1.2e-3
    assert amp == pytest.approx(0.012, rel=1e-3)
    assert err < 1.6e-3
    kpsi_err = max(abs(r[3].kappa_psi - 0.1) for r in res if r[0] >= 10.0)
    assert kpsi_err < 1e-6  # the relative heading is a ramp: the type-2 tracker has no lag on it
    assert all(r[3].kappa == (0.0, 0.0, 0.0) and r[3].kappa_dot == (0.0, 0.0, 0.0) for r in res)


def test_model_input_removes_the_lag():
    w = 0.1
    def model(t):  # zeta_ddot of the paper target (x = 0.3 sin, y = 0.3 cos) over z_d, heading ramp
        return (-0.3 * w * w * math.sin(w * t) / Z_D, -0.3 * w * w * math.cos(w * t) / Z_D, 0.0, 0.0)
    res = run(paper_target, 30.0, bandwidth=2.0, model=model)
    err = max(np.max(np.abs(est - truth)) for t, est, truth, *_ in res if t >= 8.0)
    assert err < 2e-5


def test_yawing_and_translating_vehicle_over_a_still_target():
    # vehicle yaws at 0.3 rad/s while flying at constant NED velocity: the sk(psi_dot e3) term of (15)
    # must cancel the image rotation, otherwise the error is psi_dot |zeta| > 0.04 1/s
    vel = np.array([0.05, -0.03, 0.02])

    def scene(t):
        d = np.array([0.3, -0.2, -3.0]) + t * vel
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, 0.0, d, vel, 0.1 + 0.3 * t, 0.3

    res = run(scene, 12.0, bandwidth=20.0)
    settled = [r for r in res if r[0] >= 2.0]
    truth_mag = min(np.linalg.norm(truth) for t, _, truth, *_ in res)
    assert truth_mag > 0.02
    for t, est, truth, _, zeta, _ in settled:
        rotation = 0.3 * math.hypot(zeta[0], zeta[1])  # |sk(psi_dot e3) zeta|, > 0.04 1/s
        # lag of a vector rotating at psi_dot through the filter: ~ rotation * 2 psi_dot / bandwidth = 3 %
        assert rotation > 0.04
        assert np.max(np.abs(est - truth)) < 0.05 * rotation
    # the estimate plugged into Eq. (19) gives e_dot = -zeta_dot (zeta_psi_dot = -psi_dot here)
    t, _, _, est, zeta, _ = res[-1]
    e_dot = servo_error_rate(zeta, est, Z_D)
    assert e_dot[3] == pytest.approx(0.3, abs=1e-6)


def test_alpha_beta_poles_are_at_exp_minus_bandwidth_dt():
    bw = 2.0
    alpha, beta = alpha_beta_gains(bw, DT)
    poles = np.roots([1.0, -(2.0 - alpha - beta), 1.0 - alpha])
    np.testing.assert_allclose(poles, [math.exp(-bw * DT)] * 2, rtol=1e-6)


def test_non_increasing_stamp_is_rejected_and_a_gap_restarts():
    z = (0.1, 0.0, 1.0, 0.0)
    s, e1 = estimator_step(EstimatorState(), z, 0.0, 1.0, 2.0, z_d=Z_D, psi=0.0)
    s, e2 = estimator_step(s, (0.11, 0.0, 1.0, 0.0), 0.0, 1.02, 2.0, z_d=Z_D, psi=0.0)
    assert e2.v_virtual[0] < 0.0  # zeta_x grows: the target moves ahead faster than the vehicle
    s2, e3 = estimator_step(s, (0.5, 0.0, 1.0, 0.0), 0.0, 1.02, 2.0, z_d=Z_D, psi=0.0)
    assert s2.rejected == 1 and e3 is e2 and s2.zeta_hat == s.zeta_hat
    s3, e4 = estimator_step(s2, (0.5, 0.0, 1.0, 0.0), 0.0, 5.0, 2.0, z_d=Z_D, psi=0.0)
    assert s3.zeta_hat == (0.5, 0.0, 1.0, 0.0) and e4.v_virtual == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="bandwidth"):
        estimator_step(s3, z, 0.0, 6.0, 0.0, z_d=Z_D, psi=0.0)


def closed_loop(mode: str, seconds: float, bandwidth: float = 2.0, use_model: bool = False) -> np.ndarray:
    """Paper initial condition and target, 50 Hz, point mass with an ideal attitude loop.

    The vehicle takes the commanded attitude at once and obeys m d_ddot = -T R e3 + m g e3; the
    features come from projected pixels; ``mode`` "truth" feeds relative_motion_truth, "estimate"
    the feature-only estimator. Returns rows (t, e (4), estimated minus true (v - kappa)/z_d (3)).
    """
    from companion.ibvs import initial_outer_state, outer_loop, relative_motion_truth
    from flightcore.config import Scenario

    s = Scenario()
    m, g = s.vehicle.mass, s.vehicle.gravity
    d, v = np.array(s.initial.position), np.zeros(3)
    roll = pitch = yaw = yaw_rate = 0.0
    state, est_state, prev, last, rows = initial_outer_state(s.outer), EstimatorState(), None, None, []
    for i in range(int(seconds / DT)):
        t = i * DT
        w = s.target.omega
        centre = (0.3 * math.sin(w * t), 0.3 * math.cos(w * t), 0.0)
        cvel = (0.3 * w * math.cos(w * t), -0.3 * w * math.sin(w * t), 0.0)
        cacc = (-0.3 * w * w * math.sin(w * t), -0.3 * w * w * math.cos(w * t), 0.0)
        feat = compute_features(board_pixels(centre, 0.1 * t, d, roll, pitch, yaw), roll, pitch,
                                **INTR, previous_psi=prev)
        prev = feat.zeta[3]
        truth = relative_motion_truth(tuple(v), yaw, yaw_rate, cvel, cacc, 0.1)
        if mode == "truth":
            motion = truth
        else:
            model = tuple(-x for x in last.e_ddot_cmd) if (use_model and last is not None) else None
            est_state, motion = estimator_step(est_state, feat.zeta, yaw_rate, t, bandwidth, z_d=Z_D, psi=yaw,
                                               zeta_ddot_model=model)
        last, state = outer_loop(feat.zeta, motion, state, s.outer, s.vehicle, roll, pitch, DT)
        roll, pitch = last.roll_d, last.pitch_d
        acc = (-last.thrust * rotation_matrix(roll, pitch, last.yaw_d) @ np.array([0.0, 0.0, 1.0])
               + np.array([0.0, 0.0, m * g])) / m
        d, v = d + v * DT + 0.5 * acc * DT * DT, v + acc * DT
        yaw = last.yaw_d + last.yaw_rate_d * DT + 0.5 * last.yaw_accel_d * DT * DT
        yaw_rate = last.yaw_rate_d + last.yaw_accel_d * DT
        err = (np.subtract(motion.v_virtual, motion.kappa) - np.subtract(truth.v_virtual, truth.kappa)) / Z_D
        rows.append((t, *last.e, *err))
    return np.array(rows)


def test_closed_loop_estimate_mode_tracks_like_truth_mode():
    truth = closed_loop("truth", 20.0)
    late = truth[truth[:, 0] >= 15.0]
    assert np.max(np.abs(late[:, 1:5])) < 1e-4  # truth feed-forward: exact tracking without wind
    assert np.abs(truth[0, 1:5] - (0.04, -0.12, -0.6, 0.0)).max() < 1e-12
    # estimate mode at 10 rad/s: the image error stays within 1e-3 (= 2.5 mm) of the target
    est = closed_loop("estimate", 20.0, bandwidth=10.0)
    late = est[est[:, 0] >= 15.0]
    assert np.max(np.abs(late[:, 1:5])) < 1e-3
    assert np.max(np.abs(late[:, 5:8])) < 5e-4  # (v - kappa)/z_d error [1/s]
    # the paper-default 2 rad/s needs the model input (the imposed e_ddot) to stay stable
    est = closed_loop("estimate", 20.0, bandwidth=2.0, use_model=True)
    late = est[est[:, 0] >= 15.0]
    assert np.max(np.abs(late[:, 1:5])) < 5e-3
    assert np.max(np.abs(late[:, 5:8])) < 2e-3


def test_pixel_noise_passes_through_the_tracker_bounded(rng):
    # 0.1 px rms centre noise (sub-pixel ArUco refinement), bandwidth 10 rad/s, 50 Hz: the alpha-beta
    # rate noise is ~2.2 x the feature noise [1/s]; measured rms 3e-4 (x, y), 1.4e-3 (z, from eps)
    state, prev, errs = EstimatorState(), None, []
    for i in range(int(30.0 / DT)):
        t = i * DT
        centre, cvel, tyaw, _, d, _, yaw, _ = paper_target(t)
        px = board_pixels(centre, tyaw, d, 0.0, 0.0, yaw) + rng.normal(0.0, 0.1, (4, 2))
        feat = compute_features(px, 0.0, 0.0, **INTR, previous_psi=prev)
        prev = feat.zeta[3]
        state, est = estimator_step(state, feat.zeta, 0.0, t, 10.0, z_d=Z_D, psi=0.0)
        if t >= 3.0:
            errs.append(np.array(est.v_virtual) / Z_D + np.asarray(cvel) / Z_D)
    errs = np.array(errs)
    rms = np.sqrt(np.mean(errs**2, axis=0))
    assert np.all(rms[:2] < 6e-4) and rms[2] < 3e-3  # signal amplitude 0.012 1/s in x, y
    assert np.max(np.abs(errs[:, :2])) < 2.5e-3
