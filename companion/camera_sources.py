"""Camera sources for the companion: zenoh frames, V4L2 devices, video files, stream URLs.

``--camera SOURCE`` forms (:func:`parse_camera_spec`):

* ``zenoh:KEY`` — frames published with ``flightcore.wire.pack_frame`` (the plant in SITL, or
  ``skyservo camera`` on a drone); the header carries stamp and intrinsics. Default.
* ``v4l2:/dev/videoN``, ``v4l2:N``, ``/dev/videoN`` or a bare index ``N`` — a local camera.
* ``file:PATH`` — a recorded video; frame k is stamped k / FPS (the file's rate).
* ``rtsp://…``, ``rtmp://…``, ``udp://…``, ``tcp://…``, ``http(s)://…`` — a stream opened with
  OpenCV's FFmpeg backend (opencv-python-headless has no GStreamer).

Every source has ``read(timeout_s) -> Frame | None``: a frame, None at the end of a file, and a
:class:`flightcore.errors.CameraError` naming the source when it cannot be opened or delivers
nothing within the timeout — never a hang (live cameras are read on a thread). ``clock`` says
what the stamps mean: ``"local"`` (CLOCK_MONOTONIC at capture), ``"replay"`` (file time) or
``"auto"`` (zenoh: the publisher's clock, simulation time from the plant or CLOCK_MONOTONIC
from ``skyservo camera``; the app decides against the autopilot's time).
"""

from __future__ import annotations

import logging
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from flightcore import frame_bus, wire
from flightcore.errors import CameraError, ConfigError

log = logging.getLogger(__name__)

