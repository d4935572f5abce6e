"""Mode tables a MAVLink *client* decodes HEARTBEATs with and builds DO_SET_MODE from.

PX4: ``custom_mode = main << 16 | sub << 24`` (px4_custom_mode.h; pymavlink's
``PX4_CUSTOM_MAIN_MODE_*`` / ``PX4_CUSTOM_SUB_MODE_AUTO_*``); offboard is main OFFBOARD, hold is
AUTO.LOITER ("Hold"). ArduPilot copter: ``custom_mode`` is the mode number (the dialect's
``COPTER_MODE_*``); offboard is GUIDED_NOGPS (attitude + thrust only), hold is LOITER, and
ALT_HOLD, GUIDED, LOITER, POSHOLD and BRAKE hold by themselves. HEARTBEAT ``autopilot`` gives
the personality (:func:`personality_of`). Display names: :func:`mode_name` (pymavlink's spelling,
as ground stations show it) and the short names of :func:`classify_mode`.

The emulator's own state machine (autopilot/modes.py) keeps an independent encoding;
tests/unit/flightcore/test_mavlink_modes.py checks the two agree. Pure functions only.
"""

from __future__ import annotations

import enum

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M


class Personality(str, enum.Enum):
    """Which autopilot a HEARTBEAT speaks for (compares equal to its lower-case string)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    def __str__(self) -> str:
        return self.value


class ModeKind(str, enum.Enum):
    """What a mode means to the companion (compares equal to its string)."""

    OFFBOARD = "offboard"
    HOLD = "hold"
    OTHER = "other"

    def __str__(self) -> str:
        return self.value


ARMED_FLAG = M.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM_MODE_FLAG = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

PX4_MAIN_NAMES = {
    mavutil.PX4_CUSTOM_MAIN_MODE_MANUAL: "MANUAL", mavutil.PX4_CUSTOM_MAIN_MODE_ALTCTL: "ALTCTL",
    mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL: "POSCTL", mavutil.PX4_CUSTOM_MAIN_MODE_AUTO: "AUTO",
    mavutil.PX4_CUSTOM_MAIN_MODE_ACRO: "ACRO", mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD: "OFFBOARD",
    mavutil.PX4_CUSTOM_MAIN_MODE_STABILIZED: "STABILIZED", mavutil.PX4_CUSTOM_MAIN_MODE_RATTITUDE: "RATTITUDE",
}
PX4_AUTO_SUB_NAMES = {
    mavutil.PX4_CUSTOM_SUB_MODE_AUTO_READY: "READY", mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF: "TAKEOFF",
    mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER: "LOITER", mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION: "MISSION",
    mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL: "RTL", mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND: "LAND",
}
PX4_OFFBOARD = (mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0)
PX4_HOLD = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER)
# PX4 AUTO sub-modes pymavlink's interpret_px4_mode leaves as UNKNOWN, with QGC's display names.
_PX4_AUTO_EXTRA = {mavutil.PX4_CUSTOM_SUB_MODE_AUTO_READY: "READY", 8: "PRECLAND", 10: "VTOL_TAKEOFF"}

AP_OFFBOARD = M.COPTER_MODE_GUIDED_NOGPS
AP_HOLD = M.COPTER_MODE_LOITER
AP_HOLD_MODES = frozenset({M.COPTER_MODE_ALT_HOLD, M.COPTER_MODE_GUIDED, M.COPTER_MODE_LOITER,
                           M.COPTER_MODE_POSHOLD, M.COPTER_MODE_BRAKE})
AP_OFFBOARD_NAMES = ("GUIDED", "GUIDED_NOGPS")
#: ArduPilot copter mode number -> name, from the dialect's COPTER_MODE enum.
AP_MODE_NAMES = {v: k.removeprefix("COPTER_MODE_") for k, v in vars(M).items()
                 if k.startswith("COPTER_MODE_") and k != "COPTER_MODE_ENUM_END" and isinstance(v, int)}

_PERSONALITY_OF_AUTOPILOT = {M.MAV_AUTOPILOT_PX4: Personality.PX4,
                             M.MAV_AUTOPILOT_ARDUPILOTMEGA: Personality.ARDUPILOT}
AUTOPILOT_OF_PERSONALITY = {v: k for k, v in _PERSONALITY_OF_AUTOPILOT.items()}


def personality_of(autopilot: int) -> Personality | None:
    """HEARTBEAT.autopilot -> PX4 / ARDUPILOT, or None for any other autopilot."""
    return _PERSONALITY_OF_AUTOPILOT.get(int(autopilot))


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode of (main, sub)."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    cm = int(custom_mode)
    return (cm >> 16) & 0xFF, (cm >> 24) & 0xFF


def custom_mode_from_command(personality: str, param2: float, param3: float) -> int:
    """DO_SET_MODE (param2, param3) -> HEARTBEAT custom_mode (PX4: main, sub; ArduPilot: mode number)."""
    if personality == Personality.PX4:
        return px4_custom_mode(int(param2), int(param3))
    return int(param2)


def classify_mode(personality: str, custom_mode: int) -> tuple[ModeKind, str]:
    """HEARTBEAT.custom_mode -> (kind, short name), e.g. (OFFBOARD, "OFFBOARD"), (HOLD, "AUTO.LOITER"),
    (OFFBOARD, "GUIDED_NOGPS"); unknown numbers are named ``MODE<n>``."""
    cm = int(custom_mode)
    if personality == Personality.PX4:
        main, sub = px4_main_sub(cm)
        name = PX4_MAIN_NAMES.get(main, f"MODE{main}")
        if main == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO:
            name += "." + PX4_AUTO_SUB_NAMES.get(sub, str(sub))
        if main == PX4_OFFBOARD[0]:
            return ModeKind.OFFBOARD, name
        if (main, sub) == PX4_HOLD:
            return ModeKind.HOLD, name
        return ModeKind.OTHER, name
    name = AP_MODE_NAMES.get(cm, f"MODE{cm}")
    if cm == AP_OFFBOARD:
        return ModeKind.OFFBOARD, name
    if cm in AP_HOLD_MODES:
        return ModeKind.HOLD, name
    return ModeKind.OTHER, name


def mode_command(personality: str, which: str, armed: bool) -> tuple[float, float, float]:
    """DO_SET_MODE (param1, param2, param3) asking for "offboard" or "hold"."""
    if which not in (ModeKind.OFFBOARD, ModeKind.HOLD):
        raise ValueError(f"unknown mode request {which!r}")
    base = float(CUSTOM_MODE_FLAG | (ARMED_FLAG if armed else 0))
    if personality == Personality.PX4:
        main, sub = PX4_OFFBOARD if which == ModeKind.OFFBOARD else PX4_HOLD
        return base, float(main), float(sub)
    return base, float(AP_OFFBOARD if which == ModeKind.OFFBOARD else AP_HOLD), 0.0


def autopilot_name(autopilot: int) -> str:
    """MAV_AUTOPILOT enum name without prefix, e.g. 12 -> 'PX4', 3 -> 'ARDUPILOTMEGA'."""
    entry = M.enums["MAV_AUTOPILOT"].get(autopilot)
    return entry.name.removeprefix("MAV_AUTOPILOT_") if entry else f"AUTOPILOT({autopilot})"


def vehicle_type_name(mav_type: int) -> str:
    """MAV_TYPE enum name without prefix, e.g. 2 -> 'QUADROTOR'."""
    entry = M.enums["MAV_TYPE"].get(mav_type)
    return entry.name.removeprefix("MAV_TYPE_") if entry else f"TYPE({mav_type})"


# MAV_TYPEs that are components, not vehicles (their heartbeats carry no flight mode).
_NOT_VEHICLES = frozenset(
    getattr(M, f"MAV_TYPE_{n}") for n in (
        "GCS", "ONBOARD_CONTROLLER", "ANTENNA_TRACKER", "GIMBAL", "ADSB", "CAMERA", "CHARGING_STATION",
        "FLARM", "SERVO", "ODID", "BATTERY", "PARACHUTE", "LOG", "OSD", "IMU", "GPS", "WINCH", "ILLUMINATOR",
        "GRIPPER") if hasattr(M, f"MAV_TYPE_{n}"))


def is_autopilot_heartbeat(autopilot: int, mav_type: int) -> bool:
    """True for a flight controller's heartbeat (not a GCS, companion, gimbal or other peripheral)."""
    return autopilot != M.MAV_AUTOPILOT_INVALID and mav_type not in _NOT_VEHICLES


