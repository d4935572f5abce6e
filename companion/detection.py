"""ArUco marker detection and point undistortion: the only cv2 importer of the companion.

Image in (mono8 (H, W) or bgr8 (H, W, 3) uint8), pixel measurements out. Pixel coordinates follow
OpenCV: column, row, pixel centres at integer coordinates. The paper's points of interest are the
marker centres, taken as the intersection of each marker's diagonals (exact under perspective for
the centre of a planar square, unlike the mean of the corners).

No paper equation lives here; features (Eq. (11)-(17)) are computed from these points in
companion/features.py.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

log = logging.getLogger(__name__)

#: Termination of the iterative undistortion: converged to 1e-9 (normalised) or 50 iterations
#: (OpenCV's default is a fixed 5 iterations, too few for strong distortion at the corners).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)


#: Sub-pixel corner refinement window: half-size at most REFINE_WIN_PX pixels and at most
#: REFINE_WIN_CELLS bit cells of the marker (OpenCV's relativeCornerRefinmentWinSize).
REFINE_WIN_PX = 3
REFINE_WIN_CELLS = 1.0

#: Pixels per bit cell when a candidate is unwarped to read its bits (OpenCV default 4). With 8,
#: 4x4 markers of 13-20 px are identified far more often at the same cost (fast renderer,
#: tilted and yawed views: 320x240 at 4 m with 0.20 m markers 79 % -> 96 % of frames with all
#: four markers; 640x480 at 5 m with 0.15 m markers 86 % -> 100 %).
PIXELS_PER_CELL = 8

#: Region of interest around the previous frame's markers (:meth:`ArucoDetector.detect_tracked`):
#: their bounding box grown by ROI_MARGIN_REL of its larger side plus ROI_MARGIN_PX on every
#: side. At 50 Hz the board moves a few pixels per frame (a 1 rad/s tilt rate is 10 px per frame
#: at 640x480); whatever leaves the region is caught by the full-frame fallback. The margin also
#: keeps ArUco's adaptive-threshold windows (<= 23 px) clear of the crop edge.
ROI_MARGIN_PX = 24
ROI_MARGIN_REL = 0.15


@dataclass(frozen=True)
class MarkerDetection:
    """Markers found in one image, in the configured ``marker_ids`` order (missing ones left out).

    ids: marker ids (N,); corners_px: (N, 4, 2) float64 (col, row), OpenCV corner order
    (top-left, top-right, bottom-right, bottom-left of the upright marker); centres_px: (N, 2)
    intersection of the diagonals.
    """

    ids: tuple[int, ...]
    corners_px: np.ndarray
    centres_px: np.ndarray

    @property
    def count(self) -> int:
        """Number of configured markers found."""
        return len(self.ids)

    def centre(self, marker_id: int) -> np.ndarray | None:
        """Centre (2,) of one marker, or None when it was not found."""
        try:
            return self.centres_px[self.ids.index(marker_id)]
        except ValueError:
            return None


def diagonal_intersection(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals c0-c2 and c1-c3 of quadrilaterals (N, 4, 2) -> (N, 2).

    A degenerate quadrilateral (parallel diagonals) falls back to the mean of its corners.
    """
    c = np.asarray(corners, dtype=float).reshape(-1, 4, 2)
    p, r = c[:, 0], c[:, 2] - c[:, 0]
    q, s = c[:, 1], c[:, 3] - c[:, 1]
    denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    qp = q - p
    ok = np.abs(denom) > 1e-12
    t = np.where(ok, (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / np.where(ok, denom, 1.0), 0.5)
    out = p + t[:, None] * r
    out[~ok] = c[~ok].mean(axis=1)
    return out


class ArucoDetector:
    """cv2.aruco.ArucoDetector for one dictionary, keeping only the configured ids.

    refine: sub-pixel corner refinement (CORNER_REFINE_SUBPIX). Duplicate detections of one id
    (e.g. a second, foreign board) are counted in ``duplicates`` and logged; the first is kept.
    """

    def __init__(self, dictionary: str, marker_ids: tuple[int, ...], refine: bool = True):
        try:
            dict_id = getattr(cv2.aruco, dictionary)
        except AttributeError:
            raise ValueError(f"unknown ArUco dictionary {dictionary!r}") from None
        ids = tuple(int(i) for i in marker_ids)
        if len(set(ids)) != len(ids) or not ids:
            raise ValueError(f"marker_ids = {marker_ids!r} must be non-empty and distinct")
        self.dictionary = dictionary
        self.marker_ids = ids
        params = cv2.aruco.DetectorParameters()
        params.perspectiveRemovePixelPerCell = PIXELS_PER_CELL
        if refine:
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            # The default window (0.3 of a bit cell, at most 5 px) is about 1 px on a 20 px
            # marker and leaves corner errors up to 1.1 px; a window of up to one cell (at most
            # 3 px) gives <= 0.32 px on the rendered board at 2.5 m and 4 m (640x480).
            params.cornerRefinementWinSize = REFINE_WIN_PX
            params.relativeCornerRefinmentWinSize = REFINE_WIN_CELLS
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dict_id), params)
        self._index = {mid: k for k, mid in enumerate(ids)}
        self.duplicates = 0
        self.roi_hits = 0        # frames answered from the region of interest alone
        self.roi_fallbacks = 0   # frames where the region missed a marker: full frame searched

    def detect_tracked(self, image: np.ndarray, previous: MarkerDetection | None) -> MarkerDetection:
        """Detect in a region around ``previous``'s markers, else in the whole image.

        When ``previous`` holds every configured marker, only its bounding box grown by
        ROI_MARGIN_REL of its larger side + ROI_MARGIN_PX is searched; if that region does not
        yield every configured marker, the whole image is searched (so the result never misses a
        marker the full-frame search would find because of the region). Corners are in
        full-image pixels either way.
        """
        gray = self._gray(image)
        if previous is not None and previous.count == len(self.marker_ids):
            c = previous.corners_px
            lo_c, hi_c = float(c[:, :, 0].min()), float(c[:, :, 0].max())
            lo_r, hi_r = float(c[:, :, 1].min()), float(c[:, :, 1].max())
            m = ROI_MARGIN_PX + ROI_MARGIN_REL * max(hi_c - lo_c, hi_r - lo_r)
            h, w = gray.shape
            c0, c1 = max(0, int(lo_c - m)), min(w, int(hi_c + m) + 2)
            r0, r1 = max(0, int(lo_r - m)), min(h, int(hi_r + m) + 2)
            if c1 - c0 >= 8 and r1 - r0 >= 8:
                det = self._detect_gray(gray[r0:r1, c0:c1], (c0, r0))
                if det.count == len(self.marker_ids):
                    self.roi_hits += 1
                    return det
                self.roi_fallbacks += 1
        return self._detect_gray(gray, (0, 0))

    def detect(self, image: np.ndarray) -> MarkerDetection:
        """Detect the configured markers in a mono8 (H, W) or bgr8 (H, W, 3) uint8 image."""
        return self._detect_gray(self._gray(image), (0, 0))

    @staticmethod
    def _gray(image: np.ndarray) -> np.ndarray:
        """The (H, W) uint8 view of a validated mono8 / bgr8 image (ValueError otherwise)."""
        if not isinstance(image, np.ndarray):
            raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
        if image.dtype != np.uint8:
            raise ValueError(f"image dtype must be uint8 (mono8 or bgr8), got {image.dtype}")
        if image.ndim == 3 and image.shape[2] == 3:
            gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
            gray = image.reshape(image.shape[0], image.shape[1])
        else:
            raise ValueError(f"image shape must be (H, W) mono8 or (H, W, 3) bgr8, got {image.shape}")
        if gray.shape[0] < 8 or gray.shape[1] < 8:
            raise ValueError(f"image of shape {image.shape} is too small to hold a marker")
        return gray

    def _detect_gray(self, gray: np.ndarray, offset: tuple[int, int]) -> MarkerDetection:
        """detectMarkers on a (sub-)image whose pixel (0, 0) is image pixel ``offset`` (col, row)."""
        corners, ids, _ = self._detector.detectMarkers(np.ascontiguousarray(gray))
        found: dict[int, np.ndarray] = {}
        if ids is not None:
            for c, mid in zip(corners, ids.reshape(-1)):
                mid = int(mid)
                if mid not in self._index:
                    continue
                if mid in found:
                    self.duplicates += 1
                    log.warning("marker id %d detected twice; keeping the first (%d duplicates so far)",
                                mid, self.duplicates)
                    continue
                found[mid] = np.asarray(c, dtype=float).reshape(4, 2)
        order = [mid for mid in self.marker_ids if mid in found]
        corners_px = (np.stack([found[m] for m in order]) if order else np.zeros((0, 4, 2)))
        if offset != (0, 0):
            corners_px += offset
        return MarkerDetection(ids=tuple(order), corners_px=corners_px,
                               centres_px=diagonal_intersection(corners_px))


def undistort_points(points_px: np.ndarray, camera_matrix: np.ndarray,
                     dist_coeffs: np.ndarray) -> np.ndarray:
    """Distorted pixel coordinates (N, 2) -> ideal (undistorted) pixel coordinates (N, 2).

    cv2.undistortPoints with P = camera_matrix, iterated to convergence. dist_coeffs in OpenCV's
    order (k1, k2, p1, p2[, k3[, k4, k5, k6[, ...]]]); empty or all-zero means no distortion.
    """
    pts = np.asarray(points_px, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points_px must have shape (N, 2), got {pts.shape}")
    K = np.asarray(camera_matrix, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"camera_matrix must be 3x3, got shape {K.shape}")
    dist = np.asarray(dist_coeffs, dtype=float).reshape(-1)
    if dist.size not in (0, 4, 5, 8, 12, 14):
        raise ValueError(f"dist_coeffs must have 0, 4, 5, 8, 12 or 14 values, got {dist.size}")
    if pts.shape[0] == 0 or dist.size == 0 or not dist.any():
        return pts.copy()
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist, P=K, criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)
