"""Engage state machine: driven by frame time only, so every transition time is exact."""

from __future__ import annotations

import math

import pytest

from dataclasses import replace

from companion.engage import (EngageInputs, EngageParams, Phase, Request, SetpointKind, VehicleMode, VehicleView, link_view,
                              engage_step, initial_state)
from flightcore.wire import COMPANION_STATES

DT = 0.02  # 50 Hz frames
P = EngageParams(engage_after=0.5, lost_keep=0.3, lost_hold=3.0, retry_after=1.0, confirm_timeout=2.0)

HOLD = VehicleView(connected=True, mode=VehicleMode.HOLD, mode_name="AUTO.LOITER", armed=True)
OFFB = VehicleView(connected=True, mode=VehicleMode.OFFBOARD, mode_name="OFFBOARD", armed=True)
POSCTL = VehicleView(connected=True, mode=VehicleMode.OTHER, mode_name="POSCTL", armed=True)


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
        out.append((t, state.phase.value, dec))
        k += 1
    return out, state


def requests(trace):
    return [(t, d.request.value) for t, _, d in trace if d.request]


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
        if dec.request is Request.OFFBOARD:
            requested_at.append(t)
        trace.append((t, state.phase.value, dec))
    # streaming starts at the first frame; offboard requested at exactly t = engage_after
    assert trace[0][1] == "streaming"
    assert requests(trace) == [(0.5, "offboard")]
    # hover setpoints while streaming (24 frames t < 0.5), controller output from the request on
    assert all(d.setpoint.value == "hover" for t, _, d in trace if t < 0.5)
    assert [d.setpoint.value for t, _, d in trace if t >= 0.5] == ["track"] * 36
    assert trace[25][2].reset_controller and sum(d.reset_controller for _, _, d in trace) == 1
    assert first_time(trace, "tracking") == pytest.approx(0.52)


def test_unconfirmed_request_is_repeated_after_confirm_timeout_and_refusal_restreams():
    trace, _ = run(lambda k, t: (True, HOLD), n=200)  # the vehicle never switches
    assert requests(trace) == [(0.5, "offboard"), (2.5, "offboard")]

    def refusing(k, t):
        view = HOLD
        if math.isclose(t, 0.52):
            view = VehicleView(True, VehicleMode.HOLD, "AUTO.LOITER", True, offboard_ack=1)  # TEMPORARILY_REJECTED
        return True, view

    trace, _ = run(refusing, n=80)
    # refused at 0.52 -> streaming again for engage_after -> second request at 1.02
    assert requests(trace) == [(0.5, "offboard"), (1.02, "offboard")]
    assert any("refused" in text for _, _, d in trace for _, text in d.messages)


def _engage(params=P, n=40):
    """The companion's own engagement: hold, stream, request offboard at 0.5 s, the vehicle obeys."""
    state = initial_state()
    asked = False
    for k in range(n):
        state, dec = engage_step(state, EngageInputs(round(k * DT, 10), True, OFFB if asked else HOLD), params)
        asked = asked or dec.request is Request.OFFBOARD
    return state


def _tracking_state():
    state = _engage(n=30)   # requested at 0.5 s, tracking from 0.52 s
    assert state.phase is Phase.TRACKING and state.engaged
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
        out.append((t, state.phase.value, dec))
        k += 1
    keep = [t for t, _, d in out if d.setpoint.value == "keep"]
    assert keep[0] == pytest.approx(1.0) and keep[-1] == pytest.approx(1.28)  # lost_keep = 0.3 s
    assert first_time(out, "lost_hover") == pytest.approx(1.30)
    assert [t for t, _, d in out for _, text in d.messages if text == "target lost: level hover"] == [pytest.approx(1.30)]
    assert requests(out)[0] == (pytest.approx(4.0), "hold")  # lost_hold = 3 s after the loss
    assert all(d.setpoint.value == "hover" for t, _, d in out if 1.3 <= t < 5.0)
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
    assert [d.setpoint.value for d in decs] == ["keep", "keep", "track"]
    assert state.phase.value == "tracking" and not decs[-1].reset_controller


