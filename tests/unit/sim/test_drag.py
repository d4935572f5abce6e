"""Drag, Eq. (7): value against the table in docs/notation.md §Rigid body and drag, sign, Galilean
invariance, vector form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore.config import VehicleParams
from sim.wind import drag_force, drag_force_array

RHO = 1.2
PAPER = VehicleParams()

# docs/notation.md §Rigid body and drag: relative wind [m/s] -> F_x = F_y [N], F_z [N] (rounded as printed there).
DRAG_TABLE = [(1, 0.018, 0.06), (2, 0.072, 0.24), (3, 0.162, 0.54), (5, 0.450, 1.50),
              (6, 0.648, 2.16), (8, 1.152, 3.84), (10, 1.80, 6.0), (14, 3.53, 11.8)]


def test_eq7_paper_mean_wind_values():
    # GIVEN the paper's vehicle at rest in the 5 m/s horizontal, 2 m/s vertical mean wind
    fx, fy, fz = drag_force((0.0, 0.0, 0.0), (5.0, 5.0, 2.0), PAPER, RHO)
    # THEN 1/2 * 1.2 * 0.3 * 0.1 * 25 = 0.450 N and 1/2 * 1.2 * 0.5 * 0.2 * 4 = 0.240 N
    assert fx == pytest.approx(0.450, abs=1e-12)
    assert fy == pytest.approx(0.450, abs=1e-12)
    assert fz == pytest.approx(0.240, abs=1e-12)


@pytest.mark.parametrize("speed, f_xy, f_z", DRAG_TABLE)
def test_eq7_reference_table(speed, f_xy, f_z):
    fx, fy, fz = drag_force((0.0, 0.0, 0.0), (speed, speed, speed), PAPER, RHO)
    # the table is rounded to 3 significant digits
    assert fx == pytest.approx(f_xy, rel=5e-3)
    assert fy == pytest.approx(f_xy, rel=5e-3)
    assert fz == pytest.approx(f_z, rel=5e-3)


def test_eq7_sign_opposes_relative_velocity():
    # GIVEN a vehicle moving through still air in all octant directions
    for vel in [(3.0, -2.0, 1.0), (-3.0, 2.0, -1.0), (0.5, 4.0, -7.0)]:
        f = drag_force(vel, (0.0, 0.0, 0.0), PAPER, RHO)
        for fi, vi in zip(f, vel):
            # THEN every component opposes the motion and grows with its square
            assert math.copysign(1.0, fi) == -math.copysign(1.0, vi)
        assert f[0] == pytest.approx(-0.018 * vel[0] * abs(vel[0]), rel=1e-12)
        assert f[2] == pytest.approx(-0.060 * vel[2] * abs(vel[2]), rel=1e-12)
    # a vehicle at rest in a wind is pushed along the wind (relative velocity = -wind)
    f = drag_force((0.0, 0.0, 0.0), (-4.0, 3.0, -1.0), PAPER, RHO)
    assert f[0] < 0 < f[1] and f[2] < 0


def test_eq7_depends_only_on_relative_velocity():
    vel, wind, shift = np.array([1.0, -2.0, 0.3]), np.array([4.0, 1.5, -0.7]), np.array([7.0, -3.0, 2.0])
    a = drag_force(tuple(vel), tuple(wind), PAPER, RHO)
    b = drag_force(tuple(vel + shift), tuple(wind + shift), PAPER, RHO)
    np.testing.assert_allclose(a, b, rtol=1e-12)
    assert drag_force((2.0, -1.0, 3.0), (2.0, -1.0, 3.0), PAPER, RHO) == (0.0, 0.0, 0.0)


def test_eq7_scales_with_rho_coefficients_and_areas():
    other = VehicleParams(drag_coefficients=(0.6, 0.9, 1.0), drag_areas=(0.2, 0.1, 0.05))
    f = drag_force((0.0, 0.0, 0.0), (2.0, 2.0, 2.0), other, 2.0 * RHO)
    np.testing.assert_allclose(f, (0.5 * 2.4 * 0.12 * 4, 0.5 * 2.4 * 0.09 * 4, 0.5 * 2.4 * 0.05 * 4), rtol=1e-12)


def test_vectorised_drag_equals_scalar(rng):
    vel = rng.normal(0.0, 3.0, (200, 3))
    wind = rng.normal(2.0, 4.0, (200, 3))
    out = drag_force_array(vel, wind, PAPER, RHO)
    expected = np.array([drag_force(tuple(v), tuple(w), PAPER, RHO) for v, w in zip(vel, wind)])
    np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-15)
