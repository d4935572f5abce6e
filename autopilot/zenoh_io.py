"""zenoh publisher of the plant's camera frames and target truth (eclipse-zenoh 1.x).

Peer mode, no router, multicast scouting off, listening on one endpoint (default
``tcp/127.0.0.1:7447``; the companion connects). Payloads are built with
:func:`flightcore.wire.pack_frame` / :func:`flightcore.wire.pack_target` on the keys
:func:`flightcore.wire.camera_key` / :func:`flightcore.wire.target_key` (layouts in docs/wire.md).
In lockstep the publishers use blocking congestion control, so no frame is dropped under load;
in real time they drop (the newest frame matters, not every frame).

Frames go out in zenoh shared memory (``zenoh.shm``): each frame is written with
:func:`flightcore.wire.pack_frame_into` into a fresh buffer from a provider sized for
``shm_capacity_frames`` frames and put as a ``ZShm``. eclipse-zenoh 1.10's ``ZShmMut`` has no buffer
protocol and takes bytes only, so the pixels are copied twice (``tobytes``, then into SHM; a
reused staging bytearray measured ~15 us slower per 640x480 frame with cold caches), against
the bytes path's ``pack_frame`` copy, ZBytes conversion and zenoh's own copy into its SHM pool
(``transport/shared_memory/transport_optimization``, on by default in 1.10). The wire layout is
the same on both paths. A buffer stays allocated while it is in flight or held by a subscriber;
a provider must outlive the frames put from it, so it lives until :meth:`close`. A subscriber
on the same host with SHM enabled maps the buffer; one with SHM disabled or on another host
(another container without a shared /dev/shm) gets the bytes over the network: zenoh copies
them out itself. When the provider cannot be created (no usable
/dev/shm) or a buffer cannot be allocated (all buffers still held by subscribers), the frame goes
out on the bytes path (``wire.pack_frame``); the first fallback is logged, all are counted in
:attr:`FramePublisher.shm_fallbacks`. benchmarks/bench_zenoh.py measures both paths.
"""

from __future__ import annotations

import logging

import numpy as np

from flightcore import wire

log = logging.getLogger(__name__)


peer_config = wire.zenoh_peer_config

MAX_PROVIDERS = 4   # shared-memory providers per publisher (a new one when the frame size grows)


class FramePublisher:
    """Publishes frames and target truth. Use as a context manager or call :meth:`close`.

    listen : zenoh endpoint to listen on; vehicle : the ``<vehicle>`` part of the keys;
    blocking : CongestionControl.BLOCK (lockstep) instead of DROP;
    shm : publish frames in shared-memory buffers (False: always the bytes path);
    shm_capacity_frames : frames the provider can hold at once (subscribers release a buffer when their
        sample callback returns; a full provider means a bytes-path frame, not a wait).

    Counters: frames (all published), shm_frames (in shared memory), shm_fallbacks (bytes path
    although shm was asked for).
    """

    def __init__(self, listen: str, vehicle: str = "1", blocking: bool = True, shm: bool = True,
                 shm_capacity_frames: int = 8) -> None:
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
        try:
            self.session = zenoh.open(peer_config(listen=listen))
        except Exception as exc:  # zenoh.ZError: endpoint busy or malformed
            raise OSError(f"zenoh: cannot listen on {listen!r}: {exc}") from exc
        cc = zenoh.CongestionControl.BLOCK if blocking else zenoh.CongestionControl.DROP
        self._camera = self.session.declare_publisher(wire.camera_key(vehicle), congestion_control=cc,
                                                      express=True)
        self._target = self.session.declare_publisher(wire.target_key(vehicle), congestion_control=cc,
                                                      express=True)
        self.frames = 0
        log.info("zenoh: listening on %s, publishing %s and %s", listen, wire.camera_key(vehicle),
                 wire.target_key(vehicle))

    @property
    def matching(self) -> bool:
        """True when a subscriber matches the camera key."""
        try:
            return bool(self._camera.matching_status.matching)
        except AttributeError:  # older 1.x: a bool property
            return bool(self._camera.matching_status)

    def publish_target(self, stamp_us: int, values: tuple[float, ...]) -> None:
        """Target truth (x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate) at stamp_us."""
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
            try:
                p.undeclare()
            except Exception:  # already closed
                pass
        self.session.close()
        self._provider = None   # drops the providers: their /dev/shm segments are unlinked
        self._retired.clear()

    def __enter__(self) -> "FramePublisher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
