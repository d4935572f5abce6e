"""Oracles for the target-search state machine (companion.target_search): pure, frame-time driven."""

from __future__ import annotations

import math

import pytest

from companion import target_search as ts
from companion.board_pose import BoardPoseNed
from flightcore.config import CompanionParams
from flightcore.wire import SEARCH_STAGES

P = ts.SearchParams(z_d=2.5, predict=1.5, alt=4.0, alt_step=1.5, timeout=10.0, max_attempts=3, climb_rate=1.0)
DT = 0.02


def board(t, v=(0.1, -0.05), yaw_rate=0.0):
    return BoardPoseNed(1.0 + v[0] * t, 2.0 + v[1] * t, 0.0, 0.3 + yaw_rate * t)


def run(state, t0, t1, seen, engaged=True, p=P, v=(0.1, -0.05), yaw_rate=0.0):
    """Step from t0 to t1 (exclusive); returns (state, [(t, output)])."""
    outs = []
    n = int(round((t1 - t0) / DT))
    for k in range(n):
        t = t0 + k * DT
        state, out = ts.search_step(state, ts.Inputs(t, engaged, board(t, v, yaw_rate) if seen else None), p)
        outs.append((t, state.stage, out))
    return state, outs


def test_stage_names_are_the_wire_table():
    assert tuple(s.value for s in ts.Stage) == SEARCH_STAGES


def test_defaults_are_the_config_keys():
    c, d = CompanionParams(), ts.SearchParams(z_d=2.5)
    assert (c.search_predict, c.search_alt, c.search_alt_step, c.search_timeout, c.search_max,
            c.search_climb_rate) == (d.predict, d.alt, d.alt_step, d.timeout, d.max_attempts, d.climb_rate)


def test_idle_until_engaged_and_back_to_idle():
    s, outs = run(ts.initial_state(), 0.0, 1.0, seen=True, engaged=False)
    assert all(st is ts.Stage.IDLE and o.predicted is None and o.h_ref == 2.5 for _, st, o in outs)
    s, _ = run(s, 1.0, 2.0, seen=True)
    assert s.stage is ts.Stage.TRACKING
    s, outs = run(s, 2.0, 2.1, seen=False, engaged=False)
    assert s.stage is ts.Stage.IDLE and s.last is None


def test_full_sequence_timing_heights_and_messages():
    s, _ = run(ts.initial_state(), 0.0, 2.0, seen=True)
    s, outs = run(s, 2.0, 2.0 + 1.5 + 3 * 10.0 + 2.0, seen=False)
    stages = [(t, st) for t, st, _ in outs]
    first = {}
    for t, st in stages:
        first.setdefault(st, t)
    assert first[ts.Stage.PREDICT] == pytest.approx(2.0)
    assert first[ts.Stage.SEARCH] == pytest.approx(3.5)
    assert first[ts.Stage.GAVE_UP] == pytest.approx(3.5 + 30.0)
    msgs = [(t, m) for t, _, o in outs for m in o.messages]
    assert len(msgs) == 5  # lost, search 1, attempt 2, attempt 3, gave up
    assert [t for t, _ in msgs] == pytest.approx([2.0, 3.5, 13.5, 23.5, 33.5])
    assert msgs[3][1] == (ts.WARNING, "target not found: search attempt 3/3 at 7 m")
    # Heights: z_d while predicting; a 1 m/s ramp to 4 m, then 5.5, 7 m; back down after giving up.
    h = {round(t, 2): o.h_ref for t, _, o in outs}
    assert h[3.0] == 2.5 and h[3.5] == pytest.approx(2.5 + DT)   # the ramp starts with the search
    assert h[4.5] == pytest.approx(3.5 + DT) and h[10.0] == 4.0
    assert h[13.5] == pytest.approx(4.0 + DT) and h[20.0] == 5.5 and h[30.0] == 7.0
    assert h[34.5] == pytest.approx(7.0 - 1.0 - DT)
    # Predicted boards while predicting / searching, none after giving up.
    assert all((o.predicted is not None) == (st in (ts.Stage.PREDICT, ts.Stage.SEARCH)) for _, st, o in outs)


