"""Robust reader for MAVLink telemetry logs (tlogs).

Format (MAVProxy, QGroundControl and our plant all write it): repeated records of
``[8-byte big-endian uint64 wall-clock timestamp in µs since the Unix epoch][one raw MAVLink
v1 or v2 frame]``. Frames are decoded with the ardupilotmega dialect (a superset of common),
so PX4 and ArduPilot logs both decode.

Damage handling: a record whose frame does not decode (bad start byte, bad length, bad CRC,
implausible timestamp, or cut off at the end of the file) starts a :class:`Damage` region at
its byte offset. The reader then re-synchronises by scanning forward for the next offset that
holds a plausible timestamp followed by a frame whose header and CRC check out, and counts
what it recovers after that point. Frames with a message id unknown to the dialect cannot be
CRC-checked; they are accepted (and counted as unknown) only when the next record lines up; so must the very first record (it has no earlier timestamp to
check against). Nothing in here raises on bad bytes.

No printing: progress goes to an optional callback ``progress(bytes_done, bytes_total)``.
"""

from __future__ import annotations

import logging
import mmap
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightcore import wire
from flightcore.mavlink import framing
from flightcore.mavlink import tlog as tlog_format

log = logging.getLogger(__name__)

# The record format and the frame boundaries are the MAVLink layer's (flightcore.mavlink.tlog,
# flightcore.mavlink.framing); this module adds the damage handling on top.
TIMESTAMP = tlog_format.STAMP
MAGIC_V1 = framing.MAVLINK1_MAGIC
MAGIC_V2 = framing.MAVLINK2_MAGIC
SIGNATURE_LEN = framing.SIGNATURE_LEN
# A timestamp further than this from the last good one is taken as damage (µs).
MAX_TIMESTAMP_JUMP_US = 86_400 * 1_000_000


@dataclass(frozen=True)
class Record:
    """One decoded tlog record: wall time [s since epoch], the pymavlink message, byte offset."""

    wall_time_s: float
    msg: Any
    offset: int
    signed: bool = False
    version: int = 2


@dataclass
class Damage:
    """A damaged stretch of the file.

    Attributes
    ----------
    offset : byte offset where the damage starts (the first record that failed).
    kind : "corrupt" (bytes that do not decode) or "truncated" (file ends inside a record).
    detail : what failed first (e.g. "invalid MAVLink CRC in msgID 30").
    resync_offset : byte offset of the first good record after the damage (None at EOF).
    skipped_bytes : bytes between offset and resync_offset (or EOF).
    recovered_messages : messages decoded after resync_offset up to the next damage or EOF.
    """

    offset: int
    kind: str
    detail: str
    resync_offset: int | None = None
    skipped_bytes: int = 0
    recovered_messages: int = 0

    def as_dict(self) -> dict:
        return {"offset": self.offset, "kind": self.kind, "detail": self.detail,
                "resync_offset": self.resync_offset, "skipped_bytes": self.skipped_bytes,
                "recovered_messages": self.recovered_messages}


@dataclass
class ReadStats:
    """Counters of one pass over a log."""

    size_bytes: int = 0
    records: int = 0
    unknown_ids: dict[int, int] = field(default_factory=dict)
    signed_frames: int = 0
    v1_frames: int = 0
    damage: list[Damage] = field(default_factory=list)

    @property
    def damaged_bytes(self) -> int:
        return sum(d.skipped_bytes for d in self.damage)


def encode_record(wall_time_s: float, frame: bytes) -> bytes:
    """One tlog record: the wall time [s] as big-endian µs (the layer's one timestamp rule,
    :func:`flightcore.mavlink.tlog.stamp_us`) followed by the raw frame."""
    return tlog_format.encode_record(frame, wall_time_s)


