"""AutopilotCore without sockets: setpoint activation (one frame of delay), thrust semantics."""

from __future__ import annotations

import math

import pytest

from autopilot.core import AutopilotCore
from autopilot.vehicle_interface import AttitudeSetpoint
from flightcore.config import load_scenario
from flightcore.frames import quat_from_euler
from flightcore.state import VehicleState

STATE = VehicleState(t=0.0, pos=(0.1, 0.0, -4.0), vel=(0.0, 0.0, 0.0), q_NB=(1.0, 0.0, 0.0, 0.0),
                     euler=(0.0, 0.0, 0.0), omega_B=(0.0, 0.0, 0.0))


def _sp(stamp_ms, yaw=0.0, thrust=0.5):
    return AttitudeSetpoint(stamp_ms, quat_from_euler(0.0, 0.0, yaw), thrust, None, 7, 1, 191, 0, 0.0)


def test_activate_picks_the_newest_setpoint_not_newer_than_the_due_stamp(paper):
    core = AutopilotCore(paper, "px4", STATE)
    for stamp in (20, 40, 60):
        assert core.setpoint(_sp(stamp, yaw=stamp / 1000))
    core.activate(40)                  # at t_k = 60 ms the setpoint of frame 40 ms is due
    assert core.active.stamp_ms == 40
    assert [sp.stamp_ms for sp in core.pending] == [60]
    core.activate(40)                  # nothing new that is due: unchanged
    assert core.active.stamp_ms == 40
    core.activate(60)
    assert core.active.stamp_ms == 60 and core.pending == []
    core.setpoint(_sp(5_000_000))      # a client with its own clock (> 1 s ahead): applied as it comes
    core.activate(80)
    assert core.active.stamp_ms == 5_000_000
    core.setpoint(_sp(100))
    core.setpoint(_sp(120))
    core.activate(None)                # real time: the newest
    assert core.active.stamp_ms == 120


def test_setpoint_thrust_outside_range_is_refused(paper):
    core = AutopilotCore(paper, "px4", STATE)
    assert not core.setpoint(_sp(20, thrust=1.2))
    assert core.latest is None and core.mode_state.last_setpoint_t is None


def _offboard_thrust(scenario, personality, thrust_norm, state=STATE):
    core = AutopilotCore(scenario, personality, state)
    core.setpoint(_sp(0, thrust=thrust_norm))
    core.activate(None)
    return core._offboard_target(state).thrust


def test_thrust_semantics_per_personality(paper):
    assert _offboard_thrust(paper, "px4", 0.5) == pytest.approx(15.0)              # 0.5 * 30 N
    assert _offboard_thrust(paper, "ardupilot", 0.5) == pytest.approx(15.0)        # GUID_OPTIONS = 8
    climb = load_scenario("paper", ["autopilot.guided_options=0"])
    hover = 2.0 * 9.81
    assert _offboard_thrust(climb, "ardupilot", 0.5) == pytest.approx(hover)       # 0.5 = hold altitude
    up = _offboard_thrust(climb, "ardupilot", 1.0)                                 # climb at 2.5 m/s
    assert up == pytest.approx(min(2.0 * (9.81 + 1.5 * 2.5), 30.0))
    sinking = VehicleState(0.0, STATE.pos, (0.0, 0.0, 0.4), STATE.q_NB, STATE.euler, STATE.omega_B)
    assert _offboard_thrust(climb, "ardupilot", 0.5, sinking) == pytest.approx(2.0 * (9.81 + 1.5 * 0.4))


def test_params_take_effect_in_the_next_control_step(paper):
    core = AutopilotCore(paper, "px4", STATE)
    table, err = core.params.set("THRUST_MAX", 20.0)
    assert err is None
    core.set_params(table)
    core.setpoint(_sp(0, thrust=0.5))
    core.activate(None)
    assert core._offboard_target(STATE).thrust == pytest.approx(10.0)
    assert core.snapshot().target_thrust_norm == 0.0
    assert math.isclose(core.scenario.vehicle.thrust_max, 20.0)


def test_truth_period_averages_and_peaks_every_inner_step(paper):
    # GIVEN two inner steps with different outputs, WHEN the truth takes the period, THEN it gets
    # their mean and the peaks (a 50 Hz point sample of a 100 Hz loop would see only one of them).
    core = AutopilotCore(paper, "px4", STATE)
    assert core.take_period() is None
    core._accumulate(19.0, (0.010, -0.004, 0.0106))
    core._accumulate(21.0, (0.020, 0.004, -0.0106))
    mean_T, mean_tau, peak_T, peak_tau = core.take_period()
    assert mean_T == pytest.approx(20.0) and peak_T == pytest.approx(21.0)
    assert mean_tau == pytest.approx((0.015, 0.0, 0.0)) and peak_tau == pytest.approx(0.020)
    assert core.take_period() is None  # reset
    # the real control path feeds the same accumulator
    core.control(STATE, 0.01)
    n_T, _, p_T, _ = core.take_period()
    assert n_T == pytest.approx(core.output.thrust) and p_T == pytest.approx(abs(core.output.thrust))
