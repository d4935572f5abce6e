"""MavlinkEndpoint on fake transports: floods are rate-limited and counted, junk datagrams are
counted once each and in SYS_STATUS, a partial frame cannot swallow the next datagram.

Each test fails on the endpoint before the flood limits (2000 PARAM_SETs with unknown names gave
2000 STATUSTEXTs on both links and 2000 log lines; a datagram ending in a partial frame kept the
parser waiting for the rest, which it took from the next datagram)."""

from __future__ import annotations

import logging

import pytest

from flightcore import mavlink_env

mavlink_env.configure()

from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from autopilot.core import AutopilotCore  # noqa: E402
from autopilot.mavlink_endpoint import MavlinkEndpoint  # noqa: E402
from autopilot.ratelimit import Bucket, KindLimiter, take  # noqa: E402
from flightcore.mavlink.framing import iter_frames  # noqa: E402
from flightcore.state import VehicleState  # noqa: E402

STATE = VehicleState(t=0.0, pos=(0.0, 0.0, -4.0), vel=(0.0, 0.0, 0.0), q_NB=(1.0, 0.0, 0.0, 0.0),
                     euler=(0.0, 0.0, 0.0), omega_B=(0.0, 0.0, 0.0))


class FakeLink:
    """send/recv/fileno/close; ``inbox`` datagrams are handed out by the next recv."""

    def __init__(self):
        self.inbox: list[bytes] = []
        self.sent: list[bytes] = []

    def send(self, buf):
        self.sent.append(bytes(buf))

    def recv(self):
        out, self.inbox = self.inbox, []
        return out

    def fileno(self):
        return -1

    def close(self):
        pass

    def messages(self, mtype=None):
        p = M.MAVLink(None)
        out = []
        for d in self.sent:
            for m in p.parse_buffer(d) or []:
                if mtype is None or m.get_type() == mtype:
                    out.append(m)
        return out


class Clock:
    def __init__(self, t=1.7e9):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def ep(paper):
    links = [FakeLink(), FakeLink()]
    core = AutopilotCore(paper, "px4", STATE)
    clock = Clock()
    e = MavlinkEndpoint(links, core, None, rates=lambda: core.scenario.autopilot,
                        truth=lambda: ({}, (0.0, 0.0, 0.0)), personality="px4", clock=clock)
    e.fake, e.fake_clock = links, clock
    return e


def _enc():
    return M.MAVLink(None, 1, 191)


def test_2000_unknown_param_sets_give_a_handful_of_statustexts_and_log_lines(ep, caplog):
    enc = _enc()
    with caplog.at_level(logging.INFO):
        for i in range(2000):
            ep.fake[0].inbox.append(bytes(enc.param_set_encode(1, 1, f"BOGUS{i:05d}".encode(), 1.0, 9).pack(enc)))
            ep.poll()
            ep.fake_clock.t += 0.001          # 2000 in 2 s of wall time
    for link in ep.fake:
        texts = [m.text for m in link.messages("STATUSTEXT")]
        assert 5 <= len(texts) <= 5 + 2 + 1, len(texts)   # burst 5, 1/s refill over 2 s
        assert all("refused: unknown parameter" in t for t in texts)
    n_sent = len(ep.fake[0].messages("STATUSTEXT"))
    assert ep.counters.statustext_suppressed == 2000 - n_sent
    assert ep.text_limits.suppressed == {"param": 2000 - n_sent}
    lines = [r for r in caplog.records if "refused: unknown parameter" in r.getMessage()]
    assert len(lines) == n_sent
    with caplog.at_level(logging.WARNING):
        ep.close()
    assert any(f"STATUSTEXT param: {2000 - n_sent}" in r.getMessage() for r in caplog.records)


def test_varying_set_modes_are_limited_separately_from_params(ep):
    enc = _enc()
    for i in range(500):
        ep.fake[0].inbox.append(bytes(enc.set_mode_encode(1, 1, 1000 + i).pack(enc)))
        ep.poll()
    ep.fake[0].inbox.append(bytes(enc.param_set_encode(1, 1, b"NOPE", 1.0, 9).pack(enc)))
    ep.poll()
    texts = [m.text for m in ep.fake[1].messages("STATUSTEXT")]
    assert len([t for t in texts if "NOPE" not in t]) == 5     # the burst, no time passed
    assert any("NOPE" in t for t in texts)                      # another kind still gets through
    assert ep.text_limits.suppressed["mode"] == 495


