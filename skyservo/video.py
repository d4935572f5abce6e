"""``skyservo video RUN_DIR [--out onboard.mp4]``: what the onboard camera saw, with the detections.

The frames are re-rendered, not recorded: for every camera tick (``rates.outer_hz``, the rate the
plant renders and publishes frames at, docs/wire.md) the vehicle pose (``pos_*``, ``roll``,
``pitch``, ``yaw``) and the target pose (``target_pos_*``, ``target_yaw``) are read from the
simulation truth in ``flight.tlog`` and drawn with the run's ``scenario.toml`` by the same
renderer (``sim.camera``; deterministic). The truth is logged as float32, so the poses differ
from the flight's float64 ones by their rounding (< 1e-7 relative, far below a pixel). The same
detector as the companion (``companion.detection.ArucoDetector.detect_tracked``) then runs on each
frame, and the overlay draws:

* the detected markers (outline and id) and the four POIs as measured (the marker centres, the
  diagonal intersections the companion uses; only fully detected markers: partial-marker
  tracking does not exist yet);
* the centroid of the measured POIs (pixel mean);
* the desired centre: where the virtual camera's optical axis (straight down, the ζ_x = ζ_y = 0
  set-point of docs/notation.md) meets the real image, i.e. the projection of the nadir ray;
* the image-edge margin: the rectangle inset by half a marker side at z_d, which a POI must stay
  inside for its whole marker to be in the image at the hover height;
* a HUD: simulation time, flight mode (vehicle HEARTBEAT), companion phase, e = ζd − ζ, the
  adaptive gains k and the commanded thrust (from the companion's IBVS array at that frame).

``--layout side-by-side`` adds a top view (north up, east right) of the vehicle and target paths.
The MP4 is written with OpenCV's VideoWriter: H.264 (``avc1``) where the OpenCV build has an
encoder for it, else MPEG-4 part 2 (``mp4v``); the codec used is printed.

The geometry of the overlay (:func:`overlay_geometry`) is a pure function; drawing and writing
are the shell.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightcore import wire
from flightcore.config import Scenario
from flightcore.frames import quat_from_euler
from flightcore.state import TargetState

# BGR colours
MARKER_BGR = (60, 200, 60)
POI_BGR = (40, 40, 235)
CENTROID_BGR = (220, 60, 220)
DESIRED_BGR = (230, 200, 40)
MARGIN_BGR = (40, 200, 230)
HUD_BGR = (255, 255, 255)
POI_RADIUS_PX = 5


@dataclass(frozen=True)
class FramePose:
    """The truth at one camera tick: t [s sim], wall [s, record time], vehicle NED pose
    (pos [m], q_NB body FRD -> NED (w, x, y, z)) and target (TargetState), index into the truth table."""

    t: float
    wall: float
    vehicle_pos: tuple[float, float, float]
    q_NB: tuple[float, float, float, float]
    target: TargetState
    index: int


def frame_poses(truth, camera_hz: float) -> list[FramePose]:
    """One pose per camera tick t_k = k / camera_hz inside the truth's time span, from the truth
    sample nearest t_k (the same sample when truth_hz = camera_hz, as in every scenario here)."""
    t = truth.t
    if not len(t):
        return []
    k0, k1 = math.ceil(t[0] * camera_hz - 1e-6), math.floor(t[-1] * camera_hz + 1e-6)
    out = []
    for k in range(k0, k1 + 1):
        tk = k / camera_hz
        i = int(np.searchsorted(t, tk))
        if i >= len(t) or (i > 0 and abs(t[i - 1] - tk) <= abs(t[i] - tk)):
            i -= 1
        c = {n: float(truth[n][i]) for n in ("pos_n", "pos_e", "pos_d", "roll", "pitch", "yaw", "target_pos_n",
                                             "target_pos_e", "target_pos_d", "target_yaw")}
        if not all(math.isfinite(v) for v in c.values()):
            continue
        target = TargetState(t=tk, pos=(c["target_pos_n"], c["target_pos_e"], c["target_pos_d"]),
                             vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), yaw=c["target_yaw"], yaw_rate=0.0)
        out.append(FramePose(tk, float(truth.wall[i]), (c["pos_n"], c["pos_e"], c["pos_d"]),
                             quat_from_euler(c["roll"], c["pitch"], c["yaw"]), target, i))
    return out


@dataclass(frozen=True)
class Overlay:
    """What is drawn on one frame, in pixels (col, row).

    ids: detected marker ids; corners_px (N, 4, 2); pois_px (N, 2) measured marker centres;
    centroid_px (2,) pixel mean of the POIs (None unless all four are seen); desired_px (2,) the
    nadir projection (None if the camera does not look down); margin_px (x0, y0, x1, y1).
    """

    ids: tuple[int, ...]
    corners_px: np.ndarray
    pois_px: np.ndarray
    centroid_px: np.ndarray | None
    desired_px: np.ndarray | None
    margin_px: tuple[float, float, float, float]


def overlay_geometry(detection, pose: FramePose, K, R_BC: np.ndarray, marker_size: float, z_d: float,
                     n_markers: int) -> Overlay:
    """The overlay of one frame from its detection and truth pose (pure)."""
    from sim.camera import camera_rotation

    R_NC = camera_rotation(pose.q_NB, R_BC)
    d = R_NC.T @ np.array([0.0, 0.0, 1.0])          # the nadir ray in camera coordinates
    desired = None
    if d[2] > 1e-6:
        desired = np.array([K.cx + K.fx * d[0] / d[2], K.cy + K.fy * d[1] / d[2]])
    mx, my = 0.5 * marker_size * K.fx / z_d, 0.5 * marker_size * K.fy / z_d
    margin = (-0.5 + mx, -0.5 + my, K.width - 0.5 - mx, K.height - 0.5 - my)
    pois = np.asarray(detection.centres_px, float).reshape(-1, 2)
    centroid = pois.mean(axis=0) if detection.count == n_markers else None
    return Overlay(tuple(detection.ids), np.asarray(detection.corners_px, float).reshape(-1, 4, 2), pois,
                   centroid, desired, margin)


def _pt(p) -> tuple[int, int]:
    """Pixel (col, row) as cv2's fixed-point coordinates with 4 fractional bits."""
    return (int(round(float(p[0]) * 16)), int(round(float(p[1]) * 16)))


