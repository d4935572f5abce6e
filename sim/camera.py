"""Downward camera: pinhole model, visibility check and the two renderers of the marker board.

Frames (docs/architecture.md §Frames and units). The camera frame is OpenCV's (x right in the image, y down, z along the
optical axis); mounted with R_BC = identity it coincides with the body FRD frame, so the image
column axis is body x (forward), the row axis body y (right) and the optical axis body +z (down).
R_BC (from ``camera.mount_rpy``, :func:`flightcore.frames.rotation_matrix`) maps camera vectors
into the body frame; the vehicle quaternion maps body into NED. A NED point P is seen at

    P_c = R_BC^T R_NB^T (P - d),   col = cx + fx X_c / Z_c,   row = cy + fy Y_c / Z_c

(the pixel form of the paper's Eq. (11), u = f_l X/Z, n = f_l Y/Z in metres on the image plane,
with fx = f_l W / sensor_w, fy = f_l H / sensor_h).

Pixel convention: pixel centres sit at integer coordinates (OpenCV's, also that of warpPerspective
and of the ArUco corner output), so the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5] and the
optical axis of a symmetric sensor is exactly cx = (W - 1)/2, cy = (H - 1)/2.

Renderers (same interface, ``render(vehicle_pos, q_NB, target) -> (H, W) uint8``):

* :class:`FastRenderer` composes the pinhole homography of the board plane with the board
  texture's texel-to-metre map and calls ``cv2.warpPerspective`` once (bilinear, constant border
  = the uniform ground grey). The texture level is chosen per frame from a half-octave pyramid so
  that one texel is about one image pixel (bilinear sampling then acts as area anti-aliasing).
  Optional Gaussian blur (``camera.blur_px``) then additive Gaussian noise (``camera.noise_std``,
  stream seeded by ``camera.noise_seed``).
* :class:`PyBulletRenderer` renders the board as a textured visual-only body (OBJ + MTL) with
  PyBullet's TinyRenderer. View and projection matrices are built from R_CN and K directly; the
  projection includes a fixed compensation of TinyRenderer's pixel-centre convention (measured,
  see ``TINY_SHIFT_PX``). Pixels not covered by the board take the background grey (through the
  segmentation mask), so the ground can stay collision-only.

This module is part of the plant's imperative shell (it imports cv2 and pybullet); the projection
functions themselves are pure.
"""

from __future__ import annotations

import logging
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightcore.config import CameraParams, TargetParams
from flightcore.frames import quat_to_matrix, rotation_matrix
from flightcore.state import TargetState
from sim.target import board_texture, board_to_world, marker_corners_board

log = logging.getLogger(__name__)

#: Smallest depth [m] of a point that is treated as in front of the camera.
NEAR_M = 1e-3

