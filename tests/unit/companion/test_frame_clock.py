"""Frame clock: what stamps mean, decided once at the first frame (pure)."""

from __future__ import annotations

import pytest

from companion.frame_clock import CLOCK_MATCH_S, FrameClock, autopilot_time_on_frame_clock, initial, resolve


def test_option_wins_over_the_source_and_auto_defers_to_it():
    assert initial(FrameClock.LOCAL, "autopilot") is FrameClock.LOCAL
    assert initial(FrameClock.AUTO, "replay") is FrameClock.REPLAY
    assert initial(FrameClock.AUTO, "auto") is FrameClock.AUTO
    assert initial(FrameClock.AUTO, "something else") is FrameClock.AUTO


def test_auto_resolves_against_the_attitude_time_then_the_local_clock():
    # a SITL frame at 12.34 s with ATTITUDE at 12.30 s: autopilot time; 2 s apart or more: local
    assert resolve(12.34, 12.30, 5000.0) is FrameClock.AUTOPILOT
    assert resolve(12.30 + CLOCK_MATCH_S, 12.30, 5000.0) is FrameClock.LOCAL
    # no ATTITUDE yet: a stamp near the monotonic clock is a local camera, else autopilot time
    assert resolve(5000.5, None, 5000.0) is FrameClock.LOCAL
    assert resolve(0.04, None, 5000.0) is FrameClock.AUTOPILOT


def test_autopilot_times_map_through_timesync_only_on_the_local_clock():
    def to_local(t):
        return t + 100.0

    for clock in (FrameClock.AUTOPILOT, FrameClock.AUTO, FrameClock.REPLAY):
        assert autopilot_time_on_frame_clock(clock, 3.5, True, to_local, 9.0) == 3.5
    assert autopilot_time_on_frame_clock(FrameClock.LOCAL, 3.5, True, to_local, 9.0) == pytest.approx(103.5)
    assert autopilot_time_on_frame_clock(FrameClock.LOCAL, 3.5, False, to_local, 9.0) == 9.0