def draw_overlay(img_bgr: np.ndarray, ov: Overlay) -> None:
    import cv2

    x0, y0, x1, y1 = ov.margin_px
    cv2.rectangle(img_bgr, _pt((x0, y0)), _pt((x1, y1)), MARGIN_BGR, 1, cv2.LINE_AA, 4)
    for mid, corners, poi in zip(ov.ids, ov.corners_px, ov.pois_px):
        cv2.polylines(img_bgr, [np.array([_pt(c) for c in corners], np.int32)], True, MARKER_BGR, 2, cv2.LINE_AA, 4)
        top = corners[np.argmin(corners[:, 1])]
        cv2.putText(img_bgr, f"id {mid}", (int(top[0]) + 4, int(top[1]) - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    MARKER_BGR, 1, cv2.LINE_AA)
        cv2.circle(img_bgr, _pt(poi), POI_RADIUS_PX * 16, POI_BGR, -1, cv2.LINE_AA, 4)
    if ov.desired_px is not None:
        c = _pt(ov.desired_px)
        cv2.circle(img_bgr, c, 9 * 16, DESIRED_BGR, 2, cv2.LINE_AA, 4)
        cv2.drawMarker(img_bgr, (c[0] // 16, c[1] // 16), DESIRED_BGR, cv2.MARKER_CROSS, 26, 1, cv2.LINE_AA)
    if ov.centroid_px is not None:
        c = ov.centroid_px
        cv2.drawMarker(img_bgr, (int(round(c[0])), int(round(c[1]))), CENTROID_BGR, cv2.MARKER_TILTED_CROSS, 14, 2,
                       cv2.LINE_AA)


@dataclass(frozen=True)
class HudValues:
    t: float
    mode: str
    phase: str
    e: tuple[float, float, float, float] | None
    k: tuple[float, float, float, float] | None
    thrust: float | None
    markers: int


def hud_lines(h: HudValues) -> list[str]:
    def f4(v):
        return "  ".join("   n/a" if not math.isfinite(x) else f"{x:+.3f}" for x in v) if v else "n/a"

    return [f"t {h.t:6.2f} s   mode {h.mode}   phase {h.phase}   markers {h.markers}/4",
            f"e = zd - z  (x y z psi)  {f4(h.e)}",
            f"k  (x y z psi)           {f4(h.k)}",
            "thrust T " + ("n/a" if h.thrust is None or not math.isfinite(h.thrust) else f"{h.thrust:.2f} N")]


def draw_hud(img_bgr: np.ndarray, lines: list[str]) -> None:
    import cv2

    h = 18 * len(lines) + 8
    roi = img_bgr[:h, :]
    roi[:] = (roi * 0.45).astype(np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(img_bgr, text, (6, 17 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.46, HUD_BGR, 1, cv2.LINE_AA)
    legend = (("POI (measured)", POI_BGR), ("centroid", CENTROID_BGR), ("desired centre", DESIRED_BGR),
              ("margin", MARGIN_BGR))
    strip = img_bgr[-20:, :]
    strip[:] = (strip * 0.45).astype(np.uint8)
    y = img_bgr.shape[0] - 6
    x = 6
    for text, col in legend:
        cv2.circle(img_bgr, (x + 5, y - 4), 4, col, -1, cv2.LINE_AA)
        cv2.putText(img_bgr, text, (x + 14, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, HUD_BGR, 1, cv2.LINE_AA)
        x += 22 + 8 * len(text)


class TopView:
    """North-up top view of the vehicle (and target) paths, drawn progressively."""

    def __init__(self, size: tuple[int, int], truth) -> None:
        self.w, self.h = size
        pts = [truth[c] for c in ("pos_n", "pos_e", "target_pos_n", "target_pos_e")]
        n = np.concatenate([pts[0], pts[2]])
        e = np.concatenate([pts[1], pts[3]])
        ok = np.isfinite(n) & np.isfinite(e)
        n, e = n[ok], e[ok]
        cn, ce = 0.5 * (n.max() + n.min()), 0.5 * (e.max() + e.min())
        span = max(n.max() - n.min(), e.max() - e.min(), 1.0) * 1.15
        self.scale = min(self.w, self.h - 40) / span
        self.cn, self.ce = cn, ce
        self.veh = self._px(truth["pos_n"], truth["pos_e"])
        self.tgt = self._px(truth["target_pos_n"], truth["target_pos_e"])

    def _px(self, n, e) -> np.ndarray:
        col = self.w / 2 + (np.asarray(e) - self.ce) * self.scale
        row = (self.h + 40) / 2 - (np.asarray(n) - self.cn) * self.scale
        return np.stack([col, row], axis=1)

    def draw(self, i: int) -> np.ndarray:
        import cv2

        img = np.full((self.h, self.w, 3), 245, np.uint8)
        for path, col in ((self.tgt, (60, 60, 200)), (self.veh, (200, 90, 30))):
            seg = path[: i + 1]
            seg = seg[np.isfinite(seg).all(axis=1)]
            if len(seg) > 1:
                cv2.polylines(img, [np.round(seg * 16).astype(np.int32)], False, col, 1, cv2.LINE_AA, 4)
            if len(seg):
                cv2.circle(img, _pt(seg[-1]), 5 * 16, col, -1, cv2.LINE_AA, 4)
        bar = 1.0 * self.scale
        cv2.line(img, (10, self.h - 12), (10 + int(bar), self.h - 12), (0, 0, 0), 2)
        cv2.putText(img, "1 m", (14 + int(bar), self.h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, "top view (N up, E right): vehicle blue, target red", (6, 16), cv2.FONT_HERSHEY_SIMPLEX,
                    0.42, (0, 0, 0), 1, cv2.LINE_AA)
        return img


def _open_writer(path: Path, fps: float, size: tuple[int, int], codec: str | None):
    """The first of avc1 (H.264), mp4v that this OpenCV build opens (OpenCV's own log silenced
    while probing; FFmpeg may still print why H.264 is unavailable)."""
    import cv2

    for fourcc in ((codec,) if codec else ("avc1", "mp4v")):
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        try:
            w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if w.isOpened():
            return w, fourcc
        w.release()
    raise RuntimeError(f"OpenCV cannot write {path} with {codec or 'avc1 or mp4v'}")


@dataclass(frozen=True)
class VideoResult:
    path: Path
    frames: int
    fps: float
    codec: str
    wall_s: float
    overlays: list[Overlay]


def _mode_at(heartbeats, wall: float) -> str:
    mode = "?"
    for hb in heartbeats:
        if hb.wall_time_s > wall:
            break
        mode = hb.mode
    return mode


def make_video(series, scenario: Scenario, out: Path, fps: float | None = None, layout: str = "camera",
               renderer: str | None = None, progress=None, codec: str | None = None,
               keep_overlays: bool = False) -> VideoResult:
    """Render, detect, draw and write every camera frame of the flight in ``series``."""
    import cv2

    from companion.detection import ArucoDetector
    from sim.camera import intrinsics, make_renderer, mount_rotation

    truth = series.truth
    if truth is None or not truth.has("pos_n"):
        raise ValueError("the log has no simulation truth (DEBUG_FLOAT_ARRAY SIMTRUTH): nothing to re-render")
    cam, tp = scenario.camera, scenario.target
    camera_hz = float(scenario.rates.outer_hz)
    poses = frame_poses(truth, camera_hz)
    fps = float(fps or camera_hz)
    K = intrinsics(cam)
    R_BC = mount_rotation(cam)
    rend = make_renderer(renderer or cam.renderer, cam, tp)
    det = ArucoDetector(tp.dictionary, tuple(tp.marker_ids), refine=True)
    ib = series.ibvs
    ib_t = ib.t if ib is not None else np.array([])
    top = TopView((K.height, K.height), truth) if layout == "side-by-side" else None
    size = (K.width + (K.height if top else 0), K.height)
    writer, used = _open_writer(out, fps, size, codec)
    overlays: list[Overlay] = []
    prev = None
    t0 = time.perf_counter()
    try:
        for n, pose in enumerate(poses):
            img = rend.render(pose.vehicle_pos, pose.q_NB, pose.target)
            d = det.detect_tracked(img, prev)
            prev = d
            ov = overlay_geometry(d, pose, K, R_BC, tp.marker_size, scenario.outer.z_d, len(tp.marker_ids))
            if keep_overlays:
                overlays.append(ov)
            bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            draw_overlay(bgr, ov)
            e = k = thrust = None
            phase = "not logged"
            j = int(np.searchsorted(ib_t, pose.t - 1e-6)) if len(ib_t) else 0
            if len(ib_t) and j < len(ib_t) and abs(ib_t[j] - pose.t) < 0.5 / camera_hz:
                e = tuple(float(ib[c][j]) for c in ("e_x", "e_y", "e_z", "e_psi"))
                k = tuple(float(ib[c][j]) for c in ("k_x", "k_y", "k_z", "k_psi"))
                thrust = float(ib["thrust"][j])
                s = ib["state"][j]
                phase = wire.COMPANION_STATES[int(s)] if math.isfinite(s) and 0 <= s < len(wire.COMPANION_STATES) \
                    else "?"
            draw_hud(bgr, hud_lines(HudValues(pose.t, _mode_at(series.heartbeats, pose.wall), phase, e, k, thrust,
                                              d.count)))
            if top is not None:
                bgr = np.hstack([bgr, top.draw(pose.index)])
            writer.write(bgr)
            if progress:
                progress(n + 1, len(poses), time.perf_counter() - t0)
    finally:
        writer.release()
        close = getattr(rend, "close", None)
        if close:
            close()
    return VideoResult(out, len(poses), fps, used, time.perf_counter() - t0, overlays)


def _progress_bar(stream):
    def show(done: int, total: int, elapsed: float) -> None:
        if done % 25 and done != total:
            return
        width = 30
        fill = int(width * done / max(total, 1))
        rate = done / elapsed if elapsed > 0 else 0.0
        stream.write(f"\rvideo [{'#' * fill}{'.' * (width - fill)}] {done}/{total} frames {rate:5.0f} fps")
        if done == total:
            stream.write("\n")
        stream.flush()

    return show


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, help="a run folder (flight.tlog and scenario.toml, as `skyservo run` leaves)")
    parser.add_argument("--out", type=Path, default=None, help="MP4 to write (default: RUN_DIR/onboard.mp4)")
    parser.add_argument("--layout", choices=("camera", "side-by-side"), default="camera",
                        help="side-by-side: the camera next to a top view of vehicle and target paths")
    parser.add_argument("--fps", type=float, default=None, help="frame rate of the MP4 (default: the camera's, rates.outer_hz)")
    parser.add_argument("--renderer", choices=("fast", "pybullet"), default=None,
                        help="renderer (default: the run's camera.renderer, which drew the flight's frames)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from flightcore.config import load_scenario
    from skyservo.inspect import progress_enabled
    from skyservo.series import extract_series
    from skyservo.tlog import TlogReader

    log, sc_path = args.run_dir / "flight.tlog", args.run_dir / "scenario.toml"
    for p in (log, sc_path):
        if not p.is_file():
            print(f"skyservo video: {args.run_dir}: no {p.name} (a run folder holds flight.tlog and scenario.toml)",
                  file=sys.stderr)
            return 2
    if args.fps is not None and not (args.fps > 0 and math.isfinite(args.fps)):
        print(f"skyservo video: --fps {args.fps} must be a positive number", file=sys.stderr)
        return 2
    out = args.out or args.run_dir / "onboard.mp4"
    if out.suffix.lower() != ".mp4" or not out.parent.is_dir():
        print(f"skyservo video: --out {out}: needs an .mp4 file name in an existing folder", file=sys.stderr)
        return 2
    scenario = load_scenario(sc_path)
    series = extract_series(TlogReader(log))
    show = not args.no_progress and progress_enabled(sys.stderr)
    try:
        res = make_video(series, scenario, out, fps=args.fps, layout=args.layout, renderer=args.renderer,
                         progress=_progress_bar(sys.stderr) if show else None)
    except ValueError as exc:
        print(f"skyservo video: {log}: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:                      # no MP4 writer in this OpenCV build
        print(f"skyservo video: {exc}", file=sys.stderr)
        return 1
    dur = res.frames / res.fps
    print(f"video: {res.frames} frames at {res.fps:g} fps ({dur:.2f} s), codec {res.codec} "
          f"({'H.264' if res.codec == 'avc1' else 'MPEG-4 part 2'}): {out}; rendered in {res.wall_s:.1f} s "
          f"({res.frames / res.wall_s:.0f} frames/s, {dur / res.wall_s:.1f}x real time)")
    return 0
