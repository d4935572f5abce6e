"""The camera-frame bus over zenoh 1.x: sessions, the frame/target publisher, the subscriber.

One module for every process that moves camera frames: the plant (frames rendered by sim/ and
the target truth), ``skyservo camera`` (a real camera onto the same key) and the companion's
:class:`companion.camera_sources.ZenohSource`. Peer mode, no router, multicast scouting off,
explicit endpoints (:func:`open_session`; endpoints checked by :func:`parse_zenoh_endpoint`
before anything opens). Payloads: :func:`flightcore.wire.pack_frame` / ``pack_target`` on the
keys ``wire.camera_key`` / ``wire.target_key`` (docs/wire.md §10).

Publishing (:class:`FramePublisher`): blocking congestion control in lockstep, so no frame is
dropped under load; drop in real time (the newest frame matters, not every frame). Frames go out
in zenoh shared memory (``zenoh.shm``): each frame is written with
:func:`flightcore.wire.pack_frame_into` into a fresh buffer from a provider sized for
``shm_capacity_frames`` frames and put as a ``ZShm``. eclipse-zenoh 1.10's ``ZShmMut`` has no buffer
protocol and takes bytes only, so the pixels are copied twice (``tobytes``, then into SHM; a
reused staging bytearray measured ~15 us slower per 640x480 frame with cold caches), against
the bytes path's ``pack_frame`` copy, ZBytes conversion and zenoh's own copy into its SHM pool
(``transport/shared_memory/transport_optimization``, on by default in 1.10). The wire layout is
the same on both paths. A buffer stays allocated while it is in flight or held by a subscriber;
a provider must outlive the frames put from it, so it lives until :meth:`FramePublisher.close`.
A subscriber on the same host with SHM enabled maps the buffer; one with SHM disabled or on
another host (another container without a shared /dev/shm) gets the bytes over the network:
zenoh copies them out itself. When the provider cannot be created (no usable /dev/shm) or a
buffer cannot be allocated (all buffers still held by subscribers), the frame goes out on the
bytes path (``wire.pack_frame``); the first fallback is logged, all are counted in
:attr:`FramePublisher.shm_fallbacks`. benchmarks/bench_zenoh.py measures both paths.

Subscribing (:class:`FrameSubscriber`): the sample callback copies the payload out once —
``bytes(ZShm)`` for shared memory (zenoh 1.10 has no buffer protocol, so no zero-copy view),
``to_bytes()`` otherwise — and returns, which releases the publisher's buffer.
"""

from __future__ import annotations

import logging
import re
from typing import Any, Callable

import numpy as np

from flightcore import wire
from flightcore.errors import ConfigError

log = logging.getLogger(__name__)

MAX_PROVIDERS = 4   # shared-memory providers per publisher (a new one when the frame size grows)
#: zenoh link protocols whose address is HOST:PORT, and those whose address is a path/name.
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_PATH_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d+)$")


def parse_zenoh_endpoint(text: str, option: str = "--zenoh-listen") -> str:
    """Check a zenoh endpoint, ``<protocol>/<address>[?<metadata>][#<config>]`` (zenoh 1.x),
    e.g. ``tcp/127.0.0.1:7447``; returns it unchanged or raises a one-line ConfigError naming it.
    HOST:PORT protocols need a port in 1..65535."""
    proto, sep, rest = (text or "").partition("/")
    example = "e.g. tcp/127.0.0.1:7447"
    if not sep or not rest:
        raise ConfigError(f"{option} {text!r}: expected a zenoh endpoint PROTOCOL/ADDRESS, {example}")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if proto in _HOST_PORT_PROTOCOLS:
        m = _HOST_PORT.match(address)
        if m is None:
            raise ConfigError(f"{option} {text!r}: expected {proto}/HOST:PORT, {example}")
        port = int(m.group(2))
        if not 1 <= port <= 65535:
            raise ConfigError(f"{option} {text!r}: port {port} outside 1..65535")
        return text
    if proto in _PATH_PROTOCOLS:
        if not address:
            raise ConfigError(f"{option} {text!r}: {proto}/ needs an address")
        return text
    known = ", ".join(_HOST_PORT_PROTOCOLS + _PATH_PROTOCOLS)
    raise ConfigError(f"{option} {text!r}: unknown zenoh protocol {proto!r} (one of {known})")


def open_session(listen: str | None = None, connect: str | None = None,
                 error: type[Exception] = OSError) -> Any:
    """A zenoh peer session on explicit endpoints; ``error`` (naming the endpoints) on failure."""
    import zenoh

    try:
        return zenoh.open(wire.zenoh_peer_config(listen=listen, connect=connect))
    except Exception as exc:  # zenoh.ZError: endpoint busy or malformed
        what = " and ".join(f"{k} {v!r}" for k, v in (("listen on", listen), ("connect to", connect)) if v)
        raise error(f"zenoh: cannot {what or 'open a session'}: {exc}") from None


