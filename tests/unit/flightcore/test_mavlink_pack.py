"""flightcore.mavlink.packing: frames byte-identical to pymavlink's, for every message packed there."""

from __future__ import annotations

import random

import pytest

from flightcore import mavlink_env

mavlink_env.configure()

from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from flightcore.mavlink.packing import MessagePacker, x25_crc  # noqa: E402


class _Sink:
    def __init__(self):
        self.buf = b""

    def write(self, b):
        self.buf = bytes(b)


def _reference(msg, seq, sysid, compid) -> bytes:
    sink = _Sink()
    mav = M.MAVLink(sink, sysid, compid)
    mav.seq = seq
    mav.send(msg)
    return sink.buf


def _fields(rng: random.Random):
    f = lambda: rng.uniform(-1e3, 1e3)  # noqa: E731
    return {
        M.MAVLink_attitude_message: (rng.randrange(2**32), f(), f(), f(), f(), f(), f()),
        M.MAVLink_attitude_quaternion_message: (rng.randrange(2**32), f(), f(), f(), f(), f(), f(), f(),
                                                [f(), f(), f(), f()]),
        M.MAVLink_local_position_ned_message: (rng.randrange(2**32), f(), f(), f(), f(), f(), f()),
        M.MAVLink_attitude_target_message: (rng.randrange(2**32), rng.randrange(256), [f(), f(), f(), f()],
                                            f(), f(), f(), rng.random()),
        M.MAVLink_set_attitude_target_message: (rng.randrange(2**32), 1, 1, 7, [f(), f(), f(), f()],
                                                0.0, 0.0, 0.0, rng.random()),
        M.MAVLink_debug_float_array_message: (rng.randrange(2**63), b"SIMTRUTH", rng.randrange(65536),
                                              [f() for _ in range(58)]),
        M.MAVLink_wind_cov_message: (rng.randrange(2**63), f(), f(), f(), 0.0, 0.0, f(), 0.0, 0.0),
        M.MAVLink_heartbeat_message: (2, 12, 129, rng.randrange(2**32), 4, 3),
        M.MAVLink_sys_status_message: (rng.randrange(2**32), rng.randrange(2**32), rng.randrange(2**32), 0,
                                       16800, -1, 100, rng.randrange(10001), rng.randrange(65536),
                                       rng.randrange(65536), 0, 0, rng.randrange(65536)),
        M.MAVLink_extended_sys_state_message: (0, rng.randrange(5)),
        M.MAVLink_system_time_message: (rng.randrange(2**63), rng.randrange(2**32)),
        M.MAVLink_home_position_message: (0, 0, 0, f(), f(), f(), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                          rng.randrange(2**63)),
        M.MAVLink_autopilot_version_message: (rng.randrange(2**64), rng.randrange(2**32), 0, 0, 0,
                                              [rng.randrange(256) for _ in range(8)], [0] * 8, [0] * 8,
                                              0, 0, 1, [rng.randrange(256) for _ in range(18)]),
    }


@pytest.mark.parametrize("seed", range(5))
def test_frames_equal_pymavlink_for_every_hot_message(seed):
    rng = random.Random(seed)
    for cls, fields in _fields(rng).items():
        pk = MessagePacker(cls)
        payload = pk.payload(*fields)
        for seq, sysid, compid in ((0, 1, 1), (255, 1, 25), (rng.randrange(256), 1, 191)):
            assert pk.frame(payload, seq, sysid, compid) == _reference(cls(*fields), seq, sysid, compid), cls.msgname