def _frame_length(buf: Any, pos: int, end: int) -> tuple[int | None, str]:
    """Length of the MAVLink frame starting at ``pos`` from its header, or (None, why).

    The length is the layer's (:func:`flightcore.mavlink.framing.frame_length`); on top of it a
    tlog record is damage when its header is cut or sets incompat_flags bits MAVLink 2 does not
    define (only bit 0, signed, exists).
    """
    if pos >= end:
        return None, "no frame after the timestamp"
    magic = buf[pos]
    if magic not in (MAGIC_V1, MAGIC_V2):
        return None, f"invalid MAVLink start byte 0x{magic:02x}"
    header = framing.MAVLINK2_HEADER_LEN if magic == MAGIC_V2 else framing.MAVLINK1_HEADER_LEN
    if pos + header > end:
        return None, f"truncated MAVLink {2 if magic == MAGIC_V2 else 1} header"
    if magic == MAGIC_V2 and buf[pos + 2] & ~framing.INCOMPAT_SIGNED:
        return None, f"unknown incompat_flags 0x{buf[pos + 2]:02x}"
    return framing.frame_length(buf, pos), ""


class _Parser:
    """Decodes single frames; one pymavlink MAVLink object, no file handle."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None)

    def decode(self, frame: bytes) -> tuple[Any | None, str]:
        try:
            msg = self.mav.decode(bytearray(frame))
        except Exception as exc:  # pymavlink raises MAVError and struct/Unicode errors on bad bytes
            return None, str(exc) or type(exc).__name__
        return msg, ""


@dataclass(frozen=True)
class _Attempt:
    ok: bool
    end: int                      # offset after this record (if the length was readable)
    ts_us: int = 0
    msg: Any = None
    unknown_id: int | None = None
    why: str = ""
    truncated: bool = False


def _try_record(buf: Any, pos: int, size: int, parser: _Parser, last_ts: int | None) -> _Attempt:
    if pos + 8 > size:
        return _Attempt(False, size, why="file ends inside a record timestamp", truncated=True)
    ts = TIMESTAMP.unpack_from(buf, pos)[0]
    flen, why = _frame_length(buf, pos + 8, size)
    if flen is None:
        return _Attempt(False, pos + 8, why=why, truncated="truncated" in why or pos + 8 >= size)
    end = pos + 8 + flen
    if end > size:
        return _Attempt(False, size, why=f"file ends inside a {flen}-byte frame", truncated=True)
    if last_ts is not None and abs(ts - last_ts) > MAX_TIMESTAMP_JUMP_US:
        return _Attempt(False, end, why=f"implausible timestamp {ts} µs")
    msg, why = parser.decode(bytes(buf[pos + 8:end]))
    if msg is None:
        return _Attempt(False, end, why=why)
    if isinstance(msg, mavlink.MAVLink_unknown):
        fs = pos + 8
        msgid = buf[fs + 5] if buf[fs] == MAGIC_V1 else buf[fs + 7] | buf[fs + 8] << 8 | buf[fs + 9] << 16
        return _Attempt(True, end, ts_us=ts, unknown_id=int(msgid))
    return _Attempt(True, end, ts_us=ts, msg=msg)


def _lines_up(buf: Any, pos: int, size: int, ts: int) -> bool:
    """Does a plausible record start at ``pos`` (or is ``pos`` the end of the file)?"""
    if pos == size:
        return True
    if pos + 9 > size:
        return False
    nts = TIMESTAMP.unpack_from(buf, pos)[0]
    return abs(nts - ts) <= MAX_TIMESTAMP_JUMP_US and buf[pos + 8] in (MAGIC_V1, MAGIC_V2)


class TlogReader:
    """Iterate over the records of a tlog, surviving damage.

    Example::

        reader = TlogReader("flight.tlog")
        for rec in reader:             # Record(wall_time_s, msg, offset, signed, version)
            ...
        reader.stats.damage            # list of Damage, complete once iteration ends

    Parameters
    ----------
    path : the tlog file.
    progress : optional callback ``(bytes_done, bytes_total)``, called every ``progress_every`` bytes.
    """

    def __init__(self, path: str | os.PathLike, progress: Callable[[int, int], None] | None = None,
                 progress_every: int = 1 << 20) -> None:
        self.path = Path(path)
        self.progress = progress
        self.progress_every = progress_every
        self.stats = ReadStats()

    def __iter__(self) -> Iterator[Record]:
        self.stats = ReadStats()
        size = self.path.stat().st_size
        self.stats.size_bytes = size
        if size == 0:
            return
        with open(self.path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            yield from self._records(buf, size)
        if self.progress:
            self.progress(size, size)

    def _records(self, buf: Any, size: int) -> Iterator[Record]:
        parser = _Parser()
        stats = self.stats
        pos = 0
        last_ts: int | None = None
        current: Damage | None = None
        next_progress = self.progress_every
        while pos < size:
            if self.progress and pos >= next_progress:
                self.progress(pos, size)
                next_progress = pos + self.progress_every
            att = _try_record(buf, pos, size, parser, last_ts)
            if att.ok and att.unknown_id is not None and not _lines_up(buf, att.end, size, att.ts_us):
                att = _Attempt(False, att.end, why=f"unknown message id {att.unknown_id} not followed by a record")
            elif att.ok and last_ts is None and not _lines_up(buf, att.end, size, att.ts_us):
                att = _Attempt(False, att.end, why=f"first timestamp {att.ts_us} µs does not line up with the next record")
            if att.ok:
                rec = self._count(att, pos, buf)
                pos, last_ts = att.end, att.ts_us
                if rec is not None:
                    if current is not None:
                        current.recovered_messages += 1
                    yield rec
                continue
            kind = "truncated" if att.truncated else "corrupt"
            current = Damage(offset=pos, kind=kind, detail=att.why)
            stats.damage.append(current)
            log.warning("%s: %s damage at byte %d: %s", self.path, kind, pos, att.why)
            nxt = self._resync(buf, pos + 1, size, parser, last_ts)
            if nxt is None:
                current.skipped_bytes = size - pos
                return
            current.resync_offset = nxt
            current.skipped_bytes = nxt - pos
            pos = nxt

    def _count(self, att: _Attempt, pos: int, buf: Any) -> Record | None:
        """Update the counters for a good record at ``pos``; the Record (None for unknown ids)."""
        stats = self.stats
        stats.records += 1
        v1 = buf[pos + 8] == MAGIC_V1
        signed = (not v1) and bool(buf[pos + 10] & 0x01)
        stats.v1_frames += v1
        stats.signed_frames += signed
        if att.unknown_id is not None:
            stats.unknown_ids[att.unknown_id] = stats.unknown_ids.get(att.unknown_id, 0) + 1
            return None
        return Record(att.ts_us * 1e-6, att.msg, pos, signed=signed, version=1 if v1 else 2)

    def _resync(self, buf: Any, start: int, size: int, parser: _Parser, last_ts: int | None) -> int | None:
        """First offset >= start where a good record begins (its frame's magic 8 bytes later)."""
        search = start + 8
        while True:
            i2 = buf.find(bytes([MAGIC_V2]), search)
            i1 = buf.find(bytes([MAGIC_V1]), search)
            cands = [i for i in (i1, i2) if i >= 0]
            if not cands:
                return None
            i = min(cands)
            cand = i - 8
            att = _try_record(buf, cand, size, parser, last_ts)
            needs_next = att.unknown_id is not None or last_ts is None
            if att.ok and (not needs_next or _lines_up(buf, att.end, size, att.ts_us)):
                return cand
            search = i + 1


@dataclass
class Tlog:
    """A whole log in memory: the records in file order plus the reading statistics."""

    path: Path
    records: list[Record]
    stats: ReadStats

    def __iter__(self) -> Iterator[Record]:
        return iter(self.records)

    def __len__(self) -> int:
        return len(self.records)


def read_tlog(path: str | os.PathLike, progress: Callable[[int, int], None] | None = None) -> Tlog:
    """Read every record of ``path`` (never raises on bad content; missing file -> OSError)."""
    reader = TlogReader(path, progress=progress)
    records = list(reader)
    return Tlog(Path(path), records, reader.stats)


NOT_A_TLOG = "not a tlog (no valid MAVLink frame found)"
RESTART_BACKWARDS_S = 1.0    # [s] a clock going back further than this starts a new flight


def is_tlog(stats: ReadStats) -> bool:
    """False for a non-empty file in which not one valid record was found (random bytes, a text file)."""
    return stats.size_bytes == 0 or stats.records > 0


class FlightSplitter:
    """Finds where a log holds a new flight (pure: fed one record at a time, no I/O).

    ``cat a.tlog b.tlog > c.tlog`` (and MAVProxy's ``--append-log``) puts several flights in one
    file. A record starts a new flight when

    * the log's wall time goes back by more than :data:`RESTART_BACKWARDS_S`,
    * the vehicle's boot time (``time_boot_ms`` of any message from a source that sent an
      autopilot HEARTBEAT) goes back by more than that: the vehicle rebooted, or
    * the simulation time of the plant's truth (DEBUG_FLOAT_ARRAY array_id 1, compid 25) goes
      back by more than that: a new simulation.

    Companions and GCSs are not watched (a restarted companion is the same flight). The
    boundary is the record where the step is seen; the few records of the new flight logged
    before it (a heartbeat, say) stay with the previous flight.
    """

    def __init__(self) -> None:
        self._reset()
        self.wall_max: float | None = None

    def _reset(self) -> None:
        self._autopilots: set[tuple[int, int]] = set()
        self._boot_ms: dict[tuple[int, int], int] = {}
        self._sim_us: int | None = None

    def feed(self, rec: Record) -> str | None:
        """None, or why ``rec`` starts a new flight (state is reset then)."""
        why = self._check(rec)
        if why is not None:
            self._reset()
            self._check(rec)
        self.wall_max = rec.wall_time_s if self.wall_max is None or why else max(self.wall_max, rec.wall_time_s)
        return why

    def _check(self, rec: Record) -> str | None:
        msg = rec.msg
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.wall_max is not None and rec.wall_time_s < self.wall_max - RESTART_BACKWARDS_S:
            return f"log time goes back {self.wall_max - rec.wall_time_s:.1f} s"
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in (
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
                self._autopilots.add(src)
        elif mtype == "DEBUG_FLOAT_ARRAY" and src[1] == wire.TRUTH_COMPID and msg.array_id == wire.TRUTH.array_id:
            t = int(msg.time_usec)
            if self._sim_us is not None and t < self._sim_us - RESTART_BACKWARDS_S * 1e6:
                return f"simulation time goes back from {self._sim_us * 1e-6:.2f} s to {t * 1e-6:.2f} s"
            self._sim_us = t if self._sim_us is None else max(self._sim_us, t)
        if src in self._autopilots:
            boot = getattr(msg, "time_boot_ms", None)
            if isinstance(boot, int):
                last = self._boot_ms.get(src)
                if last is not None and boot < last - RESTART_BACKWARDS_S * 1e3:
                    return (f"vehicle {src[0]}/{src[1]} boot time goes back from {last / 1e3:.2f} s to "
                            f"{boot / 1e3:.2f} s (a new boot)")
                self._boot_ms[src] = boot if last is None else max(last, boot)
        return None


@dataclass(frozen=True)
class FlightSpan:
    """One flight of a log: its records, the byte offset where it starts and why it was split off."""

    index: int
    offset: int
    reason: str | None
    records: list[Record]


def split_flights(records: Iterator[Record] | list[Record]) -> list[FlightSpan]:
    """The flights of a log in file order (one, unless :class:`FlightSplitter` sees a restart)."""
    splitter = FlightSplitter()
    flights: list[FlightSpan] = []
    current: list[Record] = []
    start, reason = 0, None
    for rec in records:
        why = splitter.feed(rec)
        if why is not None and current:
            flights.append(FlightSpan(len(flights), start, reason, current))
            current, start, reason = [], rec.offset, why
        current.append(rec)
    if current or not flights:
        flights.append(FlightSpan(len(flights), start, reason, current))
    return flights


def stderr_progress(label: str, stream: Any, enabled: bool) -> Callable[[int, int], None] | None:
    """A progress callback printing ``label NN%`` on one line of ``stream``, or None if disabled.

    The caller decides ``enabled`` (e.g. stream is a TTY and CI is not set); nothing here reads
    the environment.
    """
    if not enabled:
        return None

    def show(done: int, total: int) -> None:
        pct = 100.0 * done / total if total else 100.0
        stream.write(f"\r{label} {pct:5.1f}% ({done / 1e6:.1f}/{total / 1e6:.1f} MB)")
        if done >= total:
            stream.write("\n")
        stream.flush()

    return show