def mode_name(autopilot: int, mav_type: int, base_mode: int, custom_mode: int) -> str:
    """Mode name as PX4 / ArduPilot ground stations show it (pymavlink's spelling)."""
    if autopilot == M.MAV_AUTOPILOT_PX4:
        name = mavutil.interpret_px4_mode(base_mode, custom_mode)
        if name == "UNKNOWN" and px4_main_sub(custom_mode)[0] == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO:
            name = _PX4_AUTO_EXTRA.get(px4_main_sub(custom_mode)[1], name)
        return name
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        if not base_mode & CUSTOM_MODE_FLAG:
            return f"Mode(0x{base_mode:02x})"
        table = mavutil.mode_mapping_bynumber(mav_type) or {}
        return table.get(custom_mode, f"Mode({custom_mode})")
    return f"Mode({custom_mode})"


def is_offboard(autopilot: int, mav_type: int, base_mode: int, custom_mode: int) -> bool:
    """External (companion) control: PX4 OFFBOARD, ArduPilot GUIDED / GUIDED_NOGPS."""
    if autopilot == M.MAV_AUTOPILOT_PX4:
        return px4_main_sub(custom_mode)[0] == PX4_OFFBOARD[0]
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return mode_name(autopilot, mav_type, base_mode, custom_mode) in AP_OFFBOARD_NAMES
    return False


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & ARMED_FLAG)
