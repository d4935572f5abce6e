"""Region-of-interest detection (ArucoDetector.detect_tracked) against the full-frame search."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.detection import ArucoDetector, MarkerDetection
from flightcore.config import CameraParams, TargetParams
from flightcore.frames import quat_from_euler
from sim.camera import FastRenderer
from sim.target import target_state

pytestmark = pytest.mark.integration

TP = TargetParams()
CAM = CameraParams()


def _frames(n: int = 12) -> list[np.ndarray]:
    """A short track of the moving target seen from a tilted, yawing vehicle at 2.3-2.7 m."""
    r = FastRenderer(CAM, TP)
    out = []
    for k in range(n):
        tgt = target_state(0.5 * k, TP)
        pos = (tgt.pos[0] + 0.15 * math.sin(k), tgt.pos[1] - 0.1 * math.cos(k), -2.5 + 0.2 * math.sin(0.7 * k))
        out.append(r.render(pos, quat_from_euler(math.radians(3 * math.sin(k)), math.radians(-2.0), 0.3 * k), tgt))
    return out


def test_roi_gives_the_full_frame_corners() -> None:
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    frames = _frames()
    prev = None
    for img in frames:
        full = det.detect(img)
        tracked = det.detect_tracked(img, prev)
        assert full.count == 4 and tracked.ids == full.ids
        # Same pixels, refinement to convergence: the region (single threshold window at these
        # 30+ px markers) changes only rounding (measured 2.0e-4 px).
        np.testing.assert_allclose(tracked.corners_px, full.corners_px, atol=1e-3)
        prev = tracked
    # Frame 0 has no previous detection; the frames are 0.5 s apart, so a few may fall back.
    assert det.roi_hits + det.roi_fallbacks == len(frames) - 1
    assert det.roi_hits >= 1


def test_roi_that_misses_a_marker_falls_back_to_the_full_frame() -> None:
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    img = _frames(1)[0]
    full = det.detect(img)
    # A previous detection 120 px to the left: the region holds part of the board at most.
    shifted = MarkerDetection(full.ids, full.corners_px - (120.0, 0.0), full.centres_px - (120.0, 0.0))
    tracked = det.detect_tracked(img, shifted)
    assert det.roi_fallbacks == 1 and det.roi_hits == 0
    assert tracked.ids == full.ids
    np.testing.assert_allclose(tracked.corners_px, full.corners_px, atol=1e-9)


def test_incomplete_previous_detection_searches_the_full_frame() -> None:
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    img = _frames(1)[0]
    full = det.detect(img)
    three = MarkerDetection(full.ids[:3], full.corners_px[:3], full.centres_px[:3])
    tracked = det.detect_tracked(img, three)
    assert det.roi_hits == det.roi_fallbacks == 0
    assert tracked.ids == full.ids
    # A marker outside every region is not found by either; the empty image gives nothing.
    empty = det.detect_tracked(np.full((480, 640), 150, np.uint8), full)
    assert empty.count == 0 and det.roi_fallbacks == 1


def test_tracked_rejects_bad_images() -> None:
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    with pytest.raises(ValueError, match="dtype"):
        det.detect_tracked(np.zeros((480, 640), np.float32), None)


def _track(heights: np.ndarray) -> list[np.ndarray]:
    """The moving target seen from a tilted, yawing vehicle at the given heights, 20 ms apart."""
    r = FastRenderer(CAM, TP)
    out = []
    for k, z in enumerate(heights):
        t = 0.02 * k
        tgt = target_state(5.0 + t, TP)
        pos = (tgt.pos[0] + 0.2 * math.sin(3 * t), tgt.pos[1] - 0.15 * math.cos(2 * t), -float(z))
        q_NB = quat_from_euler(math.radians(3 * math.sin(5 * t)), math.radians(-2.0 + 2 * math.cos(4 * t)),
                               0.6 + 1.5 * t)
        out.append(r.render(pos, q_NB, tgt))
    return out


def test_tracked_search_finds_what_the_full_search_finds_from_2_5_to_5_m() -> None:
    """The guarantee of detect_tracked, over a climb from 2.5 m to 5 m (markers 32 px -> 16 px wide): the
    single-window region above ROI_FAST_MIN_SIDE_PX, three windows below it, the full search on a
    miss. Every frame: the same ids and corners as the full search."""
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    full = ArucoDetector(TP.dictionary, TP.marker_ids)
    prev = None
    frames = _track(np.linspace(2.5, 5.0, 60))
    for k, img in enumerate(frames):
        ref = full.detect(img)
        tracked = det.detect_tracked(img, prev)
        assert tracked.ids == ref.ids, f"frame {k}"
        # Refinement to convergence: the single window's contours give the three windows'
        # corners (measured max 1.8e-4 px over the track).
        np.testing.assert_allclose(tracked.corners_px, ref.corners_px, atol=1e-3)
        prev = tracked
    # The single window searches the region while the shortest previous marker side is >= 18 px
    # (up to ~4.3 m here; measured 42 of 59 region searches), three windows the rest; measured
    # 59 hits, no fallback.
    assert det.roi_hits + det.roi_fallbacks == len(frames) - 1
    assert 35 <= det.roi_fast <= 50
    assert det.roi_hits >= 55
