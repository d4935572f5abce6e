"""autopilot.tlog: records as MAVProxy writes them, read back by pymavlink."""

from __future__ import annotations

from flightcore import mavlink_env

mavlink_env.configure()

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from autopilot.tlog import TlogWriter  # noqa: E402
from flightcore.mavlink_pack import MessagePacker  # noqa: E402


def test_write_and_write_many_read_back_in_order_with_their_stamps(tmp_path):
    pk = MessagePacker(M.MAVLink_attitude_message)
    frames = [pk.frame(pk.payload(i * 20, 0.01 * i, -0.02 * i, 0.5, 0.0, 0.1, -0.1), i, 1, 1) for i in range(7)]
    path = tmp_path / "x.tlog"
    with TlogWriter(path) as tlog:
        tlog.write(frames[0], 1700000000.125)
        tlog.write_many(frames[1:6], 1700000001.5)
        tlog.write_many([], 1700000002.0)   # nothing, not even a stamp
        tlog.write(frames[6], 1700000003.25)
        assert tlog.records == 7
    assert path.stat().st_size == sum(8 + len(f) for f in frames)
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    got = []
    while (m := conn.recv_match(blocking=False)) is not None:
        got.append((m.time_boot_ms, m.get_seq(), round(m._timestamp, 6)))
    assert got == [(0, 0, 1700000000.125)] + [(i * 20, i, 1700000001.5) for i in range(1, 6)] + [(120, 6, 1700000003.25)]