#: TinyRenderer's image offset against the pinhole model with an ideal OpenGL projection
#: (NDC -1 at the left edge of pixel 0), in pixels (col, row). Measured without compensation
#: (tests/integration/test_renderers.py::test_no_systematic_pixel_offset, 12 poses at 2.5-4 m):
#: mean detected-corner offset (+0.497, -0.505) px, i.e. TinyRenderer samples pixel i at its
#: corner, not its centre (the (+0.5, -0.5) of docs/architecture.md §Design numbers).
#: :class:`PyBulletRenderer` removes it
#: in its projection matrix; the residual mean is (+0.006, +0.017) px.
TINY_SHIFT_PX = (0.5, -0.5)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; pixel centres at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        """Camera matrix K, (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def intrinsics(p: CameraParams) -> Intrinsics:
    """Intrinsics of the configured camera: fx = f_l W / sensor_w, fy = f_l H / sensor_h,
    principal point at the image centre (cx, cy) = ((W - 1)/2, (H - 1)/2)."""
    w, h = p.resolution
    return Intrinsics(width=int(w), height=int(h),
                      fx=p.focal_length * w / p.sensor_size[0],
                      fy=p.focal_length * h / p.sensor_size[1],
                      cx=0.5 * (w - 1), cy=0.5 * (h - 1))


def mount_rotation(p: CameraParams) -> np.ndarray:
    """R_BC: camera -> body rotation (3, 3) from ``camera.mount_rpy`` (identity by default)."""
    return rotation_matrix(*p.mount_rpy)


def camera_rotation(q_NB, R_BC: np.ndarray) -> np.ndarray:
    """R_NC = R_NB R_BC: camera -> NED, (3, 3). q_NB: body FRD -> NED, (w, x, y, z)."""
    return quat_to_matrix(q_NB) @ np.asarray(R_BC, dtype=float)


def project_points(points_ned: np.ndarray, vehicle_pos, q_NB, R_BC: np.ndarray,
                   K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of NED points (N, 3) [m] -> pixels (N, 2) (col, row) and depth Z_c (N,) [m].

    vehicle_pos: d, NED [m]; q_NB: body FRD -> NED (w, x, y, z); R_BC: camera -> body.
    Points with Z_c <= NEAR_M get NaN pixels (they are behind or at the camera).
    """
    pts = np.asarray(points_ned, dtype=float).reshape(-1, 3)
    R_NC = camera_rotation(q_NB, R_BC)
    pc = (pts - np.asarray(vehicle_pos, dtype=float)) @ R_NC  # rows: R_NC^T (P - d)
    z = pc[:, 2]
    px = np.full((pts.shape[0], 2), np.nan)
    ok = z > NEAR_M
    px[ok, 0] = K.cx + K.fx * pc[ok, 0] / z[ok]
    px[ok, 1] = K.cy + K.fy * pc[ok, 1] / z[ok]
    return px, z


def markers_in_view(vehicle_pos, q_NB, target: TargetState, cam: CameraParams,
                    tp: TargetParams) -> int:
    """Number of markers whose 4 corners all project inside the image (with Z_c > 0).

    Inside means within the pixel area [-0.5, W - 0.5] x [-0.5, H - 0.5].
    """
    return MarkerVisibility(cam, tp).count(vehicle_pos, q_NB, target)


class MarkerVisibility:
    """:func:`markers_in_view` with the camera and board constants computed once (per-frame use).

    The count goes through the board-plane homography in plain floats (16 corners: ~10x
    faster than the (N, 3) numpy projection, the same test as :func:`project_points`)."""

    def __init__(self, cam: CameraParams, tp: TargetParams) -> None:
        self.K = intrinsics(cam)
        self.R_BC = mount_rotation(cam)
        self._R_BC = tuple(float(v) for v in self.R_BC.reshape(-1))
        self._corners_board = tuple((float(x), float(y)) for x, y in marker_corners_board(tp).reshape(-1, 2))

    def count(self, vehicle_pos, q_NB, target: TargetState) -> int:
        """Number of markers whose 4 corners all project inside the image (with Z_c > 0)."""
        K = self.K
        g00, g01, g02, g10, g11, g12, g20, g21, g22 = homography_floats(vehicle_pos, q_NB, self._R_BC,
                                                                        K, target)
        lo, hi_c, hi_r = -0.5, K.width - 0.5, K.height - 0.5
        n = 0
        corners = self._corners_board
        for m in range(0, len(corners), 4):
            for bx, by in corners[m:m + 4]:
                z = g20 * bx + g21 * by + g22   # = Z_c (the last row of K is (0, 0, 1))
                if not z > NEAR_M:
                    break
                col = (g00 * bx + g01 * by + g02) / z
                row = (g10 * bx + g11 * by + g12) / z
                if not (lo <= col <= hi_c and lo <= row <= hi_r):
                    break
            else:
                n += 1
        return n


