"""Target truth for the ``truth`` relative-motion mode: the TargetFeed protocol and its zenoh feed.

The plant publishes the target state on ``wire.target_key()`` with each frame (the paper's
Assumption 3; SITL only). A sample is ``wire.unpack_target``'s tuple: stamp [us] and 11 floats
(pos NED [m], vel NED [m/s], acc NED [m/s^2], yaw [rad], yaw rate [rad/s]); see docs/wire.md.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Protocol

from flightcore import wire

log = logging.getLogger(__name__)


class TargetFeed(Protocol):
    """Target truth by frame stamp [us]: the 11 floats of docs/wire.md, or None."""

    def at(self, stamp_us: int) -> tuple[float, ...] | None: ...

    def close(self) -> None: ...


class ZenohTargetFeed:
    """Target truth from the plant's zenoh key, the last ``keep`` samples by stamp."""

    def __init__(self, session: Any, key: str = wire.target_key(), keep: int = 64) -> None:
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._by_stamp: dict[int, tuple[float, ...]] = {}
        self._keep = keep
        self.rejected = 0
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        try:
            stamp, values = wire.unpack_target(sample.payload.to_bytes())
        except ValueError as exc:
            self.rejected += 1
            log.warning("target truth rejected (%d): %s", self.rejected, exc)
            return
        with self._lock:
            self._by_stamp[stamp] = values
            if len(self._by_stamp) > self._keep:
                for k in sorted(self._by_stamp)[: len(self._by_stamp) - self._keep]:
                    del self._by_stamp[k]
            self._arrived.notify_all()

    def wait_for(self, stamp_us: int, timeout_s: float) -> bool:
        """Block until a sample stamped at or after stamp_us is there (at most timeout_s of wall time)."""
        with self._lock:
            return self._arrived.wait_for(lambda: any(k >= stamp_us for k in self._by_stamp), timeout_s)

    def at(self, stamp_us: int) -> tuple[float, ...] | None:
        """The sample stamped exactly stamp_us, else the newest one not after it, else None."""
        with self._lock:
            if stamp_us in self._by_stamp:
                return self._by_stamp[stamp_us]
            older = [k for k in self._by_stamp if k <= stamp_us]
            return self._by_stamp[max(older)] if older else None

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # session already closed
            pass
