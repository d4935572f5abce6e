"""Moving target: trajectory of the board centre and the ArUco marker board (geometry + texture).

Paper Section V: the target moves on the ground plane (NED z = 0) along
x = a_x sin(w t), y = a_y cos(w t) with heading psi_t = psi_0 + psi_rate t. Its velocity and
acceleration are the analytic derivatives; they are the paper's kappa (Eq. (10), after rotation
into the virtual frame by the consumer) and its derivative.

Board frame: origin at the board centre, x along the target heading (long side), y to the right,
z down (NED-aligned when the heading is 0). The four points of interest of the paper
(docs/notation.md §Feature identities:
a rectangle a x b = 0.58 x 0.45 m, which gives eps_d = 7.9685e-7 at z_d = 2.5 m) are
the marker centres, in ``marker_ids`` order: front-left (+a/2, -b/2), front-right (+a/2, +b/2),
rear-right (-a/2, +b/2), rear-left (-a/2, -b/2). Each marker is a black-bordered ArUco square of
side ``marker_size`` from ``dictionary``, upright when seen from above (looking along +z with x
"up" and y "right", as on a north-up map), i.e. its top edge points to the board's +x.

Pure functions of explicit inputs; cv2 is used only to read the marker bit patterns.
"""

from __future__ import annotations

import math

import numpy as np

from flightcore.config import TargetParams
from flightcore.frames import wrap_angle
from flightcore.state import TargetState

#: White margin between a marker's outer edge and the board edge, as a fraction of the marker
#: side (ArUco needs a light quiet zone around the black border).
BOARD_MARGIN = 0.5


def target_state(t: float, p: TargetParams) -> TargetState:
    """Target state at time t [s]: board-centre position, velocity, acceleration (NED), heading.

    x = a_x sin(w t), y = a_y cos(w t), z = 0; yaw = wrap(yaw0 + yaw_rate t) in [-pi, pi)
    (yaw_rate is the constant, unwrapped rate).
    """
    w = p.omega
    s, c = math.sin(w * t), math.cos(w * t)
    ax, ay = p.amplitude_x, p.amplitude_y
    pos = (ax * s, ay * c, 0.0)
    vel = (ax * w * c, -ay * w * s, 0.0)
    acc = (-ax * w * w * s, -ay * w * w * c, 0.0)
    yaw = wrap_angle(p.yaw0 + p.yaw_rate * t)
    return TargetState(t=float(t), pos=pos, vel=vel, acc=acc, yaw=yaw, yaw_rate=p.yaw_rate)


def marker_centres_board(p: TargetParams) -> np.ndarray:
    """Marker centres in the board frame [m], (4, 2), rows in ``marker_ids`` order (FL, FR, RR, RL)."""
    ha, hb = 0.5 * p.board_length, 0.5 * p.board_width
    return np.array([[ha, -hb], [ha, hb], [-ha, hb], [-ha, -hb]])


def _marker_corner_offsets(size: float) -> np.ndarray:
    """Corners of an upright marker relative to its centre, board frame (4, 2).

    OpenCV order (top-left, top-right, bottom-right, bottom-left) with "top" = board +x and
    "right" = board +y: the order cv2.aruco.detectMarkers returns for this marker.
    """
    h = 0.5 * size
    return np.array([[h, -h], [h, h], [-h, h], [-h, -h]])


def board_to_world(points_board: np.ndarray, target: TargetState) -> np.ndarray:
    """Board-frame points (N, 2) [m] on the board plane -> NED points (N, 3) [m]."""
    pts = np.asarray(points_board, dtype=float).reshape(-1, 2)
    c, s = math.cos(target.yaw), math.sin(target.yaw)
    out = np.empty((pts.shape[0], 3))
    out[:, 0] = target.pos[0] + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = target.pos[1] + s * pts[:, 0] + c * pts[:, 1]
    out[:, 2] = target.pos[2]
    return out


def marker_corners_board(p: TargetParams) -> np.ndarray:
    """Corners of each marker's black square in the board frame [m], (4, 4, 2).

    First index: marker in ``marker_ids`` order; second: OpenCV corner order.
    """
    return marker_centres_board(p)[:, None, :] + _marker_corner_offsets(p.marker_size)[None, :, :]


