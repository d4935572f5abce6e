"""Replay a run's camera poses through the fast renderer and ArucoDetector.detect_tracked.

Run from the repository root (RUN is a `skyservo run` folder with flight.tlog and scenario.toml):

    .venv/bin/python benchmarks/bench_detection_replay.py RUN [--against REV] [--rounds N] [--cv-threads N]

The plant's truth (DEBUG_FLOAT_ARRAY SIMTRUTH at truth_hz: vehicle position and attitude, target
position and heading) gives one camera pose per truth sample; each is rendered once with the fast
renderer, then the frames go through ``detect_tracked`` in order, each frame's result being the
next frame's ``previous``, as the companion does. Prints the detection time per frame (mean,
median, p99; each frame's time is the median over --rounds passes), the mean time by number of
markers found, and the region hits / fallbacks. With ``--against REV`` the companion/detection.py
of that git revision is replayed too, interleaved pass by pass, and the marker counts of the two
are compared frame by frame. Needs no second process and no zenoh: the detection share of a run
without running it. A script, not a test: numbers depend on the machine; compare them as ratios.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flightcore.mavlink_env import configure  # noqa: E402

configure()

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from companion.detection import ArucoDetector  # noqa: E402
from flightcore.process import add_cv_threads_argument, set_cv_threads  # noqa: E402
from flightcore.config import load_scenario  # noqa: E402
from flightcore.frames import quat_from_euler  # noqa: E402
from flightcore.state import TargetState  # noqa: E402
from sim.camera import FastRenderer  # noqa: E402
from skyservo.series import extract_series  # noqa: E402
from skyservo.tlog import read_tlog  # noqa: E402


def render_run(run: Path) -> tuple[list[np.ndarray], object]:
    """(frames, scenario): one fast-renderer frame per truth sample of run/flight.tlog."""
    scn = load_scenario(str(run / "scenario.toml"))
    truth = extract_series(read_tlog(run / "flight.tlog")).truth
    if truth is None or len(truth) == 0:
        raise SystemExit(f"{run / 'flight.tlog'}: no SIMTRUTH samples")
    renderer = FastRenderer(scn.camera, scn.target)
    frames = []
    for i in range(len(truth)):
        tgt = TargetState(float(truth["t"][i]), tuple(float(truth[f"target_pos_{a}"][i]) for a in "ned"),
                          (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), float(truth["target_yaw"][i]), 0.0)
        pos = tuple(float(truth[f"pos_{a}"][i]) for a in "ned")
        q_NB = quat_from_euler(float(truth["roll"][i]), float(truth["pitch"][i]), float(truth["yaw"][i]))
        frames.append(renderer.render(pos, q_NB, tgt))
    return frames, scn


def detector_class_at(rev: str):
    """ArucoDetector of companion/detection.py at git revision ``rev``, as a separate module."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:companion/detection.py"],
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "detection_at_rev.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("detection_at_rev", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module.ArucoDetector


def replay_once(cls, frames, scn) -> tuple[np.ndarray, np.ndarray, int, int]:
    """(seconds per frame, markers found per frame, region hits, region fallbacks) of one pass."""
    det = cls(scn.target.dictionary, tuple(scn.target.marker_ids), refine=True)
    prev = None
    times = np.empty(len(frames))
    counts = np.empty(len(frames), dtype=int)
    for k, frame in enumerate(frames):
        t0 = time.perf_counter()
        prev = det.detect_tracked(frame, prev)
        times[k] = time.perf_counter() - t0
        counts[k] = prev.count
    return times, counts, det.roi_hits, det.roi_fallbacks


def summary(label: str, passes) -> tuple[str, np.ndarray]:
    ms = 1e3 * np.median(np.stack([p[0] for p in passes]), axis=0)
    counts = passes[0][1]
    by_count = ", ".join(f"{n}: {ms[counts == n].mean():.3f} ms x {int((counts == n).sum())}"
                         for n in range(int(counts.max()) + 1) if (counts == n).any())
    text = (f"{label}: mean {ms.mean():.3f} ms, median {np.median(ms):.3f} ms, "
            f"p99 {np.percentile(ms, 99):.3f} ms per frame; region hits {passes[0][2]}, "
            f"fallbacks {passes[0][3]}\n    by markers found: {by_count}")
    return text, counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="run folder (flight.tlog, scenario.toml)")
    ap.add_argument("--against", metavar="REV", help="also replay companion/detection.py at this git revision")
    ap.add_argument("--rounds", type=int, default=3, help="passes over the run per detector (default 3)")
    add_cv_threads_argument(ap)
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds {args.rounds}: need at least 1")
    if args.cv_threads < 0:
        ap.error(f"--cv-threads {args.cv_threads}: must be >= 0")
    set_cv_threads(args.cv_threads)
    frames, scn = render_run(args.run)
    print(f"{args.run}: {len(frames)} frames {scn.camera.resolution[0]}x{scn.camera.resolution[1]}, "
          f"{cv2.getNumThreads()} cv2 thread(s), {args.rounds} passes")
    detectors = {"current": ArucoDetector}
    if args.against:
        detectors[args.against] = detector_class_at(args.against)
    passes: dict[str, list] = {name: [] for name in detectors}
    for _ in range(args.rounds):
        for name, cls in detectors.items():
            passes[name].append(replay_once(cls, frames, scn))
    counts = {}
    for name in detectors:
        text, counts[name] = summary(name, passes[name])
        print(text)
    if args.against:
        a, b = counts["current"], counts[args.against]
        print(f"markers found: same in {int((a == b).sum())}/{len(a)} frames, current finds fewer in "
              f"{int((a < b).sum())}, more in {int((a > b).sum())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
