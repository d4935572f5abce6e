"""The reply-address rule on a running plant (docs/wire.md §1.1): junk from another local port
does not move the telemetry stream; a valid frame from another port does not either while the
bound peer keeps talking.

Fails on the plant before the rule: its UdpLink took the reply address from every datagram, so
the first junk datagram moved the whole companion telemetry stream to the junk sender
(benchmarks/flood_probe.py measured 201 datagrams sent there after 2000 junk datagrams)."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink import mavutil

from harness import recv as harness_recv
from harness import PlantThread
from flightcore.config import load_scenario

pytestmark = pytest.mark.integration


def _other_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _received(s) -> int:
    n = 0
    while True:
        try:
            s.recvfrom(65535)
            n += 1
        except BlockingIOError:
            return n


def test_junk_and_foreign_frames_do_not_move_the_telemetry():
    sc = load_scenario("paper", ["wind.enabled=false"])
    with PlantThread(sc, gcs=False, max_wall_s=60.0) as h:
        c = h.companion
        assert harness_recv(c, "HEARTBEAT") is not None
        plant = next(iter(c.clients))            # the plant's companion-link socket
        c.mav.heartbeat_send(18, 8, 0, 0, 4)     # the companion binds the link
        assert harness_recv(c, "ATTITUDE") is not None
        junk, foreign = _other_port(), _other_port()
        enc = mavutil.mavlink.MAVLink(None, 1, 191)
        hb = bytes(enc.heartbeat_encode(18, 8, 0, 0, 4).pack(enc))
        for k in range(20):                      # the companion first, the others last: no later
            c.mav.heartbeat_send(18, 8, 0, 0, 4)  # datagram from the peer covers a wrong move
            foreign.sendto(hb, plant)            # valid, but the bound peer is not silent
            junk.sendto(bytes(64), plant)
            time.sleep(0.05)
        time.sleep(0.3)
        assert _received(junk) == 0 and _received(foreign) == 0
        t0 = time.monotonic()
        got = 0
        while time.monotonic() - t0 < 0.5:
            got += harness_recv(c, "ATTITUDE", timeout_s=0.5) is not None
        assert got >= 5                           # the companion still gets the stream
        tr = h.loop.endpoint.links[0].transport
        assert tr.junk >= 20 and tr.peer_refused >= 20 and tr.peer == c.port.getsockname()
        assert h.loop.endpoint.counters.rx_junk >= 20
        junk.close(), foreign.close()