def test_pilot_takeover_stops_commanding_for_good_and_never_requests():
    state = _tracking_state()
    trace = []
    for k in range(300):
        t = round(1.0 + k * DT, 10)
        view = POSCTL if k < 150 else HOLD   # pilot flies, then parks it in hold
        vis = k % 40 > 5                     # markers come and go
        state, dec = engage_step(state, EngageInputs(t, vis, view), P)
        trace.append((t, state.phase.value, dec))
    assert trace[0][1] == "pilot"
    assert {ph for _, ph, _ in trace} == {"pilot"}
    assert requests(trace) == []
    assert {d.setpoint.value for _, _, d in trace} == {"hover"}
    # the pilot selects offboard: not the companion's request, so it asks for hold and does not fly
    s2, dec = engage_step(state, EngageInputs(7.0, True, OFFB), P)
    assert s2.phase is Phase.PILOT and dec.request is Request.HOLD and dec.setpoint is SetpointKind.HOVER
    # ... unless --allow-external-offboard: then tracking resumes (fresh controller)
    s3, dec = engage_step(state, EngageInputs(7.0, True, OFFB), replace(P, allow_external_offboard=True))
    assert s3.phase is Phase.TRACKING and dec.setpoint is SetpointKind.TRACK and dec.reset_controller


def test_restart_with_vehicle_in_offboard_takes_over_only_when_allowed():
    trace, state = run(lambda k, t: (True, OFFB), params=replace(P, allow_external_offboard=True), n=40)
    assert requests(trace) == []
    assert first_time(trace, "tracking") == pytest.approx(0.5)
    # by default: a vehicle already in offboard is handed to hold at the first frame, never tracked
    trace, state = run(lambda k, t: (True, OFFB), n=200)
    # (4 s of frames; repeated every confirm_timeout = 2 s while the vehicle stays in offboard)
    assert requests(trace) == [(0.0, "hold"), (pytest.approx(2.0), "hold")]
    assert {ph for _, ph, _ in trace} == {"pilot"}
    assert {d.setpoint for _, _, d in trace} == {SetpointKind.HOVER}


def test_external_offboard_while_streaming_requests_hold_at_once_and_never_tracks():
    """A GCS switches to OFFBOARD 0.2 s into the stream (before the companion's own request at 0.5 s)."""
    def script(k, t):
        return True, (OFFB if k >= 10 else HOLD)
    trace, state = run(script, n=100)
    assert trace[9][1] == "streaming" and trace[10][1] == "pilot"
    assert requests(trace)[0] == (pytest.approx(0.2), "hold")      # at the first frame that shows it
    assert all(r == "hold" for _, r in requests(trace))             # never offboard
    assert {d.setpoint for _, _, d in trace} == {SetpointKind.HOVER}
    assert sum("without the companion's request" in text for _, _, d in trace for _, text in d.messages) == 1
    # the vehicle obeys (hold), the GCS switches to OFFBOARD again: refused again, with a new message
    for k, view in enumerate([HOLD] * 5 + [OFFB]):
        state, dec = engage_step(state, EngageInputs(3.0 + k * DT, True, view), P)
    assert state.phase is Phase.PILOT and dec.request is Request.HOLD and dec.messages


def test_external_offboard_in_a_dry_run_is_never_flown_nor_answered():
    trace, state = run(lambda k, t: (True, OFFB if k >= 10 else HOLD), params=replace(P, dry_run=True), n=100)
    assert requests(trace) == [] and not any(d.transmit for _, _, d in trace)


def test_does_not_engage_while_a_pilot_flies_another_mode():
    trace, state = run(lambda k, t: (True, POSCTL), n=200)
    assert requests(trace) == [] and state.phase.value == "waiting"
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
    assert state.phase.value == "dry_run" and first_time(trace, "dry_run") == pytest.approx(0.5)
    sps = [d.setpoint.value for t, _, d in trace]
    assert sps[100:115] == ["keep"] * 15 and sps[115] == "hover"
    assert trace[151][2].reset_controller
    # nothing of a dry run is transmitted, in any phase, whatever the vehicle does
    assert not any(d.transmit for _, _, d in trace)
    trace, _ = run(lambda k, t: (k % 7 != 0, OFFB if k % 50 > 25 else POSCTL), params=EngageParams(dry_run=True),
                   n=200)
    assert requests(trace) == [] and not any(d.transmit for _, _, d in trace)
    # a live run transmits every frame's setpoint (lockstep)
    trace, _ = run(lambda k, t: (True, HOLD), n=50)
    assert all(d.transmit for _, _, d in trace)


