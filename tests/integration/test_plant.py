"""Oracles for the Plant (sim/plant.py): hover without wind, Eq. (7) drag under a constant mean
wind, crash detection, actuator limits, time bookkeeping and the camera hooks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore.config import InitialState, Scenario, replace
from flightcore.errors import CameraError
from sim.plant import Plant

pytestmark = pytest.mark.integration

ZERO3 = (0.0, 0.0, 0.0)


def scenario(**initial) -> Scenario:
    """The paper scenario with wind disabled and the given initial state."""
    s = Scenario()
    return replace(s, wind=replace(s.wind, enabled=False), initial=replace(s.initial, **initial))


def constant_wind(mean=(5.0, 5.0, 2.0)) -> Scenario:
    """Mean wind held constant from t = 0 (no turbulence, no spread of the mean draws)."""
    s = Scenario()
    wind = replace(s.wind, enabled=True, mean=mean, mean_std=ZERO3, turbulence="none",
                   start=0.0, end=1000.0)
    return replace(s, wind=wind)


def eq7(vel, wind, s: Scenario) -> np.ndarray:
    """Eq. (7) written out independently: δ = −½ ρ c ε (ḋ − v_w)² sign(ḋ − v_w)."""
    r = np.array(vel) - np.array(wind)
    c = np.array(s.vehicle.drag_coefficients)
    e = np.array(s.vehicle.drag_areas)
    return -0.5 * s.wind.rho * c * e * r * r * np.sign(r)


def hover_thrust(s: Scenario) -> float:
    return s.vehicle.mass * s.vehicle.gravity


def test_hover_without_wind_stays_put_for_10_s(paper):
    s = replace(paper, wind=replace(paper.wind, enabled=False))
    with Plant(s, renderer="none") as plant:
        assert plant.dt == 1.0 / s.rates.physics_hz
        start = np.array(plant.state().pos)
        n = round(10.0 / plant.dt)
        for _ in range(n):
            plant.step(hover_thrust(s), ZERO3)
        assert plant.t == n * plant.dt
        assert plant.state().t == plant.t
        assert np.max(np.abs(np.array(plant.state().pos) - start)) < 1e-3
        assert plant.wind().wind == ZERO3
        assert plant.drag() == ZERO3
        assert not plant.crashed and not plant.on_ground
        assert plant.saturation_count == 0


def test_constant_mean_wind_applies_eq7_drag_every_step():
    s = constant_wind()
    with Plant(s, renderer="none") as plant:
        # At rest: the paper's 0.45 N per horizontal axis (½·1.2·0.3·0.1·5²) and ½·1.2·0.5·0.2·2² down.
        assert plant.drag() == pytest.approx((0.45, 0.45, 0.24), rel=1e-12)
        for _ in range(400):
            vel = plant.state().vel
            plant.step(hover_thrust(s), ZERO3)
            assert plant.wind().wind == pytest.approx((5.0, 5.0, 2.0), abs=0.0)
            assert np.array(plant.drag()) == pytest.approx(eq7(vel, (5.0, 5.0, 2.0), s), rel=1e-12)
        # The drag acts: the vehicle is blown downwind (N, E, D all positive after 1 s).
        v = plant.state().vel
        assert all(c > 0.1 for c in v)
        # Consistent with the applied forces: 0.45 N on 2 kg is ≈ 0.22 m/s² at first.
        assert v[0] == pytest.approx(0.45 / 2.0 * 1.0, rel=0.05)


def test_wind_sign_follows_relative_velocity():
    """Vehicle faster than the wind: drag opposes the motion (Eq. (7) sign)."""
    s = replace(constant_wind(mean=(2.0, 0.0, 0.0)), initial=InitialState(velocity=(6.0, -3.0, 0.0)))
    with Plant(s, renderer="none") as plant:
        plant.step(hover_thrust(s), ZERO3)
        d = plant.drag()
        assert d[0] == pytest.approx(-0.5 * 1.2 * 0.3 * 0.1 * 16.0, rel=1e-12)
        assert d[1] == pytest.approx(+0.5 * 1.2 * 0.3 * 0.1 * 9.0, rel=1e-12)


def test_hard_drop_is_a_crash():
    s = scenario(position=(0.0, 0.0, -4.0))
    with Plant(s, renderer="none") as plant:
        for _ in range(600):
            plant.step(0.0, ZERO3)
            if plant.crashed:
                break
        assert plant.crashed
        assert "hard landing" in plant.crash_reason and "crash_speed 1.5" in plant.crash_reason
        assert plant.on_ground
        # Impact speed of a fall through h = 3.95 m with the Eq. (7) drag k v² (k = ½ρ c_z ε_z):
        # v = v_t sqrt(1 − exp(−2 g h / v_t²)), v_t = sqrt(m g / k)  (8.31 m/s; 8.80 without drag).
        v = s.vehicle
        k = 0.5 * s.wind.rho * v.drag_coefficients[2] * v.drag_areas[2]
        v_t = math.sqrt(v.mass * v.gravity / k)
        h = 4.0 - 0.05
        expected = v_t * math.sqrt(1.0 - math.exp(-2.0 * v.gravity * h / v_t ** 2))
        assert plant.rigid_body.ground_contact().normal_speed == pytest.approx(expected, abs=0.05)


def test_gentle_touchdown_is_not_a_crash():
    s = scenario(position=(0.0, 0.0, -0.5), velocity=(0.0, 0.0, 0.5))
    with Plant(s, renderer="none") as plant:
        for _ in range(800):
            plant.step(hover_thrust(s), ZERO3)  # coasts down at 0.5 m/s
            if plant.on_ground:
                break
        assert plant.on_ground
        assert not plant.crashed and plant.crash_reason is None
        # Sitting on the ground with low thrust is still fine.
        for _ in range(400):
            plant.step(0.3 * hover_thrust(s), ZERO3)
        assert plant.on_ground and not plant.crashed


def test_descent_just_above_crash_speed_is_a_crash():
    v = Scenario().vehicle.crash_speed + 0.2
    s = scenario(position=(0.0, 0.0, -0.3), velocity=(0.0, 0.0, v))
    with Plant(s, renderer="none") as plant:
        for _ in range(400):
            plant.step(hover_thrust(s), ZERO3)
            if plant.on_ground:
                break
        assert plant.crashed and "hard landing" in plant.crash_reason


def test_tilt_beyond_limit_in_flight_is_a_crash():
    limit = Scenario().vehicle.crash_tilt
    s = scenario(attitude=(limit + 0.05, 0.0, 0.0))
    with Plant(s, renderer="none") as plant:
        plant.step(hover_thrust(s), ZERO3)
        assert plant.crashed and "tilt" in plant.crash_reason
        assert not plant.on_ground
    s = scenario(attitude=(limit - 0.05, 0.0, 0.0))
    with Plant(s, renderer="none") as plant:
        plant.step(hover_thrust(s), ZERO3)
        assert not plant.crashed


def test_actuator_limits_clip_and_count():
    s = scenario()
    v = s.vehicle
    with Plant(s, renderer="none") as plant:
        n = 20
        for _ in range(n):
            plant.step(100.0, ZERO3)
        t = n * plant.dt
        # (drag at the final 0.26 m/s is 4 mN, 2e-4 of the net force)
        assert plant.state().vel[2] == pytest.approx(-(v.thrust_max / v.mass - v.gravity) * t, rel=1e-3)
        for _ in range(n):
            plant.step(hover_thrust(s), (1.0, -1.0, 0.0))
        J = v.inertia
        assert plant.state().omega_B[0] == pytest.approx(v.torque_max / J[0] * t, rel=0.01)
        assert plant.state().omega_B[1] == pytest.approx(-v.torque_max / J[1] * t, rel=0.01)
        assert plant.saturation_count == 2 * n
        plant.step(-5.0, ZERO3)  # negative thrust: rotors cannot push
        assert plant.saturation_count == 2 * n + 1


def test_non_finite_command_is_rejected():
    with Plant(scenario(), renderer="none") as plant:
        with pytest.raises(ValueError, match="non-finite"):
            plant.step(math.nan, ZERO3)
        with pytest.raises(ValueError, match="non-finite"):
            plant.step(10.0, (0.0, math.inf, 0.0))
        assert plant.t == 0.0


def test_advance_to_counts_steps_and_target_follows_time():
    from sim.target import target_state

    s = scenario()
    with Plant(s, renderer="none") as plant:
        n = plant.advance_to(0.5, hover_thrust(s), ZERO3)
        assert n == round(0.5 / plant.dt)
        assert plant.t == n * plant.dt
        assert plant.target() == target_state(plant.t, s.target)
        assert plant.advance_to(0.5, hover_thrust(s), ZERO3) == 0


def test_no_camera_when_renderer_is_none():
    with Plant(scenario(), renderer="none") as plant:
        with pytest.raises(CameraError, match="none"):
            plant.render()


@pytest.mark.parametrize("kind", ["fast", "pybullet"])
def test_render_sees_the_board_from_the_start_position(kind):
    s = replace(scenario(), camera=replace(Scenario().camera, resolution=(320, 240)))
    with Plant(s, renderer=kind) as plant:
        img = plant.render()
        k = plant.intrinsics()
        assert img.shape == (k.height, k.width) and img.dtype == np.uint8
        assert plant.markers_in_view() == 4
        # The board (black and white cells) is in the frame, not just the uniform background.
        assert img.min() < 60 and img.max() > 200
