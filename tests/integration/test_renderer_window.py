"""PyBulletRenderer renders only the window the board covers: same image as the full render."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from companion.detection import ArucoDetector
from flightcore.config import CameraParams, TargetParams
from flightcore.frames import quat_from_euler
from sim.camera import PyBulletRenderer
from sim.target import target_state

pytestmark = pytest.mark.integration

TP = TargetParams()
CAM = CameraParams()


@pytest.fixture(scope="module")
def pair():
    """(windowed, full) renderers, each in its own DIRECT client (one board per client)."""
    cids = [p.connect(p.DIRECT) for _ in range(2)]
    rs = (PyBulletRenderer(cids[0], CAM, TP, window=True), PyBulletRenderer(cids[1], CAM, TP, window=False))
    yield rs
    for r, cid in zip(rs, cids):
        r.close()
        p.disconnect(cid)


POSES = [((0.1, -0.05, -2.5), (math.radians(5.0), math.radians(-4.0), 0.8), 5.0),
         ((0.6, 0.3, -3.5), (math.radians(-8.0), math.radians(6.0), -1.9), 12.0),
         ((0.45, 0.0, -2.2), (0.0, math.radians(12.0), 0.3), 2.0)]   # board cut by the image edge


@pytest.mark.parametrize("pos, rpy, t", POSES)
def test_window_render_equals_full_render(pair, pos, rpy, t) -> None:
    win, full = pair
    tgt = target_state(t, TP)
    vpos = (tgt.pos[0] + pos[0], tgt.pos[1] + pos[1], pos[2])
    q = quat_from_euler(*rpy)
    a, b = win.render(vpos, q, tgt), full.render(vpos, q, tgt)
    assert a.shape == b.shape == (CAM.resolution[1], CAM.resolution[0]) and a.dtype == np.uint8
    # Same rays, a smaller viewport: only float rounding at a few edge pixels may differ.
    differ = np.count_nonzero(a != b)
    assert differ <= 0.002 * a.size
    assert (a != 150).any()                      # the board is in the image
    det = ArucoDetector(TP.dictionary, TP.marker_ids)
    da, db = det.detect(a), det.detect(b)
    assert da.ids == db.ids and da.count >= 2
    assert np.abs(da.corners_px - db.corners_px).max() < 0.05


def test_board_outside_the_image_gives_the_background(pair) -> None:
    win, full = pair
    tgt = target_state(0.0, TP)
    vpos = (tgt.pos[0] + 5.0, tgt.pos[1], -2.5)      # 5 m off to the side, looking straight down
    before = win.windowed_frames
    img = win.render(vpos, quat_from_euler(0.0, 0.0, 0.0), tgt)
    assert (img == CAM.background).all() and win.windowed_frames == before + 1
    assert (full.render(vpos, quat_from_euler(0.0, 0.0, 0.0), tgt) == CAM.background).all()


@pytest.mark.parametrize("pos, rpy, t", POSES)
def test_banded_render_on_two_workers_equals_one_band(pair, pos, rpy, t) -> None:
    win, _ = pair
    cid = p.connect(p.DIRECT)
    two = PyBulletRenderer(cid, CAM, TP, window=True, workers=2)
    try:
        tgt = target_state(t, TP)
        vpos = (tgt.pos[0] + pos[0], tgt.pos[1] + pos[1], pos[2])
        q = quat_from_euler(*rpy)
        a, b = two.render(vpos, q, tgt), win.render(vpos, q, tgt)
        # Exact band edges: measured identical, a few rounding pixels at most allowed.
        assert np.count_nonzero(a != b) <= 0.001 * a.size
    finally:
        two.close()
        p.disconnect(cid)
    bad = p.connect(p.DIRECT)
    try:
        with pytest.raises(ValueError, match="workers"):
            PyBulletRenderer(bad, CAM, TP, workers=0)
    finally:
        p.disconnect(bad)


def test_own_client_holds_only_the_board_and_is_closed() -> None:
    r = PyBulletRenderer(None, CAM, TP)
    cid = r.client_id
    assert p.getNumBodies(physicsClientId=cid) == 1
    r.close()
    assert not p.getConnectionInfo(cid)["isConnected"]


def test_plant_pybullet_camera_sees_all_markers_at_the_start() -> None:
    """The plant's physics client has a collision-only ground at z = 0; drawn by TinyRenderer it
    z-fought with the board (0 of 4 markers found at the paper's initial 4 m before the renderer
    got a client of its own)."""
    from flightcore.config import load_scenario
    from sim.plant import Plant

    sc = load_scenario("paper", [])
    with Plant(sc, renderer="pybullet") as plant:
        img = plant.render()
        assert plant.markers_in_view() == 4
        det = ArucoDetector(TP.dictionary, TP.marker_ids).detect(img)
        assert det.count == 4