def homography_floats(vehicle_pos, q_NB, R_BC: tuple[float, ...], K: Intrinsics,
                      target: TargetState) -> tuple[float, ...]:
    """:func:`board_plane_homography` as 9 plain floats, row-major; R_BC as 9 floats row-major.

    G = K [R_CN e_x(ψ_t), R_CN e_y(ψ_t), R_CN (p_t - d)] with R_CN = (R_NB R_BC)^T, e_x(ψ_t) =
    (cos ψ_t, sin ψ_t, 0) and e_y(ψ_t) = (-sin ψ_t, cos ψ_t, 0) the board axes in NED.
    """
    w, x, y, z = (float(v) for v in q_NB)
    n = w * w + x * x + y * y + z * z
    s2 = 2.0 / n
    # R_NB (body FRD -> NED), rows.
    a00, a01, a02 = 1.0 - s2 * (y * y + z * z), s2 * (x * y - w * z), s2 * (x * z + w * y)
    a10, a11, a12 = s2 * (x * y + w * z), 1.0 - s2 * (x * x + z * z), s2 * (y * z - w * x)
    a20, a21, a22 = s2 * (x * z - w * y), s2 * (y * z + w * x), 1.0 - s2 * (x * x + y * y)
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = R_BC
    # R_NC = R_NB R_BC; R_CN = R_NC^T, so row i of R_CN is column i of R_NC.
    c00, c10, c20 = a00 * b00 + a01 * b10 + a02 * b20, a10 * b00 + a11 * b10 + a12 * b20, a20 * b00 + a21 * b10 + a22 * b20
    c01, c11, c21 = a00 * b01 + a01 * b11 + a02 * b21, a10 * b01 + a11 * b11 + a12 * b21, a20 * b01 + a21 * b11 + a22 * b21
    c02, c12, c22 = a00 * b02 + a01 * b12 + a02 * b22, a10 * b02 + a11 * b12 + a12 * b22, a20 * b02 + a21 * b12 + a22 * b22
    cy_, sy_ = math.cos(target.yaw), math.sin(target.yaw)
    tx = float(target.pos[0]) - float(vehicle_pos[0])
    ty = float(target.pos[1]) - float(vehicle_pos[1])
    tz = float(target.pos[2]) - float(vehicle_pos[2])
    # Columns of M in camera coordinates: R_CN e_x, R_CN e_y, R_CN t (row i of R_CN = (c0i, c1i, c2i)).
    m00, m10, m20 = c00 * cy_ + c10 * sy_, c01 * cy_ + c11 * sy_, c02 * cy_ + c12 * sy_
    m01, m11, m21 = -c00 * sy_ + c10 * cy_, -c01 * sy_ + c11 * cy_, -c02 * sy_ + c12 * cy_
    m02 = c00 * tx + c10 * ty + c20 * tz
    m12 = c01 * tx + c11 * ty + c21 * tz
    m22 = c02 * tx + c12 * ty + c22 * tz
    fx, fy, cx, cy = K.fx, K.fy, K.cx, K.cy
    return (fx * m00 + cx * m20, fx * m01 + cx * m21, fx * m02 + cx * m22,
            fy * m10 + cy * m20, fy * m11 + cy * m21, fy * m12 + cy * m22,
            m20, m21, m22)


def board_plane_homography(vehicle_pos, q_NB, R_BC: np.ndarray, K: Intrinsics,
                           target: TargetState) -> np.ndarray:
    """Homography (3, 3) from board-frame plane coordinates (x, y, 1) [m] to pixels (col, row, 1)."""
    R = tuple(float(v) for v in np.asarray(R_BC, dtype=float).reshape(-1))
    return np.array(homography_floats(vehicle_pos, q_NB, R, K, target)).reshape(3, 3)


def texel_to_board(length: float, width: float, px_per_m: float) -> np.ndarray:
    """Affine map (3, 3) from texture pixel coords (col, row, 1) to board coords (x, y, 1) [m]
    for the layout of :func:`sim.target.board_texture` (row 0 = front edge, col 0 = left edge)."""
    k = 1.0 / px_per_m
    return np.array([[0.0, -k, 0.5 * length - 0.5 * k],
                     [k, 0.0, -0.5 * width + 0.5 * k],
                     [0.0, 0.0, 1.0]])


