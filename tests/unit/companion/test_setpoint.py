"""Oracles for the setpoint conversion: quaternion, normalised thrust, safety limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.setpoint import (apply_safety_limits, attitude_quaternion, limit_setpoint, thrust_newtons,
                               thrust_normalised)
from flightcore.state import AttitudeThrustSetpoint
from flightcore.config import Scenario
from flightcore.frames import euler_from_quat, quat_to_matrix, rotation_matrix

S = Scenario()
VEH, COMP = S.vehicle, S.companion
MG = VEH.mass * VEH.gravity


def test_quaternion_of_a_known_attitude():
    q = attitude_quaternion(math.radians(2.0), math.radians(-3.0), math.radians(90.0))
    np.testing.assert_allclose(q, (0.7064, 0.0308, -0.0062, 0.7071), atol=6e-5)
    assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-12)


def test_quaternion_is_the_ned_to_frd_rotation(rng):
    for _ in range(20):
        rpy = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-math.pi, math.pi))
        q = attitude_quaternion(*rpy)
        np.testing.assert_allclose(quat_to_matrix(q), rotation_matrix(*rpy), atol=1e-12)
        np.testing.assert_allclose(euler_from_quat(q), rpy, atol=1e-12)


@pytest.mark.parametrize("mapping", ["linear", "hover"])
def test_thrust_mapping_round_trip(mapping, rng):
    for x in np.concatenate([rng.uniform(0.0, 1.0, 20), [0.0, 1.0]]):
        t = thrust_newtons(x, VEH, mapping, COMP.hover_thrust)
        assert thrust_normalised(t, VEH, mapping, COMP.hover_thrust) == pytest.approx(x, abs=1e-12)


def test_thrust_mapping_anchors_and_clipping():
    assert thrust_normalised(MG, VEH, "linear", COMP.hover_thrust) == pytest.approx(19.62 / 30.0)
    assert thrust_normalised(MG, VEH, "hover", 0.42) == pytest.approx(0.42)
    assert thrust_normalised(VEH.thrust_max, VEH, "linear", 0.5) == 1.0
    assert thrust_normalised(45.0, VEH, "linear", 0.5) == 1.0
    assert thrust_normalised(-2.0, VEH, "hover", 0.5) == 0.0
    with pytest.raises(ValueError, match="mapping"):
        thrust_normalised(10.0, VEH, "cubic", 0.5)
    with pytest.raises(ValueError, match="thrust_N"):
        thrust_normalised(float("nan"), VEH, "linear", 0.5)
    with pytest.raises(ValueError, match="thrust_norm"):
        thrust_newtons(1.5, VEH, "linear", 0.5)


def test_safety_limits():
    assert apply_safety_limits(0.1, -0.2, 15.0, COMP, VEH) == (0.1, -0.2, 15.0, False)
    r, p, t, limited = apply_safety_limits(0.8, -0.9, 35.0, COMP, VEH)
    assert (r, p, t, limited) == (COMP.tilt_max, -COMP.tilt_max, VEH.thrust_max, True)
    assert apply_safety_limits(0.0, 0.0, -1.0, COMP, VEH) == (0.0, 0.0, 0.0, True)
    with pytest.raises(ValueError, match="roll_d"):
        apply_safety_limits(float("inf"), 0.0, 10.0, COMP, VEH)


def test_limit_setpoint_clips_roll_pitch_thrust_and_keeps_yaw():
    from flightcore.config import CompanionParams, VehicleParams

    c, v = CompanionParams(), VehicleParams()
    sp, limited = limit_setpoint(AttitudeThrustSetpoint(0.9, -0.7, 2.5, v.thrust_max + 3.0), c, v)
    assert limited and sp == AttitudeThrustSetpoint(c.tilt_max, -c.tilt_max, 2.5, v.thrust_max)
    same = AttitudeThrustSetpoint(0.1, -0.2, -1.0, 5.0)
    assert limit_setpoint(same, c, v) == (same, False)