class FramePublisher:
    """Publishes frames (and, for the plant, target truth). Use as a context manager or call
    :meth:`close`.

    listen / connect : endpoints of the session it opens (ignored when ``session`` is given; the
    caller then closes that session). vehicle : the ``<vehicle>`` part of the keys; key : the
    frame key instead of ``wire.camera_key(vehicle)``. blocking : CongestionControl.BLOCK
    (lockstep) instead of DROP. shm : publish frames in shared-memory buffers (False: always the
    bytes path). shm_capacity_frames : frames the provider can hold at once (subscribers release
    a buffer when their sample callback returns; a full provider means a bytes-path frame, not a
    wait). target : also declare the target-truth publisher (the plant).

    Counters: frames (all published), shm_frames (in shared memory), shm_fallbacks (bytes path
    although shm was asked for).
    """

    def __init__(self, listen: str | None = None, vehicle: str = "1", blocking: bool = True, shm: bool = True,
                 shm_capacity_frames: int = 8, *, connect: str | None = None, session: Any = None,
                 key: str | None = None, target: bool = True) -> None:
        import zenoh

        if shm_capacity_frames < 1:
            raise ValueError(f"shm_capacity_frames must be >= 1, got {shm_capacity_frames}")
        self.listen = listen
        self.shm = shm
        self.shm_capacity_frames = shm_capacity_frames
        self._ZError = zenoh.ZError
        self._provider = None          # zenoh.shm.ShmProvider, created for the first frame's size
        self._policy = None
        self._retired: list = []       # earlier providers, kept until close (frames may be in flight)
        self._provider_frame_size = 0
        self._shm_disabled_reason: str | None = None if shm else "disabled by the caller"
        self.shm_frames = 0
        self.shm_fallbacks = 0
        self._own_session = session is None
        self.session = open_session(listen, connect) if session is None else session
        cc = zenoh.CongestionControl.BLOCK if blocking else zenoh.CongestionControl.DROP
        self.key = key or wire.camera_key(vehicle)
        self._camera = self.session.declare_publisher(self.key, congestion_control=cc, express=True)
        self._target = (self.session.declare_publisher(wire.target_key(vehicle), congestion_control=cc, express=True)
                        if target else None)
        self.frames = 0
        log.info("zenoh: %s, publishing %s%s", f"listening on {listen}" if listen else f"connected to {connect}",
                 self.key, f" and {wire.target_key(vehicle)}" if target else "")

    @property
    def matching(self) -> bool:
        """True when a subscriber matches the camera key."""
        try:
            return bool(self._camera.matching_status.matching)
        except AttributeError:  # older 1.x: a bool property
            return bool(self._camera.matching_status)

    def publish_target(self, stamp_us: int, values: tuple[float, ...]) -> None:
        """Target truth (x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate) at stamp_us."""
        if self._target is None:
            raise RuntimeError("this FramePublisher was created with target=False")
        self._target.put(wire.pack_target(stamp_us, values))

    def publish_frame(self, header: wire.FrameHeader, image: np.ndarray) -> None:
        """Publish one frame (wire.pack_frame layout); in shared memory when possible."""
        buf = self._shm_frame(header, image) if self._shm_disabled_reason is None else None
        if buf is not None:
            self._camera.put(buf)
            self.shm_frames += 1
        else:
            if self.shm:
                self.shm_fallbacks += 1
            self._camera.put(wire.pack_frame(header, image))
        self.frames += 1

    def _fallback(self, reason: str, permanent: bool) -> None:
        if permanent:
            self._shm_disabled_reason = reason
        if self.shm_fallbacks == 0:
            log.warning("zenoh: frame %d goes out as bytes, not shared memory: %s%s", self.frames, reason,
                        "" if permanent else " (counted in shm_fallbacks; logged once)")
        else:
            log.debug("zenoh: frame %d as bytes: %s", self.frames, reason)

    def _shm_frame(self, header: wire.FrameHeader, image: np.ndarray):
        """The frame in a fresh ZShmMut buffer, or None (fallback noted) when SHM cannot take it."""
        ZError = self._ZError
        size = wire.frame_size(header)
        if self._provider is None or size > self._provider_frame_size:
            if len(self._retired) >= MAX_PROVIDERS - 1:
                self._fallback(f"frame size grew to {size} bytes after {MAX_PROVIDERS} providers", permanent=False)
                return None
            try:
                from zenoh import shm

                # one buffer of slack: a provider of k * size holds k - 1 buffers of size at once
                # (the backend refuses pools of a few hundred bytes: at least 64 KiB)
                provider = shm.ShmProvider.default_backend(max((self.shm_capacity_frames + 1) * size, 1 << 16))
                self._policy = shm.GarbageCollect()
            except (ImportError, ZError, OSError) as exc:
                self._fallback(f"no shared-memory provider ({exc})", permanent=True)
                return None
            if self._provider is not None:
                # a provider must outlive the frames put from it: a subscriber maps the segment
                # when the sample arrives, after put() returned (dropping it loses those frames)
                self._retired.append(self._provider)
            self._provider, self._provider_frame_size = provider, size
            log.info("zenoh: shared-memory provider for %d frames of %d bytes", self.shm_capacity_frames, size)
        try:
            buf = self._provider.alloc(size, policy=self._policy)
        except ZError as exc:
            self._fallback(f"shared-memory allocation of {size} bytes failed ({exc}; "
                           f"all {self.shm_capacity_frames} buffers held by subscribers?)", permanent=False)
            return None
        wire.pack_frame_into(buf, header, image)   # ValueError for an image not matching the header
        return buf

    def close(self) -> None:
        for p in (self._camera, self._target):
            if p is None:
                continue
            try:
                p.undeclare()
            except Exception:  # already closed
                pass
        if self._own_session:
            self.session.close()
        self._provider = None   # drops the providers: their /dev/shm segments are unlinked
        self._retired.clear()

    def __enter__(self) -> "FramePublisher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FrameSubscriber:
    """Calls ``on_payload(data: bytes, in_shm: bool)`` for every sample on ``key``, from zenoh's
    callback thread, with the payload copied out (see module doc). :meth:`close` undeclares."""

    def __init__(self, session: Any, key: str, on_payload: Callable[[bytes, bool], None]) -> None:
        self.key = key
        self._on_payload = on_payload
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        payload = sample.payload
        shm = payload.as_shm()
        if shm is not None:
            self._on_payload(bytes(shm), True)   # one copy (about half the time of ZBytes.to_bytes on SHM)
        else:
            self._on_payload(payload.to_bytes(), False)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # already closed with its session
            pass
