"""sim.link_impairment: the impairment model against binomial and uniform bounds, swap counts,
determinism per seed, key independence, the outage window and the zero-impairment identity;
sim.impaired_link: the transport wrapper's timing rules on a fake transport."""

from __future__ import annotations

import math
import struct

import pytest

from sim import link_impairment as li
from sim.impaired_link import ImpairedLink

N = 20000
Z = 5.0   # bounds at 5 standard deviations: a deterministic draw this far out is a bug


def _dgram(i: int, msgid: int = 30) -> bytes:
    """A MAVLink 2 frame of message id msgid carrying the index i (payload: 8 bytes)."""
    payload = struct.pack("<Q", i)
    return bytes([0xFD, len(payload), 0, 0, i & 0xFF, 1, 1, msgid & 0xFF, msgid >> 8 & 0xFF, 0]) + payload + b"\0\0"


def _index(data: bytes) -> int:
    return struct.unpack("<Q", data[10:18])[0]


def _run(p: li.ImpairmentParams, n: int = N, step_s: float = 0.01, stream=li.Stream.DOWNLINK):
    """n datagrams, one every step_s of sim time (each its own stamp); returns (state,
    [(release or send time, index)] of every copy delivered, flushed at the end)."""
    q = li.QueueState()
    out = []
    for i in range(n):
        t = (i + 1) * step_s
        q, now = li.schedule(p, q, stream, _dgram(i), t, round(t * 1000))
        out += [(t, _index(d)) for d in now]
        q, rel = li.due(q, t)
        out += [(t, _index(d)) for d in rel]
    q, rel = li.due(q, math.inf)
    out += [(math.inf, _index(d)) for d in rel]
    return q, out


def _binomial_ok(k: int, n: int, p: float) -> bool:
    sd = math.sqrt(n * p * (1 - p))
    return abs(k - n * p) <= Z * sd


def test_zero_impairment_is_the_identity():
    p = li.ImpairmentParams()
    assert p.link_identity
    q = li.QueueState()
    for i in range(500):
        data = _dgram(i, msgid=i % 7)
        q, now = li.schedule(p, q, li.Stream.UPLINK, data, 0.01 * i, 10 * i)
        assert now == (data,)                      # at once, unchanged
        assert q.pending == () and q.held is None
    assert li.due(q, math.inf)[1] == ()
    assert q.counts == li.LinkCounts(offered=500, delivered=500)
    assert not any(li.frame_dropped(p, k) for k in range(1000))


@pytest.mark.parametrize("loss", [0.05, 0.1, 0.5])
def test_loss_fraction_within_binomial_bounds(loss):
    q, out = _run(li.ImpairmentParams(loss=loss))
    assert _binomial_ok(q.counts.lost, N, loss), q.counts
    assert len(out) == N - q.counts.lost == q.counts.delivered
    assert [i for _, i in out] == sorted(i for _, i in out)    # survivors in order, once each


def test_loss_one_loses_everything_and_zero_nothing():
    assert _run(li.ImpairmentParams(loss=1.0), n=2000)[1] == []
    assert len(_run(li.ImpairmentParams(loss=0.0), n=2000)[1]) == 2000


def test_delay_and_jitter_are_uniform_on_delay_to_delay_plus_jitter():
    d, j = 0.010, 0.020
    p = li.ImpairmentParams(delay_s=d, jitter_s=j)
    q = li.QueueState()
    delays = []
    for i in range(N):
        q, now = li.schedule(p, q, li.Stream.DOWNLINK, _dgram(i), float(i), i * 1000)
        assert now == ()                            # delayed: nothing at once
        (copy,) = q.pending
        delays.append(copy.release_s - float(i))
        q, rel = li.due(q, copy.release_s - 1e-6)
        assert rel == ()                            # not before its release time
        q, rel = li.due(q, copy.release_s)
        assert len(rel) == 1
    assert min(delays) >= d and max(delays) <= d + j
    mean = sum(delays) / N
    assert abs(mean - (d + j / 2)) <= Z * j / math.sqrt(12 * N)
    below = sum(x < d + j / 4 for x in delays)      # uniform: a quarter below the first quartile
    assert _binomial_ok(below, N, 0.25)
    assert q.counts.delayed == N


def test_duplicates_within_binomial_bounds_and_identical():
    q, out = _run(li.ImpairmentParams(duplicate=0.2))
    assert _binomial_ok(q.counts.duplicated, N, 0.2)
    assert len(out) == N + q.counts.duplicated
    idx = [i for _, i in out]
    assert len(set(idx)) == N                       # every datagram at least once
    assert sum(1 for a, b in zip(idx, idx[1:]) if a == b) == q.counts.duplicated   # the copy follows at once


