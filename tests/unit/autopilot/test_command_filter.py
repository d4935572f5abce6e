"""Command filter: exact 2nd-order responses at the sample instants, and the yaw wrap."""

from __future__ import annotations

import math

import pytest

from autopilot.command_filter import (FilterState, filter_step, filter_step_angle,
                                      filter_step_angle_limited, filter_step_limited, unwrap_near)
from flightcore.frames import wrap_angle


def _run(omega: float, zeta: float, dt: float, n: int, target: float = 1.0,
         start: FilterState = FilterState(0.0, 0.0)):
    s = start
    out = []
    for i in range(1, n + 1):
        s, acc = filter_step(s, target, omega, zeta, dt)
        out.append((i * dt, s.x, s.x_dot, acc))
    return out


@pytest.mark.parametrize("dt", [0.01, 0.003])
def test_critically_damped_step_matches_analytic_response(dt: float) -> None:
    w = 25.0
    for t, x, xd, xdd in _run(w, 1.0, dt, int(0.5 / dt)):
        e = math.exp(-w * t)
        assert x == pytest.approx(1.0 - (1.0 + w * t) * e, abs=1e-12)
        assert xd == pytest.approx(w * w * t * e, abs=1e-10)
        assert xdd == pytest.approx(w * w * (1.0 - w * t) * e, abs=1e-8)


def test_underdamped_step_matches_analytic_response() -> None:
    w, z = 10.0, 0.3
    wd = w * math.sqrt(1 - z * z)
    for t, x, xd, _ in _run(w, z, 0.01, 200):
        e = math.exp(-z * w * t)
        assert x == pytest.approx(1.0 - e * (math.cos(wd * t) + z * w / wd * math.sin(wd * t)), abs=1e-12)
        assert xd == pytest.approx(e * (w * w / wd) * math.sin(wd * t), abs=1e-10)


def test_overdamped_step_matches_analytic_response() -> None:
    w, z = 10.0, 2.0
    r = w * math.sqrt(z * z - 1)
    s1, s2 = -z * w + r, -z * w - r
    for t, x, _, _ in _run(w, z, 0.01, 200):
        # y = x - 1, y(0) = -1, y'(0) = 0
        c1 = (0.0 - s2 * -1.0) / (s1 - s2)
        c2 = -1.0 - c1
        assert x == pytest.approx(1.0 + c1 * math.exp(s1 * t) + c2 * math.exp(s2 * t), abs=1e-12)


def test_near_critical_damping_is_continuous() -> None:
    a = _run(20.0, 1.0, 0.01, 50)
    b = _run(20.0, 1.0 + 1e-5, 0.01, 50)
    c = _run(20.0, 1.0 - 1e-5, 0.01, 50)
    for ra, rb, rc in zip(a, b, c):
        assert rb[1] == pytest.approx(ra[1], abs=1e-5)
        assert rc[1] == pytest.approx(ra[1], abs=1e-5)


def test_large_step_is_stable_and_exact() -> None:
    # dt * omega = 5: an explicit Euler discretisation would diverge, the exact one converges.
    (_, x, xd, _), = _run(50.0, 1.0, 0.1, 1)
    assert x == pytest.approx(1.0 - 6.0 * math.exp(-5.0), abs=1e-12)
    assert abs(xd) < 50.0 * 50.0 * 0.1


def test_acceleration_is_consistent_with_ode() -> None:
    s = FilterState(0.3, -2.0)
    new, acc = filter_step(s, -0.1, 20.0, 0.7, 0.01)
    assert acc == pytest.approx(400.0 * (-0.1 - new.x) - 2 * 0.7 * 20.0 * new.x_dot, rel=1e-12)


def test_bad_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="omega_n"):
        filter_step(FilterState(0, 0), 1.0, 0.0, 1.0, 0.01)
    with pytest.raises(ValueError, match="nan"):
        filter_step(FilterState(0, 0), math.nan, 10.0, 1.0, 0.01)


