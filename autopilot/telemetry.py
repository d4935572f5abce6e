"""The plant's telemetry streams: which messages, at what rates, with what fields (pure).

Streams are scheduled by simulation time on a fixed grid (no drift): :class:`StreamSchedule`
says which of them are due at t, honouring SET_MESSAGE_INTERVAL overrides; the rates come from
the current AutopilotParams (``*_hz``), so a PARAM_SET takes effect at once. HEARTBEAT and
SYS_STATUS also keep a 1 Hz wall-clock pace while the simulation waits (the endpoint's
keepalive). :func:`vehicle_message` builds one vehicle message (pymavlink class and constructor
fields) from a :class:`~autopilot.vehicle_interface.VehicleSnapshot`; :func:`truth_message` the
simulation-truth ones. Field layouts: docs/wire.md §3 and §6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.vehicle_interface import Counters, VehicleSnapshot
from flightcore import wire
from flightcore.mavlink.modes import Personality

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY)
# Health additionally carries GEOFENCE ("not breached"), as ArduPilot reports it without a fence;
# clients such as MAVProxy announce "fence breach" when that health bit is clear.
HEALTH = SENSORS | M.MAV_SYS_STATUS_GEOFENCE
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

# Streams scheduled by simulation time: message id -> default-rate key in AutopilotParams
# (or a fixed rate in Hz).
STREAM_RATE_KEYS: dict[int, str | float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    M.MAVLINK_MSG_ID_ATTITUDE: "attitude_hz",
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "attitude_hz",
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "position_hz",
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: "attitude_target_hz",
    M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: "truth_hz",
    M.MAVLINK_MSG_ID_WIND_COV: "truth_hz",
}
# Sent in this order at each tick (one datagram per link): the attitude first.
STREAM_ORDER = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
                M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, M.MAVLINK_MSG_ID_WIND_COV,
                M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS,
                M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_SYSTEM_TIME,
                M.MAVLINK_MSG_ID_HOME_POSITION)
#: The simulation-truth streams (component TRUTH_COMPID) and the vehicle's own, as STREAM_ORDER orders them.
TRUTH_STREAMS = (M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, M.MAVLINK_MSG_ID_WIND_COV)
VEHICLE_STREAMS = tuple(m for m in STREAM_ORDER if m not in TRUTH_STREAMS)
KEEPALIVE_STREAMS = (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS)
WALL_KEEPALIVE_S = 1.0
_EPS = 1e-9


@dataclass
class StreamSchedule:
    """When each stream is next due (sim time [s]) and the SET_MESSAGE_INTERVAL overrides
    (msg id -> interval [s], < 0 = off)."""

    next_due: dict[int, float] = field(default_factory=dict)
    interval_override: dict[int, float] = field(default_factory=dict)

    def interval(self, msg_id: int, rates: object) -> float:
        """Current interval [s] of a stream (inf = off)."""
        if msg_id in self.interval_override:
            v = self.interval_override[msg_id]
            return math.inf if v < 0 else v
        key = STREAM_RATE_KEYS[msg_id]
        hz = key if isinstance(key, float) else float(getattr(rates, key))
        return math.inf if hz <= 0 else 1.0 / hz

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: 0 = default rate, < 0 = off, else µs. False if not a stream."""
        if msg_id not in STREAM_RATE_KEYS:
            return False
        if interval_us == 0:
            self.interval_override.pop(msg_id, None)
        else:
            self.interval_override[msg_id] = -1.0 if interval_us < 0 else interval_us * 1e-6
        self.next_due.pop(msg_id, None)
        return True

    def due(self, t: float, streams: tuple[int, ...], rates: object) -> list[int]:
        """The streams of ``streams`` due at sim time t (in that order); advances their grid."""
        out = []
        for msg_id in streams:
            due = self.next_due.get(msg_id, -math.inf)
            if t + _EPS < due:
                continue
            interval = self.interval(msg_id, rates)
            if math.isinf(interval):
                self.next_due[msg_id] = t + 1.0  # re-check once per second of sim time
                continue
            # keep a fixed grid (no drift): next = due + k*interval > t
            self.next_due[msg_id] = t + interval if math.isinf(due) or due < t - interval else due + interval
            out.append(msg_id)
        return out