def _check_pose(vehicle_pos, q_NB, target: TargetState) -> None:
    """Reject a non-finite pose or a zero quaternion with a ValueError naming the value."""
    vals = (*vehicle_pos, *q_NB, *target.pos, target.yaw)
    if len(vals) != 11 or not all(math.isfinite(float(v)) for v in vals):
        raise ValueError(f"cannot render: non-finite or malformed pose (vehicle_pos={tuple(vehicle_pos)!r}, "
                         f"q_NB={tuple(q_NB)!r}, target pos={target.pos!r}, yaw={target.yaw!r})")
    if sum(float(v) * float(v) for v in q_NB) < 1e-12:
        raise ValueError(f"cannot render: q_NB={tuple(q_NB)!r} has zero norm")


def _board_outline(length: float, width: float) -> np.ndarray:
    """Board outline corners in the board frame [m], (4, 2)."""
    hl, hw = 0.5 * length, 0.5 * width
    return np.array([[hl, -hw], [hl, hw], [-hl, hw], [-hl, -hw]])


class _ImageEffects:
    """Blur then additive Gaussian noise, deterministic for a seed (one stream per renderer).

    The noise is drawn with cv2.randn (5x faster than numpy's generator for a 640x480 frame),
    its thread-local RNG re-seeded for every frame from the renderer's own numpy stream seeded
    by ``camera.noise_seed``; the sum is rounded to nearest and saturated to 0..255.
    """

    def __init__(self, cam: CameraParams):
        self._blur = float(cam.blur_px)
        self._std = float(cam.noise_std)
        self._rng = np.random.default_rng(cam.noise_seed)
        self._noise: np.ndarray | None = None

    def apply(self, img: np.ndarray) -> np.ndarray:
        import cv2

        if self._blur > 0.0:
            img = cv2.GaussianBlur(img, (0, 0), self._blur)
        if self._std > 0.0:
            if self._noise is None or self._noise.shape != img.shape:
                self._noise = np.empty(img.shape, np.float32)
            cv2.setRNGSeed(int(self._rng.integers(0, 2**31 - 1)))
            cv2.randn(self._noise, 0.0, self._std)
            img = cv2.add(img, self._noise, dtype=cv2.CV_8U)
        return img


class FastRenderer:
    """Pinhole projection of the board + one ``cv2.warpPerspective`` of its texture.

    Texture levels: px_per_m = BASE_PPM * 2^(k/2), built on first use and cached, chosen per frame
    so that a texel is about one image pixel at the nearest board corner.
    """

    BASE_PPM = 100.0
    MAX_LEVEL = 10  # 3200 px/m

    def __init__(self, cam: CameraParams, tp: TargetParams):
        self.cam = cam
        self.tp = tp
        self.K = intrinsics(cam)
        self.R_BC = mount_rotation(cam)
        self._R_BC = tuple(float(v) for v in self.R_BC.reshape(-1))
        self._background = int(cam.background)
        self._levels: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._effects = _ImageEffects(cam)
        self._outline0 = tuple((float(x), float(y)) for x, y in self._level(0)[2])

    def _level(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if k not in self._levels:
            ppm = self.BASE_PPM * 2.0 ** (0.5 * k)
            tex, length, width = board_texture(self.tp, ppm)
            self._levels[k] = (tex, texel_to_board(length, width, ppm), _board_outline(length, width))
        return self._levels[k]

    def render(self, vehicle_pos, q_NB, target: TargetState) -> np.ndarray:
        """Render one mono8 frame (H, W) of the board seen from the vehicle pose (NED, q_NB body FRD -> NED)."""
        import cv2

        _check_pose(vehicle_pos, q_NB, target)
        W, H = self.K.width, self.K.height
        g = homography_floats(vehicle_pos, q_NB, self._R_BC, self.K, target)
        # Depth of the board outline corners picks the texture level and detects the horizon
        # (Z_c = third row of G applied to the corner, since the last row of K is (0, 0, 1)).
        z = [g[6] * bx + g[7] * by + g[8] for bx, by in self._outline0]
        camera_above = float(vehicle_pos[2]) < float(target.pos[2])
        if not camera_above or max(z) <= NEAR_M:
            img = np.full((H, W), self._background, np.uint8)
            return self._effects.apply(img)
        scale = max(self.K.fx, self.K.fy) / max(min(v for v in z if v > NEAR_M), NEAR_M)
        k = min(max(round(2.0 * math.log2(scale / self.BASE_PPM)), 0), self.MAX_LEVEL)
        tex, A, _ = self._level(k)
        G = np.array(g).reshape(3, 3)
        Hm = G @ A
        img = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=self._background)
        if min(z) <= NEAR_M:
            img = self._mask_behind(img, G)
        return self._effects.apply(img)

    def _mask_behind(self, img: np.ndarray, G: np.ndarray) -> np.ndarray:
        """Blank the pixels whose ray meets the board plane behind the camera (board crosses Z = 0)."""
        Ginv = np.linalg.inv(G)
        H, W = img.shape
        cols, rows = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        w = Ginv[2, 0] * cols + Ginv[2, 1] * rows + Ginv[2, 2]
        # G (x, y, 1) = Z_c (col, row, 1), so the third component of G^-1 (col, row, 1) is 1 / Z_c:
        # w <= 0 means the ray meets the plane behind the camera.
        out = img.copy()
        out[w <= 0] = self._background
        return out


