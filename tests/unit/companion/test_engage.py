"""Engage state machine: driven by frame time only, so every transition time is exact."""

from __future__ import annotations

import math

import pytest

from companion.engage import (EngageInputs, EngageParams, VehicleView, engage_step, initial_state)
from flightcore.wire import COMPANION_STATES

DT = 0.02  # 50 Hz frames
P = EngageParams(engage_after=0.5, lost_keep=0.3, lost_hold=3.0, retry_after=1.0, confirm_timeout=2.0)

HOLD = VehicleView(connected=True, mode="hold", mode_name="AUTO.LOITER", armed=True)
OFFB = VehicleView(connected=True, mode="offboard", mode_name="OFFBOARD", armed=True)
POSCTL = VehicleView(connected=True, mode="other", mode_name="POSCTL", armed=True)


def run(script, params=P, n=None, state=None):
    """script(k, t) -> (visible, VehicleView[, abort]); returns per-frame (t, phase, decision)."""
    state = state or initial_state()
    out = []
    k = 0
    while n is None or k < n:
        t = round(k * DT, 10)
        item = script(k, t)
        if item is None:
            break
        vis, view, *rest = item
        state, dec = engage_step(state, EngageInputs(t, vis, view, rest[0] if rest else None), params)
        out.append((t, state.phase, dec))
        k += 1
    return out, state


def requests(trace):
    return [(t, d.request) for t, _, d in trace if d.request]


def first_time(trace, phase):
    return next(t for t, ph, _ in trace if ph == phase)


def test_px4_sequence_streams_for_engage_after_then_requests_once_and_tracks():
    requested_at = []

    def script(k, t):
        if k > 60:
            return None
        view = OFFB if requested_at and t > requested_at[0] + 1e-9 else HOLD
        return True, view

    state = initial_state()
    trace = []
    for k in range(61):
        t = round(k * DT, 10)
        vis, view = script(k, t)
        state, dec = engage_step(state, EngageInputs(t, vis, view), P)
        if dec.request == "offboard":
            requested_at.append(t)
        trace.append((t, state.phase, dec))
    # streaming starts at the first frame; offboard requested at exactly t = engage_after
    assert trace[0][1] == "streaming"
    assert requests(trace) == [(0.5, "offboard")]
    # hover setpoints while streaming (24 frames t < 0.5), controller output from the request on
    assert all(d.setpoint == "hover" for t, _, d in trace if t < 0.5)
    assert [d.setpoint for t, _, d in trace if t >= 0.5] == ["track"] * 36
    assert trace[25][2].reset_controller and sum(d.reset_controller for _, _, d in trace) == 1
    assert first_time(trace, "tracking") == pytest.approx(0.52)


def test_unconfirmed_request_is_repeated_after_confirm_timeout_and_refusal_restreams():
    trace, _ = run(lambda k, t: (True, HOLD), n=200)  # the vehicle never switches
    assert requests(trace) == [(0.5, "offboard"), (2.5, "offboard")]

    def refusing(k, t):
        view = HOLD
        if math.isclose(t, 0.52):
            view = VehicleView(True, "hold", "AUTO.LOITER", True, offboard_ack=1)  # TEMPORARILY_REJECTED
        return True, view

    trace, _ = run(refusing, n=80)
    # refused at 0.52 -> streaming again for engage_after -> second request at 1.02
    assert requests(trace) == [(0.5, "offboard"), (1.02, "offboard")]
    assert any("refused" in text for _, _, d in trace for _, text in d.messages)


def _tracking_state():
    trace, state = run(lambda k, t: (True, OFFB), n=30)  # restart in offboard: tracks at 0.5
    assert state.phase == "tracking"
    return state


def test_target_lost_keeps_then_hovers_then_requests_hold_once_and_reengages():
    state = _tracking_state()
    t_lost = 1.0
    seen_back = 5.0

    def script(k, t):
        t = t + t_lost
        if t > 7.0:
            return None
        mode = HOLD if t > 4.0 else OFFB   # the autopilot obeys our hold request
        return (t >= seen_back), mode

    out = []
    k = 0
    while True:
        t = round(t_lost + k * DT, 10)
        item = script(k, 0.0 + k * DT)
        if item is None:
            break
        state, dec = engage_step(state, EngageInputs(t, *item), P)
        out.append((t, state.phase, dec))
        k += 1
    keep = [t for t, _, d in out if d.setpoint == "keep"]
    assert keep[0] == pytest.approx(1.0) and keep[-1] == pytest.approx(1.28)  # lost_keep = 0.3 s
    assert first_time(out, "lost_hover") == pytest.approx(1.30)
    assert [t for t, _, d in out for _, text in d.messages if text == "target lost: level hover"] == [pytest.approx(1.30)]
    assert requests(out)[0] == (pytest.approx(4.0), "hold")  # lost_hold = 3 s after the loss
    assert all(d.setpoint == "hover" for t, _, d in out if 1.3 <= t < 5.0)
    # markers back at 5.0 with the vehicle in hold: stream again, re-request offboard 0.5 s later
    assert first_time(out, "streaming") == pytest.approx(5.0)
    assert requests(out) == [(pytest.approx(4.0), "hold"), (pytest.approx(5.5), "offboard")]


