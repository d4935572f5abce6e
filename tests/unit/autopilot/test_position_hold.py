"""Hold / land / level-hold controllers: the force mapping inverts the model, signs, tilt limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.position_hold import attitude_from_acceleration, hold_position, land, level_hold_altitude
from flightcore.config import AutopilotParams, VehicleParams
from flightcore.frames import quat_from_euler, rotation_matrix
from flightcore.state import VehicleState

VEH = VehicleParams()
AP = AutopilotParams()
MG = VEH.mass * VEH.gravity


def _state(pos=(0.0, 0.0, -4.0), vel=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(0.0, tuple(pos), tuple(vel), quat_from_euler(*euler), tuple(euler), (0.0, 0.0, 0.0))


def _accel_of(tgt) -> np.ndarray:
    """m d'' = -T R e3 + m g e3 (docs/notation.md §Rigid body and drag) for the target attitude and thrust."""
    R = rotation_matrix(tgt.roll, tgt.pitch, tgt.yaw)
    return (-tgt.thrust * R[:, 2] + np.array([0.0, 0.0, MG])) / VEH.mass


def test_force_mapping_reproduces_the_requested_acceleration(rng) -> None:
    for _ in range(200):
        a = rng.uniform(-1.5, 1.5, 3)
        yaw = rng.uniform(-math.pi, math.pi)
        tgt = attitude_from_acceleration(tuple(a), yaw, AP, VEH)
        assert tgt.yaw == yaw
        np.testing.assert_allclose(_accel_of(tgt), a, atol=1e-12)


def test_tilt_limit_keeps_the_vertical_and_caps_the_tilt() -> None:
    tgt = attitude_from_acceleration((30.0, -20.0, 0.0), 0.7, AP, VEH)
    R = rotation_matrix(tgt.roll, tgt.pitch, tgt.yaw)
    tilt = math.acos(R[2, 2])
    assert tilt == pytest.approx(AP.hold_tilt_max, rel=1e-12)
    acc = _accel_of(tgt)
    assert acc[2] == pytest.approx(0.0, abs=1e-12)  # altitude has priority
    assert math.atan2(acc[1], acc[0]) == pytest.approx(math.atan2(-20.0, 30.0), abs=1e-12)


def test_thrust_never_exceeds_the_limit_or_goes_negative() -> None:
    assert attitude_from_acceleration((0.0, 0.0, -50.0), 0.0, AP, VEH).thrust == VEH.thrust_max
    assert attitude_from_acceleration((0.0, 0.0, 50.0), 0.0, AP, VEH).thrust > 0.0


def test_hold_at_the_point_is_level_hover() -> None:
    tgt = hold_position(_state(euler=(0.0, 0.0, 0.2)), (0.0, 0.0, -4.0), 1.1, AP, VEH)
    assert (tgt.roll, tgt.pitch, tgt.yaw) == pytest.approx((0.0, 0.0, 1.1), abs=1e-15)
    assert tgt.thrust == pytest.approx(MG, rel=1e-12)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.0])
def test_hold_pushes_back_towards_the_point(yaw) -> None:
    # 1 m north and 0.5 m east of the point, 0.3 m low: accelerate south-west and up.
    tgt = hold_position(_state(pos=(1.0, 0.5, -3.7)), (0.0, 0.0, -4.0), yaw, AP, VEH)
    acc = _accel_of(tgt)
    assert acc[0] < 0.0 and acc[1] < 0.0 and acc[2] < 0.0
    np.testing.assert_allclose(acc, [AP.hold_kv * AP.hold_kp * -1.0, AP.hold_kv * AP.hold_kp * -0.5,
                                     AP.hold_kv * AP.hold_kp * -0.3], atol=1e-12)
    if yaw == 0.0:
        assert tgt.pitch > 0.0 and tgt.roll < 0.0  # nose up -> south, left roll -> west


def test_hold_damps_velocity() -> None:
    tgt = hold_position(_state(vel=(0.4, 0.0, 0.0)), (0.0, 0.0, -4.0), 0.0, AP, VEH)
    assert _accel_of(tgt)[0] == pytest.approx(-AP.hold_kv * 0.4, abs=1e-12)


def test_level_hold_altitude_is_level_and_climbs_back() -> None:
    tgt = level_hold_altitude(_state(pos=(3.0, 3.0, -3.5), vel=(1.0, 0.0, 0.0)), -4.0, 0.4, AP, VEH)
    assert (tgt.roll, tgt.pitch, tgt.yaw) == (0.0, 0.0, 0.4)
    assert tgt.thrust == pytest.approx(VEH.mass * (VEH.gravity + AP.hold_kv * AP.hold_kp * 0.5), rel=1e-12)


def test_land_descends_at_land_speed() -> None:
    at_rest = land(_state(), (0.0, 0.0), 0.0, AP, VEH)
    assert _accel_of(at_rest)[2] == pytest.approx(AP.hold_kv * AP.land_speed, abs=1e-12)  # downwards
    cruising = land(_state(vel=(0.0, 0.0, AP.land_speed)), (0.0, 0.0), 0.0, AP, VEH)
    assert cruising.thrust == pytest.approx(MG, rel=1e-12)


def test_hold_integral_integrates_the_velocity_error_and_is_clamped():
    from autopilot.position_hold import hold_integral_step
    from flightcore.config import AutopilotParams
    from flightcore.state import VehicleState

    ap = AutopilotParams()
    st = VehicleState(0.0, (1.0, 0.0, -4.0), (0.0, 0.5, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    b = hold_integral_step((0.0, 0.0, 0.0), st, (0.0, 0.0, -4.0), ap, 0.1)
    # v_cmd = kp (p_hold - p) = (-1, 0, 0); v_err = (-1, -0.5, 0); bias = ki dt v_err
    assert b == pytest.approx((0.5 * 0.1 * -1.0, 0.5 * 0.1 * -0.5, 0.0))
    for _ in range(10_000):
        b = hold_integral_step(b, st, (0.0, 0.0, -4.0), ap, 0.1)
    assert b == pytest.approx((-ap.hold_bias_max, -ap.hold_bias_max, 0.0))
