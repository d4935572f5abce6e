"""Unsigned MAVLink 2 frames packed once per message and addressed per link; the fast decoder.

pymavlink builds a message object and packs it again for every link it is sent on (≈ 8–12 µs a
message here, most of it Python object work around a 30-byte ``struct.pack``). The hot streams of
the lockstep loop — the plant's 50 Hz telemetry on two links and the companion's setpoint and
signals at every frame — go through :class:`MessagePacker` instead: the payload is packed once
(:meth:`MessagePacker.payload`) and each link only adds its header (its own sequence number) and
the CRC (:meth:`MessagePacker.frame`). The bytes are identical to what
``pymavlink.dialects.v20.ardupilotmega.MAVLink.send`` writes for the same sequence number and ids
(tests/unit/flightcore/test_mavlink_pack.py checks that for every message packed here).

Signed links are not handled here: signing appends a per-link timestamp and SHA-256 tag, so
:class:`flightcore.mavlink.sender.Sender` takes pymavlink's own path for them. Sequence numbers
are the sender's, not the packer's. No paper equation lives here.
"""

from __future__ import annotations

import inspect
import struct
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as _dialect

from flightcore.mavlink.framing import MAVLINK2_MAGIC, x25_crc

__all__ = ["MAVLINK2_MAGIC", "MessageDecoder", "MessagePacker", "adopt_frame", "x25_crc"]

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def _flattener(msg_class: type) -> Callable[[tuple], tuple]:
    """Map constructor-order values (arrays as sequences) to the flat wire order of the struct."""
    names = list(msg_class.fieldnames)
    lengths = dict(zip(msg_class.ordered_fieldnames, msg_class.array_lengths))
    types = dict(zip(msg_class.fieldnames, msg_class.fieldtypes))
    plan = []   # (constructor index, array length or 0, is char array)
    for name in msg_class.ordered_fieldnames:
        n = lengths[name]
        plan.append((names.index(name), n, n > 0 and types[name] == "char"))
    if all(n == 0 or char for _, n, char in plan):
        order = [i for i, _, _ in plan]
        return lambda values: tuple(values[i] for i in order)

    def flatten(values: tuple) -> tuple:
        out: list = []
        for i, n, char in plan:
            v = values[i]
            if n == 0 or char:
                out.append(v)
            else:
                if len(v) != n:
                    raise ValueError(f"{msg_class.msgname}.{names[i]}: expected {n} values, got {len(v)}")
                out.extend(v)
        return tuple(out)

    return flatten


class MessagePacker:
    """Packs one message type: ``frame(payload(*fields), seq, sysid, compid)``.

    msg_class : a pymavlink message class of the ardupilotmega dialect (e.g.
    ``MAVLink_attitude_message``); fields are given in its constructor order, arrays as
    sequences, char arrays as bytes. Trailing zero bytes of the payload are cut as MAVLink 2
    requires (at least one byte is kept).
    """

    def __init__(self, msg_class: type) -> None:
        self.msg_class = msg_class
        self.msg_id = int(msg_class.id)
        self.crc_extra = bytes([msg_class.crc_extra])
        self._struct = msg_class.unpacker
        self._flatten = _flattener(msg_class)
        # Extension fields have constructor defaults; a caller may leave them out.
        params = list(inspect.signature(msg_class.__init__).parameters.values())[1:]
        self._n_fields = len(msg_class.fieldnames)
        self._defaults = tuple(p.default for p in params)

    def payload(self, *fields: Any) -> bytes:
        """The payload bytes (trailing zeros removed) of one message with these field values
        (trailing extension fields left out take their defaults)."""
        if len(fields) > self._n_fields:
            raise ValueError(f"{self.msg_class.msgname}: {len(fields)} fields given, {self._n_fields} expected")
        if len(fields) < self._n_fields:
            missing = self._defaults[len(fields):]
            if any(d is inspect.Parameter.empty for d in missing):
                raise ValueError(f"{self.msg_class.msgname}: {len(fields)} fields given, {self._n_fields} expected")
            fields = fields + missing
        raw = self._struct.pack(*self._flatten(fields))
        return raw.rstrip(b"\x00") or raw[:1]

    def frame(self, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
        """The whole unsigned MAVLink 2 frame: header (this seq / ids), payload, CRC."""
        mid = self.msg_id
        head = _HEADER.pack(MAVLINK2_MAGIC, len(payload), 0, 0, seq & 0xFF, sysid, compid, mid & 0xFFFF, mid >> 16)
        body = head[1:] + payload
        return head[:1] + body + _CRC.pack(x25_crc(body + self.crc_extra))

    def message(self, *fields: Any):
        """The pymavlink message object with these fields (for signed links and tests)."""
        return self.msg_class(*fields)


class MessageDecoder:
    """Decodes whole unsigned MAVLink 2 frames of one message type without arrays (ATTITUDE,
    LOCAL_POSITION_NED, ...) into the pymavlink message object ``parse_buffer`` would return
    (same fields, header, buffer and CRC), at a fraction of its cost; None when the CRC or the
    length is wrong, so the caller can hand the bytes to pymavlink's parser to count and drop.
    """

    def __init__(self, msg_class: type) -> None:
        if sum(msg_class.lengths) != len(msg_class.lengths):
            raise ValueError(f"{msg_class.msgname} has array fields; MessageDecoder handles plain fields only")
        self.msg_class = msg_class
        self.msg_id = int(msg_class.id)
        self._crc_extra = bytes([msg_class.crc_extra])
        self._struct = msg_class.unpacker
        self._order = tuple(msg_class.orders)
        self._pad = b"\x00" * self._struct.size

    def decode(self, frame: bytes):
        """The message in ``frame`` (a whole unsigned MAVLink 2 frame of this id), or None."""
        n = len(frame)
        if n < 12 or frame[0] != MAVLINK2_MAGIC or frame[2] != 0 or frame[1] != n - 12:
            return None
        if (frame[7] | frame[8] << 8 | frame[9] << 16) != self.msg_id:
            return None
        crc = frame[n - 2] | frame[n - 1] << 8
        if x25_crc(bytes(frame[1:n - 2]) + self._crc_extra) != crc:
            return None
        size = self._struct.size
        payload = bytes(frame[10:n - 2])
        t = self._struct.unpack((payload + self._pad)[:size] if len(payload) != size else payload)
        return adopt_frame(self.msg_class(*(t[i] for i in self._order)), frame, crc)


def adopt_frame(m, frame: bytes, crc: int):
    """Give message object ``m`` the wire state pymavlink's parser would have given it for the
    unsigned MAVLink 2 ``frame`` (header, buffer, payload, CRC), so ``get_msgbuf``, ``get_seq``,
    ``get_srcSystem`` ... answer as for a parsed message. The one place that writes pymavlink's
    private attributes (tests/unit/flightcore/test_mavlink_pack.py compares with parse_buffer)."""
    buf = bytearray(frame)
    m._signed = False
    m._msgbuf = buf
    m._payload = buf[6:len(frame) - 2]
    m._crc = crc
    m._header = _dialect.MAVLink_header(m.id, 0, frame[3], frame[1], frame[4], frame[5], frame[6])
    return m
