"""Both camera renderers against the pinhole model, each other, and the paper's eps_d.

Oracles: the analytic projection of the marker corners (sim.camera.project_points), the
paper's eps_d = 7.97e-7 (docs/notation.md §Feature identities: f^2 (a^2 + b^2) / z_d^2 = 7.9685e-7 with a x b =
0.58 x 0.45 m at z_d = 2.5 m), and PyBullet's own ray test for the visual-only board.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as pb
import pytest

from companion.detection import ArucoDetector
from flightcore.config import CameraParams, TargetParams
from flightcore.frames import quat_from_euler
from sim.camera import (FastRenderer, PyBulletRenderer, intrinsics, make_renderer,
                        mount_rotation, project_points)
from sim.target import marker_corners_world, target_state

pytestmark = pytest.mark.integration

TP = TargetParams()
CAM = CameraParams()
TARGET_T = 7.0  # s: target at (0.193, 0.230), yaw 0.7 rad
TGT = target_state(TARGET_T, TP)

# name -> (vehicle position NED relative to the target, (roll, pitch, yaw) [rad])
POSES = {
    "level_2.5m": ((0.0, 0.0, -2.5), (0.0, 0.0, 0.0)),
    "level_4m_offset": ((0.25, -0.3, -4.0), (0.0, 0.0, 0.0)),
    "tilted_yawed_2.5m": ((-0.1, 0.15, -2.5), (math.radians(4.0), math.radians(-3.0), 1.1)),
    "tilted_yawed_4m": ((0.2, 0.1, -4.0), (math.radians(-3.0), math.radians(5.0), -2.3)),
}


@pytest.fixture(scope="module")
def client():
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(cid)


@pytest.fixture(scope="module")
def renderers(client):
    fast = make_renderer("fast", CAM, TP)
    pyb = make_renderer("pybullet", CAM, TP, client_id=client)
    yield {"fast": fast, "pybullet": pyb}
    pyb.close()


@pytest.fixture(scope="module")
def detector() -> ArucoDetector:
    return ArucoDetector(TP.dictionary, TP.marker_ids)


def _pose(name: str, target=TGT):
    rel, rpy = POSES[name]
    pos = tuple(t + r for t, r in zip(target.pos, rel))
    return pos, quat_from_euler(*rpy)


def _analytic(pos, q_NB, cam=CAM, tp=TP, target=TGT) -> np.ndarray:
    px, z = project_points(marker_corners_world(target, tp).reshape(-1, 3), pos, q_NB,
                           mount_rotation(cam), intrinsics(cam))
    assert (z > 0).all()
    return px.reshape(4, 4, 2)


def _detected(renderer, detector, pos, q_NB, target=TGT) -> np.ndarray:
    det = detector.detect(renderer.render(pos, q_NB, target))
    assert det.ids == TP.marker_ids, f"found only {det.ids}"
    return det.corners_px


# Max corner error [px] against the analytic projection, measured (fast / pybullet):
#   level_2.5m 0.18 / 0.49, level_4m_offset 0.18 / 0.53, tilted_yawed_2.5m 0.34 / 0.82,
#   tilted_yawed_4m 0.30 / 1.06 (fast: with the detector's converged refinement; TinyRenderer samples the texture and the board edges at pixel
#   centres without anti-aliasing, so its corners carry up to ~0.5 px of quantisation each way).
#   Limits (docs/architecture.md §Design numbers): 1 px (fast), 2 px (pybullet).
LIMIT_PX = {"fast": 1.0, "pybullet": 2.0}


@pytest.mark.parametrize("kind", ["fast", "pybullet"])
@pytest.mark.parametrize("name", list(POSES))
def test_detected_corners_match_the_pinhole_projection(renderers, detector, kind, name) -> None:
    pos, q_NB = _pose(name)
    err = np.abs(_detected(renderers[kind], detector, pos, q_NB) - _analytic(pos, q_NB))
    assert err.max() < LIMIT_PX[kind], f"{kind} {name}: max corner error {err.max():.3f} px"


@pytest.mark.parametrize("kind", ["fast", "pybullet"])
def test_no_systematic_pixel_offset(renderers, detector, kind) -> None:
    """Mean corner offset over 12 poses at random sub-pixel positions: TinyRenderer's (+0.5, -0.5)
    px shift (docs/architecture.md §Design numbers) is compensated in the projection matrix, the fast
    renderer has none."""
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(12):
        rel = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), -rng.uniform(2.5, 4.0))
        pos = tuple(t + r for t, r in zip(TGT.pos, rel))
        q_NB = quat_from_euler(*rng.uniform(-0.06, 0.06, 2), rng.uniform(-math.pi, math.pi))
        errs.append(_detected(renderers[kind], detector, pos, q_NB) - _analytic(pos, q_NB))
    mean = np.concatenate(errs).reshape(-1, 2).mean(axis=0)
    # Measured mean (col, row): fast (-0.001, +0.002) px, pybullet (+0.006, +0.017) px
    # (uncompensated TinyRenderer: (+0.50, -0.50) px).
    assert np.abs(mean).max() < 0.1, f"{kind}: mean offset {mean} px"


@pytest.mark.parametrize("name", list(POSES))
def test_renderers_agree_with_each_other(renderers, detector, name) -> None:
    pos, q_NB = _pose(name)
    a = _detected(renderers["fast"], detector, pos, q_NB)
    b = _detected(renderers["pybullet"], detector, pos, q_NB)
    # Limit (docs/architecture.md §Design numbers): < 1.5 px at 640x480.
    # Measured max 0.45 / 0.52 / 0.50 / 0.83 px (pose order above).
    assert np.abs(a - b).max() < 1.5


@pytest.mark.parametrize("kind", ["fast", "pybullet"])
def test_eps_from_detected_centres_matches_paper(renderers, detector, kind) -> None:
    """eps = mu20 + mu02 of the four marker centres in metric image coordinates at z_d, level."""
    K = intrinsics(CAM)
    f = CAM.focal_length
    z_d = 2.5
    for t in (0.0, TARGET_T):  # two headings of the board (0 and 0.7 rad)
        tgt = target_state(t, TP)
        pos = (tgt.pos[0], tgt.pos[1], -z_d)
        det = detector.detect(renderers[kind].render(pos, (1.0, 0.0, 0.0, 0.0), tgt))
        assert det.count == 4
        u = f * (det.centres_px[:, 0] - K.cx) / K.fx
        n = f * (det.centres_px[:, 1] - K.cy) / K.fy
        eps = float(np.sum((u - u.mean()) ** 2) + np.sum((n - n.mean()) ** 2))
        # Measured (t = 0 / 7 s): fast 7.966e-7 / 7.978e-7, pybullet 7.905e-7 / 7.937e-7
        # (-0.8 % / -0.4 %: TinyRenderer's pixel-quantised edges), paper 7.97e-7.
        assert eps == pytest.approx(7.97e-7, rel=0.01), f"{kind} t={t}: eps = {eps:.4e}"
        # The centroid sits on the optical axis (board centre below the camera): measured
        # within 0.006 px.
        assert abs(det.centres_px[:, 0].mean() - K.cx) < 0.1
        assert abs(det.centres_px[:, 1].mean() - K.cy) < 0.1


def test_small_image_with_larger_markers(detector) -> None:
    """320x240 needs 0.20 m markers (docs/architecture.md §Design numbers): 21 px wide at 2.5 m,
    corners within the limits."""
    cam = dataclasses.replace(CAM, resolution=(320, 240))
    tp = dataclasses.replace(TP, marker_size=0.20)
    pos, q_NB = _pose("tilted_yawed_2.5m")
    ref = _analytic(pos, q_NB, cam, tp)
    fast = FastRenderer(cam, tp)
    cid = pb.connect(pb.DIRECT)  # own scene: a second board in the shared one would overlap
    pyb = PyBulletRenderer(cid, cam, tp)
    try:
        for r, limit in ((fast, 1.0), (pyb, 2.0)):
            det = detector.detect(r.render(pos, q_NB, TGT))
            assert det.ids == tp.marker_ids
            # Measured max 0.31 (fast), 0.56 (pybullet) px.
            assert np.abs(det.corners_px - ref).max() < limit
    finally:
        pyb.close()
        pb.disconnect(cid)


def test_noise_and_blur_keep_corners(detector) -> None:
    cam = dataclasses.replace(CAM, noise_std=3.0, blur_px=0.8, noise_seed=5)
    pos, q_NB = _pose("tilted_yawed_2.5m")
    r = FastRenderer(cam, TP)
    for _ in range(3):  # three different noise draws
        corners = _detected(r, detector, pos, q_NB)
        # Measured max 0.27, 0.28, 0.29 px (noise-free: 0.33 px).
        assert np.abs(corners - _analytic(pos, q_NB)).max() < 1.0


def test_pybullet_board_is_visual_only_and_follows_the_target(client, renderers) -> None:
    pyb = renderers["pybullet"]
    pyb.render(*_pose("level_2.5m"), TGT)
    pos, orn = pb.getBasePositionAndOrientation(pyb.body_id, physicsClientId=client)
    np.testing.assert_allclose(pos, TGT.pos, atol=1e-9)
    assert pb.getEulerFromQuaternion(orn)[2] == pytest.approx(TGT.yaw)
    # A ray straight down through the board centre hits nothing: no collision shape.
    hit = pb.rayTest([TGT.pos[0], TGT.pos[1], -1.0], [TGT.pos[0], TGT.pos[1], 1.0],
                     physicsClientId=client)[0]
    assert hit[0] == -1
    assert pb.getCollisionShapeData(pyb.body_id, -1, physicsClientId=client) == ()


def test_pybullet_background_is_uniform(renderers) -> None:
    far = (TGT.pos[0] + 20.0, TGT.pos[1], -2.5)
    img = renderers["pybullet"].render(far, (1.0, 0.0, 0.0, 0.0), TGT)
    assert img.shape == (480, 640) and img.dtype == np.uint8
    assert (img == CAM.background).all()


def test_rotated_camera_mount(detector) -> None:
    """A camera mounted yawed 90 deg and tilted (R_BC != I): both renderers follow R_BC."""
    cam = dataclasses.replace(CAM, mount_rpy=(0.03, -0.02, math.pi / 2))
    pos, q_NB = _pose("tilted_yawed_2.5m")
    ref = _analytic(pos, q_NB, cam)
    cid = pb.connect(pb.DIRECT)
    pyb = PyBulletRenderer(cid, cam, TP)
    try:
        for r, limit in ((FastRenderer(cam, TP), 1.0), (pyb, 2.0)):
            corners = _detected(r, detector, pos, q_NB)
            # Measured max 0.33 (fast), 0.76 (pybullet) px.
            assert np.abs(corners - ref).max() < limit
    finally:
        pyb.close()
        pb.disconnect(cid)


def test_pybullet_rejects_bad_pose(renderers) -> None:
    with pytest.raises(ValueError, match="non-finite"):
        renderers["pybullet"].render((0.0, 0.0, float("inf")), (1.0, 0.0, 0.0, 0.0), TGT)
