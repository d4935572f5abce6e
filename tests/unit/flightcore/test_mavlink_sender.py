"""flightcore.mavlink.sender: per-source sequence numbers; bytes identical to pymavlink's, signed or not."""

from __future__ import annotations

import random

from flightcore import mavlink_env

mavlink_env.configure()

from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from flightcore.mavlink.packing import MessagePacker  # noqa: E402
from flightcore.mavlink.sender import Outgoing, Sender  # noqa: E402
from flightcore.mavlink.signing import signing_timestamp  # noqa: E402


class _Sink:
    def __init__(self):
        self.bufs = []

    def write(self, b):
        self.bufs.append(bytes(b))


def _script(rng):
    """A mixed sequence: (source, packer-or-None, fields / message)."""
    att, dfa = MessagePacker(M.MAVLink_attitude_message), MessagePacker(M.MAVLink_debug_float_array_message)
    out = []
    for k in range(300):
        r = rng.random()
        if r < 0.5:
            out.append(((1, 1), att, (k, rng.random(), 0.2, 0.3, 0.0, 0.1, -0.1)))
        elif r < 0.8:
            out.append(((1, 25), dfa, (k * 1000, b"SIMTRUTH", 1, [rng.random() for _ in range(58)])))
        else:
            out.append(((1, 1), None, M.MAVLink_statustext_message(4, b"hello %d" % k, 0, 0)))
    return out


def _reference(script, key=None, t0=None):
    sink = _Sink()
    mavs = {}
    for src, pk, f in script:
        mav = mavs.get(src)
        if mav is None:
            mav = mavs[src] = M.MAVLink(sink, *src)
            if key is not None:
                mav.signing.secret_key = key
                mav.signing.sign_outgoing = True
                mav.signing.link_id = 1
                mav.signing.timestamp = signing_timestamp(t0)
        mav.send(pk.message(*f) if pk is not None else f)
    return sink.bufs


def _ours(script, sender):
    out = []
    for src, pk, f in script:
        if pk is not None:
            out.append(sender.encode(Outgoing(pk, f), *src))
        else:
            out.append(sender.encode_message(f, *src))
    return out


def test_unsigned_frames_and_sequence_numbers_equal_pymavlink_per_source():
    script = _script(random.Random(4))
    ours = _ours(script, Sender())
    assert ours == _reference(script)
    # sequence numbers wrap per source, independently
    n11 = sum(1 for s, _, _ in script if s == (1, 1))
    assert ours[-1][4] == ((n11 if script[-1][0] == (1, 1) else len(script) - n11) - 1) % 256


def test_signed_frames_equal_pymavlink_signer():
    key = bytes(range(32))
    script = _script(random.Random(5))
    t0 = 1.7e9
    ours = _ours(script, Sender(key, link_id=1, clock=lambda: t0))
    ref = _reference(script, key, t0)
    assert ours == ref
    assert all(b[2] & 1 for b in ours)   # every frame signed


def test_unsigned_hot_path_builds_no_pymavlink_message(monkeypatch):
    pk = MessagePacker(M.MAVLink_attitude_message)
    monkeypatch.setattr(MessagePacker, "message", lambda *a: (_ for _ in ()).throw(AssertionError("built")))
    s = Sender()
    out = Outgoing(pk, (1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    s.encode(out, 1, 1)
    assert s.next_seq(1, 1) == 1 and s.next_seq(1, 25) == 0 and s.frames == 1


def test_encode_unsigned_is_the_same_frames_as_encode():
    script = _script(random.Random(6))
    a, b = Sender(), Sender()
    for src, pk, f in script:
        if pk is None:
            assert a.encode_message(f, *src) == b.encode_message(f, *src)
        else:
            assert a.encode(Outgoing(pk, f), *src) == b.encode_unsigned(pk, pk.payload(*f), *src)
    assert _ours(script, Sender()) == _reference(script)
