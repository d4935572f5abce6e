"""Inner loop and hold controllers in closed loop with the PyBullet body (sim.physics).

100 Hz control (rates.inner_hz) with the torques held over 4 physics steps of 1/400 s, no wind.
Measured with the paper's inner gains (law (49), k(0) = 0) on this setup:

* 0.05 rad steps, 2 % settling: roll 1.87 s / pitch 1.86 s / yaw 2.74 s with the
  (acceleration-limited) command filter, torque at the 0.025 N m limit for a moment; 2.00 / 2.01 /
  2.81 s without it (peaks 0.0032 / 0.0038 / 0.0018 N m); no overshoot, nothing the wrong way;
  identical from a 90 deg heading.
* hold_position from 1.16 m away: inside 5 cm after 4.57 s, tilt <= 0.074 rad.
* land: descends at 0.70 m/s (ap.land_speed) and touches down below the crash speed.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot import modes
from autopilot.attitude_control import AttitudeTarget, attitude_control, initial_controller_state
from autopilot.position_hold import hold_position, land, level_hold_altitude
from flightcore.config import InitialState, Scenario
from flightcore.frames import quat_from_euler, wrap_angle
from sim import physics

pytestmark = pytest.mark.integration

SC = Scenario()
VEH = SC.vehicle
AP = SC.autopilot
DT_INNER = 1.0 / SC.rates.inner_hz
SUB = SC.rates.physics_hz // SC.rates.inner_hz
HOVER = VEH.mass * VEH.gravity


def fly(initial: InitialState, target_fn, duration: float, inner=SC.inner, omega0=None, stop=None):
    """Closed loop; returns [(state, output)] per inner step (output None after the last)."""
    sim = physics.RigidBodySim(VEH, initial, 1.0 / SC.rates.physics_hz)
    try:
        if omega0 is not None:
            st = sim.state()
            sim.set_state(st.pos, st.vel, st.q_NB, omega0)
        ctrl = initial_controller_state(inner, sim.state())
        hist = []
        for _ in range(int(round(duration / DT_INNER))):
            st = sim.state()
            out, ctrl = attitude_control(st, target_fn(st), ctrl, inner, VEH, DT_INNER)
            hist.append((st, out))
            for _ in range(SUB):
                sim.step(out.thrust, out.torque_B, (0.0, 0.0, 0.0))
            if stop is not None and stop(sim):
                break
        hist.append((sim.state(), None))
        return hist, sim.ground_contact()
    finally:
        sim.close()


def settling_time(hist, axis: int, goal: float, band: float) -> float:
    last = 0.0
    for st, _ in hist:
        if abs(wrap_angle(st.euler[axis] - goal)) > band:
            last = st.t
    return last


@pytest.mark.parametrize("yaw0", [0.0, math.pi / 2], ids=["north", "yaw90"])
@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
@pytest.mark.parametrize("command_filter", [True, False], ids=["filtered", "raw"])
def test_attitude_step_converges_with_right_sign_within_torque_limit(yaw0, axis, command_filter) -> None:
    step = 0.05
    inner = dataclasses.replace(SC.inner, command_filter=command_filter)
    goal = [0.0, 0.0, yaw0]
    goal[axis] += step
    thrust = HOVER / (math.cos(goal[0]) * math.cos(goal[1]))
    hist, _ = fly(InitialState(position=(0.0, 0.0, -4.0), attitude=(0.0, 0.0, yaw0)),
                  lambda st: AttitudeTarget(goal[0], goal[1], goal[2], thrust), 6.0, inner)
    outs = [o for _, o in hist if o is not None]
    assert max(abs(t) for o in outs for t in o.torque_B) <= VEH.torque_max + 1e-15
    # measured 1.87 / 1.86 / 2.74 s filtered, 2.00 / 2.01 / 2.81 s raw
    assert settling_time(hist, axis, goal[axis], 0.02 * step) < (2.1, 2.1, 3.0)[axis]
    if not command_filter:
        assert max(abs(o.torque_B[axis]) for o in outs) < 0.005
    final = hist[-1][0]
    assert abs(wrap_angle(final.euler[axis] - goal[axis])) < 1e-4
    # Right sign all the way: the angle never moves the wrong way (the unlimited linear filter's
    # feed-forward made it roll 0.018 rad backwards first), no overshoot, other axes stay put.
    rel = [wrap_angle(st.euler[axis] - (yaw0 if axis == 2 else 0.0)) for st, _ in hist]
    assert min(rel) > -1e-6 and max(rel) < step * 1.001
    others = [i for i in range(3) if i != axis]
    assert max(abs(wrap_angle(st.euler[i] - goal[i])) for st, _ in hist for i in others) < 1e-6
    # The whole chain's sign: roll right accelerates along body +y, nose up along body -x.
    c, s = math.cos(yaw0), math.sin(yaw0)
    v_body_x = c * final.vel[0] + s * final.vel[1]
    v_body_y = -s * final.vel[0] + c * final.vel[1]
    if axis == 0:
        assert v_body_y > 0.1
    elif axis == 1:
        assert v_body_x < -0.1


def test_peak_torque_of_a_raw_roll_step_matches_reference_section_4() -> None:
    # docs/notation.md §Vehicle limits: a decoupled 0.05 rad roll step needs ~0.008 N m (0.0077 N m under law (A)).
    inner = dataclasses.replace(SC.inner, command_filter=False, adaptive_law="printed")
    hist, _ = fly(InitialState(position=(0.0, 0.0, -4.0)), lambda st: AttitudeTarget(0.05, 0.0, 0.0, HOVER),
                  3.0, inner)
    peak = max(abs(o.torque_B[0]) for _, o in hist if o is not None)
    assert peak == pytest.approx(0.0077, abs=0.0005)


@pytest.mark.parametrize("yaw0", [0.0, math.pi / 2, -3.0])
def test_hover_setpoint_holds_altitude(yaw0) -> None:
    hist, _ = fly(InitialState(position=(0.3, -0.2, -4.0), attitude=(0.0, 0.0, yaw0)),
                  lambda st: AttitudeTarget(0.0, 0.0, yaw0, HOVER), 10.0)
    assert max(abs(st.pos[2] + 4.0) for st, _ in hist) < 1e-4
    assert max(math.dist(st.pos[:2], (0.3, -0.2)) for st, _ in hist) < 1e-4
    assert max(max(abs(t) for t in o.torque_B) for _, o in hist if o is not None) < 1e-9


@pytest.mark.parametrize("yaw0", [0.0, math.pi / 2])
def test_hover_setpoint_recovers_from_a_rate_kick(yaw0) -> None:
    # Body rates (0.1, -0.1, 0.05) rad/s at t = 0: the attitude comes back; the pure attitude
    # setpoint (thrust m g, no altitude feedback) loses only the cos(tilt) of the transient.
    hist, _ = fly(InitialState(position=(0.3, -0.2, -4.0), attitude=(0.0, 0.0, yaw0)),
                  lambda st: AttitudeTarget(0.0, 0.0, yaw0, HOVER), 8.0, omega0=(0.1, -0.1, 0.05))
    final = hist[-1][0]
    assert abs(final.euler[0]) < 1e-3 and abs(final.euler[1]) < 1e-3
    assert abs(wrap_angle(final.euler[2] - yaw0)) < 1e-3
    assert max(abs(w) for w in final.omega_B) < 1e-3
    assert max(abs(st.pos[2] + 4.0) for st, _ in hist) < 0.1


@pytest.mark.parametrize("yaw0", [0.0, math.pi / 2])
def test_hold_position_brings_a_displaced_vehicle_back(yaw0) -> None:
    hold = (0.0, 0.0, -4.0)
    hist, _ = fly(InitialState(position=(1.0, -0.5, -3.7), attitude=(0.0, 0.0, yaw0)),
                  lambda st: hold_position(st, hold, yaw0, AP, VEH), 12.0)
    final = hist[-1][0]
    assert math.dist(final.pos, hold) < 0.01
    inside = [st.t for st, _ in hist if math.dist(st.pos, hold) > 0.05]
    assert inside[-1] < 6.0  # measured 4.57 s
    assert max(max(abs(st.euler[0]), abs(st.euler[1])) for st, _ in hist) <= AP.hold_tilt_max
    assert abs(wrap_angle(final.euler[2] - yaw0)) < 1e-3


def test_level_hold_altitude_levels_and_returns_to_the_altitude() -> None:
    hist, _ = fly(InitialState(position=(0.0, 0.0, -3.5), attitude=(0.1, -0.08, 0.3)),
                  lambda st: level_hold_altitude(st, -4.0, 0.3, AP, VEH), 12.0)
    final = hist[-1][0]
    assert final.pos[2] == pytest.approx(-4.0, abs=0.01)
    assert abs(final.euler[0]) < 1e-3 and abs(final.euler[1]) < 1e-3
    assert final.euler[2] == pytest.approx(0.3, abs=1e-3)


def test_land_descends_at_land_speed_touches_down_and_disarms() -> None:
    pers = modes.personality("px4")
    mode_state, result, _ = modes.request_mode(modes.initial_mode_state(pers, armed=True), "LAND", 0.0, AP, pers)
    assert result == modes.ACCEPTED
    hist, contact = fly(InitialState(position=(0.0, 0.0, -3.0), attitude=(0.0, 0.0, 0.3)),
                        lambda st: land(st, (0.0, 0.0), 0.3, AP, VEH), 10.0,
                        stop=lambda sim: sim.ground_contact() is not None)
    mid = [st.vel[2] for st, _ in hist if 3.0 < st.t < 3.5]
    assert mid and all(v == pytest.approx(AP.land_speed, abs=0.02) for v in mid)
    assert contact is not None and contact.normal_speed < VEH.crash_speed
    assert math.hypot(hist[-1][0].pos[0], hist[-1][0].pos[1]) < 0.01
    mode_state, events = modes.tick(mode_state, hist[-1][0].t, AP, pers, landed=True)
    assert not mode_state.armed and events[0].kind == "disarmed"


def test_quaternion_of_the_state_is_consistent_with_its_euler_angles() -> None:
    # Guards the controller's use of state.euler: the plant's Euler angles describe its quaternion.
    hist, _ = fly(InitialState(position=(0.0, 0.0, -4.0), attitude=(0.02, -0.03, 1.0)),
                  lambda st: AttitudeTarget(0.0, 0.0, 1.0, HOVER), 0.5)
    for st, _ in hist[::10]:
        q = quat_from_euler(*st.euler)
        assert abs(sum(a * b for a, b in zip(q, st.q_NB))) == pytest.approx(1.0, abs=1e-9)


def _fly_with_drag(force_ned, ki, duration):
    """HOLD under a constant drag force, with the core's integral stepping as in AutopilotCore."""
    from autopilot.position_hold import hold_integral_step

    ap = dataclasses.replace(AP, hold_ki=ki)
    hold = (0.0, 0.0, -4.0)
    sim = physics.RigidBodySim(VEH, InitialState(position=hold), 1.0 / SC.rates.physics_hz)
    try:
        ctrl = initial_controller_state(SC.inner, sim.state())
        bias = (0.0, 0.0, 0.0)
        for _ in range(int(round(duration / DT_INNER))):
            st = sim.state()
            out, ctrl = attitude_control(st, hold_position(st, hold, 0.0, ap, VEH, bias), ctrl, SC.inner,
                                         VEH, DT_INNER)
            bias = hold_integral_step(bias, st, hold, ap, DT_INNER)
            for _ in range(SUB):
                sim.step(out.thrust, out.torque_B, force_ned)
        return sim.state(), bias
    finally:
        sim.close()


def test_hold_integral_cancels_a_steady_drag() -> None:
    # GIVEN a steady 0.6 N drag north and 0.3 N down (the paper's mean wind gives 0.45 / 0.24 N),
    # WHEN HOLD runs 40 s, THEN the P-P cascade alone sits F / (m kp kv) = 0.6 / 3 = 0.20 m off
    # north, and with the integral the offset goes to ~0 with the bias equal to F / m.
    force = (0.6, 0.0, 0.3)
    pd, _ = _fly_with_drag(force, 0.0, 40.0)
    assert pd.pos[0] == pytest.approx(0.6 / (VEH.mass * AP.hold_kp * AP.hold_kv), rel=0.05)
    pi, bias = _fly_with_drag(force, AP.hold_ki, 40.0)
    assert abs(pi.pos[0]) < 0.01 and abs(pi.pos[2] + 4.0) < 0.01
    assert bias[0] == pytest.approx(-0.6 / VEH.mass, rel=0.02)
    assert bias[2] == pytest.approx(-0.3 / VEH.mass, rel=0.02)