def test_unwrap_near_picks_nearest_branch() -> None:
    assert unwrap_near(-3.1, 3.1) == pytest.approx(-3.1 + 2 * math.pi)
    assert unwrap_near(3.1, -3.1) == pytest.approx(3.1 - 2 * math.pi)
    assert unwrap_near(0.2, 0.0) == pytest.approx(0.2)


def test_angle_filter_takes_the_short_way_across_pi() -> None:
    # From 3.0 rad to -3.0 rad is +0.283 rad across pi, not -6.0 rad the long way round.
    s = FilterState(3.0, 0.0)
    target = -3.0
    short = 2 * math.pi - 6.0
    for i in range(1, 101):
        s, _ = filter_step_angle(s, target, 25.0, 1.0, 0.01)
        t = i * 0.01
        expected = 3.0 + short * (1.0 - (1.0 + 25.0 * t) * math.exp(-25.0 * t))
        assert s.x == pytest.approx(wrap_angle(expected), abs=1e-9)
        assert s.x_dot >= 0.0
        assert -math.pi <= s.x < math.pi
    assert s.x == pytest.approx(-3.0, abs=1e-6)


def test_limited_filter_without_a_limit_is_the_exact_filter() -> None:
    s1 = s2 = FilterState(0.0, 0.0)
    for _ in range(50):
        s1, a1 = filter_step(s1, 1.0, 25.0, 1.0, 0.01)
        s2, a2 = filter_step_limited(s2, 1.0, 25.0, 1.0, 0.01, math.inf)
        assert (s1, a1) == (s2, a2)


def test_limited_filter_is_exact_inside_its_linear_region() -> None:
    # 1 mrad step with a generous limit: never leaves the linear region, exact response.
    w, amax = 25.0, 10.0
    s = FilterState(0.0, 0.0)
    for i in range(1, 41):
        s, acc = filter_step_limited(s, 1e-3, w, 1.0, 0.01, amax)
        t = i * 0.01
        assert s.x == pytest.approx(1e-3 * (1 - (1 + w * t) * math.exp(-w * t)), abs=1e-15)


@pytest.mark.parametrize("step", [0.05, -0.3])
def test_limited_filter_respects_the_acceleration_limit_and_arrives(step: float) -> None:
    w, amax, dt = 25.0, 0.3, 0.01
    s = FilterState(0.0, 0.0)
    xs = []
    for _ in range(400):
        s, acc = filter_step_limited(s, step, w, 1.0, dt, amax)
        assert abs(acc) <= amax * (1 + 1e-12)
        xs.append(s.x)
    # Physical bounds: from rest, 98 % of the way needs at least sqrt(2 0.98 |step| / amax) even
    # at full acceleration; bang-bang rest-to-rest takes 2 sqrt(|step| / amax). Measured 0.71 s /
    # 1.75 s for bang-bang times 0.82 s / 2.0 s (the shaped command overshoots 2 %).
    t_min = 2.0 * math.sqrt(abs(step) / amax)
    first = (next(i for i, x in enumerate(xs) if abs(x - step) < 0.02 * abs(step)) + 1) * dt
    assert math.sqrt(2 * 0.98 * abs(step) / amax) < first < 1.3 * t_min
    assert max(x / step for x in xs) < 1.03  # small overshoot
    assert s.x == pytest.approx(step, abs=1e-6) and abs(s.x_dot) < 1e-5


def test_limited_angle_filter_crosses_pi_the_short_way() -> None:
    s = FilterState(3.1, 0.0)
    for _ in range(300):
        s, acc = filter_step_angle_limited(s, -3.1, 25.0, 1.0, 0.01, 0.2)
        assert abs(s.x) > 3.0 and abs(acc) <= 0.2 + 1e-12  # never the long way through 0
    assert s.x == pytest.approx(-3.1, abs=1e-4)
