"""Pinhole model, visibility count and the fast renderer's geometry (sim/camera.py)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from flightcore.config import CameraParams, TargetParams
from flightcore.frames import quat_from_euler
from sim.camera import (FastRenderer, board_plane_homography, intrinsics, make_renderer,
                        markers_in_view, mount_rotation, project_points)
from sim.target import board_size, target_state

LEVEL = (1.0, 0.0, 0.0, 0.0)


def test_paper_intrinsics() -> None:
    K = intrinsics(CameraParams())
    # f W / sensor_w = 3.04 mm * 640 / 3.68 mm; square pixels for the Pi camera v2.
    assert K.fx == pytest.approx(528.6957, abs=1e-4) and K.fy == pytest.approx(528.6957, abs=1e-4)
    assert (K.cx, K.cy) == (319.5, 239.5)
    assert K.width == 640 and K.height == 480
    np.testing.assert_array_equal(K.matrix, [[K.fx, 0, 319.5], [0, K.fy, 239.5], [0, 0, 1]])
    # Half the image width (to the pixel edge) subtends half the sensor: atan(1.84 / 3.04).
    assert math.degrees(2 * math.atan((K.width / 2) / K.fx)) == pytest.approx(62.36, abs=0.01)


def test_projection_axes_follow_frd() -> None:
    K = intrinsics(CameraParams())
    d = (1.0, 2.0, -3.0)
    pts = np.array([[1.0, 2.0, 0.0],      # straight below
                    [1.5, 2.0, 0.0],      # 0.5 m ahead (north, body x at yaw 0)
                    [1.0, 2.5, 0.0],      # 0.5 m right (east)
                    [1.0, 2.0, -4.0]])    # above the camera
    px, z = project_points(pts, d, LEVEL, np.eye(3), K)
    np.testing.assert_allclose(z[:3], 3.0)
    assert z[3] == pytest.approx(-1.0) and np.isnan(px[3]).all()
    np.testing.assert_allclose(px[0], (319.5, 239.5))
    np.testing.assert_allclose(px[1], (319.5 + K.fx * 0.5 / 3.0, 239.5))  # forward -> column
    np.testing.assert_allclose(px[2], (319.5, 239.5 + K.fy * 0.5 / 3.0))  # right -> row
    # Yaw 90 deg: body x points east, so the east point is now "ahead" (column).
    px, _ = project_points(pts[2:3], d, quat_from_euler(0, 0, math.pi / 2), np.eye(3), K)
    np.testing.assert_allclose(px[0], (319.5 + K.fx * 0.5 / 3.0, 239.5), atol=1e-9)
    # Pitch +5 deg (nose up): the optical axis tilts forward-up, the point below moves aft (left).
    px, z = project_points(pts[0:1], d, quat_from_euler(0, math.radians(5), 0), np.eye(3), K)
    np.testing.assert_allclose(px[0], (319.5 - K.fx * math.tan(math.radians(5)), 239.5), atol=1e-9)
    assert z[0] == pytest.approx(3.0 * math.cos(math.radians(5)))
    # Metric image coordinates of Eq. (11): u = f X / Z = f (col - cx) / fx.
    f = CameraParams().focal_length
    assert f * (px[0, 0] - K.cx) / K.fx == pytest.approx(-f * math.tan(math.radians(5)))


def test_mount_rotation_rotates_the_image() -> None:
    # A camera mounted yawed by +90 deg in the body: camera x = body y (right).
    cam = CameraParams(mount_rpy=(0.0, 0.0, math.pi / 2))
    K = intrinsics(cam)
    px, _ = project_points(np.array([[0.0, 0.5, 0.0]]), (0.0, 0.0, -2.0), LEVEL,
                           mount_rotation(cam), K)
    np.testing.assert_allclose(px[0], (319.5 + K.fx * 0.25, 239.5), atol=1e-9)


def test_markers_in_view_counts() -> None:
    cam, tp = CameraParams(), TargetParams()
    tgt = target_state(0.0, tp)
    tx, ty = tgt.pos[0], tgt.pos[1]
    assert markers_in_view((tx, ty, -2.5), LEVEL, tgt, cam, tp) == 4
    assert markers_in_view((tx, ty, -4.0), LEVEL, tgt, cam, tp) == 4
    assert markers_in_view((tx + 10.0, ty, -2.5), LEVEL, tgt, cam, tp) == 0
    assert markers_in_view((tx, ty, 0.5), LEVEL, tgt, cam, tp) == 0  # below the ground plane
    # The image half-width covers 2.5 m * 1.84 / 3.04 = 1.513 m ahead: put the board centre on the
    # image's front edge, so only the rear pair of markers (x = -0.29 m) is inside.
    half = 2.5 * cam.sensor_size[0] / 2 / cam.focal_length
    assert markers_in_view((tx - half, ty, -2.5), LEVEL, tgt, cam, tp) == 2
    # Board centre 0.25 m inside the right (row) edge: the right pair's outer edges
    # (0.225 + 0.075 m from the centre) are 0.05 m beyond it, the left pair is inside.
    half_n = 2.5 * cam.sensor_size[1] / 2 / cam.focal_length
    assert markers_in_view((tx, ty - half_n + 0.25, -2.5), LEVEL, tgt, cam, tp) == 2
    # One marker only: the front-left marker 0.2 m inside the image's rear-right corner, its
    # neighbours 0.58 m aft and 0.45 m right of it beyond the edges.
    pos = (tx + 0.29 + half - 0.2, ty - 0.225 - half_n + 0.2, -2.5)
    assert markers_in_view(pos, LEVEL, tgt, cam, tp) == 1


def test_visibility_and_homography_agree_with_the_point_projection() -> None:
    """The plain-float homography path (MarkerVisibility, FastRenderer) against project_points
    (numpy, R_NC from flightcore.frames) over random poses, tilted mounts included."""
    from sim.camera import MarkerVisibility
    from sim.target import board_to_world, marker_corners_board

    rng = np.random.default_rng(7)
    tp = TargetParams()
    counts = set()
    for i in range(300):
        cam = CameraParams(mount_rpy=(0.0, 0.0, 0.0) if i % 2 else tuple(rng.uniform(-0.2, 0.2, 3)))
        K, R_BC = intrinsics(cam), mount_rotation(cam)
        tgt = target_state(float(rng.uniform(0, 60)), tp)
        pos = (tgt.pos[0] + rng.uniform(-2.5, 2.5), tgt.pos[1] + rng.uniform(-2.5, 2.5), -rng.uniform(1.0, 6.0))
        q_NB = quat_from_euler(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi))
        corners = board_to_world(marker_corners_board(tp).reshape(-1, 2), tgt)
        px, z = project_points(corners, pos, q_NB, R_BC, K)
        with np.errstate(invalid="ignore"):
            inside = ((z > 1e-3) & (px[:, 0] >= -0.5) & (px[:, 0] <= K.width - 0.5)
                      & (px[:, 1] >= -0.5) & (px[:, 1] <= K.height - 0.5))
        expected = int(inside.reshape(4, 4).all(axis=1).sum())
        assert MarkerVisibility(cam, tp).count(pos, q_NB, tgt) == expected
        counts.add(expected)
        G = board_plane_homography(pos, q_NB, R_BC, K, tgt)
        h = np.column_stack((marker_corners_board(tp).reshape(-1, 2), np.ones(16))) @ G.T
        np.testing.assert_allclose(h[:, 2], z, rtol=1e-12, atol=1e-12)
        ok = z > 1e-3
        np.testing.assert_allclose(h[ok, :2] / h[ok, 2:], px[ok], rtol=1e-12, atol=1e-9)
    assert counts == {0, 1, 2, 3, 4}   # every partial-view case was exercised


def _raycast_board_mask(cam: CameraParams, tp: TargetParams, pos, q_NB, target) -> np.ndarray:
    """Pixels whose ray meets the board rectangle in front of the camera (brute force)."""
    K = intrinsics(cam)
    G = board_plane_homography(pos, q_NB, mount_rotation(cam), K, target)
    cols, rows = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    q = np.linalg.solve(G, np.stack([cols.ravel(), rows.ravel(), np.ones(cols.size)]))
    x, y, w = q
    length, width = board_size(tp)
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = (w > 0) & (np.abs(x / w) < length / 2) & (np.abs(y / w) < width / 2)
    return inside.reshape(K.height, K.width)


@pytest.mark.parametrize("pos, rpy", [
    ((0.1, 0.2, -2.5), (0.07, -0.05, 0.6)),
    # 5 cm above the board, looking forward 20 deg below the horizon: the aft half of the board
    # is behind the camera and a plain warpPerspective mirrors it into the image (27 360 ghost
    # pixels measured without the horizon mask).
    ((0.0, 0.3, -0.05), (0.0, math.radians(70.0), 0.0)),
])
def test_fast_renderer_covers_exactly_the_board(pos, rpy) -> None:
    cam = CameraParams(background=0)
    tp = TargetParams()
    tgt = target_state(0.0, tp)
    q = quat_from_euler(*rpy)
    img = FastRenderer(cam, tp).render(pos, q, tgt)
    assert img.shape == (480, 640) and img.dtype == np.uint8
    truth = _raycast_board_mask(cam, tp, pos, q, tgt)
    rendered = img > 0  # background 0; the board is white except its black marker cells
    # Marker cells are black too: compare only where the ray-cast says background, and require
    # the board's white margin to be rendered. Edge pixels are partially covered: allow a
    # 1-pixel band (measured: 0 wrong pixels beyond it for both poses; 91 % and 99.95 % of the
    # pixels inside are non-black, the rest are marker cells).
    import cv2

    band = cv2.dilate(truth.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & \
        ~cv2.erode(truth.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert not (rendered & ~truth & ~band).any()  # nothing drawn outside the board (no ghost)
    assert truth.sum() > 1000
    assert rendered[truth & ~band].mean() > 0.8  # the board is drawn where it is


def test_fast_renderer_blank_when_board_behind_or_above() -> None:
    cam, tp = CameraParams(), TargetParams()
    tgt = target_state(0.0, tp)
    r = FastRenderer(cam, tp)
    upside_down = quat_from_euler(math.pi, 0.0, 0.0)
    assert (r.render((0.0, 0.3, -2.5), upside_down, tgt) == cam.background).all()
    assert (r.render((0.0, 0.3, 1.0), LEVEL, tgt) == cam.background).all()


def test_noise_is_seeded_and_has_the_configured_std() -> None:
    tp = TargetParams()
    tgt = target_state(0.0, tp)
    cam = CameraParams(noise_std=4.0, noise_seed=7)
    pose = ((0.0, 0.3, -2.5), LEVEL)
    a = FastRenderer(cam, tp).render(*pose, tgt)
    b = FastRenderer(cam, tp).render(*pose, tgt)
    c = FastRenderer(dataclasses.replace(cam, noise_seed=8), tp).render(*pose, tgt)
    np.testing.assert_array_equal(a, b)
    assert (a != c).mean() > 0.5
    clean = FastRenderer(dataclasses.replace(cam, noise_std=0.0), tp).render(*pose, tgt)
    bg = clean == cam.background
    diff = a[bg].astype(float) - cam.background
    # 8-bit rounding adds 1/12 grey level^2 of variance: sqrt(16 + 1/12) = 4.01.
    assert diff.std() == pytest.approx(4.01, rel=0.03)
    assert abs(diff.mean()) < 0.05


def test_make_renderer_errors() -> None:
    cam, tp = CameraParams(), TargetParams()
    assert isinstance(make_renderer("fast", cam, tp), FastRenderer)
    with pytest.raises(ValueError, match="workers"):
        make_renderer("pybullet", cam, tp, workers=0)
    with pytest.raises(ValueError, match="'opengl'"):
        make_renderer("opengl", cam, tp)


def test_render_rejects_bad_poses() -> None:
    cam, tp = CameraParams(), TargetParams()
    r = FastRenderer(cam, tp)
    tgt = target_state(0.0, tp)
    with pytest.raises(ValueError, match="nan"):
        r.render((0.0, float("nan"), -2.5), LEVEL, tgt)
    with pytest.raises(ValueError, match="zero norm"):
        r.render((0.0, 0.0, -2.5), (0.0, 0.0, 0.0, 0.0), tgt)
    with pytest.raises(ValueError, match="inf"):
        r.render((0.0, 0.0, -2.5), LEVEL, dataclasses.replace(tgt, yaw=math.inf))