LOST = VehicleView(connected=False)


def _outage(state, t0, n_lost, back, params=P):
    """n_lost frames without a link from t0, then one frame with the vehicle view ``back``."""
    t = t0
    for k in range(n_lost):
        t = round(t0 + k * DT, 10)
        state, dec = engage_step(state, EngageInputs(t, True, LOST), params)
        assert dec.request is None
    return engage_step(state, EngageInputs(round(t + DT, 10), True, back), params)


def test_link_outage_then_offboard_loss_failsafe_reengages_with_a_statustext():
    state = _tracking_state()
    state, dec = _outage(state, 1.0, 200, HOLD)   # 1.0..4.98 s without heartbeat; back at 5.0 s in hold
    assert state.phase is Phase.STREAMING and state.reengages == 1 and not state.engaged
    assert [text for _, text in dec.messages] == ["link back, vehicle in AUTO.LOITER: re-engaging (1/3)"]
    # then the ordinary sequence: stream engage_after, request offboard, track
    t = 5.02
    reqs = []
    for k in range(40):
        view = OFFB if reqs else HOLD
        state, dec = engage_step(state, EngageInputs(round(t + k * DT, 10), True, view), P)
        if dec.request:
            reqs.append((round(t + k * DT, 10), dec.request))
    assert reqs == [(pytest.approx(5.5), Request.OFFBOARD)]   # streaming from 5.0 s + engage_after
    assert state.phase is Phase.TRACKING and state.engaged


def test_reengagement_is_bounded_by_reengage_max():
    params = replace(P, reengage_max=2)
    state = _engage(params)
    t = 1.0
    for n in (1, 2):
        state, dec = _outage(state, t, 10, HOLD, params)
        assert state.phase is Phase.STREAMING and state.reengages == n
        t += 0.22
        asked = False
        for k in range(60):
            state, d = engage_step(state, EngageInputs(round(t + k * DT, 10), True, OFFB if asked else HOLD), params)
            asked = asked or d.request is Request.OFFBOARD
        assert state.phase is Phase.TRACKING
        t += 1.2
    state, dec = _outage(state, t, 10, HOLD, params)
    assert state.phase is Phase.PILOT and dec.request is None
    assert "re-engage limit 2 reached" in dec.messages[0][1]
    with pytest.raises(ValueError):
        EngageParams(reengage_max=-1)


def test_short_outage_with_the_vehicle_still_in_offboard_keeps_tracking():
    state = _tracking_state()
    state, dec = _outage(state, 1.0, 20, OFFB)
    assert state.phase is Phase.TRACKING and dec.setpoint is SetpointKind.TRACK and state.reengages == 0
    assert not state.link_lost_engaged


def test_no_reengagement_after_a_mode_change_seen_on_a_healthy_link():
    state = _tracking_state()
    state, dec = engage_step(state, EngageInputs(1.0, True, HOLD), P)   # GCS selects hold, link up
    assert state.phase is Phase.PILOT
    state, dec = _outage(state, 1.02, 200, HOLD)                          # a later outage changes nothing
    assert state.phase is Phase.PILOT and dec.request is None and state.reengages == 0
    # nor after an outage when the vehicle comes back in a pilot mode (not the failsafe's hold)
    state = _tracking_state()
    state, dec = _outage(state, 1.0, 200, POSCTL)
    assert state.phase is Phase.PILOT and dec.request is None and state.reengages == 0
    # nor an outage while not engaged (streaming before the request)
    trace, state = run(lambda k, t: (True, HOLD), n=10)
    state, dec = _outage(state, 0.2, 200, HOLD)
    assert state.reengages == 0 and not any("re-engaging" in text for _, text in dec.messages)


def test_severity_and_result_values_are_pymavlinks():
    from flightcore import mavlink_env

    mavlink_env.configure()
    from pymavlink.dialects.v20 import ardupilotmega as m

    from companion.engage import MavResult, Severity

    for sev in Severity:
        assert getattr(m, f"MAV_SEVERITY_{sev.name}") == sev.value
    for res in MavResult:
        assert getattr(m, f"MAV_RESULT_{res.name}") == res.value