DEFAULT_ZENOH_CONNECT = f"tcp/127.0.0.1:{wire.ZENOH_PORT}"
_URL_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "udp://", "tcp://", "http://", "https://", "srt://")


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    seq : sequence number; stamp_us : capture/simulation time [us] on the source's clock;
    image : (H, W) mono8 or (H, W, 3) bgr8, uint8; intrinsics : (fx, fy, cx, cy) [px] from the
    frame header, or None (then the calibration or the scenario gives them);
    received_s : CLOCK_MONOTONIC [s] when the companion got it (processing-time origin).
    """

    seq: int
    stamp_us: int
    image: np.ndarray
    intrinsics: tuple[float, float, float, float] | None
    received_s: float


class CameraSource(Protocol):
    name: str
    clock: str

    def read(self, timeout_s: float) -> Frame | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class CameraSpec:
    """A parsed --camera value: kind in {"zenoh", "v4l2", "file", "url"} and its target."""

    kind: str
    target: str | int

    def __str__(self) -> str:
        return f"{self.kind}:{self.target}" if self.kind != "url" else str(self.target)


def parse_camera_spec(spec: str) -> CameraSpec:
    """Parse a --camera value (see the module doc); ConfigError for anything else."""
    s = spec.strip()
    if s.startswith("zenoh:"):
        key = s[len("zenoh:"):]
        if not key or any(c in key for c in " #?$") or key.startswith("/") or key.endswith("/"):
            raise ConfigError(f"--camera {spec!r}: bad zenoh key expression {key!r}")
        return CameraSpec("zenoh", key)
    if s.startswith("v4l2:"):
        dev = s[len("v4l2:"):]
        if dev.isdigit():
            return CameraSpec("v4l2", int(dev))
        if not dev:
            raise ConfigError(f"--camera {spec!r}: expected v4l2:/dev/videoN or v4l2:N")
        return CameraSpec("v4l2", dev)
    if s.isdigit():
        return CameraSpec("v4l2", int(s))
    if re.fullmatch(r"/dev/video\d+", s):
        return CameraSpec("v4l2", s)
    if s.startswith("file:"):
        path = s[len("file:"):]
        if not path:
            raise ConfigError(f"--camera {spec!r}: expected file:PATH")
        return CameraSpec("file", path)
    if s.lower().startswith(_URL_SCHEMES):
        return CameraSpec("url", s)
    raise ConfigError(f"--camera {spec!r}: expected zenoh:KEY, v4l2:/dev/videoN, a device index, "
                      "file:PATH or a stream URL (rtsp://, udp://, ...)")


def open_camera(spec: str | CameraSpec, *, zenoh_connect: str = DEFAULT_ZENOH_CONNECT,
                open_timeout_s: float = 5.0, pace: bool = False, latest_only: bool = False,
                session: Any = None) -> "CameraSource":
    """Open a camera source. Raises CameraError naming it when it cannot be opened.

    pace : play a file at its frame rate instead of as fast as possible.
    latest_only : zenoh/live: hand out only the newest frame (real-time consumers); lockstep
        wants every frame (the default).
    session : an open zenoh session to reuse (zenoh sources only).
    """
    cs = parse_camera_spec(spec) if isinstance(spec, str) else spec
    if cs.kind == "zenoh":
        return ZenohSource(str(cs.target), connect=zenoh_connect, latest_only=latest_only, session=session)
    if cs.kind == "file":
        return FileSource(str(cs.target), pace=pace)
    return LiveSource(cs, open_timeout_s=open_timeout_s, latest_only=latest_only)


# ------------------------------------------------------------------------------------------
# zenoh


def zenoh_config(connect: str | None = None, listen: str | None = None) -> Any:
    """zenoh peer-mode config with explicit endpoints and multicast scouting off (docs/wire.md §10)."""
    return wire.zenoh_peer_config(listen=listen, connect=connect)


def open_zenoh(connect: str | None = None, listen: str | None = None) -> Any:
    """Open a zenoh session (:func:`flightcore.frame_bus.open_session`); CameraError naming the endpoint."""
    return frame_bus.open_session(listen=listen, connect=connect, error=CameraError)


class ZenohSource:
    """Frames from a zenoh key (payload = wire.pack_frame), through the frame bus
    (:class:`flightcore.frame_bus.FrameSubscriber`). Malformed payloads are counted and logged.

    A payload in shared memory (the plant's FramePublisher on the same host) is copied out once
    inside the sample callback, which releases the publisher's buffer when it returns; a network
    payload is copied once too. ``shm_frames`` counts the payloads that came in shared memory.
    """

    clock = "auto"

    def __init__(self, key: str, connect: str | None = DEFAULT_ZENOH_CONNECT, latest_only: bool = False,
                 session: Any = None, max_queue: int = 256) -> None:
        self.name = f"zenoh:{key} via {connect}"
        self.key = key
        self._own_session = session is None
        self._session = open_zenoh(connect) if session is None else session
        self._queue: queue.Queue[tuple[bytes, float]] = queue.Queue(maxsize=max_queue)
        self._latest_only = latest_only
        self.rejected = 0
        self.dropped = 0
        self.shm_frames = 0
        self._sub = frame_bus.FrameSubscriber(self._session, key, self._on_payload)

    def _on_payload(self, data: bytes, in_shm: bool) -> None:
        if in_shm:
            self.shm_frames += 1
        item = (data, time.monotonic())
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            try:
                self._queue.get_nowait()
                self._queue.put_nowait(item)
            except (queue.Empty, queue.Full):
                pass

    def read(self, timeout_s: float) -> Frame | None:
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            try:
                payload, received = self._queue.get(timeout=max(remaining, 0.0))
            except queue.Empty:
                raise CameraError(f"camera {self.name}: no frame within {timeout_s:g} s "
                                  "(is the plant or `skyservo camera` publishing?)") from None
            if self._latest_only:
                while True:
                    try:
                        payload, received = self._queue.get_nowait()
                    except queue.Empty:
                        break
            try:
                hdr, img = wire.unpack_frame(payload)
            except ValueError as exc:
                self.rejected += 1
                log.warning("camera %s: rejected frame %d: %s", self.name, self.rejected, exc)
                continue
            return Frame(hdr.seq, hdr.stamp_us, img, (hdr.fx, hdr.fy, hdr.cx, hdr.cy), received)

    def close(self) -> None:
        self._sub.close()
        if self._own_session:
            self._session.close()


# ------------------------------------------------------------------------------------------
# OpenCV sources


def _cv_open(target: str | int, kind: str, open_timeout_s: float) -> Any:
    import cv2

    timeout_ms = int(open_timeout_s * 1000)
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, timeout_ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms]
    if kind == "v4l2":
        cap = cv2.VideoCapture(target, cv2.CAP_V4L2)
    else:
        cap = cv2.VideoCapture(target, cv2.CAP_FFMPEG, params)
    return cap


class FileSource:
    """A recorded video; frame k is stamped round(k * 1e6 / fps) us (file time, clock "replay")."""

    clock = "replay"

    def __init__(self, path: str, pace: bool = False, fps: float | None = None) -> None:
        self.name = f"file:{path}"
        if not Path(path).is_file():
            raise CameraError(f"camera {self.name}: no such file")
        self._cap = _cv_open(path, "file", 5.0)
        if not self._cap.isOpened():
            raise CameraError(f"camera {self.name}: OpenCV cannot open it as a video")
        import cv2

        rate = fps if fps is not None else float(self._cap.get(cv2.CAP_PROP_FPS))
        if not (rate > 0 and rate < 10000):
            self._cap.release()
            raise CameraError(f"camera {self.name}: the file has no usable frame rate ({rate!r})")
        self.fps = rate
        self._pace = pace
        self._seq = 0
        self._t0: float | None = None

    def read(self, timeout_s: float) -> Frame | None:
        ok, img = self._cap.read()
        if not ok:
            return None
        seq = self._seq
        self._seq += 1
        stamp_us = round(seq * 1e6 / self.fps)
        if self._pace:
            now = time.monotonic()
            if self._t0 is None:
                self._t0 = now
            wait = self._t0 + stamp_us * 1e-6 - now
            if wait > 0:
                time.sleep(wait)
        return Frame(seq, stamp_us, np.ascontiguousarray(img), None, time.monotonic())

    def close(self) -> None:
        self._cap.release()


class LiveSource:
    """A V4L2 device or a stream URL, read on a thread; stamps = CLOCK_MONOTONIC at capture [us]."""

    clock = "local"

    def __init__(self, spec: CameraSpec, open_timeout_s: float = 5.0, latest_only: bool = False) -> None:
        self.name = str(spec)
        self._cap = _cv_open(spec.target, spec.kind, open_timeout_s)
        if not self._cap.isOpened():
            self._cap.release()
            what = "device" if spec.kind == "v4l2" else "stream"
            raise CameraError(f"camera {self.name}: the {what} could not be opened (missing, busy or unreachable)")
        self._queue: queue.Queue[tuple[np.ndarray | None, int, float]] = queue.Queue(maxsize=4 if latest_only else 64)
        self._latest_only = latest_only
        self._stop = threading.Event()
        self._seq = 0
        self._thread = threading.Thread(target=self._run, name=f"camera {self.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ok, img = self._cap.read()
            stamp_us = time.monotonic_ns() // 1000
            item = (img if ok else None, stamp_us, time.monotonic())
            try:
                self._queue.put(item, timeout=1.0)
            except queue.Full:
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    pass
            if not ok:
                break

    def read(self, timeout_s: float) -> Frame | None:
        try:
            img, stamp_us, received = self._queue.get(timeout=timeout_s)
            if self._latest_only:
                while not self._queue.empty():
                    img, stamp_us, received = self._queue.get_nowait()
        except queue.Empty:
            raise CameraError(f"camera {self.name}: no frame within {timeout_s:g} s") from None
        if img is None:
            raise CameraError(f"camera {self.name}: stopped delivering frames")
        seq = self._seq
        self._seq += 1
        return Frame(seq, stamp_us, np.ascontiguousarray(img), None, received)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._cap.release()


# ------------------------------------------------------------------------------------------
# In-process source (tests, embedding)


class QueueSource:
    """Frames pushed by the caller (``put``); ``finish()`` ends the stream. Clock as given."""

    def __init__(self, name: str = "queue", clock: str = "auto") -> None:
        self.name = name
        self.clock = clock
        self._queue: queue.Queue[Frame | None] = queue.Queue()

    def put(self, frame: Frame) -> None:
        self._queue.put(frame)

    def finish(self) -> None:
        self._queue.put(None)

    def read(self, timeout_s: float) -> Frame | None:
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            raise CameraError(f"camera {self.name}: no frame within {timeout_s:g} s") from None

    def close(self) -> None:
        pass
