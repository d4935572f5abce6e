"""What frame stamps mean (the frame clock) and how autopilot times map onto it (pure).

* AUTOPILOT: stamps are autopilot time (SITL lockstep: the plant stamps frames with its
  simulation time, the same clock as ATTITUDE.time_boot_ms);
* LOCAL: stamps are CLOCK_MONOTONIC at capture (a real camera); autopilot times are mapped with
  the TIMESYNC estimate;
* REPLAY: a recorded file; the latest attitude is used for every frame;
* AUTO: decided at the first frame (:func:`resolve`).

See docs/architecture.md (companion data flow).
"""

from __future__ import annotations

import enum
from typing import Callable

CLOCK_MATCH_S = 2.0  # "auto": stamps within this of the autopilot's time [s] are its clock


class FrameClock(enum.Enum):
    AUTO = "auto"
    AUTOPILOT = "autopilot"
    LOCAL = "local"
    REPLAY = "replay"


def initial(option: FrameClock, source_clock: str) -> FrameClock:
    """The clock before the first frame: the option, else what the camera source says it is."""
    if option is not FrameClock.AUTO:
        return option
    return FrameClock(source_clock) if source_clock in {c.value for c in FrameClock} else FrameClock.AUTO


def resolve(stamp_s: float, latest_attitude_s: float | None, now_monotonic_s: float) -> FrameClock:
    """AUTO at the first frame: AUTOPILOT when the stamp [s] is within CLOCK_MATCH_S of the newest
    ATTITUDE time [s] (or, with none yet, far from the local monotonic time), else LOCAL."""
    if latest_attitude_s is not None:
        return FrameClock.AUTOPILOT if abs(stamp_s - latest_attitude_s) < CLOCK_MATCH_S else FrameClock.LOCAL
    return FrameClock.LOCAL if abs(stamp_s - now_monotonic_s) < CLOCK_MATCH_S else FrameClock.AUTOPILOT


def autopilot_time_on_frame_clock(clock: FrameClock, t_autopilot_s: float, timesync_valid: bool,
                                  autopilot_to_local: Callable[[float], float], now_monotonic_s: float) -> float:
    """An autopilot time [s] on the frame clock [s]: itself (AUTOPILOT / AUTO / REPLAY), else mapped
    through TIMESYNC (``autopilot_to_local``), else the local receive time when TIMESYNC has no
    estimate yet."""
    if clock in (FrameClock.AUTOPILOT, FrameClock.AUTO, FrameClock.REPLAY):
        return t_autopilot_s
    return autopilot_to_local(t_autopilot_s) if timesync_valid else now_monotonic_s
