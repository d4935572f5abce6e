"""MAVLink telemetry log (tlog) writer, in the format MAVProxy writes and pymavlink reads.

Each record is an 8-byte big-endian unsigned timestamp (microseconds of wall-clock time since
the Unix epoch) followed by the raw bytes of one whole MAVLink message. The file is unbuffered
and each record goes to the kernel in one ``write`` call, so a process killed with SIGKILL
leaves a log that ``mavutil.mavlink_connection`` reads up to the last whole message (the
kernel keeps what was written; only a machine crash could lose the tail).
"""

from __future__ import annotations

import logging
import struct
import time
from pathlib import Path

log = logging.getLogger(__name__)

_STAMP = struct.Struct(">Q")


def tlog_record(msgbuf: bytes, wall_time_s: float) -> bytes:
    """One tlog record: big-endian µs timestamp + the message bytes."""
    return _STAMP.pack(int(wall_time_s * 1e6)) + bytes(msgbuf)


class TlogWriter:
    """Append MAVLink messages to a tlog file.

    Use as a context manager or call :meth:`close`. ``clock`` returns wall time in seconds
    (injected for tests).
    """

    def __init__(self, path: str | Path, clock=time.time) -> None:
        self.path = Path(path)
        self._clock = clock
        # buffering=0: each record is one write(2); nothing waits in a user-space buffer.
        self._f = open(self.path, "wb", buffering=0)
        self.records = 0

    def write(self, msgbuf: bytes, wall_time_s: float | None = None) -> None:
        """Write one message (its raw bytes as sent or received)."""
        if self._f is None:
            return
        t = self._clock() if wall_time_s is None else wall_time_s
        self._f.write(tlog_record(msgbuf, t))
        self.records += 1

    def write_many(self, msgbufs: list[bytes], wall_time_s: float | None = None) -> None:
        """Write several messages with one timestamp in one ``write`` call (whole records only,
        so a kill between two calls still leaves a log of whole messages)."""
        if self._f is None or not msgbufs:
            return
        stamp = _STAMP.pack(int((self._clock() if wall_time_s is None else wall_time_s) * 1e6))
        self._f.write(b"".join(stamp + bytes(b) for b in msgbufs))
        self.records += len(msgbufs)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
            log.info("tlog %s closed with %d messages", self.path, self.records)

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
