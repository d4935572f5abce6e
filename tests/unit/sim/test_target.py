"""Target trajectory and marker board geometry (sim/target.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flightcore.config import TargetParams
from sim.target import (board_size, board_texture, marker_bits, marker_centres_board,
                        marker_corners_world, target_state)


def _central(f, t: float, h: float) -> np.ndarray:
    return (np.asarray(f(t + h)) - np.asarray(f(t - h))) / (2.0 * h)


@pytest.mark.parametrize("t", [0.0, 3.7, 41.2, 79.9])
def test_velocity_and_acceleration_are_the_derivatives_of_position(t: float) -> None:
    p = TargetParams(amplitude_x=0.3, amplitude_y=0.45, omega=0.7, yaw0=0.2, yaw_rate=0.1)
    h = 1e-4
    s = target_state(t, p)
    vel_num = _central(lambda x: target_state(x, p).pos, t, h)
    acc_num = _central(lambda x: target_state(x, p).vel, t, h)
    # Central differences are O(h^2): |error| ~ a w^3 h^2 / 6 ~ 1e-10 here.
    np.testing.assert_allclose(s.vel, vel_num, atol=1e-8)
    np.testing.assert_allclose(s.acc, acc_num, atol=1e-8)
    # The paper's trajectory is a (scaled) circle: acc = -w^2 pos (harmonic motion).
    np.testing.assert_allclose(s.acc, -p.omega ** 2 * np.asarray(s.pos), atol=1e-12)
    assert s.pos[2] == 0.0 and s.vel[2] == 0.0 and s.acc[2] == 0.0


def test_paper_trajectory_values() -> None:
    p = TargetParams()  # x = 0.3 sin 0.1t, y = 0.3 cos 0.1t, psi = 0.1t
    s0 = target_state(0.0, p)
    assert s0.pos == pytest.approx((0.0, 0.3, 0.0))
    assert s0.vel == pytest.approx((0.03, 0.0, 0.0))
    s = target_state(10.0 * math.pi / 2.0, p)  # w t = pi/2
    assert s.pos == pytest.approx((0.3, 0.0, 0.0), abs=1e-15)
    assert s.yaw == pytest.approx(math.pi / 2.0)
    assert s.yaw_rate == 0.1
    # yaw is wrapped to [-pi, pi): at t = 40 s, 4 rad -> 4 - 2 pi.
    assert target_state(40.0, p).yaw == pytest.approx(4.0 - 2.0 * math.pi)


def test_marker_centres_form_the_a_by_b_rectangle() -> None:
    p = TargetParams()
    c = marker_centres_board(p)
    d = lambda i, j: float(np.linalg.norm(c[i] - c[j]))  # noqa: E731
    assert d(0, 1) == pytest.approx(0.45) and d(3, 2) == pytest.approx(0.45)  # across, b
    assert d(0, 3) == pytest.approx(0.58) and d(1, 2) == pytest.approx(0.58)  # along, a
    assert d(0, 2) == pytest.approx(math.hypot(0.58, 0.45))
    # Front-left is ahead (+x) and left (-y); the ring FL, FR, RR, RL turns clockwise seen from
    # above (positive signed area in x-north, y-east axes).
    assert c[0, 0] > 0 and c[0, 1] < 0
    x, y = c[:, 0], c[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    assert area == pytest.approx(0.58 * 0.45)
    # eps = f^2 (a^2 + b^2) / z^2 with the moment sums (docs/notation.md §Feature identities): 7.9685e-7 at 2.5 m.
    f, z = 0.00304, 2.5
    u, n = f * x / z, f * y / z
    eps = float(np.sum((u - u.mean()) ** 2) + np.sum((n - n.mean()) ** 2))
    assert eps == pytest.approx(7.9685e-7, rel=1e-4)


def test_marker_corners_world_follow_pose() -> None:
    p = TargetParams()
    s = dataclasses.replace(target_state(0.0, p), pos=(1.0, -2.0, 0.0), yaw=math.radians(30.0))
    corners = marker_corners_world(s, p)
    assert corners.shape == (4, 4, 3)
    np.testing.assert_array_equal(corners[..., 2], 0.0)
    # Each black square has side marker_size, and its corners' mean is the rotated centre.
    sides = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2)
    np.testing.assert_allclose(sides, 0.15, atol=1e-12)
    c, sn = math.cos(s.yaw), math.sin(s.yaw)
    centres = marker_centres_board(p) @ np.array([[c, sn], [-sn, c]]) + np.array([1.0, -2.0])
    np.testing.assert_allclose(corners[..., :2].mean(axis=1), centres, atol=1e-12)
    # Corner 0 -> 1 (the top edge, left to right) runs along the board's +y (right) and the top
    # edge lies on the +x side (front) of the marker: the marker is upright from above.
    heading, right = np.array([c, sn]), np.array([-sn, c])
    e01 = corners[:, 1, :2] - corners[:, 0, :2]
    np.testing.assert_allclose(e01 @ right, 0.15, atol=1e-12)
    np.testing.assert_allclose((corners[:, 0, :2] - corners[:, 3, :2]) @ heading, 0.15, atol=1e-12)


def test_board_texture_has_exact_marker_geometry() -> None:
    p = TargetParams()
    ppm = 400.0
    img, length, width = board_texture(p, ppm)
    L0, W0 = board_size(p)
    assert img.dtype == np.uint8 and img.shape == (round(L0 * ppm), round(W0 * ppm))
    assert length == pytest.approx(L0, abs=0.5 / ppm) and width == pytest.approx(W0, abs=0.5 / ppm)
    dark = 1.0 - img.astype(float) / 255.0
    rows, cols = img.shape
    r = np.arange(rows) + 0.5
    c = np.arange(cols) + 0.5
    x = 0.5 * length - r / ppm  # board x of each texel row centre
    y = -0.5 * width + c / ppm
    for k, ((mx, my), mid) in enumerate(zip(marker_centres_board(p), p.marker_ids)):
        bits = marker_bits(p.dictionary, mid)
        cell_area = (p.marker_size / bits.shape[0]) ** 2
        sel_r = np.abs(x - mx) < 0.6 * p.marker_size
        sel_c = np.abs(y - my) < 0.6 * p.marker_size
        block = dark[np.ix_(sel_r, sel_c)]
        # Dark area equals the black cells' area (exact coverage, up to 8-bit rounding).
        area = block.sum() / ppm ** 2
        assert area == pytest.approx(bits.sum() * cell_area, rel=2e-3)
        # The dark-area centroid equals the centroid of the black cells laid out at the nominal
        # marker position (row 0 of the bits at the front edge): placement and orientation.
        cx = (block.sum(axis=1) @ x[sel_r]) / block.sum()
        cy = (block.sum(axis=0) @ y[sel_c]) / block.sum()
        n = bits.shape[0]
        cell = p.marker_size / n
        gx = mx + 0.5 * p.marker_size - (np.arange(n) + 0.5) * cell
        gy = my - 0.5 * p.marker_size + (np.arange(n) + 0.5) * cell
        assert cx == pytest.approx(float((bits.sum(axis=1) @ gx) / bits.sum()), abs=1e-4), k
        assert cy == pytest.approx(float((bits.sum(axis=0) @ gy) / bits.sum()), abs=1e-4), k
    # Away from the markers the board is white.
    assert img[rows // 2, cols // 2] == 255


def test_marker_bits_reject_bad_ids() -> None:
    with pytest.raises(ValueError, match="DICT_NOPE"):
        marker_bits("DICT_NOPE", 0)
    with pytest.raises(ValueError, match="marker id 50"):
        marker_bits("DICT_4X4_50", 50)
    with pytest.raises(ValueError, match="px_per_m"):
        board_texture(TargetParams(), 0.0)
