"""`skyservo video`: the re-rendered onboard camera has the flight's frames and its overlay sits
where the truth projects the markers."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightcore import wire
from flightcore.config import dump_scenario
from flightcore.state import TargetState
from skyservo import video

import cv2  # noqa: E402

K0, N_FRAMES = 300, 25          # scripted truth k = 300 .. 324: t = 6.00 .. 6.48 s at 50 Hz


def _run_dir(lb, tmp_path, truth=True):
    b = lb.TlogBuilder()
    for k in range(K0, K0 + N_FRAMES):
        w = lb.wall(k)
        if k % 10 == 0:
            b.add(w, mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, lb.PX4, lb.ARMED, lb.OFFBOARD,
                                                       mavlink.MAV_STATE_ACTIVE, 3))
        if truth:
            b.add_truth(w, k * 20000, lb.truth_values(k))
        b.add(w, mavlink.MAVLink_debug_float_array_message(k * 20000, wire.IBVS.name.encode(), wire.IBVS.array_id,
                                                           wire.IBVS.pack(lb.ibvs_values(k))),
              compid=wire.COMPANION_COMPID)
    run = tmp_path / "run"
    run.mkdir()
    b.write(run / "flight.tlog")
    (run / "scenario.toml").write_text(dump_scenario(lb.scripted_scenario()))
    return run


def _main(args):
    p = argparse.ArgumentParser()
    video.add_arguments(p)
    return video.main(p.parse_args([str(a) for a in args]))


def _truth_pois(lb, k, scenario):
    """Marker centres projected with the logged (float32) truth pose: the oracle."""
    from flightcore.frames import quat_from_euler
    from sim.camera import intrinsics, mount_rotation, project_points
    from sim.target import board_to_world, marker_centres_board

    tv = {n: float(np.float32(v)) for n, v in lb.truth_values(k).items()}
    target = TargetState(k / 50, (tv["target_pos_n"], tv["target_pos_e"], tv["target_pos_d"]), (0, 0, 0), (0, 0, 0),
                         tv["target_yaw"], 0.0)
    pts = board_to_world(marker_centres_board(scenario.target), target)
    px, _ = project_points(pts, (tv["pos_n"], tv["pos_e"], tv["pos_d"]),
                           quat_from_euler(tv["roll"], tv["pitch"], tv["yaw"]), mount_rotation(scenario.camera),
                           intrinsics(scenario.camera))
    return px


def test_video_has_the_flights_frames_and_the_overlay_where_truth_says(lb, tmp_path, capsys):
    run = _run_dir(lb, tmp_path)
    out = tmp_path / "onboard.mp4"
    assert _main([run, "--out", out, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"{N_FRAMES} frames at 50 fps (0.50 s)" in printed and "codec " in printed
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES          # one frame per camera tick
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(50.0)             # rates.outer_hz: 0.5 s of flight
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    assert len(frames) == N_FRAMES and frames[0].shape == (480, 640, 3)
    # the overlay: the drawn POIs are the truth projection of the marker centres within 0.5 px
    from flightcore.config import load_scenario
    from skyservo.series import extract_series
    from skyservo.tlog import read_tlog

    scenario = load_scenario(run / "scenario.toml")
    res = video.make_video(extract_series(read_tlog(run / "flight.tlog")), scenario, tmp_path / "again.mp4",
                           keep_overlays=True)
    assert res.frames == N_FRAMES and len(res.overlays) == N_FRAMES
    for i in (0, 12, N_FRAMES - 1):
        ov = res.overlays[i]
        assert ov.ids == tuple(scenario.target.marker_ids)
        want = _truth_pois(lb, K0 + i, scenario)
        np.testing.assert_allclose(ov.pois_px, want, atol=0.5)
        np.testing.assert_allclose(ov.centroid_px, want.mean(axis=0), atol=0.5)
        # and in the decoded MP4 frame the pixel there carries the POI colour (red)
        for c, r in np.round(want).astype(int):
            b, g, rr = (int(v) for v in frames[i][r, c])
            assert rr > 150 and rr - max(b, g) > 80, (i, c, r, (b, g, rr))


def test_desired_centre_is_the_nadir_projection():
    """Level: the principal point; pitched up by theta: cx - fx tan(theta) (the optical axis tilts forward)."""
    from flightcore.config import Scenario
    from flightcore.frames import quat_from_euler
    from sim.camera import intrinsics, mount_rotation

    s = Scenario()
    K = intrinsics(s.camera)
    det = type("D", (), {"ids": (), "corners_px": np.zeros((0, 4, 2)), "centres_px": np.zeros((0, 2)), "count": 0})()
    tgt = TargetState(0.0, (0.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0), 0.0, 0.0)
    for roll, pitch, yaw in ((0.0, 0.0, 0.7), (0.0, 0.1, -1.0), (0.08, 0.0, 0.3)):
        pose = video.FramePose(0.0, 0.0, (0.0, 0.0, -2.5), quat_from_euler(roll, pitch, yaw), tgt, 0)
        ov = video.overlay_geometry(det, pose, K, mount_rotation(s.camera), s.target.marker_size, 2.5, 4)
        want = (K.cx - K.fx * math.tan(pitch), K.cy + K.fy * math.tan(roll))
        np.testing.assert_allclose(ov.desired_px, want, atol=1e-9)
        assert ov.centroid_px is None
    mx = 0.5 * s.target.marker_size * K.fx / 2.5
    assert ov.margin_px[0] == pytest.approx(-0.5 + mx) and ov.margin_px[2] == pytest.approx(K.width - 0.5 - mx)


def test_video_without_truth_or_run_folder_is_one_line_exit_2(lb, tmp_path, capsys):
    run = _run_dir(lb, tmp_path, truth=False)
    assert _main([run, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no simulation truth" in err and err.count("\n") == 1
    assert _main([tmp_path / "nowhere", "--no-progress"]) == 2
    assert "no flight.tlog" in capsys.readouterr().err
    assert _main([run, "--fps", "0", "--no-progress"]) == 2


def test_video_bad_out_is_exit_2(lb, tmp_path, capsys):
    run = _run_dir(lb, tmp_path)
    assert _main([run, "--out", tmp_path / "missing" / "v.mp4", "--no-progress"]) == 2
    assert _main([run, "--out", tmp_path / "v.avi", "--no-progress"]) == 2
    assert capsys.readouterr().err.count("needs an .mp4 file name") == 2
