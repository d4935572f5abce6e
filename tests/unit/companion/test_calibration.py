"""Calibration files: OpenCV FileStorage YAML/XML as the calibration sample writes them, JSON, errors."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from companion.calibration import load_calibration
from flightcore.errors import ConfigError
from flightcore.frames import rotation_matrix

K = np.array([[612.5, 0.0, 318.25], [0.0, 611.75, 241.5], [0.0, 0.0, 1.0]])
D = np.array([[-0.281], [0.0913], [0.00115], [-0.00071], [-0.0121]])


def write_opencv(path, K=K, D=D, size=(640, 480), extra=None):
    """As OpenCV's samples/cpp/calibration.cpp saveCameraParams writes it."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_time", "Sun Dec 13 2026")
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    fs.write("flags", 0)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.write("avg_reprojection_error", 0.31)
    for key, value in (extra or {}).items():
        fs.write(key, value)
    fs.release()
    return path


@pytest.mark.parametrize("suffix", [".yml", ".yaml", ".xml"])
def test_opencv_filestorage_round_trip(tmp_path, suffix):
    R = rotation_matrix(0.02, -0.03, math.pi / 2)
    path = write_opencv(tmp_path / f"cam{suffix}", extra={"R_BC": R})
    cal = load_calibration(path)
    np.testing.assert_array_equal(cal.camera_matrix, K)
    np.testing.assert_array_equal(cal.dist_coeffs, D.reshape(-1))
    assert cal.image_size == (640, 480)
    np.testing.assert_allclose(cal.R_BC, R, atol=1e-15)
    assert (cal.fx, cal.fy, cal.cx, cal.cy) == (612.5, 611.75, 318.25, 241.5)
    assert cal.has_distortion


def test_filestorage_without_mount_has_no_R_BC_and_mount_rpy_builds_it(tmp_path):
    cal = load_calibration(write_opencv(tmp_path / "a.yml"))
    assert cal.R_BC is None
    cal = load_calibration(write_opencv(tmp_path / "b.yml", extra={"mount_rpy": np.array([[0.1, 0.2, -0.3]])}))
    np.testing.assert_allclose(cal.R_BC, rotation_matrix(0.1, 0.2, -0.3), atol=1e-15)


