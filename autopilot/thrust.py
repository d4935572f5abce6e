"""Wire thrust semantics of SET_ATTITUDE_TARGET.thrust for both personalities.

* PX4 (and ArduPilot with GUID_OPTIONS bit 3 "SetAttitudeTarget_ThrustAsThrust" = 8 set):
  thrust_norm in 0..1 is a fraction of the vehicle's maximum collective thrust, linear:
  T = thrust_norm * vehicle.thrust_max [N] (docs/wire.md §5.2; the companion's "linear" mapping).
* ArduPilot with bit 3 clear: thrust_norm is a climb-rate command, as ArduCopter's
  ``ModeGuided::set_angle`` does: 0.5 = hold (0 m/s), 0.5..1 climbs linearly up to
  ``ap.climb_rate_max`` (WPNAV_SPEED_UP), 0..0.5 descends linearly down to ``ap.climb_rate_max``
  (the emulator uses one limit for WPNAV_SPEED_UP and WPNAV_SPEED_DN). The emulator turns it
  into thrust with :func:`climb_rate_thrust`, a documented vertical-velocity P loop.

Climb rate is positive up [m/s] (= -v_z in NED). The quadrotor has no reverse thrust: a
thrust_norm in [-1, 0) (MAVLink allows it for reversible vehicles) is clipped to 0; anything
outside [-1, 1] or non-finite raises ValueError naming the value (the endpoint counts it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightcore.config import AutopilotParams, VehicleParams
from flightcore.state import VehicleState

GUID_OPTIONS_THRUST_AS_THRUST = 8  # ArduCopter GUID_OPTIONS bit 3
_MIN_TILT_COS = 0.2  # tilt compensation stops growing beyond ~78 deg of tilt


@dataclass(frozen=True, slots=True)
class ThrustCommand:
    """Exactly one of: thrust [N] (thrust semantics) or climb_rate [m/s, positive up]."""

    thrust: float | None = None
    climb_rate: float | None = None


def _check_norm(thrust_norm: float) -> float:
    if not math.isfinite(thrust_norm) or not -1.0 <= thrust_norm <= 1.0:
        raise ValueError(f"thrust {thrust_norm!r} is outside the normalised range [-1, 1]")
    return min(max(thrust_norm, 0.0), 1.0)


def px4_thrust_newton(thrust_norm: float, vehicle: VehicleParams) -> float:
    """PX4 semantics: collective thrust [N] = clip(thrust_norm, 0, 1) * vehicle.thrust_max."""
    return _check_norm(thrust_norm) * vehicle.thrust_max


def ardupilot_thrust(thrust_norm: float, guided_options: int, vehicle: VehicleParams,
                     ap: AutopilotParams) -> ThrustCommand:
    """ArduPilot semantics, chosen by GUID_OPTIONS bit 3.

    Returns ThrustCommand(thrust=N) when bit 3 is set, else ThrustCommand(climb_rate=m/s up)
    with 0.5 -> 0, 1 -> +ap.climb_rate_max, 0 -> -ap.climb_rate_max.
    """
    if guided_options & GUID_OPTIONS_THRUST_AS_THRUST:
        return ThrustCommand(thrust=px4_thrust_newton(thrust_norm, vehicle))
    u = _check_norm(thrust_norm)
    return ThrustCommand(climb_rate=(u - 0.5) * 2.0 * ap.climb_rate_max)


def climb_rate_thrust(climb_rate_cmd: float, state: VehicleState, vehicle: VehicleParams,
                      kv: float) -> float:
    """Thrust [N] that tracks a climb rate [m/s, up]: gravity feed-forward plus a P loop.

    a_up = kv (climb_rate_cmd - climb_rate),  climb_rate = -v_z (NED);
    T = m (g + a_up) / (cos(roll) cos(pitch)), clipped to [0, vehicle.thrust_max].
    kv [1/s] is the vertical velocity gain (the emulator passes ap.hold_kv). Without a vertical
    disturbance the climb rate converges to the command with time constant 1/kv.
    """
    roll, pitch, _ = state.euler
    tilt_cos = max(math.cos(roll) * math.cos(pitch), _MIN_TILT_COS)
    a_up = kv * (climb_rate_cmd - (-state.vel[2]))
    thrust = vehicle.mass * (vehicle.gravity + a_up) / tilt_cos
    return min(max(thrust, 0.0), vehicle.thrust_max)