def marker_corners_world(target: TargetState, p: TargetParams) -> np.ndarray:
    """NED corners [m] of each marker's black square, (4, 4, 3), marker_ids x OpenCV corner order."""
    return board_to_world(marker_corners_board(p).reshape(-1, 2), target).reshape(4, 4, 3)


def board_size(p: TargetParams) -> tuple[float, float]:
    """Nominal board extent [m]: (length along x, width along y), markers plus white margins."""
    extra = p.marker_size * (1.0 + 2.0 * BOARD_MARGIN)
    return p.board_length + extra, p.board_width + extra


def marker_bits(dictionary: str, marker_id: int) -> np.ndarray:
    """Cell pattern of one ArUco marker including its black border, (n+2, n+2) bool, True = black.

    Row 0 is the marker's top edge, column 0 its left edge (as cv2.aruco draws it upright).
    """
    import cv2  # only here: the bit patterns live in OpenCV's predefined dictionaries

    try:
        dict_id = getattr(cv2.aruco, dictionary)
    except AttributeError:
        raise ValueError(f"unknown ArUco dictionary {dictionary!r}") from None
    d = cv2.aruco.getPredefinedDictionary(dict_id)
    cells = d.markerSize + 2
    if not 0 <= marker_id < d.bytesList.shape[0]:
        raise ValueError(f"marker id {marker_id} is not in {dictionary} (0..{d.bytesList.shape[0] - 1})")
    img = cv2.aruco.generateImageMarker(d, int(marker_id), cells)
    return img < 128


def _overlap(edges_px: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Overlap length of texel intervals [e_k, e_k+1] with cell intervals [lo_j, hi_j], in texels.

    edges_px: (T+1,) ascending texel edges; lo, hi: (C,) cell bounds in texel units. -> (T, C).
    """
    a = np.maximum(edges_px[:-1, None], lo[None, :])
    b = np.minimum(edges_px[1:, None], hi[None, :])
    return np.clip(b - a, 0.0, None)


def board_texture(p: TargetParams, px_per_m: float) -> tuple[np.ndarray, float, float]:
    """Greyscale image of the board as seen from above, front up, with exact area anti-aliasing.

    Layout: row 0 is the board's front edge (+x), column 0 its left edge (-y); texel (col c, row r)
    has its centre at board x = L/2 - (r + 0.5)/px_per_m, y = -W/2 + (c + 0.5)/px_per_m, where
    (L, W) are the returned sizes (the nominal :func:`board_size` rounded to whole texels). Markers
    sit at their exact nominal positions; each texel holds 255 x (white area fraction), computed
    analytically (per marker one product of 1-D overlap matrices), so edges are exact to 1/255.

    Returns (image (rows, cols) uint8, length L along x [m], width W along y [m]).
    """
    if not (math.isfinite(px_per_m) and px_per_m > 0):
        raise ValueError(f"px_per_m = {px_per_m!r} must be a positive number")
    length, width = board_size(p)
    rows = max(1, int(round(length * px_per_m)))
    cols = max(1, int(round(width * px_per_m)))
    length, width = rows / px_per_m, cols / px_per_m
    dark = np.zeros((rows, cols))
    row_edges = np.arange(rows + 1, dtype=float)
    col_edges = np.arange(cols + 1, dtype=float)
    for (mx, my), mid in zip(marker_centres_board(p), p.marker_ids):
        bits = marker_bits(p.dictionary, mid).astype(float)
        n = bits.shape[0]
        k = np.arange(n, dtype=float)
        cell = p.marker_size / n
        # Cell i (marker row i) spans board x in [top - (i+1) cell, top - i cell] -> texel rows.
        top = mx + 0.5 * p.marker_size
        r_lo = (0.5 * length - (top - k * cell)) * px_per_m
        r_hi = (0.5 * length - (top - (k + 1) * cell)) * px_per_m
        left = my - 0.5 * p.marker_size
        c_lo = (0.5 * width + left + k * cell) * px_per_m
        c_hi = (0.5 * width + left + (k + 1) * cell) * px_per_m
        ox = _overlap(row_edges, r_lo, r_hi)  # (rows, n)
        oy = _overlap(col_edges, c_lo, c_hi)  # (cols, n)
        dark += ox @ bits @ oy.T
    img = np.rint(255.0 * np.clip(1.0 - dark, 0.0, 1.0)).astype(np.uint8)
    return img, length, width
