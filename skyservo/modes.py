"""Flight-mode names from HEARTBEAT fields, for PX4 and ArduPilot logs.

PX4: ``custom_mode = main << 16 | sub << 24`` (px4_custom_mode.h); pymavlink's
``interpret_px4_mode`` decodes it from custom_mode alone. ArduPilot: ``custom_mode`` is the
mode number of the vehicle type (pymavlink's ``mode_mapping_bynumber``). Other autopilots get
``Mode(n)``. Pure functions of the HEARTBEAT fields.
"""

from __future__ import annotations

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
PX4_OFFBOARD_MAIN = 6
ARDUPILOT_OFFBOARD_MODES = ("GUIDED", "GUIDED_NOGPS")
# PX4 AUTO sub-modes pymavlink leaves as UNKNOWN, and QGC's display names.
_PX4_AUTO_EXTRA = {1: "READY", 8: "PRECLAND", 10: "VTOL_TAKEOFF"}


def autopilot_name(autopilot: int) -> str:
    """MAV_AUTOPILOT enum name without prefix, e.g. 12 -> 'PX4', 3 -> 'ARDUPILOTMEGA'."""
    entry = mavlink.enums["MAV_AUTOPILOT"].get(autopilot)
    return entry.name.removeprefix("MAV_AUTOPILOT_") if entry else f"AUTOPILOT({autopilot})"


def vehicle_type_name(mav_type: int) -> str:
    """MAV_TYPE enum name without prefix, e.g. 2 -> 'QUADROTOR'."""
    entry = mavlink.enums["MAV_TYPE"].get(mav_type)
    return entry.name.removeprefix("MAV_TYPE_") if entry else f"TYPE({mav_type})"


# MAV_TYPEs that are components, not vehicles (their heartbeats carry no flight mode).
_NOT_VEHICLES = frozenset(
    getattr(mavlink, f"MAV_TYPE_{n}") for n in (
        "GCS", "ONBOARD_CONTROLLER", "ANTENNA_TRACKER", "GIMBAL", "ADSB", "CAMERA", "CHARGING_STATION",
        "FLARM", "SERVO", "ODID", "BATTERY", "PARACHUTE", "LOG", "OSD", "IMU", "GPS", "WINCH", "ILLUMINATOR",
        "GRIPPER") if hasattr(mavlink, f"MAV_TYPE_{n}"))


def is_autopilot_heartbeat(autopilot: int, mav_type: int) -> bool:
    """True for a flight controller's heartbeat (not a GCS, companion, gimbal or other peripheral)."""
    return autopilot != mavlink.MAV_AUTOPILOT_INVALID and mav_type not in _NOT_VEHICLES


def mode_name(autopilot: int, mav_type: int, base_mode: int, custom_mode: int) -> str:
    """Human mode name as PX4 / ArduPilot ground stations show it (pymavlink's spelling)."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        name = mavutil.interpret_px4_mode(base_mode, custom_mode)
        if name == "UNKNOWN" and (custom_mode >> 16) & 0xFF == 4:
            name = _PX4_AUTO_EXTRA.get((custom_mode >> 24) & 0xFF, name)
        return name
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return f"Mode(0x{base_mode:02x})"
        table = mavutil.mode_mapping_bynumber(mav_type) or {}
        return table.get(custom_mode, f"Mode({custom_mode})")
    return f"Mode({custom_mode})"


def is_offboard(autopilot: int, mav_type: int, base_mode: int, custom_mode: int) -> bool:
    """External (companion) control: PX4 OFFBOARD, ArduPilot GUIDED / GUIDED_NOGPS."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return (custom_mode >> 16) & 0xFF == PX4_OFFBOARD_MAIN
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return mode_name(autopilot, mav_type, base_mode, custom_mode) in ARDUPILOT_OFFBOARD_MODES
    return False


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & ARMED_FLAG)
