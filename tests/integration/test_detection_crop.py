"""The full search's content crop (companion.detection.content_window, ArucoDetector.content_crop).

Oracle: the same detector without the crop (the whole frame through OpenCV), on frames with four
markers, a board cut by the image edge, a board in an image corner, no board, and a noisy image.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from companion.detection import ArucoDetector, content_window
from flightcore.config import CameraParams, TargetParams
from flightcore.frames import quat_from_euler
from sim.camera import FastRenderer
from sim.target import target_state

pytestmark = pytest.mark.integration

TP = TargetParams()
CAM = CameraParams()
TGT = target_state(5.0, TP)

# (north offset, east offset, height) of the vehicle from the target [m]; at 2.5 m the 640x480
# view is 3.0 m x 2.3 m on the ground, so a 0.9 m / 1.1 m offset cuts the board at the image edge.
VIEWS = {
    "four_tilted_2.5m": (0.1, -0.05, 2.5),
    "four_4m": (-0.2, 0.3, 4.0),
    "two_at_edge": (0.9, 0.0, 2.5),
    "one_at_edge": (1.1, 0.0, 2.5),
    "image_corner": (1.0, 1.3, 2.5),
    "none": (3.0, 0.0, 2.5),
}
FOUND = {"four_tilted_2.5m": 4, "four_4m": 4, "two_at_edge": 2, "one_at_edge": 1, "image_corner": 2, "none": 0}


def _render(view: str, cam: CameraParams = CAM) -> np.ndarray:
    dn, de, z = VIEWS[view]
    return FastRenderer(cam, TP).render((TGT.pos[0] + dn, TGT.pos[1] + de, -z),
                                        quat_from_euler(0.05, -0.04, TGT.yaw + 0.8), TGT)


@pytest.mark.parametrize("view", list(VIEWS))
def test_cropped_search_equals_the_whole_frame(view) -> None:
    img = _render(view)
    full = ArucoDetector(TP.dictionary, TP.marker_ids, content_crop=False).detect(img)
    crop = ArucoDetector(TP.dictionary, TP.marker_ids).detect(img)
    assert full.count == FOUND[view], f"{view}: the view no longer shows {FOUND[view]} markers"
    assert crop.ids == full.ids
    # Same pixels, same candidates: only float32 rounding of the shifted coordinates differs
    # (measured <= 4.6e-5 px over these views).
    np.testing.assert_allclose(crop.corners_px, full.corners_px, atol=1e-3)


def test_noisy_image_is_searched_whole() -> None:
    cam = dataclasses.replace(CAM, noise_std=2.0, blur_px=0.7, noise_seed=3)
    img = _render("two_at_edge", cam)
    assert content_window(img, 24) == (0, 0, 640, 480)  # noise: every pixel is "content"
    full = ArucoDetector(TP.dictionary, TP.marker_ids, content_crop=False).detect(img)
    crop = ArucoDetector(TP.dictionary, TP.marker_ids).detect(img)
    assert crop.ids == full.ids and full.count == 2
    np.testing.assert_allclose(crop.corners_px, full.corners_px, atol=1e-9)


def test_uniform_image_is_answered_without_opencv() -> None:
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    empty = det.detect(np.full((480, 640), 150, np.uint8))
    assert empty.count == 0 and empty.corners_px.shape == (0, 4, 2) and det.uniform_frames == 1
    # One pixel off the background value is content: searched (and holds no marker).
    img = np.full((480, 640), 150, np.uint8)
    img[100, 200] = 0
    assert det.detect(img).count == 0 and det.uniform_frames == 1


def test_content_window_bounds_every_non_background_pixel() -> None:
    img = np.full((240, 320), 90, np.uint8)
    img[50:61, 100:131] = 255
    img[70, 20] = 89
    c0, r0, c1, r1 = content_window(img, 0)
    assert (c0, r0, c1, r1) == (20, 50, 131, 71)
    outside = img.copy()
    outside[r0:r1, c0:c1] = 90
    assert (outside == 90).all()
    # Padding grows every side and is clipped to the image.
    assert content_window(img, 30) == (0, 20, 161, 101)
    assert content_window(np.full((20, 20), 7, np.uint8), 5) is None


def test_background_value_is_the_corner_median() -> None:
    # A bright patch in one image corner is content, not background: the window holds it.
    img = np.full((240, 320), 150, np.uint8)
    img[:40, :60] = 255
    img[200, 300] = 10
    assert content_window(img, 0) == (0, 0, 301, 201)
    # Three corners different from the rest: the majority of corners names the background,
    # so the window is the whole image (still correct, no saving).
    img = np.full((240, 320), 150, np.uint8)
    img[0, 0] = img[0, -1] = img[-1, 0] = 20
    assert content_window(img, 0) == (0, 0, 320, 240)


def _small_marker_image(shape: tuple[int, int], side_px: int) -> np.ndarray:
    """Uniform image with one crisp DICT_4X4_50 marker id 0 (side_px wide, white quiet zone)."""
    img = np.full(shape, 150, np.uint8)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    m = cv2.aruco.generateImageMarker(d, 0, side_px)
    r, c = shape[0] // 2, shape[1] // 2
    img[r - side_px:r + 2 * side_px, c - side_px:c + 2 * side_px] = 255
    img[r:r + side_px, c:c + side_px] = m
    return img


def test_crop_keeps_the_whole_image_perimeter_limits() -> None:
    """OpenCV's perimeter limits are fractions of the searched image's larger side: a 12 px
    marker (perimeter 48 px) is below the limit of a 2000 px wide image (0.03 x 2000 = 60 px) but
    above that of its ~80 px content crop. The crop must reject what the whole image rejects."""
    det = ArucoDetector(TP.dictionary, (0,))
    whole = ArucoDetector(TP.dictionary, (0,), content_crop=False)
    assert det.detect(_small_marker_image((200, 200), 12)).ids == (0,)  # found where it may be
    wide = _small_marker_image((200, 2000), 12)
    assert whole.detect(wide).count == 0
    assert det.detect(wide).count == 0


def test_cropped_search_on_rotated_views(rng) -> None:
    """Tilted and yawed views at 2.5-5 m: the cropped search finds what the whole frame finds."""
    r = FastRenderer(CAM, TP)
    full = ArucoDetector(TP.dictionary, TP.marker_ids, content_crop=False)
    crop = ArucoDetector(TP.dictionary, TP.marker_ids)
    for k in range(10):
        tgt = target_state(1.3 * k, TP)
        z = 2.5 + 0.25 * k
        pos = (tgt.pos[0] + rng.uniform(-0.4, 0.4), tgt.pos[1] + rng.uniform(-0.4, 0.4), -z)
        img = r.render(pos, quat_from_euler(*rng.uniform(-0.08, 0.08, 2), rng.uniform(-math.pi, math.pi)), tgt)
        a, b = full.detect(img), crop.detect(img)
        assert a.ids == b.ids
        np.testing.assert_allclose(b.corners_px, a.corners_px, atol=1e-3)
