"""Attitude history interpolation at frame stamps and the TIMESYNC offset estimate."""

from __future__ import annotations

import math

import pytest

from companion.attitude_buffer import (AttitudeHistory, AttitudeSample, History, TimesyncEstimate,
                                       timesync_update)


def test_linear_signals_are_reproduced_exactly_between_and_at_samples(rng):
    h = AttitudeHistory()
    # roll = 0.1 + 0.5 t, pitch = -0.2 t, yaw = 1 + 0.3 t, at 50 Hz with ms-quantised stamps
    for k in range(100):
        t = k * 0.02
        h.add(AttitudeSample(t, 0.1 + 0.5 * t, -0.2 * t, 1.0 + 0.3 * t, 0.5, -0.2, 0.3))
    for t in rng.uniform(0.0, 1.98, 50):
        s = h.at(float(t))
        assert s.roll == pytest.approx(0.1 + 0.5 * t, abs=1e-12)
        assert s.pitch == pytest.approx(-0.2 * t, abs=1e-12)
        assert s.yaw == pytest.approx(1.0 + 0.3 * t, abs=1e-12)
        assert s.yawspeed == pytest.approx(0.3, abs=1e-12)
    t20 = 20 * 0.02
    exact = h.at(t20)
    assert (exact.roll, exact.pitch) == (0.1 + 0.5 * t20, -0.2 * t20)  # a sample is returned unchanged


def test_yaw_is_interpolated_along_the_short_arc_across_pi():
    h = AttitudeHistory()
    h.add(AttitudeSample(0.0, 0.0, 0.0, math.pi - 0.1))
    h.add(AttitudeSample(0.02, 0.0, 0.0, -math.pi + 0.1))
    mid = h.at(0.01).yaw
    assert abs(abs(mid) - math.pi) < 1e-12          # not 0, the naive average
    quarter = h.at(0.005).yaw
    assert quarter == pytest.approx(math.pi - 0.05, abs=1e-12)


def test_outside_the_span_the_end_sample_within_max_gap_else_none():
    h = History(1)
    h.add(1.0, (10.0,))
    h.add(1.1, (20.0,))
    assert h.at(1.15, max_gap_s=0.1) == (20.0,)
    assert h.at(1.25, max_gap_s=0.1) is None
    assert h.at(0.95, max_gap_s=0.1) == (10.0,)
    assert h.at(0.8, max_gap_s=0.1) is None
    # a hole of 1 s: mid-way is neither neighbour, close to one end is fine
    h.add(2.1, (30.0,))
    assert h.at(1.6, max_gap_s=0.1) is None
    assert h.at(2.05, max_gap_s=0.1) == pytest.approx((29.5,))


def test_rejects_out_of_order_and_non_finite_and_replaces_duplicates():
    h = History(2)
    assert h.add(1.0, (1.0, 2.0))
    assert not h.add(0.5, (1.0, 2.0))
    assert not h.add(1.5, (math.nan, 2.0))
    assert not h.add(1.5, (1.0,))
    assert h.rejected == 3
    assert h.add(1.0, (5.0, 6.0))   # re-sent sample with the same stamp replaces
    assert len(h) == 1 and h.at(1.0) == (5.0, 6.0)


def test_horizon_and_cap_bound_the_memory():
    h = History(1, horizon_s=1.0, max_samples=10)
    for k in range(100):
        h.add(k * 0.01, (float(k),))
    assert len(h) == 10 and h.span == (pytest.approx(0.90), pytest.approx(0.99))
    h2 = History(1, horizon_s=0.5, max_samples=1000)
    for k in range(100):
        h2.add(k * 0.02, (float(k),))
    lo, hi = h2.span
    assert hi - lo <= 0.5 and hi == pytest.approx(1.98)


def test_timesync_recovers_a_known_offset_with_symmetric_delay():
    offset = 123_456_789_000  # autopilot clock ahead of ours by 123.456789 s [ns]
    est = TimesyncEstimate()
    assert not est.valid
    local = 1_000_000_000
    for k in range(20):
        ts1 = local + k * 1_000_000_000
        one_way = 300_000 + 10_000 * (k % 3)  # 0.30-0.32 ms each way
        tc1 = ts1 + one_way + offset
        now = ts1 + 2 * one_way
        est = timesync_update(est, tc1, ts1, now)
    assert est.valid and est.samples == 20
    assert est.offset_ns == pytest.approx(offset, abs=1.0)
    # map the autopilot's time of an ATTITUDE back to our clock
    assert est.autopilot_to_local_s((5_000_000_000 + offset) * 1e-9) == pytest.approx(5.0, abs=1e-9)


def test_timesync_asymmetric_path_error_is_half_the_asymmetry_and_long_rtt_is_rejected():
    offset = -2_000_000_000  # autopilot booted 2 s after us
    ts1 = 10_000_000_000
    est = timesync_update(TimesyncEstimate(), tc1_ns=ts1 + 1_000_000 + offset, ts1_ns=ts1,
                          now_ns=ts1 + 1_000_000 + 200_000)  # 1 ms out, 0.2 ms back
    assert est.offset_ns - offset == pytest.approx(0.5 * (1_000_000 - 200_000))
    slow = timesync_update(est, tc1_ns=ts1 + 50_000_000 + offset, ts1_ns=ts1 + 30_000_000,
                           now_ns=ts1 + 70_000_000)  # 40 ms round trip
    assert slow.rejected == 1 and slow.offset_ns == est.offset_ns and slow.samples == 1