def test_reorder_swaps_pairs_and_counts_them():
    p = li.ImpairmentParams(reorder=0.1)
    q, out = _run(p)
    idx = [i for _, i in out]
    assert sorted(idx) == list(range(N))            # a permutation: nothing lost, nothing added
    swaps = sum(1 for a, b in zip(idx, idx[1:]) if a == b + 1)
    assert swaps == q.counts.reordered
    assert sum(1 for a, b in zip(idx, idx[1:]) if a > b) == swaps   # only adjacent swaps
    # A datagram can be held only when its predecessor was not: P = p / (1 + p) per datagram.
    assert _binomial_ok(q.counts.reordered, N, p.reorder / (1 + p.reorder))
    _, out1 = _run(li.ImpairmentParams(reorder=1.0), n=10)
    assert [i for _, i in out1] == [1, 0, 3, 2, 5, 4, 7, 6, 9, 8]


def test_a_held_datagram_without_successor_goes_after_the_hold_limit():
    p = li.ImpairmentParams(reorder=1.0)
    q, now = li.schedule(p, li.QueueState(), li.Stream.DOWNLINK, _dgram(0), 1.0, 1000)
    assert now == () and q.held is not None
    assert li.due(q, 1.0 + li.REORDER_HOLD_MAX_S - 1e-6)[1] == ()
    assert li.due(q, 1.0 + li.REORDER_HOLD_MAX_S)[1] == (_dgram(0),)


def test_outage_window_loses_everything_in_it_and_nothing_outside():
    p = li.ImpairmentParams(outage_start_s=30.0, outage_s=2.0)
    q, out = _run(p, n=5000)                        # t = 0.01 .. 50 s
    times = [t for t, _ in out]
    assert all(not (30.0 <= t < 32.0) for t in times)
    assert q.counts.outage == sum(1 for i in range(5000) if 30.0 <= (i + 1) * 0.01 < 32.0)
    assert q.counts.lost == 0 and len(out) == 5000 - q.counts.outage
    assert li.in_outage(p, 30.0) and li.in_outage(p, 31.999) and not li.in_outage(p, 32.0)
    assert not li.in_outage(li.ImpairmentParams(outage_start_s=30.0), 30.0)   # outage_s = 0: none


def test_start_time_leaves_earlier_datagrams_alone():
    p = li.ImpairmentParams(loss=1.0, delay_s=0.05, duplicate=1.0, reorder=1.0, start_s=10.0)
    q, out = _run(p, n=2000)                        # t = 0.01 .. 20 s
    assert [i for _, i in out] == list(range(999))  # sent before 10 s: at once, once, in order
    assert q.counts.lost == 1001 and q.counts.delayed == 0


def test_same_seed_same_fates_other_seed_other_fates():
    p = li.ImpairmentParams(loss=0.2, delay_s=0.01, jitter_s=0.02, duplicate=0.1, reorder=0.1, seed=7)
    a, b = _run(p, n=3000), _run(p, n=3000)
    assert a == b
    c = _run(li.ImpairmentParams(loss=0.2, delay_s=0.01, jitter_s=0.02, duplicate=0.1, reorder=0.1, seed=8), n=3000)
    assert c[1] != a[1]
    assert _run(p, n=3000, stream=li.Stream.UPLINK)[1] != a[1]      # each direction its own stream


def test_fates_do_not_depend_on_extra_datagrams_of_another_kind():
    """A wall-clock keep-alive HEARTBEAT (id 0) between two ticks leaves the fates of the
    telemetry datagrams (id 30) as they were: the draws are keyed, not sequential."""
    p = li.ImpairmentParams(loss=0.3, seed=3)

    def fates(with_keepalives: bool) -> list[int]:
        q, got = li.QueueState(), []
        for i in range(2000):
            t = (i + 1) * 0.02
            if with_keepalives and i % 7 == 0:
                q, _ = li.schedule(p, q, li.Stream.DOWNLINK, _dgram(10**6 + i, msgid=0), t, round(t * 1000))
            q, now = li.schedule(p, q, li.Stream.DOWNLINK, _dgram(i), t, round(t * 1000))
            got += [_index(d) for d in now]
        return got

    assert fates(True) == fates(False)


