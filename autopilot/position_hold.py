"""Simple documented controllers the emulator flies when the companion is not in charge.

Used in PX4 HOLD (AUTO_LOITER) and LAND, ArduPilot LOITER/BRAKE and LAND, and ArduPilot's
GUID_TIMEOUT "level and hold altitude". The emulator knows the true state, so these are plain
cascaded P loops (not the paper's controller):

    v_cmd = kp (p_hold - p)               [m/s]     kp = ap.hold_kp [1/s]
    a_d   = kv (v_cmd - v)                [m/s^2]   kv = ap.hold_kv [1/s]

i.e. a PD on position with stiffness kp kv and damping kv (paper defaults kp = 1, kv = 1.5:
omega_n = 1.22 rad/s, zeta = 0.61). The desired NED acceleration is mapped to an attitude and
thrust by inverting m d_ddot = -T R e3 + m g e3 (docs/notation.md §Rigid body and drag), the same force mapping as the
outer loop's (29)-(32):

    f = m (g e3 - a_d)       (thrust vector T R e3, NED)
    f_v = R_z(yaw)^T f = T [cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)]
    T = |f|,  roll = asin(-f_v,y / T),  pitch = atan2(f_v,x, f_v,z).

Tilt limit: the horizontal part of f is scaled down so the tilt stays <= ap.hold_tilt_max while
the vertical part (altitude) has priority. Every function returns an
:class:`~autopilot.attitude_control.AttitudeTarget` (rad, N).
"""

from __future__ import annotations

import math

from autopilot.attitude_control import AttitudeTarget
from flightcore.config import AutopilotParams, VehicleParams
from flightcore.state import VehicleState

_MIN_VERTICAL_FRACTION = 0.1  # f_z kept >= 0.1 m g: never command a free fall or inversion


def attitude_from_acceleration(a_ned: tuple[float, float, float], yaw: float,
                               ap: AutopilotParams, vehicle: VehicleParams) -> AttitudeTarget:
    """Attitude + thrust producing the desired NED acceleration a_ned [m/s^2] at heading yaw [rad].

    The inverse of the outer loop's force mapping (29)-(32), tilt-limited to ap.hold_tilt_max and
    thrust-limited to [0, vehicle.thrust_max].
    """
    m, g = vehicle.mass, vehicle.gravity
    fx, fy, fz = -m * a_ned[0], -m * a_ned[1], m * (g - a_ned[2])
    fz = max(fz, _MIN_VERTICAL_FRACTION * m * g)
    h = math.hypot(fx, fy)
    h_max = fz * math.tan(ap.hold_tilt_max)
    if h > h_max:
        fx, fy = fx * h_max / h, fy * h_max / h
    c, s = math.cos(yaw), math.sin(yaw)
    fvx, fvy = c * fx + s * fy, -s * fx + c * fy  # R_z(yaw)^T f
    thrust = math.sqrt(fx * fx + fy * fy + fz * fz)
    roll = math.asin(max(-1.0, min(1.0, -fvy / thrust)))
    pitch = math.atan2(fvx, fz)
    return AttitudeTarget(roll=roll, pitch=pitch, yaw=yaw, thrust=min(thrust, vehicle.thrust_max))


def _hold_accel(p: float, v: float, p_hold: float, ap: AutopilotParams) -> float:
    return ap.hold_kv * (ap.hold_kp * (p_hold - p) - v)


def hold_position(state: VehicleState, hold_point: tuple[float, float, float], hold_yaw: float,
                  ap: AutopilotParams, vehicle: VehicleParams,
                  accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> AttitudeTarget:
    """Hold a NED point [m] and heading [rad] (PX4 HOLD, ArduPilot LOITER/BRAKE).

    accel_bias : the integral term [m/s^2, NED] from :func:`hold_integral_step` (zero: P-P only).
    """
    a = tuple(_hold_accel(state.pos[i], state.vel[i], hold_point[i], ap) + accel_bias[i] for i in range(3))
    return attitude_from_acceleration(a, hold_yaw, ap, vehicle)  # type: ignore[arg-type]


def hold_integral_step(bias: tuple[float, float, float], state: VehicleState,
                       hold_point: tuple[float, float, float], ap: AutopilotParams,
                       dt: float) -> tuple[float, float, float]:
    """Advance the hold's integral of the velocity error [m/s^2 NED] by dt [s].

    bias_dot = hold_ki (v_cmd - v) with v_cmd = hold_kp (p_hold - p): the velocity loop becomes
    PI, so a steady drag is cancelled instead of leaving F / (m kp kv) of offset. Each axis is
    clamped at +-hold_bias_max (anti-windup).
    """
    lim = ap.hold_bias_max
    out = []
    for i in range(3):
        v_err = ap.hold_kp * (hold_point[i] - state.pos[i]) - state.vel[i]
        out.append(min(max(bias[i] + dt * ap.hold_ki * v_err, -lim), lim))
    return (out[0], out[1], out[2])


def level_hold_altitude(state: VehicleState, hold_altitude_ned_z: float, hold_yaw: float,
                        ap: AutopilotParams, vehicle: VehicleParams) -> AttitudeTarget:
    """Roll = pitch = 0, heading hold_yaw [rad], altitude held at NED z [m] (ArduPilot GUID_TIMEOUT).

    T = m (g - a_z) / (cos(roll) cos(pitch)) with the same vertical P-P cascade as the hold;
    horizontal drift is not corrected, as on ArduCopter without position.
    """
    a_z = _hold_accel(state.pos[2], state.vel[2], hold_altitude_ned_z, ap)
    roll, pitch, _ = state.euler
    tilt_cos = max(math.cos(roll) * math.cos(pitch), 0.2)
    thrust = vehicle.mass * (vehicle.gravity - a_z) / tilt_cos
    return AttitudeTarget(roll=0.0, pitch=0.0, yaw=hold_yaw,
                          thrust=min(max(thrust, 0.0), vehicle.thrust_max))


def land(state: VehicleState, hold_xy: tuple[float, float], hold_yaw: float,
         ap: AutopilotParams, vehicle: VehicleParams) -> AttitudeTarget:
    """Descend at ap.land_speed [m/s] over the NED point hold_xy [m] at heading hold_yaw [rad]."""
    ax = _hold_accel(state.pos[0], state.vel[0], hold_xy[0], ap)
    ay = _hold_accel(state.pos[1], state.vel[1], hold_xy[1], ap)
    az = ap.hold_kv * (ap.land_speed - state.vel[2])  # NED: descending is +v_z
    return attitude_from_acceleration((ax, ay, az), hold_yaw, ap, vehicle)