def test_json_nested_lists_and_opencv_style_matrices(tmp_path):
    p = tmp_path / "cam.json"
    p.write_text(json.dumps({"camera_matrix": K.tolist(), "distortion_coefficients": [0.1, -0.05, 0.0, 0.0],
                             "image_width": 1280, "image_height": 720, "mount_rpy": [0.0, 0.0, math.pi]}))
    cal = load_calibration(p)
    np.testing.assert_array_equal(cal.camera_matrix, K)
    assert cal.dist_coeffs.tolist() == [0.1, -0.05, 0.0, 0.0] and cal.image_size == (1280, 720)
    np.testing.assert_allclose(cal.R_BC @ np.array([1.0, 0.0, 0.0]), [-1.0, 0.0, 0.0], atol=1e-15)
    p.write_text(json.dumps({"camera_matrix": {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
                             "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0, 0, 0, 0, 0]}}))
    cal = load_calibration(p)
    np.testing.assert_array_equal(cal.camera_matrix, K)
    assert cal.image_size is None and cal.R_BC is None and not cal.has_distortion


@pytest.mark.parametrize("content, key", [
    ({"distortion_coefficients": [0, 0, 0, 0, 0]}, "camera_matrix"),
    ({"camera_matrix": [[1, 0, 0], [0, 1, 0]]}, "camera_matrix"),
    ({"camera_matrix": [[-600, 0, 320], [0, 600, 240], [0, 0, 1]]}, "camera_matrix"),
    ({"camera_matrix": K.tolist(), "distortion_coefficients": [0.1, 0.2, 0.3]}, "distortion_coefficients"),
    ({"camera_matrix": K.tolist(), "distortion_coefficients": ["a", 0, 0, 0]}, "distortion_coefficients"),
    ({"camera_matrix": {"rows": 3, "cols": 3, "data": [1, 2]}}, "camera_matrix"),
    ({"camera_matrix": K.tolist(), "image_width": 640}, "image_height"),
    ({"camera_matrix": K.tolist(), "image_width": 640.5, "image_height": 480}, "image_width"),
    ({"camera_matrix": K.tolist(), "R_BC": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "R_BC"),
    ({"camera_matrix": K.tolist(), "R_BC": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}, "R_BC"),
    ({"camera_matrix": K.tolist(), "mount_rpy": [0, 0]}, "mount_rpy"),
    ({"camera_matrix": K.tolist(), "mount_rpy": [0, 0, 0], "R_BC": np.eye(3).tolist()}, "mount_rpy"),
])
def test_malformed_json_names_file_and_key(tmp_path, content, key):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(content))
    with pytest.raises(ConfigError) as info:
        load_calibration(p)
    assert str(p) in str(info.value) and key in str(info.value)


def test_malformed_files_are_config_errors_naming_the_file(tmp_path):
    bad_yaml = tmp_path / "broken.yml"
    bad_yaml.write_text("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: [3\n")
    bad_json = tmp_path / "broken.json"
    bad_json.write_text("{camera_matrix: ")
    for p in (bad_yaml, bad_json):
        with pytest.raises(ConfigError, match="broken"):
            load_calibration(p)
    with pytest.raises(ConfigError, match="does not exist"):
        load_calibration(tmp_path / "missing.yml")
    (tmp_path / "cam.ini").write_text("x")
    with pytest.raises(ConfigError, match="unknown format"):
        load_calibration(tmp_path / "cam.ini")
    # a FileStorage file with a 2x3 camera matrix
    p = write_opencv(tmp_path / "wrong.xml", K=np.ones((2, 3)))
    with pytest.raises(ConfigError, match=r"wrong\.xml: camera_matrix must be 3x3"):
        load_calibration(p)
    p = tmp_path / "nocam.yml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.release()
    with pytest.raises(ConfigError, match="missing key 'camera_matrix'"):
        load_calibration(p)


# ------------------------------------------------------------------------------------------
# Malformed matrices and numbers: one ConfigError each, never an OpenCV assertion or a ValueError


@pytest.mark.parametrize("n", [8, 11])
def test_an_opencv_matrix_whose_rows_times_cols_differs_from_its_data_is_a_config_error(tmp_path, n):
    data = ", ".join(f"{x:.1f}" for x in list(K.reshape(-1)) + [7.0, 8.0])
    data = ", ".join(data.split(", ")[:n])
    p = tmp_path / "bad.yml"
    p.write_text("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                 f"   data: [ {data} ]\n")
    with pytest.raises(ConfigError, match=rf"camera_matrix has {n} data values for 3x3"):
        load_calibration(p)


@pytest.mark.parametrize("text,match", [
    ('{"camera_matrix": {"rows": -3, "cols": -3, "data": %s}}', r"rows = -3, cols = -3 must be positive integers"),
    ('{"camera_matrix": {"rows": Infinity, "cols": 3, "data": %s}}', r"Infinity is not a number"),
    ('{"camera_matrix": {"rows": 3, "cols": 3, "data": %s}, "image_width": NaN, "image_height": 480}',
     r"NaN is not a number"),
    ('{"camera_matrix": {"rows": 3, "cols": 3, "data": %s}, "image_width": 1e400, "image_height": 480}',
     r"image_width must be a positive integer"),
])
def test_json_calibration_with_non_finite_or_negative_shape_is_a_config_error(tmp_path, text, match):
    p = tmp_path / "bad.json"
    p.write_text(text % json.dumps(K.reshape(-1).tolist()))
    with pytest.raises(ConfigError, match=match):
        load_calibration(p)
