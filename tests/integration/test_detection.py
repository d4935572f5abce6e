"""ArUco detection and point undistortion (companion/detection.py)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from companion.detection import ArucoDetector, MarkerDetection, diagonal_intersection, undistort_points
from flightcore.config import CameraParams, TargetParams
from flightcore.frames import quat_from_euler
from sim.camera import FastRenderer, intrinsics, mount_rotation, project_points
from sim.target import board_to_world, marker_centres_board, marker_corners_world, target_state

pytestmark = pytest.mark.integration

TP = TargetParams()
CAM = CameraParams()
TGT = target_state(5.0, TP)
POS = (TGT.pos[0] + 0.1, TGT.pos[1] - 0.05, -2.5)
QUAT = quat_from_euler(math.radians(5.0), math.radians(-4.0), 0.8)


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return FastRenderer(CAM, TP).render(POS, QUAT, TGT)


def test_detects_all_markers_in_configured_order(image) -> None:
    det = ArucoDetector(TP.dictionary, (3, 1, 0, 2)).detect(image)
    assert det.ids == (3, 1, 0, 2)
    assert det.corners_px.shape == (4, 4, 2) and det.centres_px.shape == (4, 2)
    assert det.count == 4
    # Each centre is where the marker's true centre projects (perspective-exact diagonal
    # intersection): measured max 0.05 px on this tilted view.
    true_c, _ = project_points(board_to_world(marker_centres_board(TP), TGT), POS, QUAT,
                               mount_rotation(CAM), intrinsics(CAM))
    order = [TP.marker_ids.index(i) for i in det.ids]
    assert np.abs(det.centres_px - true_c[order]).max() < 0.2
    np.testing.assert_allclose(det.centre(0), det.centres_px[2])
    assert det.centre(7) is None


def test_keeps_only_configured_ids(image) -> None:
    assert ArucoDetector(TP.dictionary, (10, 11, 12, 13)).detect(image).count == 0
    partial = ArucoDetector(TP.dictionary, (2, 0, 42)).detect(image)
    assert partial.ids == (2, 0)
    # Another dictionary does not see 4x4 markers.
    assert ArucoDetector("DICT_6X6_50", TP.marker_ids).detect(image).count == 0


def test_bgr_and_mono_give_the_same_corners(image) -> None:
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    a = det.detect(image)
    b = det.detect(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    c = det.detect(image[:, :, None])
    assert a.ids == b.ids == c.ids == TP.marker_ids
    np.testing.assert_allclose(a.corners_px, b.corners_px, atol=1e-6)
    np.testing.assert_allclose(a.corners_px, c.corners_px, atol=1e-6)


def test_refinement_improves_corners(image) -> None:
    ref, _ = project_points(marker_corners_world(TGT, TP).reshape(-1, 3), POS, QUAT,
                            mount_rotation(CAM), intrinsics(CAM))
    ref = ref.reshape(4, 4, 2)
    fine = ArucoDetector(TP.dictionary, TP.marker_ids, refine=True).detect(image)
    coarse = ArucoDetector(TP.dictionary, TP.marker_ids, refine=False).detect(image)
    e_fine = np.abs(fine.corners_px - ref).max()
    e_coarse = np.abs(coarse.corners_px - ref).max()
    # Measured: 0.30 px refined (to convergence), 0.95 px from the contour polygon alone.
    assert e_fine < 0.5 and e_fine < e_coarse


def test_empty_image_gives_empty_detection() -> None:
    det = ArucoDetector(TP.dictionary, TP.marker_ids).detect(np.full((480, 640), 150, np.uint8))
    assert isinstance(det, MarkerDetection)
    assert det.ids == () and det.corners_px.shape == (0, 4, 2) and det.centres_px.shape == (0, 2)


@pytest.mark.parametrize("bad, match", [
    (np.zeros((480, 640), np.float32), "dtype must be uint8"),
    (np.zeros((480, 640), np.uint16), "dtype must be uint8"),
    (np.zeros((480, 640, 4), np.uint8), r"shape must be .*got \(480, 640, 4\)"),
    (np.zeros((2, 480, 640, 3), np.uint8), "shape must be"),
    (np.zeros((640,), np.uint8), "shape must be"),
    (np.zeros((4, 4), np.uint8), "too small"),
    ([[0, 1], [2, 3]], "numpy array, got list"),
])
def test_rejects_bad_images(bad, match) -> None:
    with pytest.raises(ValueError, match=match):
        ArucoDetector(TP.dictionary, TP.marker_ids).detect(bad)


def test_rejects_bad_configuration() -> None:
    with pytest.raises(ValueError, match="DICT_9X9"):
        ArucoDetector("DICT_9X9", TP.marker_ids)
    with pytest.raises(ValueError, match="distinct"):
        ArucoDetector(TP.dictionary, (1, 1, 2, 3))


def test_diagonal_intersection_is_the_projected_centre() -> None:
    # A square under a strong homography: the diagonals still meet at the image of its centre,
    # the corner mean does not.
    H = np.array([[1.2, 0.3, 50.0], [-0.2, 0.9, 80.0], [0.002, -0.0015, 1.0]])
    sq = np.array([[0, 0], [100, 0], [100, 100], [0, 100]], float)
    img = cv2.perspectiveTransform(sq[None], H)[0]
    centre = cv2.perspectiveTransform(np.array([[[50.0, 50.0]]]), H)[0, 0]
    np.testing.assert_allclose(diagonal_intersection(img[None])[0], centre, atol=1e-9)
    assert np.linalg.norm(img.mean(axis=0) - centre) > 1.0
    # Degenerate quadrilateral (all corners on a line): the corner mean, not a crash.
    line = np.array([[[0, 0], [1, 1], [2, 2], [3, 3]]], float)
    np.testing.assert_allclose(diagonal_intersection(line)[0], (1.5, 1.5))


def test_undistort_recovers_ideal_pixels() -> None:
    K = intrinsics(CAM).matrix
    # Wide-angle barrel distortion with tangential terms (k1, k2, p1, p2, k3).
    dist = np.array([-0.32, 0.12, 0.0012, -0.0008, -0.02])
    cols, rows = np.meshgrid(np.linspace(0, 639, 17), np.linspace(0, 479, 13))
    ideal = np.column_stack([cols.ravel(), rows.ravel()])
    # Ideal pixels -> rays at Z = 1 -> distorted pixels through OpenCV's forward model.
    rays = np.column_stack([(ideal - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(len(ideal))])
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, dist)
    distorted = distorted.reshape(-1, 2)
    assert np.abs(distorted - ideal).max() > 40.0  # the distortion is strong at the corners
    out = undistort_points(distorted, K, dist)
    # Measured max 1.3e-9 px over the grid, with up to 48 px of distortion at the image corners
    # (OpenCV's default fixed 5 iterations leave 0.075 px).
    assert np.abs(out - ideal).max() < 0.05
    # No distortion: identity.
    np.testing.assert_allclose(undistort_points(ideal, K, np.zeros(5)), ideal)
    np.testing.assert_allclose(undistort_points(ideal, K, np.zeros(0)), ideal)
    assert undistort_points(np.zeros((0, 2)), K, dist).shape == (0, 2)


@pytest.mark.parametrize("pts, K, dist, match", [
    (np.zeros((3, 3)), np.eye(3), np.zeros(5), "points_px must have shape"),
    (np.zeros((3, 2)), np.eye(4), np.zeros(5), "camera_matrix must be 3x3"),
    (np.zeros((3, 2)), np.eye(3), np.zeros(3), "0, 4, 5, 8, 12 or 14 values, got 3"),
])
def test_undistort_rejects_bad_shapes(pts, K, dist, match) -> None:
    with pytest.raises(ValueError, match=match):
        undistort_points(pts, K, dist)


def test_small_markers_are_found() -> None:
    """docs/architecture.md §Design numbers: a marker >= 16 px wide is found 98-100 % of the time. 0.15 m markers at 5 m
    (15.9 px at 640x480), tilted and yawed views of the moving target, seeded poses."""
    rng = np.random.default_rng(2)
    renderer = FastRenderer(CAM, TP)
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    n, all_four = 60, 0
    for k in range(n):
        tgt = target_state(0.37 * k, TP)
        pos = (tgt.pos[0] + rng.uniform(-0.2, 0.2), tgt.pos[1] + rng.uniform(-0.2, 0.2), -5.0)
        q_NB = quat_from_euler(*rng.uniform(-0.05, 0.05, 2), rng.uniform(-3.0, 3.0))
        all_four += det.detect(renderer.render(pos, q_NB, tgt)).count == 4
    # Measured 60/60 (OpenCV's default 4 px per cell for the bit read-out: 49/60).
    assert all_four >= 59
