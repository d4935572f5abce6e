"""The tlog format (MAVProxy's, read by pymavlink), its writer and a record reader.

A record is an 8-byte big-endian unsigned timestamp — microseconds of Unix wall time — followed
by the raw bytes of one whole MAVLink frame (MAVLink 2 or 1, signed or not). Timestamp rule
(docs/wire.md §12), the one every skyservo writer uses: ``stamp_us = floor(wall_time_s × 10⁶)``,
i.e. truncation to the whole microsecond (:func:`stamp_us`); no rounding, no masking of low bits.

:class:`TlogWriter` writes each call's records in one ``write(2)`` on an unbuffered file, whole
records only, so a SIGKILL leaves a file readable to the last whole record. When the disk fails
(ENOSPC, EIO or any other OSError) it truncates a partly written record away if it can, logs one
line, stops writing and counts every record it could not write (:attr:`TlogWriter.lost`); the
process keeps flying.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable, Iterable, Iterator, NamedTuple

from flightcore.mavlink.framing import frame_length

log = logging.getLogger(__name__)

STAMP = struct.Struct(">Q")
STAMP_LEN = STAMP.size


def stamp_us(wall_time_s: float) -> int:
    """The tlog timestamp of a wall time [s]: whole microseconds, truncated (floor)."""
    return int(math.floor(wall_time_s * 1e6))


def encode_record(frame: bytes, wall_time_s: float) -> bytes:
    """One tlog record: big-endian µs timestamp (:func:`stamp_us`) + the frame bytes."""
    return STAMP.pack(stamp_us(wall_time_s)) + bytes(frame)


class TlogWriter:
    """Append MAVLink frames to a tlog.

    target : a path (opened ``wb`` unbuffered) or an open binary file object (its ``write`` is
    called once per :meth:`write` / :meth:`write_many`). clock : Unix wall time [s] used when a
    call gives none. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, target: str | Path | BinaryIO, clock: Callable[[], float] = time.time) -> None:
        if isinstance(target, (str, Path)):
            self.path: Path | None = Path(target)
            self._f = open(self.path, "wb", buffering=0)
        else:
            self.path = None
            self._f = target
        self._clock = clock
        self.records = 0          # records written
        self.bytes = 0            # bytes of whole records written
        self.lost = 0             # records not written after a write error
        self.error: str | None = None

    @property
    def failed(self) -> bool:
        return self.error is not None

    def write(self, frame: bytes, wall_time_s: float | None = None) -> None:
        """Write one frame (its raw bytes as sent or received)."""
        self._write(encode_record(frame, self._clock() if wall_time_s is None else wall_time_s), 1)

    def write_many(self, frames: Iterable[bytes], wall_time_s: float | None = None) -> None:
        """Write several frames with one timestamp in one ``write`` call."""
        frames = list(frames)
        if not frames:
            return
        stamp = STAMP.pack(stamp_us(self._clock() if wall_time_s is None else wall_time_s))
        self._write(b"".join(stamp + bytes(f) for f in frames), len(frames))

    def _write(self, data: bytes, n: int) -> None:
        if self._f is None or self.error is not None:
            self.lost += n
            return
        done = 0
        try:
            view = memoryview(data)
            while done < len(data):
                k = self._f.write(view[done:])
                if k is None:   # non-blocking file with nothing written: treat as an error
                    raise BlockingIOError("write returned None")
                done += k
        except OSError as exc:
            self._fail(exc, done, n)
            return
        self.records += n
        self.bytes += len(data)

    def _fail(self, exc: OSError, partial: int, n: int) -> None:
        self.error = f"{type(exc).__name__}: {exc}"
        self.lost += n
        if partial:
            try:   # cut the half-written record so the file ends on a whole record
                self._f.truncate(self.bytes)
            except (OSError, AttributeError, ValueError):
                pass
        log.error("tlog %s: write failed after %d records (%s); no more records are written",
                  self.path or "<file>", self.records, self.error)

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.close()
            except OSError:
                pass
            self._f = None
            extra = f", {self.lost} lost after a write error" if self.lost else ""
            log.info("tlog %s closed with %d messages%s", self.path or "<file>", self.records, extra)

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TlogRecord(NamedTuple):
    """One record: timestamp [µs of Unix time] and the frame bytes."""

    stamp_us: int
    frame: bytes

    @property
    def wall_time_s(self) -> float:
        return self.stamp_us * 1e-6


@dataclass
class TlogReadStats:
    records: int = 0
    trailing_bytes: int = 0   # bytes after the last whole record (a cut or damaged tail)


def iter_records(data: bytes, stats: TlogReadStats | None = None) -> Iterator[TlogRecord]:
    """The whole records of a tlog's bytes, in order; stops at the first record that is cut
    short or does not start with a MAVLink start byte (counted in ``stats.trailing_bytes``).
    A damage-tolerant reader that resynchronises lives in skyservo/tlog.py."""
    st = stats if stats is not None else TlogReadStats()
    pos, n = 0, len(data)
    while pos < n:
        if pos + STAMP_LEN >= n:
            break
        size = frame_length(data, pos + STAMP_LEN)
        if size is None or pos + STAMP_LEN + size > n:
            break
        (ts,) = STAMP.unpack_from(data, pos)
        start = pos + STAMP_LEN
        yield TlogRecord(ts, bytes(data[start:start + size]))
        st.records += 1
        pos = start + size
    st.trailing_bytes = n - pos


def read_records(path: str | Path, stats: TlogReadStats | None = None) -> list[TlogRecord]:
    """All whole records of the tlog file at ``path``."""
    return list(iter_records(Path(path).read_bytes(), stats))
