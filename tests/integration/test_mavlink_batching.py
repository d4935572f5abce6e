"""One tick's telemetry in few datagrams (plant) and the companion's receive fast path over them."""

from __future__ import annotations

import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from harness import PlantThread
from companion.engage import VehicleMode
from companion.offboard import LinkConfig, OffboardClient
from flightcore import wire
from flightcore.config import load_scenario

pytestmark = pytest.mark.integration


class _Sink:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf = bytes(b)


def _packed(srccomp: int, msg) -> bytes:
    sink = _Sink()
    M.MAVLink(sink, wire.VEHICLE_SYSID, srccomp).send(msg)
    return sink.buf


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_plant_sends_a_ticks_telemetry_in_few_datagrams_in_stream_order():
    sc = load_scenario("paper", ["duration=0.2"])
    with PlantThread(sc, gcs=False, max_wall_s=20.0) as h:
        sock = h.companion.port
        sock.setblocking(True)
        sock.settimeout(5.0)
        datagrams = []
        while len(datagrams) < 40:
            try:
                datagrams.append(sock.recv(65535))
            except socket.timeout:
                break
    parser = M.MAVLink(None)
    per_datagram = [[m.get_type() for m in parser.parse_buffer(d) or []] for d in datagrams]
    assert all(len(d) <= 1400 for d in datagrams)
    # ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ... of one tick share a datagram, in
    # the documented order (the companion relies on ATTITUDE coming before the frame)
    ticks = [names for names in per_datagram if "ATTITUDE" in names]
    assert ticks, per_datagram
    for names in ticks:
        i = names.index("ATTITUDE")
        assert names[i:i + 3] == ["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"]
    assert max(len(n) for n in per_datagram) >= 5


def test_companion_skips_unused_messages_inside_a_batched_datagram(tmp_path):
    port = _free_port()
    tlog = tmp_path / "c.tlog"
    client = OffboardClient(LinkConfig(url=f"udpin:127.0.0.1:{port}", tlog_path=tlog)).open()
    try:
        att = M.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        attq = M.MAVLink_attitude_quaternion_message(1000, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)
        lpn = M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.5, 0.0, 0.0)
        truth = M.MAVLink_debug_float_array_message(10**6, b"SIMTRUTH", 1, [0.25] * 58)
        parts = [_packed(1, att), _packed(1, attq), _packed(1, lpn), _packed(wire.TRUTH_COMPID, truth)]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(b"".join(parts), ("127.0.0.1", port))
            tx.sendto(b"\xfd\x05garbage", ("127.0.0.1", port))   # a broken frame: dropped, not raised
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < 2 and time.monotonic() < deadline:
            got += client.poll()
            time.sleep(0.002)
        assert [m.get_type() for m in got] == ["ATTITUDE", "LOCAL_POSITION_NED"]
        assert got[0].roll == pytest.approx(0.1) and got[1].z == pytest.approx(-3.0)
        assert client.skipped == 2 and client.received == 4
    finally:
        client.close()
    # every message of the datagram is in the tlog, in order, byte for byte (besides what the
    # client sent itself: heartbeat, TIMESYNC)
    data = tlog.read_bytes()
    records, i = [], 0
    while i < len(data):
        size = 12 + data[i + 9] if data[i + 8] == 0xFD else None
        assert size is not None
        rec = data[i + 8:i + 8 + size]
        assert struct.unpack(">Q", data[i:i + 8])[0] > 0
        if rec[6] != wire.COMPANION_COMPID:
            records.append(rec)
        i += 8 + size
    assert records == parts


def test_poll_until_holds_back_what_follows_the_frames_telemetry(tmp_path):
    """Frame k sees the vehicle as of its own telemetry: an answer sent after the frame (here a
    HEARTBEAT with a new mode) waits in the socket for frame k+1, however early it arrived."""
    port = _free_port()
    client = OffboardClient(LinkConfig(url=f"udpin:127.0.0.1:{port}")).open()
    try:
        hb = lambda mode: _packed(1, M.MAVLink_heartbeat_message(2, 12, 129, mode, 4, 3))  # noqa: E731
        att = lambda ms: _packed(1, M.MAVLink_attitude_message(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # noqa: E731
        lpn = lambda ms: _packed(1, M.MAVLink_local_position_ned_message(ms, 0, 0, -2.5, 0, 0, 0))  # noqa: E731
        hold, offboard = 4 << 16 | 3 << 24, 6 << 16
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for d in (hb(hold), att(20), lpn(20), hb(offboard), att(40), lpn(40)):
                tx.sendto(d, ("127.0.0.1", port))
        time.sleep(0.2)   # everything has arrived before the first poll
        first = client.poll(until_ms=20)
        assert [(m.get_type(), m.time_boot_ms) for m in first] == [("ATTITUDE", 20), ("LOCAL_POSITION_NED", 20)]
        assert client.mode()[0] is VehicleMode.HOLD
        assert client.poll(until_ms=20) == []                  # nothing more for frame 20
        second = client.poll(until_ms=40)
        assert [(m.get_type(), m.time_boot_ms) for m in second] == [("ATTITUDE", 40), ("LOCAL_POSITION_NED", 40)]
        assert client.mode() == (VehicleMode.OFFBOARD, "OFFBOARD")
        # an autopilot whose clock runs far ahead of the frames (not a lockstep peer) is read on
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for ms in (60, 5000, 5020):
                tx.sendto(att(ms), ("127.0.0.1", port))
        time.sleep(0.2)
        assert [m.time_boot_ms for m in client.poll(until_ms=60)] == [60, 5000, 5020]
    finally:
        client.close()
