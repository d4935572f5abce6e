"""flightcore.mavlink.framing: frame boundaries and CRC against pymavlink's own frames."""

from __future__ import annotations

import random

from flightcore import mavlink_env

mavlink_env.configure()

from pymavlink.dialects.v10 import ardupilotmega as M1  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from flightcore.mavlink.framing import (FrameStats, dialect_crc_extras, has_valid_frame,  # noqa: E402
                                        iter_frames, x25_crc)

EXTRAS = dialect_crc_extras()


class _Sink:
    def __init__(self):
        self.buf = b""

    def write(self, b):
        self.buf = bytes(b)


def _pack(msg, seq=0, sysid=1, compid=1, key=None, mod=M):
    sink = _Sink()
    mav = mod.MAVLink(sink, sysid, compid)
    mav.seq = seq
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 3
        mav.signing.timestamp = 123456789
    mav.send(msg)
    return sink.buf


def test_header_fields_and_bytes_of_v2_v1_and_signed_frames():
    a = _pack(M.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0), seq=7, sysid=1, compid=1)
    b = _pack(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3), seq=200, sysid=1, compid=191, key=b"k" * 32)
    c = _pack(M1.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), seq=9, sysid=255, compid=190, mod=M1)
    assert c[0] == 0xFE and len(b) == 12 + b[1] + 13
    st = FrameStats()
    got = list(iter_frames(a + b + c, st, EXTRAS))
    assert [(f.version, f.seq, f.sysid, f.compid, f.msgid, f.signed) for f in got] == [
        (2, 7, 1, 1, 30, False), (2, 200, 1, 191, 0, True), (1, 9, 255, 190, 0, False)]
    assert [f.data for f in got] == [a, b, c]
    assert [f.offset for f in got] == [0, len(a), len(a) + len(b)]
    assert st.frames == 3 and st.rejected == 0


def test_garbage_is_skipped_and_counted_partial_frames_counted_never_raised():
    a = _pack(M.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0))
    st = FrameStats()
    got = list(iter_frames(b"\x00\x01junk" + a + a[:9], st))
    assert [f.data for f in got] == [a]
    assert st.garbage_bytes == 6 and st.garbage_runs == 1 and st.partial == 1 and st.rejected == 2
    rng = random.Random(1)
    for _ in range(300):   # random bytes: never an exception, every yielded frame well delimited
        buf = bytes(rng.randrange(256) for _ in range(rng.randrange(80)))
        for f in iter_frames(buf, FrameStats(), EXTRAS):
            assert buf[f.offset:f.offset + len(f.data)] == f.data


def test_crc_check_rejects_one_flipped_byte_and_finds_the_next_frame():
    a = _pack(M.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0))
    b = _pack(M.MAVLink_local_position_ned_message(10, 1, 2, 3, 4, 5, 6), seq=1)
    for i in range(1, len(a)):
        bad = bytearray(a)
        bad[i] ^= 0x10
        st = FrameStats()
        got = [f.data for f in iter_frames(bytes(bad) + b, st, EXTRAS)]
        assert got[-1] == b, i
        assert a not in got
    assert not has_valid_frame(b"\xfd" + bytes(63), EXTRAS)
    assert has_valid_frame(bytes(5) + a, EXTRAS)


def test_unknown_ids_are_counted_with_a_crc_table():
    a = bytearray(_pack(M.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0)))
    a[7:10] = (0xEE, 0xEE, 0x0E)   # msgid not in the dialect
    st = FrameStats()
    assert list(iter_frames(bytes(a), st, EXTRAS)) == [] and st.unknown_ids == 1
    assert len(list(iter_frames(bytes(a)))) == 1   # without a table: delimited, not checked


def test_crc_is_pymavlinks():
    from pymavlink.generator.mavcrc import x25crc
    rng = random.Random(2)
    for _ in range(50):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        assert x25_crc(data) == x25crc(data).crc
