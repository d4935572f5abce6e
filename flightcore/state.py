"""Value types exchanged between modules: vehicle, target and wind state.

Frozen, slotted dataclasses with plain float tuples (cheap to build per step). Frames are
in the field names' docs: NED inertial, FRD body, scalar-first quaternions named by frame
pair (``q_NB``: body FRD -> NED, docs/notation.md §Attitude).
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Rigid-body state of the vehicle.

    t : simulation time [s]; pos : d, NED [m]; vel : d_dot, NED [m/s];
    q_NB : attitude, body FRD -> NED (w, x, y, z) (docs/notation.md §Attitude); euler : (roll, pitch, yaw) ZYX [rad];
    omega_B : body rates (p, q, r), FRD [rad/s].
    """

    t: float
    pos: Vec3
    vel: Vec3
    q_NB: Quat
    euler: Vec3
    omega_B: Vec3


@dataclass(frozen=True, slots=True)
class TargetState:
    """Moving target (board centre on the ground plane), NED.

    pos [m], vel [m/s], acc [m/s^2], yaw [rad] (board long side heading), yaw_rate [rad/s].
    """

    t: float
    pos: Vec3
    vel: Vec3
    acc: Vec3
    yaw: float
    yaw_rate: float


@dataclass(frozen=True, slots=True)
class WindSample:
    """Wind at one instant, NED [m/s]: wind = gate * (mean + gust) (Eq. (8) gated to the window)."""

    t: float
    mean: Vec3
    gust: Vec3
    gate: float
    wind: Vec3


@dataclass(frozen=True, slots=True)
class AttitudeThrustSetpoint:
    """An attitude + collective-thrust command, the boundary between the outer law and the
    autopilot (what SET_ATTITUDE_TARGET carries after the thrust mapping).

    roll_rad, pitch_rad, yaw_rad : desired ZYX Euler angles of the body FRD in NED [rad];
    thrust_n : collective thrust along -z_B [N].
    """

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_n: float
