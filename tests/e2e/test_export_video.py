"""`skyservo export` and `skyservo video` on a real (short) `skyservo run` of the paper scenario.

* the MCAP opens in Foxglove's data model, checked with the ``mcap`` reader: the channels and
  their schemas (jsonschema, Foxglove's well-known names), the per-channel message counts equal
  the per-type/source counts pymavlink's own reader gives for the tlog, and a decoded
  ``foxglove.FrameTransform`` is the truth sample of the same record time in ENU;
* the CSV's truth table has every truth sample, to the float;
* the video has one frame per camera tick of the flight (rates.outer_hz), its duration is the
  flight's, and the measured POIs of a frame lie on the truth projection of the marker centres.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from flightcore import wire

pytestmark = pytest.mark.e2e

SKYSERVO = [sys.executable, "-m", "skyservo.cli"]
DURATION_S = 6.0


def _run(cmd, timeout=240.0):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "paper"
    proc = _run([*SKYSERVO, "run", "--scenario", "paper", "--duration", str(DURATION_S), "--out", str(out),
                 "--no-progress"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def _reference(path):
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (m := conn.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            out.append((int(round(m._timestamp * 1e6)), m))
    return out


def test_paper_run_mcap_in_foxglove_data_model(flown, tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "flight.mcap"
    proc = _run([*SKYSERVO, "export", str(flown / "flight.tlog"), "--format", "mcap", "--out", str(out),
                 "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    ref = _reference(flown / "flight.tlog")
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        by_topic = {ch.topic: ch for ch in summary.channels.values()}
        schema = {t: summary.schemas[ch.schema_id] for t, ch in by_topic.items()}
        tf = [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages(topics=["/tf/vehicle"])]
    for topic in ("/mavlink/1/1/HEARTBEAT", "/mavlink/1/1/ATTITUDE", "/mavlink/1/1/LOCAL_POSITION_NED",
                  "/mavlink/1/25/DEBUG_FLOAT_ARRAY/SIMTRUTH", "/mavlink/1/191/DEBUG_FLOAT_ARRAY/IBVS",
                  "/mavlink/1/191/SET_ATTITUDE_TARGET", "/tf/vehicle", "/tf/target", "/pose/vehicle", "/log"):
        assert topic in by_topic, (topic, sorted(by_topic))
    assert all(ch.message_encoding == "json" for ch in by_topic.values())
    assert all(sc.encoding == "jsonschema" for sc in schema.values())
    assert schema["/tf/vehicle"].name == "foxglove.FrameTransform"
    assert schema["/pose/target"].name == "foxglove.PoseInFrame"
    assert schema["/log"].name == "foxglove.Log"
    props = json.loads(schema["/mavlink/1/25/DEBUG_FLOAT_ARRAY/SIMTRUTH"].data)["properties"]
    assert set(wire.TRUTH.names) <= set(props) and "data" not in props
    expected = Counter()
    for _, m in ref:
        t = f"/mavlink/{m.get_srcSystem()}/{m.get_srcComponent()}/{m.get_type()}"
        expected[t + (f"/{m.name}" if m.get_type() == "DEBUG_FLOAT_ARRAY" else "")] += 1
    got = {t: counts[ch.id] for t, ch in by_topic.items() if t.startswith("/mavlink/")}
    assert got == dict(expected)
    truth = [(us, m) for us, m in ref if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.get_srcComponent() == 25]
    assert counts[by_topic["/tf/vehicle"].id] == len(truth) >= DURATION_S * 50
    k = len(truth) // 2
    us, m = truth[k]
    lt, d = tf[k]
    assert lt == us * 1000 and d["timestamp"] == {"sec": us // 10**6, "nsec": us % 10**6 * 1000}
    n, e, dn = (m.data[wire.TRUTH.index(c)] for c in ("pos_n", "pos_e", "pos_d"))
    assert d["translation"] == {"x": e, "y": n, "z": -dn}
    assert d["parent_frame_id"] == "world" and d["child_frame_id"] == "vehicle"


def test_paper_run_csv_truth_to_the_float(flown, tmp_path):
    out = tmp_path / "csv"
    proc = _run([*SKYSERVO, "export", str(flown / "flight.tlog"), "--format", "csv", "--out", str(out),
                 "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    with open(out / "truth.csv") as fh:
        rows = list(csv.DictReader(fh))
    truth = [m for _, m in _reference(flown / "flight.tlog")
             if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.get_srcComponent() == 25]
    assert len(rows) == len(truth)
    i = wire.TRUTH.index("pos_d")
    assert [float(r["pos_d_m"]) for r in rows] == [m.data[i] for m in truth]


def test_paper_run_video_frames_and_overlay(flown, tmp_path):
    import cv2

    from flightcore.config import load_scenario
    from flightcore.frames import quat_from_euler
    from sim.camera import intrinsics, mount_rotation, project_points
    from sim.target import board_to_world, marker_centres_board
    from skyservo import video
    from skyservo.series import extract_series
    from skyservo.tlog import read_tlog

    out = tmp_path / "onboard.mp4"
    proc = _run([*SKYSERVO, "video", str(flown), "--out", str(out), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    series = extract_series(read_tlog(flown / "flight.tlog"))
    sc = load_scenario(flown / "scenario.toml")
    ticks = int(round((series.truth.t[-1] - series.truth.t[0]) * sc.rates.outer_hz)) + 1
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == ticks
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(sc.rates.outer_hz)
    assert ticks / cap.get(cv2.CAP_PROP_FPS) == pytest.approx(series.truth.t[-1] - series.truth.t[0] + 0.02, abs=1e-6)
    assert f"{ticks} frames at 50 fps" in proc.stdout
    res = video.make_video(series, sc, tmp_path / "again.mp4", keep_overlays=True)
    tr = series.truth
    checked = 0
    for i in range(0, res.frames, 50):
        ov = res.overlays[i]
        if len(ov.ids) != 4:
            continue
        j = video.frame_poses(tr, sc.rates.outer_hz)[i].index
        from flightcore.state import TargetState

        tgt = TargetState(tr.t[j], (tr["target_pos_n"][j], tr["target_pos_e"][j], tr["target_pos_d"][j]),
                          (0, 0, 0), (0, 0, 0), tr["target_yaw"][j], 0.0)
        px, _ = project_points(board_to_world(marker_centres_board(sc.target), tgt),
                               (tr["pos_n"][j], tr["pos_e"][j], tr["pos_d"][j]),
                               quat_from_euler(tr["roll"][j], tr["pitch"][j], tr["yaw"][j]),
                               mount_rotation(sc.camera), intrinsics(sc.camera))
        np.testing.assert_allclose(ov.pois_px, px, atol=0.5)
        checked += 1
    assert checked >= 4
