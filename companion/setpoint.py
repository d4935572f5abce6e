"""Outer-loop output -> SET_ATTITUDE_TARGET values (pure): quaternion, normalised thrust, limits.

* attitude: ZYX Euler (roll_d, pitch_d, yaw_d) -> scalar-first quaternion (w, x, y, z) of the
  rotation NED -> body FRD (MAVLink's attitude convention), via flightcore.frames.
* thrust: newtons -> [0, 1]. "linear": T / thrust_max (our SITL autopilot, docs/wire.md §5.2);
  "hover": hover_thrust T / (m g), anchored at the vehicle's normalised hover thrust (PX4's
  MPC_THR_HOVER semantics) for real vehicles. :func:`thrust_newtons` is the inverse.
* safety limits: roll and pitch each clipped to +-companion.tilt_max, thrust to
  [0, vehicle.thrust_max]; the caller is told when a limit acted.

No paper equation is implemented here; the values come from Eq. (30)-(33) in companion.ibvs.
"""

from __future__ import annotations

import logging
import math

from flightcore.config import CompanionParams, VehicleParams
from flightcore.frames import quat_from_euler
from flightcore.state import AttitudeThrustSetpoint

log = logging.getLogger(__name__)

THRUST_MAPPINGS = ("linear", "hover")


def _finite(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def attitude_quaternion(roll_d: float, pitch_d: float, yaw_d: float) -> tuple[float, float, float, float]:
    """Scalar-first unit quaternion q_NB (w, x, y, z; body FRD -> NED) of the ZYX Euler angles [rad]."""
    return quat_from_euler(_finite(roll_d, "roll_d"), _finite(pitch_d, "pitch_d"), _finite(yaw_d, "yaw_d"))


def _check_mapping(mapping: str, hover_thrust: float) -> None:
    if mapping not in THRUST_MAPPINGS:
        raise ValueError(f"thrust mapping {mapping!r} is not one of {THRUST_MAPPINGS}")
    if mapping == "hover" and not (0.0 < hover_thrust <= 1.0):
        raise ValueError(f"hover_thrust must lie in (0, 1], got {hover_thrust!r}")


def thrust_normalised(thrust_N: float, vehicle: VehicleParams, mapping: str, hover_thrust: float) -> float:
    """Collective thrust [N] -> normalised thrust in [0, 1] (clipped).

    mapping "linear": T / thrust_max; "hover": hover_thrust * T / (m g).
    """
    t = _finite(thrust_N, "thrust_N")
    _check_mapping(mapping, hover_thrust)
    if mapping == "linear":
        norm = t / vehicle.thrust_max
    else:
        norm = hover_thrust * t / (vehicle.mass * vehicle.gravity)
    return min(1.0, max(0.0, norm))


def thrust_newtons(thrust_norm: float, vehicle: VehicleParams, mapping: str, hover_thrust: float) -> float:
    """Inverse of :func:`thrust_normalised` on [0, 1]: normalised thrust -> collective thrust [N]."""
    x = _finite(thrust_norm, "thrust_norm")
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"thrust_norm must lie in [0, 1], got {thrust_norm!r}")
    _check_mapping(mapping, hover_thrust)
    if mapping == "linear":
        return x * vehicle.thrust_max
    return x * vehicle.mass * vehicle.gravity / hover_thrust


def apply_safety_limits(roll_d: float, pitch_d: float, thrust_N: float, companion: CompanionParams,
                        vehicle: VehicleParams) -> tuple[float, float, float, bool]:
    """Clip roll, pitch to +-companion.tilt_max [rad] and thrust to [0, vehicle.thrust_max] [N].

    Returns
    -------
    (roll, pitch, thrust, limited): limited is True when any value was changed.
    """
    r, p, t = _finite(roll_d, "roll_d"), _finite(pitch_d, "pitch_d"), _finite(thrust_N, "thrust_N")
    lim = companion.tilt_max
    r2 = min(lim, max(-lim, r))
    p2 = min(lim, max(-lim, p))
    t2 = min(vehicle.thrust_max, max(0.0, t))
    limited = (r2, p2, t2) != (r, p, t)
    if limited:
        log.debug("safety limits: roll %.3f->%.3f, pitch %.3f->%.3f, thrust %.2f->%.2f N", r, r2, p, p2, t, t2)
    return r2, p2, t2, limited


def limit_setpoint(sp: AttitudeThrustSetpoint, companion: CompanionParams,
                   vehicle: VehicleParams) -> tuple[AttitudeThrustSetpoint, bool]:
    """:func:`apply_safety_limits` on a setpoint (yaw passes unchanged); (limited setpoint, limited)."""
    r, p, t, limited = apply_safety_limits(sp.roll_rad, sp.pitch_rad, sp.thrust_n, companion, vehicle)
    return AttitudeThrustSetpoint(r, p, sp.yaw_rad, t), limited
