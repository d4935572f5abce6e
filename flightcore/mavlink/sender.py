"""Outgoing MAVLink 2 frames of one link: sequence numbers per source and the signing path.

A :class:`Sender` belongs to one link. It owns the sequence number of every source
(sysid, compid) that sends on that link (MAVLink counts per source and link) and how frames are
made: unsigned, the payload packed once for all links by a
:class:`~flightcore.mavlink.packing.MessagePacker` gets this link's header and CRC (no pymavlink
object per message); with a key, pymavlink's own encoder and signer (per-source
``MAVLink`` objects with the key, this link's ``link_id`` and a timestamp from the wall clock at
creation). Either way the bytes equal what a pymavlink ``MAVLink`` object for that source would
write (tests/unit/flightcore/test_mavlink_sender.py).
"""

from __future__ import annotations

import time
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as _dialect

from flightcore.mavlink.packing import MessagePacker
from flightcore.mavlink.signing import signing_timestamp


class Outgoing:
    """One message given by packer and constructor fields; the payload is packed on first use
    and shared by every link the message goes to."""

    __slots__ = ("packer", "fields", "_payload")

    def __init__(self, packer: MessagePacker, fields: tuple, payload: bytes | None = None) -> None:
        self.packer = packer
        self.fields = fields
        self._payload = payload

    @property
    def payload(self) -> bytes:
        if self._payload is None:
            self._payload = self.packer.payload(*self.fields)
        return self._payload

    def message(self):
        return self.packer.message(*self.fields)


class _Sink:
    """File-like object handed to pymavlink encoders: keeps the last packed buffer."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = b""

    def write(self, buf: bytes) -> None:
        self.buf = bytes(buf)


class Sender:
    """Frames for one link.

    key : 32-byte signing key or None (unsigned). link_id : the signing link id of this link.
    clock : Unix wall time [s], read once per source for the first signing timestamp.
    """

    def __init__(self, key: bytes | None = None, link_id: int = 0,
                 clock: Callable[[], float] = time.time) -> None:
        self.key = key
        self.link_id = link_id
        self._clock = clock
        self._seq: dict[tuple[int, int], int] = {}
        self._mav: dict[tuple[int, int], Any] = {}
        self._sink = _Sink()
        self.frames = 0
        self.bytes = 0

    @property
    def signed(self) -> bool:
        return self.key is not None

    def next_seq(self, sysid: int, compid: int) -> int:
        """The sequence number the next frame of this source will carry."""
        return self._seq.get((sysid, compid), 0)

    def _mav_for(self, src: tuple[int, int]):
        mav = self._mav.get(src)
        if mav is None:
            mav = self._mav[src] = _dialect.MAVLink(self._sink, src[0], src[1])
            if self.key is not None:
                s = mav.signing
                s.secret_key = self.key
                s.sign_outgoing = True
                s.link_id = self.link_id
                s.timestamp = signing_timestamp(self._clock())
        return mav

    def _count(self, src: tuple[int, int], seq: int, buf: bytes) -> bytes:
        self._seq[src] = (seq + 1) & 0xFF
        self.frames += 1
        self.bytes += len(buf)
        return buf

    def encode(self, out: Outgoing, sysid: int, compid: int) -> bytes:
        """The frame of ``out`` from source (sysid, compid): the fast packer unsigned, pymavlink
        with a key."""
        if self.key is not None:
            return self.encode_message(out.message(), sysid, compid)
        payload = out._payload
        if payload is None:
            payload = out.payload
        return self.encode_unsigned(out.packer, payload, sysid, compid)

    def encode_unsigned(self, packer: MessagePacker, payload: bytes, sysid: int, compid: int) -> bytes:
        """The unsigned frame of a packed payload from (sysid, compid): the per-tick hot path of
        a caller that already knows the link is unsigned (:attr:`signed` False)."""
        src = (sysid, compid)
        seqs = self._seq
        seq = seqs.get(src, 0)
        buf = packer.frame(payload, seq, sysid, compid)
        seqs[src] = (seq + 1) & 0xFF
        self.frames += 1
        self.bytes += len(buf)
        return buf

    def encode_message(self, msg, sysid: int, compid: int) -> bytes:
        """The frame of a pymavlink message object from source (sysid, compid) (pymavlink's encoder,
        signed with a key; this sender's sequence number)."""
        src = (sysid, compid)
        seq = self._seq.get(src, 0)
        mav = self._mav_for(src)
        mav.seq = seq
        mav.send(msg)
        return self._count(src, seq, self._sink.buf)