def test_disarmed_vehicle_is_armed_only_with_arm_flag():
    disarmed = VehicleView(True, VehicleMode.HOLD, "AUTO.LOITER", armed=False)
    trace, state = run(lambda k, t: (True, disarmed), n=200)
    assert requests(trace) == [] and state.phase.value == "streaming"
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
            reqs.append((t, dec.request.value))
            if dec.request is Request.ARM:
                armed_from.append(t)
    assert reqs == [(0.5, "arm"), (0.52, "offboard")]


def test_abort_requests_hold_once_when_commanding_and_stays_aborted():
    state = _tracking_state()
    state, dec = engage_step(state, EngageInputs(1.0, True, OFFB, "tilt limit exceeded"), P)
    assert state.phase.value == "aborted" and dec.request is Request.HOLD and dec.setpoint is SetpointKind.HOVER
    for k in range(1, 50):
        state, dec = engage_step(state, EngageInputs(1.0 + k * DT, True, OFFB, "tilt limit exceeded"), P)
        assert dec.request is None and state.phase.value == "aborted"
    # an abort before engaging (ArduPilot GUID_OPTIONS refusal) never requests anything
    trace, state = run(lambda k, t: (True, HOLD, "GUID_OPTIONS bit 3 off"), n=100)
    assert requests(trace) == [] and state.phase.value == "aborted"


def test_state_index_matches_wire_enum():
    for i, name in enumerate(COMPANION_STATES):
        assert initial_state().__class__(phase=Phase(name)).index == i == Phase(name).index
    with pytest.raises(ValueError):
        EngageParams(lost_keep=2.0, lost_hold=1.0)


def test_link_view_counts_stale_attitude_as_a_lost_link_on_frame_time():
    p = replace(P, link_timeout=0.5)
    assert link_view(OFFB, 10.0, None, p) is OFFB                     # nothing received yet: heartbeats decide
    assert link_view(OFFB, 10.0, 9.5, p) is OFFB                      # exactly the timeout: still fresh
    assert link_view(OFFB, 10.0, 9.48, p) == replace(OFFB, connected=False, mode=VehicleMode.UNKNOWN, mode_name="")
    assert link_view(LOST, 10.0, 9.99, p) is LOST                     # a lost heartbeat stays lost
    with pytest.raises(ValueError):
        EngageParams(link_timeout=math.nan)


def test_an_outage_shorter_than_the_heartbeat_timeout_still_reengages_after_the_failsafe():
    """A 2 s outage (PX4's offboard-loss failsafe fires after 1 s) while the client's heartbeat
    timeout (3 s of wall time) never runs out: heartbeats say "connected" throughout, only the
    ATTITUDE stream stops. Judged on heartbeats alone the hold after it reads as a pilot takeover
    (the old behaviour: Phase.PILOT); with the frame-time link view it is the failsafe, re-engaged."""
    state = _tracking_state()
    t0, last_att = 1.0, 1.0
    for k in range(100):                                              # 2 s of frames, no ATTITUDE
        t = round(t0 + k * DT, 10)
        view = link_view(OFFB if t < 2.0 else HOLD, t, last_att, P)  # failsafe hold from 2.0 s
        state, dec = engage_step(state, EngageInputs(t, True, view), P)
        assert dec.request is None
    t = round(t0 + 100 * DT, 10)                                      # the link is back, in hold
    state, dec = engage_step(state, EngageInputs(t, True, link_view(HOLD, t, t, P)), P)
    assert state.phase is Phase.STREAMING and state.reengages == 1
    assert [text for _, text in dec.messages] == ["link back, vehicle in AUTO.LOITER: re-engaging (1/3)"]
    # heartbeats alone: the same sequence ends with the pilot owning the vehicle
    old = _tracking_state()
    for k in range(101):
        t = round(t0 + k * DT, 10)
        old, _ = engage_step(old, EngageInputs(t, True, OFFB if t < 2.0 else HOLD), P)
    assert old.phase is Phase.PILOT