def test_junk_datagrams_are_counted_once_each_and_reported_in_sys_status(ep):
    enc = _enc()
    for i in range(50):
        ep.fake[0].inbox.append(bytes(64) if i % 2 else b"\xfd\x09" + bytes(62))   # a HEARTBEAT-sized frame, bad CRC
    ep.fake[0].inbox.append(bytes(enc.heartbeat_encode(18, 8, 0, 0, 4).pack(enc)))
    ep.poll()
    c = ep.counters
    assert (c.rx_junk, c.rx_bad, c.rx_messages) == (50, 0, 1)
    ep.send_due(ep.handler.snapshot())
    (st,) = ep.fake[0].messages("SYS_STATUS")
    assert st.errors_comm == c.dropped == 50
    assert st.drop_rate_comm == round(10000 * 50 / 51)


def test_a_partial_frame_does_not_swallow_the_next_datagram(ep):
    enc = _enc()
    req = bytes(enc.param_request_read_encode(1, 1, b"TORQUE_MAX", -1).pack(enc))
    ep.fake[0].inbox += [b"\xfd\xff" + bytes(20), req]   # claims a 255-byte payload, then stops
    ep.poll()
    values = ep.fake[0].messages("PARAM_VALUE")
    assert [v.param_id for v in values] == ["TORQUE_MAX"]
    assert ep.counters.rx_junk == 1


def test_unsigned_telemetry_stays_on_the_fast_packer(ep, monkeypatch):
    """The per-tick streams never build a pymavlink message object on an unsigned link."""
    built = []
    for cls in (M.MAVLink_attitude_message, M.MAVLink_local_position_ned_message, M.MAVLink_heartbeat_message):
        monkeypatch.setattr(cls, "pack", lambda self, *a, **k: built.append(self) or b"")
    n = ep.send_due(ep.handler.snapshot())
    assert n >= 5 and built == []
    frames = list(iter_frames(ep.fake[0].sent[0]))
    assert [f.seq for f in frames if f.compid == 1] == list(range(len([f for f in frames if f.compid == 1])))


def test_token_bucket_takes_and_refills():
    ok, b = take(None, 0.0, rate_hz=1.0, burst=2.0)
    assert ok and b == Bucket(1.0, 0.0)
    ok, b = take(b, 0.0, 1.0, 2.0)
    assert ok and b.tokens == 0.0
    ok, b = take(b, 0.5, 1.0, 2.0)
    assert not ok and b.tokens == 0.5
    ok, b = take(b, 1.0, 1.0, 2.0)
    assert ok and b.tokens == 0.0
    ok, b = take(b, 100.0, 1.0, 2.0)             # capped at the burst
    assert ok and b.tokens == 1.0
    ok, b2 = take(b, 50.0, 1.0, 2.0)             # a clock going back adds nothing
    assert ok and b2.tokens == 0.0
    lim = KindLimiter(rate_hz=0.0, burst=3.0)
    assert [lim.allow("a", 0.0) for _ in range(5)] == [True] * 3 + [False] * 2
    assert lim.allow("b", 0.0) and lim.suppressed == {"a": 2} and lim.total_suppressed == 2


def test_a_forged_far_future_signing_timestamp_does_not_lock_out_the_signed_peer(paper):
    """pymavlink records a stream's timestamp before checking the signature: without the
    endpoint's own check, one forged frame stamped far in the future made every genuine frame of
    that stream look replayed (all later setpoints of the companion dropped)."""
    from flightcore.mavlink.signing import signing_timestamp

    key = bytes(range(1, 33))
    links = [FakeLink()]
    core = AutopilotCore(paper, "px4", STATE)
    clock = Clock()
    ep = MavlinkEndpoint(links, core, None, rates=lambda: core.scenario.autopilot,
                         truth=lambda: ({}, (0.0, 0.0, 0.0)), personality="px4", signing_key=key, clock=clock)

    class Sink:
        buf = b""

        def write(self, b):
            self.buf = bytes(b)

    sink = Sink()
    comp = M.MAVLink(sink, 1, 191)
    comp.signing.secret_key = key
    comp.signing.sign_outgoing = True
    comp.signing.link_id = 0
    comp.signing.timestamp = signing_timestamp(clock())
    comp.send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    forged = bytearray(sink.buf)
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")      # far future; signature now wrong
    links[0].inbox.append(bytes(forged))
    ep.poll()
    assert ep.counters.rx_signing == 1 and ep.counters.rx_messages == 0
    for _ in range(3):
        comp.send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        links[0].inbox.append(sink.buf)
        ep.poll()
    assert ep.counters.rx_messages == 3 and ep.counters.rx_signing == 1