def test_prediction_follows_the_estimated_motion():
    s, _ = run(ts.initial_state(), 0.0, 2.0, seen=True, v=(0.2, 0.1))
    assert s.last.n == pytest.approx(1.0 + 0.2 * 1.98)
    s, outs = run(s, 2.0, 3.0, seen=False, v=(0.2, 0.1))
    assert s.vel_ne == pytest.approx((0.2, 0.1), abs=1e-9) and s.turn_rate == pytest.approx(0.0, abs=1e-9)
    for t, _, o in outs:
        assert (o.predicted.n, o.predicted.e) == pytest.approx((1.0 + 0.2 * t, 2.0 + 0.1 * t), abs=1e-9)


def test_constant_turn_prediction_stays_on_the_circle():
    # A target on a circle of radius r at rate w: v0 tangent; the prediction must stay on the circle.
    r, w = 0.5, 0.4
    last = BoardPoseNed(r, 0.0, 0.0, 0.0)
    for tau in (0.5, 2.0, 7.0):
        p = ts.predict(last, (0.0, r * w), w, tau)
        assert (p.n, p.e) == pytest.approx((r * math.cos(w * tau), r * math.sin(w * tau)), abs=1e-12)
        assert p.yaw == pytest.approx(w * tau)


def test_turn_rate_estimate_unwraps_through_pi():
    hist = tuple((0.02 * k, 0.0, 0.0, 0.0, math.remainder(math.pi - 0.2 + 0.5 * 0.02 * k, 2 * math.pi))
                 for k in range(51))
    (_, _), rate = ts.motion_estimate(hist)
    assert rate == pytest.approx(0.5, abs=1e-9)


def test_a_glitchy_estimate_is_clipped_and_a_short_history_is_still():
    hist = ((0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 10.0, 0.0, 0.0, 0.0))
    (vn, ve), _ = ts.motion_estimate(hist)
    assert math.hypot(vn, ve) == pytest.approx(ts.MAX_TARGET_SPEED)
    assert ts.motion_estimate(((0.0, 0.0, 0.0, 0.0, 0.0), (0.1, 1.0, 0.0, 0.0, 0.0))) == ((0.0, 0.0), 0.0)


@pytest.mark.parametrize("lost_for", [0.5, 5.0, 25.0, 40.0])
def test_found_again_returns_to_tracking_and_descends(lost_for):
    s, _ = run(ts.initial_state(), 0.0, 2.0, seen=True)
    s, _ = run(s, 2.0, 2.0 + lost_for, seen=False)
    before = s.stage
    h0 = s.h_ref
    s, outs = run(s, 2.0 + lost_for, 2.0 + lost_for + 8.0, seen=True)
    assert s.stage is ts.Stage.TRACKING
    msgs = [m for _, _, o in outs for m in o.messages]
    assert len(msgs) == 1 and msgs[0][1].startswith(f"target found again after {lost_for:.1f} s")
    assert before.value in msgs[0][1] or "search attempt" in msgs[0][1]
    # The height reference descends at the climb rate, never jumps.
    hs = [h0] + [o.h_ref for _, _, o in outs]
    assert max(abs(a - b) for a, b in zip(hs, hs[1:])) <= P.climb_rate * DT + 1e-12
    assert hs[-1] == 2.5


def test_without_search_the_loss_gives_up_after_the_prediction():
    p = ts.SearchParams(z_d=2.5, predict=1.0, max_attempts=0)
    s, _ = run(ts.initial_state(), 0.0, 1.0, seen=True, p=p)
    s, outs = run(s, 1.0, 3.0, seen=False, p=p)
    gave = [t for t, st, _ in outs if st is ts.Stage.GAVE_UP]
    assert gave[0] == pytest.approx(2.0)
    p0 = ts.SearchParams(z_d=2.5, predict=0.0, max_attempts=0)
    s, _ = run(ts.initial_state(), 0.0, 1.0, seen=True, p=p0)
    s, out = ts.search_step(s, ts.Inputs(1.0, True, None), p0)
    assert s.stage is ts.Stage.GAVE_UP and out.predicted is None


@pytest.mark.parametrize("kw", [dict(alt=0.0), dict(climb_rate=-1.0), dict(timeout=math.nan), dict(max_attempts=1.5),
                                dict(predict=-0.1)])
def test_bad_parameters_are_named(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        ts.SearchParams(z_d=2.5, **kw)


def test_scaled_zeta_sets_the_depth_reference():
    assert ts.scaled_zeta((0.1, -0.2, 1.6, 0.3), 2.5, 4.0) == pytest.approx((0.1, -0.2, 1.0, 0.3))