def _write_board_mesh(directory: Path, tex: np.ndarray, length: float, width: float) -> Path:
    """Write board.obj / board.mtl / board.png (a textured quad in the board frame, normal -z)."""
    import cv2

    png = directory / "board.png"
    if not cv2.imwrite(str(png), cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)):
        raise OSError(f"could not write the board texture {png}")
    (directory / "board.mtl").write_text(
        "newmtl board\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd board.png\n")
    hl, hw = 0.5 * length, 0.5 * width
    # Texture v runs from the image bottom (v = 0) to its top (v = 1); image row 0 is the front edge
    # (+x), column 0 the left edge (-y).
    obj = (
        "mtllib board.mtl\no board\n"
        f"v {hl} {-hw} 0\nv {hl} {hw} 0\nv {-hl} {hw} 0\nv {-hl} {-hw} 0\n"
        "vt 0 1\nvt 1 1\nvt 1 0\nvt 0 0\n"
        "vn 0 0 -1\nusemtl board\n"
        # Counter-clockwise seen from -z (from above in NED): FL -> RL -> RR, FL -> RR -> FR.
        "f 1/1/1 4/4/1 3/3/1\nf 1/1/1 3/3/1 2/2/1\n"
    )
    path = directory / "board.obj"
    path.write_text(obj)
    return path