def test_frame_drop_fraction_and_frame_zero_kept():
    p = li.ImpairmentParams(frame_drop=0.05, seed=11)
    dropped = sum(li.frame_dropped(p, k) for k in range(1, N + 1))
    assert _binomial_ok(dropped, N, 0.05)
    assert not li.frame_dropped(li.ImpairmentParams(frame_drop=1.0), 0)
    assert all(li.frame_dropped(li.ImpairmentParams(frame_drop=1.0), k) for k in range(1, 100))


def test_params_reject_bad_values():
    for kw in ({"loss": 1.5}, {"duplicate": -0.1}, {"reorder": math.nan}, {"delay_s": -1.0},
               {"jitter_s": math.inf}, {"frame_drop": 2.0}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            li.ImpairmentParams(**kw)


# ------------------------------------------------------------------------------------------
# MAVLink peeking against pymavlink's own bytes


def _pymavlink():
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.robust_parsing = True
    return mavlink, mav


def test_setpoint_stamp_and_first_id_of_pymavlink_frames():
    mavlink, mav = _pymavlink()
    sp = mavlink.MAVLink_set_attitude_target_message(123456, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5).pack(mav)
    hb = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(mav)
    assert li.first_msgid(sp) == 82 and li.first_msgid(hb) == 0 and li.first_msgid(b"garbage") == -1
    assert li.setpoint_stamp_ms(sp) == 123456
    assert li.setpoint_stamp_ms(hb + sp) == 123456 and li.first_msgid(hb + sp) == 0
    assert li.setpoint_stamp_ms(hb) is None
    z = mavlink.MAVLink_set_attitude_target_message(0, 0, 0, 0, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.0).pack(mav)
    assert li.setpoint_stamp_ms(z) == 0            # MAVLink 2 truncates the zero payload
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    signed = mavlink.MAVLink_set_attitude_target_message(777, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)
    assert li.setpoint_stamp_ms(hb + signed + hb) == 777


# ------------------------------------------------------------------------------------------
# the transport wrapper


class FakeTransport:
    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.inbox: list[bytes] = []
        self.closed = False
        self.name = "mavlink"

    def send(self, buf: bytes) -> None:
        self.sent.append(buf)

    def recv(self) -> list[bytes]:
        out, self.inbox = self.inbox, []
        return out

    def fileno(self) -> int:
        return 42

    def close(self) -> None:
        self.closed = True


def _setpoint(stamp_ms: int) -> bytes:
    mavlink, mav = _pymavlink()
    return mavlink.MAVLink_set_attitude_target_message(stamp_ms, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(mav)


def _wrapper(**kw):
    clock = {"t": 0.0}
    inner = FakeTransport()
    link = ImpairedLink(inner, li.ImpairmentParams(**kw), 0.02, lambda: clock["t"])
    return link, inner, clock


def test_wrapper_delays_downlink_until_released_after_the_wait():
    link, inner, clock = _wrapper(delay_s=0.01)
    clock["t"] = 1.0
    link.send(b"x")
    assert inner.sent == []
    assert link.release(1.0) == 0 and link.release(1.0099) == 0
    assert link.release(1.02) == 1 and inner.sent == [b"x"]
    clock["t"] = 0.0
    link.send(b"at t=0")               # simulation time 0 (the hold): unimpaired
    assert inner.sent[-1] == b"at t=0"
    assert link.fileno() == 42 and link.name == "mavlink"
    link.close()
    assert inner.closed


def test_wrapper_uplink_send_time_is_the_setpoint_stamp_plus_one_frame():
    link, inner, clock = _wrapper(delay_s=0.01)
    inner.inbox = [b"hello before any setpoint"]
    assert link.recv() == [b"hello before any setpoint"]          # before the stream: unimpaired
    sp = _setpoint(1000)
    inner.inbox = [sp]
    clock["t"] = 1.02
    assert link.recv() == []                                      # due at 1.000 + 0.020 + 0.010
    assert link.arrived_stamp_ms == 1000                          # the lockstep wait is satisfied
    clock["t"] = 1.0299
    assert link.recv() == []
    clock["t"] = 1.03
    assert link.recv() == [sp]


def test_wrapper_counts_a_lost_setpoint_as_arrived():
    link, inner, clock = _wrapper(loss=1.0)
    inner.inbox = [_setpoint(2000), _setpoint(2020)]
    clock["t"] = 5.0
    assert link.recv() == []
    assert link.arrived_stamp_ms == 2020 and link.setpoint_arrivals == 2
    assert link.counts()["uplink"]["lost"] == 2