def test_markers_back_within_lost_keep_resume_tracking_without_reset():
    state = _tracking_state()
    seq = [(1.0, False), (1.02, False), (1.04, True)]
    decs = []
    for t, vis in seq:
        state, dec = engage_step(state, EngageInputs(t, vis, OFFB), P)
        decs.append(dec)
    assert [d.setpoint for d in decs] == ["keep", "keep", "track"]
    assert state.phase == "tracking" and not decs[-1].reset_controller


def test_pilot_takeover_stops_commanding_for_good_and_never_requests():
    state = _tracking_state()
    trace = []
    for k in range(300):
        t = round(1.0 + k * DT, 10)
        view = POSCTL if k < 150 else HOLD   # pilot flies, then parks it in hold
        vis = k % 40 > 5                     # markers come and go
        state, dec = engage_step(state, EngageInputs(t, vis, view), P)
        trace.append((t, state.phase, dec))
    assert trace[0][1] == "pilot"
    assert {ph for _, ph, _ in trace} == {"pilot"}
    assert requests(trace) == []
    assert {d.setpoint for _, _, d in trace} == {"hover"}
    # the pilot hands it back by selecting offboard: tracking resumes (fresh controller)
    state, dec = engage_step(state, EngageInputs(7.0, True, OFFB), P)
    assert state.phase == "tracking" and dec.setpoint == "track" and dec.reset_controller


def test_restart_with_vehicle_in_offboard_takes_over_without_request():
    trace, state = run(lambda k, t: (True, OFFB), n=40)
    assert requests(trace) == []
    assert first_time(trace, "tracking") == pytest.approx(0.5)


def test_does_not_engage_while_a_pilot_flies_another_mode():
    trace, state = run(lambda k, t: (True, POSCTL), n=200)
    assert requests(trace) == [] and state.phase == "waiting"
    assert "POSCTL" in trace[-1][2].waiting_for


def test_waits_for_heartbeat_and_markers_and_says_so():
    trace, _ = run(lambda k, t: (True, VehicleView()), n=5)
    assert trace[-1][2].waiting_for == "autopilot heartbeat" and trace[-1][1] == "waiting"
    trace, _ = run(lambda k, t: (False, HOLD), n=5)
    assert trace[-1][2].waiting_for == "all four markers in view"
    # markers flicker during streaming: the engage_after timer restarts
    trace, _ = run(lambda k, t: (k != 10, HOLD), n=60)
    assert requests(trace) == [(pytest.approx(0.22 + 0.5), "offboard")]


def test_dry_run_never_requests_and_tracks():
    trace, state = run(lambda k, t: (k < 100 or k > 150, HOLD), params=EngageParams(dry_run=True), n=200)
    assert requests(trace) == []
    assert state.phase == "dry_run" and first_time(trace, "dry_run") == pytest.approx(0.5)
    sps = [d.setpoint for t, _, d in trace]
    assert sps[100:115] == ["keep"] * 15 and sps[115] == "hover"
    assert trace[151][2].reset_controller


def test_disarmed_vehicle_is_armed_only_with_arm_flag():
    disarmed = VehicleView(True, "hold", "AUTO.LOITER", armed=False)
    trace, state = run(lambda k, t: (True, disarmed), n=200)
    assert requests(trace) == [] and state.phase == "streaming"
    assert sum("disarmed" in text for _, _, d in trace for _, text in d.messages) == 1

    armed_from = []

    def script(k, t):
        return True, (HOLD if armed_from and t > armed_from[0] else disarmed)

    state = initial_state()
    reqs = []
    for k in range(100):
        t = round(k * DT, 10)
        state, dec = engage_step(state, EngageInputs(t, *script(k, t)), EngageParams(arm=True))
        if dec.request:
            reqs.append((t, dec.request))
            if dec.request == "arm":
                armed_from.append(t)
    assert reqs == [(0.5, "arm"), (0.52, "offboard")]


def test_abort_requests_hold_once_when_commanding_and_stays_aborted():
    state = _tracking_state()
    state, dec = engage_step(state, EngageInputs(1.0, True, OFFB, "tilt limit exceeded"), P)
    assert state.phase == "aborted" and dec.request == "hold" and dec.setpoint == "hover"
    for k in range(1, 50):
        state, dec = engage_step(state, EngageInputs(1.0 + k * DT, True, OFFB, "tilt limit exceeded"), P)
        assert dec.request is None and state.phase == "aborted"
    # an abort before engaging (ArduPilot GUID_OPTIONS refusal) never requests anything
    trace, state = run(lambda k, t: (True, HOLD, "GUID_OPTIONS bit 3 off"), n=100)
    assert requests(trace) == [] and state.phase == "aborted"


def test_state_index_matches_wire_enum():
    for i, name in enumerate(COMPANION_STATES):
        assert initial_state().__class__(phase=name).index == i
    with pytest.raises(ValueError):
        EngageParams(lost_keep=2.0, lost_hold=1.0)
