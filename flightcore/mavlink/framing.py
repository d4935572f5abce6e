"""MAVLink frame boundaries and the X.25 CRC: iteration over datagrams without decoding.

:func:`iter_frames` walks a buffer (one UDP datagram, or a chunk of a byte stream) and yields a
:class:`Frame` per whole MAVLink 2 or MAVLink 1 frame (signed MAVLink 2 frames included): header
fields and the frame bytes. Bytes that do not start a frame are skipped up to the next start
byte and counted in :class:`FrameStats`; a frame cut short at the end of the buffer is counted
as partial. Nothing here raises on bad input. The CRC is checked only when a CRC-extra table is
given (``crc_extras``, e.g. :func:`dialect_crc_extras`), since the CRC covers a per-message seed.

Layouts (MAVLink 2): STX 0xFD, len, incompat_flags, compat_flags, seq, sysid, compid, msgid
(3 bytes LE), payload, CRC (2 bytes LE), then 13 signature bytes when incompat_flags bit 0 is
set. MAVLink 1: STX 0xFE, len, seq, sysid, compid, msgid, payload, CRC.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Iterator, Mapping, NamedTuple

try:  # the C CRC pymavlink itself uses when it is installed (a dependency of this project)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a declared dependency
    _mcrf4xx = None

MAVLINK2_MAGIC = 0xFD
MAVLINK1_MAGIC = 0xFE
MAVLINK2_HEADER_LEN = 10
MAVLINK1_HEADER_LEN = 6
CRC_LEN = 2
SIGNATURE_LEN = 13
INCOMPAT_SIGNED = 0x01


def x25_crc(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``, initial value 0xFFFF."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data if type(data) is bytes else bytes(data), 0xFFFF)
    crc = 0xFFFF  # pragma: no cover - pure-Python fallback, same polynomial as pymavlink's x25crc
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


class Frame(NamedTuple):
    """One whole frame found in a buffer.

    version : 2 or 1. seq, sysid, compid, msgid : header fields. signed : MAVLink 2 signature
    present. offset : where it starts in the buffer. data : the frame bytes (header to CRC, and
    the signature when signed). crc : the CRC field as sent.
    """

    version: int
    seq: int
    sysid: int
    compid: int
    msgid: int
    signed: bool
    offset: int
    data: bytes

    @property
    def payload(self) -> bytes:
        start = MAVLINK2_HEADER_LEN if self.version == 2 else MAVLINK1_HEADER_LEN
        return self.data[start:start + self.data[1]]

    @property
    def crc(self) -> int:
        end = (MAVLINK2_HEADER_LEN if self.version == 2 else MAVLINK1_HEADER_LEN) + self.data[1]
        return self.data[end] | self.data[end + 1] << 8


@dataclass
class FrameStats:
    """Counters of what :func:`iter_frames` skipped (cumulative over calls that share it)."""

    frames: int = 0          # whole frames yielded
    garbage_bytes: int = 0   # bytes skipped that did not start a frame
    partial: int = 0         # frames cut short by the end of the buffer
    bad_crc: int = 0         # whole frames whose CRC did not match (only with crc_extras)
    unknown_ids: int = 0     # whole frames of an id missing from crc_extras (only with crc_extras)
    garbage_runs: int = 0    # separate runs of skipped bytes (one junk datagram counts 1)

    @property
    def rejected(self) -> int:
        """Events that did not come out as a whole frame: garbage runs and partial frames."""
        return self.garbage_runs + self.partial


def frame_length(buf: bytes, pos: int) -> int | None:
    """Length of the frame whose start byte is at ``pos`` from its header, or None if the header
    is not all there or ``buf[pos]`` is not a start byte."""
    n = len(buf)
    magic = buf[pos]
    if magic == MAVLINK2_MAGIC:
        if pos + 3 > n:
            return None
        return MAVLINK2_HEADER_LEN + buf[pos + 1] + CRC_LEN + (SIGNATURE_LEN if buf[pos + 2] & INCOMPAT_SIGNED else 0)
    if magic == MAVLINK1_MAGIC:
        if pos + 2 > n:
            return None
        return MAVLINK1_HEADER_LEN + buf[pos + 1] + CRC_LEN
    return None


def crc_ok(frame: Frame, crc_extra: int) -> bool:
    """True when the frame's CRC matches its bytes and the message's CRC extra seed."""
    head = MAVLINK2_HEADER_LEN if frame.version == 2 else MAVLINK1_HEADER_LEN
    end = head + frame.data[1]
    return x25_crc(frame.data[1:end] + bytes((crc_extra,))) == frame.crc


def iter_frames(buf: bytes, stats: FrameStats | None = None,
                crc_extras: Mapping[int, int] | None = None) -> Iterator[Frame]:
    """The whole frames in ``buf`` in order; garbage is skipped to the next start byte.

    crc_extras : msgid -> CRC extra; when given, frames of unknown ids or with a bad CRC are
    counted in ``stats`` and skipped (a bad-CRC frame's start byte is skipped, so a frame hidden
    inside garbage is still found). Without it every well-delimited frame is yielded.
    """
    st = stats if stats is not None else FrameStats()
    pos, n = 0, len(buf)
    in_garbage = False
    while pos < n:
        magic = buf[pos]
        if magic != MAVLINK2_MAGIC and magic != MAVLINK1_MAGIC:
            st.garbage_bytes += 1
            if not in_garbage:
                st.garbage_runs += 1
                in_garbage = True
            pos += 1
            continue
        size = frame_length(buf, pos)
        if size is None or pos + size > n:
            st.partial += 1
            return
        data = bytes(buf[pos:pos + size])
        if magic == MAVLINK2_MAGIC:
            fr = Frame(2, data[4], data[5], data[6], data[7] | data[8] << 8 | data[9] << 16,
                       bool(data[2] & INCOMPAT_SIGNED), pos, data)
        else:
            fr = Frame(1, data[2], data[3], data[4], data[5], False, pos, data)
        if crc_extras is not None:
            extra = crc_extras.get(fr.msgid)
            if extra is None or not crc_ok(fr, extra):
                if extra is None:
                    st.unknown_ids += 1
                else:
                    st.bad_crc += 1
                st.garbage_bytes += 1
                if not in_garbage:
                    st.garbage_runs += 1
                    in_garbage = True
                pos += 1
                continue
        in_garbage = False
        st.frames += 1
        yield fr
        pos += size


@functools.cache
def dialect_crc_extras() -> Mapping[int, int]:
    """msgid -> CRC extra of the ardupilotmega dialect (a superset of common); built once, shared
    read-only by every validator."""
    from pymavlink.dialects.v20 import ardupilotmega as dialect
    return {mid: cls.crc_extra for mid, cls in dialect.mavlink_map.items()}


def has_valid_frame(buf: bytes, crc_extras: Mapping[int, int]) -> bool:
    """True when ``buf`` holds at least one whole, CRC-valid frame of a known id."""
    for _ in iter_frames(buf, None, crc_extras):
        return True
    return False
