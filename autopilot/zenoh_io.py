"""zenoh publisher of the plant's camera frames and target truth (eclipse-zenoh 1.x).

Peer mode, no router, multicast scouting off, listening on one endpoint (default
``tcp/127.0.0.1:7447``; the companion connects). Payloads are built with
:func:`flightcore.wire.pack_frame` / :func:`flightcore.wire.pack_target` on the keys
:func:`flightcore.wire.camera_key` / :func:`flightcore.wire.target_key` (layouts in docs/wire.md).
In lockstep the publishers use blocking congestion control, so no frame is dropped under load;
in real time they drop (the newest frame matters, not every frame).
"""

from __future__ import annotations

import logging

import numpy as np

from flightcore import wire

log = logging.getLogger(__name__)


peer_config = wire.zenoh_peer_config


class FramePublisher:
    """Publishes frames and target truth. Use as a context manager or call :meth:`close`.

    listen : zenoh endpoint to listen on; vehicle : the ``<vehicle>`` part of the keys;
    blocking : CongestionControl.BLOCK (lockstep) instead of DROP.
    """

    def __init__(self, listen: str, vehicle: str = "1", blocking: bool = True) -> None:
        import zenoh

        self.listen = listen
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
        self._camera.put(wire.pack_frame(header, image))
        self.frames += 1

    def close(self) -> None:
        for p in (self._camera, self._target):
            try:
                p.undeclare()
            except Exception:  # already closed
                pass
        self.session.close()

    def __enter__(self) -> "FramePublisher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
