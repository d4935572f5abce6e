"""Rotations: golden MAVLink quaternion, round trips, Eq. (6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore import frames
from flightcore.errors import FrameError


def test_golden_quaternion_roll2_pitchm3_yaw90():
    # MAVSDK's Attitude(2, -3, 90) went on the wire as this q (docs/wire.md §13.4).
    q = frames.quat_from_euler(math.radians(2), math.radians(-3), math.radians(90))
    np.testing.assert_allclose(q, [0.7064, 0.0308, -0.0062, 0.7071], atol=6e-5)


def test_euler_quaternion_matrix_round_trips(rng):
    for _ in range(200):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-1.5, 1.5)
        q = frames.quat_from_euler(roll, pitch, yaw)
        R = frames.rotation_matrix(roll, pitch, yaw)
        np.testing.assert_allclose(frames.quat_to_matrix(q), R, atol=1e-12)
        np.testing.assert_allclose(frames.euler_from_quat(q), (roll, pitch, yaw), atol=1e-9)
        q2 = frames.matrix_to_quat(R)
        assert abs(abs(np.dot(q, q2)) - 1.0) < 1e-12


def test_rotation_matrix_is_body_to_ned():
    # Yaw 90 deg: body forward points east; pitch +10 deg (nose up): body forward has a -down component.
    R = frames.rotation_matrix(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    R = frames.rotation_matrix(0.0, math.radians(10), 0.0)
    assert (R @ [1, 0, 0])[2] < 0


def test_euler_rates_matrix_eq6_against_finite_difference(rng):
    # Integrate body rates for a tiny dt and compare the Euler-angle change with R2 omega.
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.8, 0.8, 3)
        w = rng.uniform(-1, 1, 3)
        dt = 1e-7
        R = frames.rotation_matrix(roll, pitch, yaw)
        W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        R2 = R @ (np.eye(3) + W * dt)
        e2 = frames.euler_from_quat(frames.matrix_to_quat(R2))
        num = (np.array(e2) - [roll, pitch, yaw]) / dt
        np.testing.assert_allclose(frames.euler_rates_matrix(roll, pitch) @ w, num, atol=1e-5)
        np.testing.assert_allclose(frames.euler_rates(roll, pitch, *w), num, atol=1e-5)


def test_wrap_angle():
    assert frames.wrap_angle(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert frames.wrap_angle(-0.2) == pytest.approx(-0.2)


def test_bad_quaternion_is_frame_error():
    with pytest.raises(FrameError):
        frames.euler_from_quat((math.nan, 0, 0, 0))
