"""Wire thrust semantics: PX4 linear thrust, ArduPilot climb rate (GUID_OPTIONS bit 3 clear) vs thrust."""

from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot.thrust import ThrustCommand, ardupilot_thrust, climb_rate_thrust, px4_thrust_newton
from flightcore.config import AutopilotParams, Scenario, VehicleParams
from flightcore.frames import quat_from_euler
from flightcore.state import VehicleState

VEH = VehicleParams()
AP = AutopilotParams()


def _state(vz: float = 0.0, roll: float = 0.0, pitch: float = 0.0) -> VehicleState:
    return VehicleState(0.0, (0.0, 0.0, -4.0), (0.0, 0.0, vz), quat_from_euler(roll, pitch, 0.0),
                        (roll, pitch, 0.0), (0.0, 0.0, 0.0))


@pytest.mark.parametrize("norm, newton", [(0.0, 0.0), (1.0, 30.0), (0.654, 19.62), (0.25, 7.5), (-0.3, 0.0)])
def test_px4_thrust_is_linear_in_thrust_max(norm: float, newton: float) -> None:
    assert px4_thrust_newton(norm, VEH) == pytest.approx(newton, abs=1e-12)


def test_px4_thrust_scales_with_the_vehicle_limit() -> None:
    assert px4_thrust_newton(0.5, dataclasses.replace(VEH, thrust_max=40.0)) == pytest.approx(20.0)


@pytest.mark.parametrize("bad", [1.5, -1.01, math.nan, math.inf])
def test_out_of_range_thrust_is_refused_by_value(bad: float) -> None:
    with pytest.raises(ValueError, match="thrust"):
        px4_thrust_newton(bad, VEH)
    with pytest.raises(ValueError, match="thrust"):
        ardupilot_thrust(bad, 0, VEH, AP)


@pytest.mark.parametrize("options", [8, 9, 8 | 64])
def test_ardupilot_bit3_set_means_thrust(options: int) -> None:
    assert ardupilot_thrust(0.5, options, VEH, AP) == ThrustCommand(thrust=15.0)


@pytest.mark.parametrize("norm, climb", [(0.5, 0.0), (1.0, 2.5), (0.0, -2.5), (0.75, 1.25), (0.4, -0.5)])
@pytest.mark.parametrize("options", [0, 1, 4])
def test_ardupilot_bit3_clear_means_climb_rate(norm: float, climb: float, options: int) -> None:
    cmd = ardupilot_thrust(norm, options, VEH, AP)
    assert cmd.thrust is None
    assert cmd.climb_rate == pytest.approx(climb, abs=1e-12)


def test_half_thrust_differs_between_the_two_semantics() -> None:
    # 0.5 as thrust is 15 N (below the 19.62 N hover: the vehicle sinks); as climb rate it is hold.
    as_thrust = ardupilot_thrust(0.5, 8, VEH, AP).thrust
    as_climb = climb_rate_thrust(ardupilot_thrust(0.5, 0, VEH, AP).climb_rate, _state(), VEH, AP.hold_kv)
    assert as_thrust == pytest.approx(15.0)
    assert as_climb == pytest.approx(VEH.mass * VEH.gravity, rel=1e-12)


def test_climb_rate_thrust_compensates_tilt_and_velocity() -> None:
    mg = VEH.mass * VEH.gravity
    tilted = climb_rate_thrust(0.0, _state(roll=0.2, pitch=-0.1), VEH, 1.5)
    assert tilted == pytest.approx(mg / (math.cos(0.2) * math.cos(-0.1)), rel=1e-12)
    sinking = climb_rate_thrust(0.0, _state(vz=0.4), VEH, 1.5)  # NED +vz = descending
    assert sinking == pytest.approx(VEH.mass * (VEH.gravity + 1.5 * 0.4), rel=1e-12)
    assert climb_rate_thrust(100.0, _state(), VEH, 1.5) == VEH.thrust_max
    assert climb_rate_thrust(-100.0, _state(), VEH, 1.5) == 0.0


def test_climb_rate_loop_is_first_order_with_time_constant_1_over_kv() -> None:
    # Vertical point mass under the loop: climb = c (1 - exp(-kv t)) exactly for the continuous loop.
    kv, c, dt = 1.5, 1.0, 0.001
    vz = 0.0
    for n in range(int(round(1.0 / kv / dt))):
        T = climb_rate_thrust(c, _state(vz=vz), VEH, kv)
        vz += (VEH.gravity - T / VEH.mass) * dt
    assert -vz == pytest.approx(c * (1.0 - math.exp(-1.0)), rel=2e-3)


def test_paper_scenario_keeps_thrust_as_thrust() -> None:
    # GUID_OPTIONS default 8 in the scenario: the companion's linear thrust means thrust.
    assert Scenario().autopilot.guided_options & 8