class PyBulletRenderer:
    """TinyRenderer image of the board as a textured, visual-only body in an existing client.

    The PyBullet world is NED (as in sim/physics.py). The board body is created here and moved to
    the target pose at every render; it has no collision shape and no mass. Use one renderer per
    client (a second board in the same scene would overlap the first); :meth:`close` removes it.
    """

    TEXTURE_PPM = 1000.0
    #: Pixels added around the projected board outline when only that window is rendered.
    WINDOW_MARGIN_PX = 2

    def __init__(self, client_id: int | None, cam: CameraParams, tp: TargetParams, window: bool = True,
                 workers: int = 1):
        """window : render only the image window the board covers and fill the rest with the
        background grey. workers : render that window in this many horizontal bands at once
        (band 1 in ``client_id``, the others in helper DIRECT clients holding their own board on
        worker threads; PyBullet releases the GIL while it renders). The image is the same.
        client_id None: the renderer opens (and closes) a DIRECT client of its own, holding only
        the board; a physics client's collision-only ground would be drawn too (TinyRenderer
        draws collision shapes that have no visual shape) and z-fight with the board at z = 0."""
        import pybullet as p
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers = {workers!r} must be an integer >= 1")

        self._p = p
        self._own_client = client_id is None
        self.client_id = int(p.connect(p.DIRECT) if client_id is None else client_id)
        self.cam = cam
        self.tp = tp
        self.K = intrinsics(cam)
        self.R_BC = mount_rotation(cam)
        self._background = int(cam.background)
        self._effects = _ImageEffects(cam)
        self._tmp = tempfile.TemporaryDirectory(prefix="skyservo-board-")
        tex, length, width = board_texture(tp, self.TEXTURE_PPM)
        self._outline = np.column_stack((_board_outline(length, width), np.ones(4)))  # board frame, (4, 3)
        self._window = bool(window)
        self.windowed_frames = 0
        obj = _write_board_mesh(Path(self._tmp.name), tex, length, width)
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), meshScale=[1.0, 1.0, 1.0],
                                  physicsClientId=self.client_id)
        if vis < 0:
            raise RuntimeError(f"PyBullet could not load the board mesh {obj}")
        self.body_id = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1,
                                         baseVisualShapeIndex=vis, basePosition=[0.0, 0.0, 0.0],
                                         physicsClientId=self.client_id)
        self._proj = self._projection_matrix(near=0.01, far=100.0)
        self._helpers: list[tuple[int, int]] = []   # (client id, board body id)
        self._pool = None
        for _ in range(workers - 1):
            cid = p.connect(p.DIRECT)
            hv = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), meshScale=[1.0, 1.0, 1.0], physicsClientId=cid)
            self._helpers.append((cid, p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1,
                                                         baseVisualShapeIndex=hv, physicsClientId=cid)))
        if self._helpers:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=len(self._helpers), thread_name_prefix="tinyrenderer")

    def _projection_matrix(self, near: float, far: float, window: tuple[int, int, int, int] | None = None
                           ) -> list[float]:
        """OpenGL projection (column-major 16 floats) reproducing K, with TinyRenderer's offset removed.

        Eye frame: x right, y up, looking along -z (= OpenCV camera frame with y, z negated).
        NDC x = -1 is the left edge of pixel column 0, so col = (x_ndc + 1) W / 2 - 0.5.
        """
        K = self.K
        W, H = K.width, K.height
        cx, cy = K.cx, K.cy
        if window is not None:  # (col0, row0, width, height): the same rays, a smaller image
            cx, cy = cx - window[0], cy - window[1]
            W, H = window[2], window[3]
        sx, sy = TINY_SHIFT_PX
        P = np.zeros((4, 4))
        P[0, 0] = 2.0 * K.fx / W
        P[0, 2] = 1.0 - 2.0 * (cx - sx + 0.5) / W
        P[1, 1] = 2.0 * K.fy / H
        P[1, 2] = 2.0 * (cy - sy + 0.5) / H - 1.0
        P[2, 2] = -(far + near) / (far - near)
        P[2, 3] = -2.0 * far * near / (far - near)
        P[3, 2] = -1.0
        return [float(v) for v in P.T.reshape(-1)]

    def _view_matrix(self, vehicle_pos, q_NB) -> list[float]:
        """World (NED) -> eye matrix (column-major 16 floats): X_e = diag(1,-1,-1) R_NC^T (P - d)."""
        R_NC = camera_rotation(q_NB, self.R_BC)
        R_EN = np.diag([1.0, -1.0, -1.0]) @ R_NC.T
        V = np.eye(4)
        V[:3, :3] = R_EN
        V[:3, 3] = -R_EN @ np.asarray(vehicle_pos, dtype=float)
        return [float(v) for v in V.T.reshape(-1)]

    def render(self, vehicle_pos, q_NB, target: TargetState) -> np.ndarray:
        """Render one mono8 frame (H, W) of the board seen from the vehicle pose (NED, q_NB body FRD -> NED)."""
        _check_pose(vehicle_pos, q_NB, target)
        p = self._p
        orn = p.getQuaternionFromEuler([0.0, 0.0, float(target.yaw)])  # PyBullet (x, y, z, w)
        p.resetBasePositionAndOrientation(self.body_id, [float(v) for v in target.pos], orn,
                                          physicsClientId=self.client_id)
        W, H = self.K.width, self.K.height
        win = self._board_window(vehicle_pos, q_NB, target) if self._window else None
        if win is not None and win[2] * win[3] == 0:  # the board is outside the image
            self.windowed_frames += 1
            return self._effects.apply(np.full((H, W), self._background, np.uint8))
        view = self._view_matrix(vehicle_pos, q_NB)
        c0, r0, w, h = (0, 0, W, H) if win is None else win
        n = min(1 + len(self._helpers), h)
        edges = [r0 + (h * i) // n for i in range(n + 1)]
        bands = [(c0, edges[i], w, edges[i + 1] - edges[i]) for i in range(n)]
        for cid, body in self._helpers[:n - 1]:
            p.resetBasePositionAndOrientation(body, [float(v) for v in target.pos], orn, physicsClientId=cid)
        jobs = [self._pool.submit(self._render_band, view, band, cid, body)
                for band, (cid, body) in zip(bands[1:], self._helpers)] if n > 1 else []
        parts = [self._render_band(view, bands[0], self.client_id, self.body_id)] + [j.result() for j in jobs]
        if win is None and n == 1:
            img = parts[0]
        else:
            if win is not None:
                self.windowed_frames += 1
            img = np.full((H, W), self._background, np.uint8)
            for (bc, br, bw, bh), part in zip(bands, parts):
                img[br:br + bh, bc:bc + bw] = part
        return self._effects.apply(img)

    def _render_band(self, view: list[float], band: tuple[int, int, int, int], cid: int, body: int) -> np.ndarray:
        """TinyRenderer image of one window (col0, row0, width, height) of the frame, mono8."""
        p = self._p
        full = band == (0, 0, self.K.width, self.K.height)
        proj = self._proj if full else self._projection_matrix(0.01, 100.0, band)
        w, h = band[2], band[3]
        _, _, rgba, _, seg = p.getCameraImage(
            w, h, viewMatrix=view, projectionMatrix=proj, renderer=p.ER_TINY_RENDERER, shadow=0,
            lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0, lightSpecularCoeff=0.0, physicsClientId=cid)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)
        seg = np.asarray(seg).reshape(h, w)
        return np.where(seg == body, rgba[:, :, 0], np.uint8(self._background)).astype(np.uint8)

    def _board_window(self, vehicle_pos, q_NB, target: TargetState) -> tuple[int, int, int, int] | None:
        """(col0, row0, width, height) of the image window holding the projected board (+ margin),
        clipped to the image; None when the board reaches behind the camera (render it all)."""
        G = board_plane_homography(vehicle_pos, q_NB, self.R_BC, self.K, target)
        pts = self._outline @ G.T
        z = pts[:, 2]
        if z.min() <= NEAR_M:
            return None
        cols, rows = pts[:, 0] / z, pts[:, 1] / z
        m = self.WINDOW_MARGIN_PX
        W, H = self.K.width, self.K.height
        c0 = max(0, int(math.floor(cols.min())) - m)
        c1 = min(W, int(math.ceil(cols.max())) + m + 1)
        r0 = max(0, int(math.floor(rows.min())) - m)
        r1 = min(H, int(math.ceil(rows.max())) + m + 1)
        return (c0, r0, max(0, c1 - c0), max(0, r1 - r0))

    def close(self) -> None:
        """Remove the board body and its temporary mesh files (the client stays connected)."""
        try:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None
            for cid, _ in self._helpers:
                self._p.disconnect(physicsClientId=cid)
            self._helpers = []
            if self._p.getConnectionInfo(self.client_id).get("isConnected"):
                if self._own_client:
                    self._p.disconnect(physicsClientId=self.client_id)
                else:
                    self._p.removeBody(self.body_id, physicsClientId=self.client_id)
        finally:
            self._tmp.cleanup()


def make_renderer(kind: str, cam: CameraParams, tp: TargetParams, client_id: int | None = None,
                  workers: int = 1):
    """Renderer by name: "fast" -> FastRenderer, "pybullet" -> PyBulletRenderer (in ``client_id``,
    or None: a client of its own; ``workers`` bands rendered at once)."""
    if kind == "fast":
        return FastRenderer(cam, tp)
    if kind == "pybullet":
        return PyBulletRenderer(client_id, cam, tp, workers=workers)
    raise ValueError(f"unknown renderer {kind!r} (choose 'fast' or 'pybullet')")