def test_trailing_zeros_are_cut_but_one_byte_stays():
    pk = MessagePacker(M.MAVLink_attitude_message)
    assert pk.payload(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == b"\x00"
    frame = pk.frame(pk.payload(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 7, 1, 1)
    assert frame == _reference(M.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0), 7, 1, 1)
    assert frame[1] == 1   # payload length byte


def test_frames_parse_back_to_the_values():
    pk = MessagePacker(M.MAVLink_debug_float_array_message)
    data = [float(i) * 0.5 for i in range(58)]
    buf = pk.frame(pk.payload(123456789, b"IBVS", 2, data), 42, 1, 191)
    m = M.MAVLink(None).parse_char(buf)
    assert m.get_type() == "DEBUG_FLOAT_ARRAY" and m.get_seq() == 42 and m.get_srcComponent() == 191
    assert m.time_usec == 123456789 and m.array_id == 2 and list(m.data) == data


def test_too_many_or_too_few_fields_are_named():
    pk = MessagePacker(M.MAVLink_attitude_message)
    with pytest.raises(ValueError, match="ATTITUDE: 9 fields given, 7 expected"):
        pk.payload(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 99.0, "junk")
    with pytest.raises(ValueError, match="ATTITUDE: 3 fields given, 7 expected"):
        pk.payload(1, 0.1, 0.2)   # no defaults for non-extension fields


def test_wrong_array_length_is_named():
    pk = MessagePacker(M.MAVLink_attitude_quaternion_message)
    with pytest.raises(ValueError, match="repr_offset_q"):
        pk.payload(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0, 0.0])


def test_crc_matches_the_mavlink_check_value():
    # CRC-16/MCRF4XX check value of b"123456789" (reveng catalogue): 0x6F91.
    assert x25_crc(b"123456789") == 0x6F91


@pytest.mark.parametrize("cls", [M.MAVLink_attitude_message, M.MAVLink_local_position_ned_message,
                                 M.MAVLink_heartbeat_message, M.MAVLink_command_ack_message])
def test_decoder_returns_what_pymavlink_parses(cls):
    from flightcore.mavlink.packing import MessageDecoder

    rng = random.Random(3)
    dec = MessageDecoder(cls)
    for k in range(50):
        if cls is M.MAVLink_heartbeat_message:
            fields = (rng.randrange(30), rng.randrange(20), rng.randrange(256), rng.randrange(2**32), 4, 3)
        elif cls is M.MAVLink_command_ack_message:
            fields = (rng.randrange(65536), rng.randrange(10))   # extensions left at their defaults
        else:
            fields = (rng.randrange(2**32), *(rng.uniform(-10, 10) if k % 5 else 0.0 for _ in range(6)))
        buf = _reference(cls(*fields), k % 256, 1, 1 + k % 3)
        ref = M.MAVLink(None).parse_buffer(buf)[0]
        got = dec.decode(buf)
        assert got is not None and got.get_type() == ref.get_type()
        assert got.to_dict() == ref.to_dict()
        assert bytes(got.get_msgbuf()) == bytes(ref.get_msgbuf()) == buf
        assert (got.get_seq(), got.get_srcSystem(), got.get_srcComponent(), got.get_crc()) == \
               (ref.get_seq(), ref.get_srcSystem(), ref.get_srcComponent(), ref.get_crc())
        assert bytes(got.get_payload()) == bytes(ref.get_payload())


def test_decoder_rejects_bad_crc_length_and_id():
    from flightcore.mavlink.packing import MessageDecoder

    dec = MessageDecoder(M.MAVLink_attitude_message)
    buf = bytearray(_reference(M.MAVLink_attitude_message(20, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6), 1, 1, 1))
    assert dec.decode(bytes(buf)) is not None
    for i in range(1, len(buf)):   # any single flipped byte after the magic is caught
        bad = bytearray(buf)
        bad[i] ^= 0x40
        assert dec.decode(bytes(bad)) is None, i
    assert dec.decode(bytes(buf[:-1])) is None
    other = _reference(M.MAVLink_local_position_ned_message(20, 1, 2, 3, 4, 5, 6), 1, 1, 1)
    assert dec.decode(other) is None
    with pytest.raises(ValueError, match="array"):
        MessageDecoder(M.MAVLink_attitude_quaternion_message)
