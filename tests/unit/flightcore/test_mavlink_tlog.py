"""flightcore.mavlink.tlog: the timestamp rule, pymavlink reads what the writer wrote, disk errors."""

from __future__ import annotations

import errno
import io
import logging

from flightcore import mavlink_env

mavlink_env.configure()

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from flightcore.mavlink.packing import MessagePacker  # noqa: E402
from flightcore.mavlink.tlog import (TlogReadStats, TlogWriter, encode_record, iter_records,  # noqa: E402
                                     read_records, stamp_us)

PK = MessagePacker(M.MAVLink_attitude_message)


def _frames(n):
    return [PK.frame(PK.payload(i * 20, 0.01 * i, -0.02 * i, 0.5, 0.0, 0.1, -0.1), i, 1, 1) for i in range(n)]


def test_timestamp_rule_truncates_to_the_microsecond():
    assert stamp_us(1700000000.0 + 3 * 2.0**-22) == 1700000000000000   # +0.715 µs: truncated, not rounded
    assert stamp_us(1.9999995) == 1999999
    assert stamp_us(2.0) == 2000000
    assert encode_record(b"\xfe", 1.0000009)[:8] == (1000000).to_bytes(8, "big")


def test_written_records_read_back_by_pymavlink_and_by_the_reader(tmp_path):
    frames = _frames(7)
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
    recs = read_records(path)
    assert [r.frame for r in recs] == frames
    assert [r.stamp_us for r in recs] == [1700000000125000] + [1700000001500000] * 5 + [1700000003250000]


def test_reader_stops_at_a_cut_record_and_counts_the_tail():
    data = b"".join(encode_record(f, 1.0) for f in _frames(3))
    st = TlogReadStats()
    recs = list(iter_records(data[:-5], st))
    assert len(recs) == 2 and st.records == 2 and st.trailing_bytes == 8 + len(_frames(3)[2]) - 5


class _FullDisk(io.RawIOBase):
    """A file that takes ``room`` bytes, writes part of the record that does not fit, then raises."""

    def __init__(self, room: int, err: int = errno.ENOSPC):
        self.data = bytearray()
        self.room, self.err = room, err

    def writable(self):
        return True

    def write(self, b):
        free = self.room - len(self.data)
        if free <= 0:
            raise OSError(self.err, "No space left on device")
        k = min(free, len(b))
        self.data += bytes(b[:k])
        return k

    def truncate(self, size=None):
        del self.data[size:]
        return size


def test_enospc_stops_writing_logs_once_counts_losses_and_leaves_whole_records(caplog):
    frames = _frames(10)
    rec = 8 + len(frames[0])
    f = _FullDisk(room=3 * rec + rec // 2)   # three records and half of the fourth fit
    w = TlogWriter(f)
    with caplog.at_level(logging.ERROR, logger="flightcore.mavlink.tlog"):
        for i, fr in enumerate(frames):
            w.write(fr, 100.0 + i)
        w.write_many(frames[:2], 200.0)
    assert w.failed and "No space left" in w.error
    assert (w.records, w.lost) == (3, 7 + 2)
    assert len([r for r in caplog.records if "write failed" in r.getMessage()]) == 1
    recs = list(iter_records(bytes(f.data)))
    assert [r.frame for r in recs] == frames[:3] and len(f.data) == 3 * rec   # half record cut away


def test_eio_on_first_write_loses_everything_without_raising():
    f = _FullDisk(room=0, err=errno.EIO)
    w = TlogWriter(f)
    w.write(_frames(1)[0], 1.0)
    w.close()
    assert (w.records, w.lost) == (0, 1) and w.failed