def _u16(v: int) -> int:
    return min(int(v), 65535)


def sys_status_fields(counters: Counters) -> tuple:
    """SYS_STATUS constructor fields with the receive counters (docs/wire.md §8)."""
    total = counters.rx_messages + counters.dropped
    drop_rate = int(round(10000 * counters.dropped / total)) if total else 0
    return (SENSORS, SENSORS, HEALTH, 0, 16800, -1, 100, drop_rate, _u16(counters.dropped), _u16(counters.rx_nonfinite),
            _u16(counters.setpoints_rejected), _u16(counters.rx_signing), _u16(counters.rx_unknown))


def vehicle_message(msg_id: int, snap: VehicleSnapshot, counters: Counters, wall_s: float,
                    personality: str) -> tuple[type, tuple] | None:
    """One vehicle message by id from the snapshot: (pymavlink class, constructor fields), or
    None if it is not one the plant sends. wall_s : Unix time [s] for SYSTEM_TIME."""
    s = snap.state
    time_boot_ms = int(round(s.t * 1000.0))
    if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
        return M.MAVLink_attitude_message, (time_boot_ms, *s.euler, *s.omega_B)
    if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
        return M.MAVLink_attitude_quaternion_message, (time_boot_ms, *s.q_NB, *s.omega_B, (0.0, 0.0, 0.0, 0.0))
    if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        return M.MAVLink_local_position_ned_message, (time_boot_ms, *s.pos, *s.vel)
    if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
        return M.MAVLink_attitude_target_message, (time_boot_ms, 0, tuple(snap.target_q_NB), *snap.target_rates,
                                                   snap.target_thrust_norm)
    if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
        return M.MAVLink_heartbeat_message, (M.MAV_TYPE_QUADROTOR, snap.autopilot, snap.base_mode,
                                             snap.custom_mode, snap.system_status, 3)
    if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
        return M.MAVLink_sys_status_message, sys_status_fields(counters)
    if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        return M.MAVLink_extended_sys_state_message, (M.MAV_VTOL_STATE_UNDEFINED, snap.landed_state)
    if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
        return M.MAVLink_system_time_message, (int(wall_s * 1e6), time_boot_ms)
    if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
        h = snap.home
        return M.MAVLink_home_position_message, (0, 0, 0, h[0], h[1], h[2], (1.0, 0.0, 0.0, 0.0),
                                                 0.0, 0.0, 0.0, int(s.t * 1e6))
    if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        ver = (1 << 24 | 15 << 16 | 0 << 8 | 255) if personality == Personality.PX4 else (4 << 24 | 5 << 16 | 0 << 8 | 255)
        return M.MAVLink_autopilot_version_message, (CAPABILITIES, ver, 0, 0, 0, (0,) * 8, (0,) * 8,
                                                     (0,) * 8, 0, 0, 1, (0,) * 18)
    return None


_TRUTH_NAME = wire.TRUTH.name.encode()


def truth_message(msg_id: int, t: float, values: dict, wind_total: tuple, z: float) -> tuple[type, tuple]:
    """DEBUG_FLOAT_ARRAY (SIMTRUTH layout, docs/wire.md §6.1) or WIND_COV at sim time t [s];
    values : truth by TRUTH field name; wind_total : NED [m/s]; z : NED down position [m]."""
    t_us = int(round(t * 1e6))
    if msg_id == M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY:
        return M.MAVLink_debug_float_array_message, (t_us, _TRUTH_NAME, wire.TRUTH.array_id, wire.TRUTH.pack(values))
    return M.MAVLink_wind_cov_message, (t_us, *wind_total, 0.0, 0.0, -z, 0.0, 0.0)
