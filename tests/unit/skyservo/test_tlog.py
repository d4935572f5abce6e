"""The tlog reader: exact round trip, damage offsets and recovery, foreign frames, progress."""

from __future__ import annotations

import io
import random
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from skyservo.tlog import TlogReader, encode_record, read_tlog, stderr_progress


@pytest.fixture
def small(lb, tlog_builder, tmp_path):
    """A 200-tick scripted flight (≈1100 records) and its bytes/offsets."""
    lb.build_scripted(tlog_builder, n=200)
    path = tlog_builder.write(tmp_path / "small.tlog")
    return path, path.read_bytes(), tlog_builder.offsets(), tlog_builder.records


def _sig(rec):
    m = rec.msg
    return (m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.get_seq())


def test_round_trip_offsets_times_types(small):
    path, data, offs, written = small
    tl = read_tlog(path)
    assert len(tl) == len(written) == tl.stats.records
    assert [r.offset for r in tl] == offs
    assert [r.msg.get_type() for r in tl] == [name for _, _, name in written]
    assert [r.wall_time_s for r in tl] == pytest.approx([t for t, _, _ in written], abs=1e-6)
    assert not tl.stats.damage and tl.stats.size_bytes == len(data)


def test_truncated_inside_a_frame(small, tmp_path):
    path, data, offs, written = small
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: offs[500] + 20])            # 8 timestamp bytes + 12 of the frame
    tl = read_tlog(cut)
    assert len(tl) == 500
    [d] = tl.stats.damage
    assert (d.kind, d.offset, d.skipped_bytes, d.resync_offset) == ("truncated", offs[500], 20, None)
    assert "frame" in d.detail


def test_truncated_inside_a_timestamp(small, tmp_path):
    path, data, offs, _ = small
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: offs[700] + 3])
    tl = read_tlog(cut)
    assert len(tl) == 700
    [d] = tl.stats.damage
    assert (d.kind, d.offset, d.skipped_bytes) == ("truncated", offs[700], 3)


@pytest.mark.parametrize("where, what", [(8 + 12, "payload"), (8, "start byte"), (1, "timestamp")])
def test_bit_flip_is_located_and_the_rest_recovered(small, tmp_path, where, what):
    path, data, offs, written = small
    good = read_tlog(path).records
    bad = bytearray(data)
    bad[offs[300] + where] ^= 0x40
    p = tmp_path / "flip.tlog"
    p.write_bytes(bytes(bad))
    tl = read_tlog(p)
    [d] = tl.stats.damage
    assert d.kind == "corrupt" and d.offset == offs[300], what
    assert d.resync_offset == offs[301] and d.skipped_bytes == offs[301] - offs[300]
    assert d.recovered_messages == len(written) - 301
    assert [_sig(r) for r in tl] == [_sig(r) for r in good[:300] + good[301:]]


def test_garbage_between_records_is_skipped_exactly(small, tmp_path):
    path, data, offs, written = small
    junk = bytes([0xFD, 0x05, 0x00, 0x00, 0x11, 0x01, 0x01]) * 30 + b"\xfe\x09garbage"
    p = tmp_path / "junk.tlog"
    p.write_bytes(data[: offs[400]] + junk + data[offs[400]:])
    tl = read_tlog(p)
    assert len(tl) == len(written)
    [d] = tl.stats.damage
    assert (d.offset, d.resync_offset, d.skipped_bytes) == (offs[400], offs[400] + len(junk), len(junk))
    assert d.recovered_messages == len(written) - 400


def test_corrupt_first_timestamp_does_not_poison_the_rest(small, tmp_path):
    path, data, offs, written = small
    bad = bytearray(data)
    bad[1] ^= 0x40                                      # first record's timestamp jumps by years
    p = tmp_path / "first.tlog"
    p.write_bytes(bytes(bad))
    tl = read_tlog(p)
    [d] = tl.stats.damage
    assert (d.offset, d.resync_offset) == (0, offs[1])
    assert len(tl) == len(written) - 1


def test_two_damaged_regions_each_count_their_recovery(small, tmp_path):
    path, data, offs, written = small
    bad = bytearray(data)
    bad[offs[100] + 20] ^= 1
    bad[offs[900] + 20] ^= 1
    p = tmp_path / "two.tlog"
    p.write_bytes(bytes(bad))
    tl = read_tlog(p)
    assert [d.offset for d in tl.stats.damage] == [offs[100], offs[900]]
    assert [d.recovered_messages for d in tl.stats.damage] == [900 - 101, len(written) - 901]


@pytest.mark.parametrize("content", [b"", b"abc", bytes(random.Random(3).randbytes(50_000))])
def test_not_a_log_never_crashes(tmp_path, content):
    p = tmp_path / "x.tlog"
    p.write_bytes(content)
    tl = read_tlog(p)
    assert len(tl) == 0
    assert sum(d.skipped_bytes for d in tl.stats.damage) == len(content)


def test_foreign_frames_v1_unknown_id_counted(lb, foreign_flight):
    conftest = lb
    tl = read_tlog(foreign_flight.path)
    assert not tl.stats.damage
    assert tl.stats.unknown_ids == {conftest.UNKNOWN_MSGID: 1}
    assert tl.stats.v1_frames == 6                      # heartbeats at s = 0, 4, 8, 12, 16, 20
    assert all(r.version == 1 for r in tl if r.msg.get_type() == "HEARTBEAT" and r.msg.get_srcSystem() == 1
               and round(r.wall_time_s - conftest.W0) % 4 == 0)
    assert len(tl) == len(foreign_flight.builder.records) - 1


def test_signed_frames_are_decoded_and_counted(tmp_path):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 1234
    frames = []
    for i in range(3):
        msg = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        frames.append(msg.pack(mav))
        mav.seq += 1
    unsigned = mavlink.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(mavlink.MAVLink(None))
    p = tmp_path / "signed.tlog"
    p.write_bytes(b"".join(encode_record(1e9 + i, f) for i, f in enumerate(frames + [unsigned])))
    tl = read_tlog(p)
    assert [r.signed for r in tl] == [True, True, True, False]
    assert tl.stats.signed_frames == 3 and not tl.stats.damage
    assert frames[0][2] & 0x01 and len(frames[0]) == 10 + frames[0][1] + 2 + 13


def test_progress_callback_reaches_the_end(small):
    path, data, _, _ = small
    seen = []
    list(TlogReader(path, progress=lambda d, t: seen.append((d, t)), progress_every=10_000))
    assert len(seen) >= len(data) // 10_000
    assert seen[-1] == (len(data), len(data))
    assert all(b[0] >= a[0] for a, b in zip(seen, seen[1:]))


def test_stderr_progress_enabled_and_disabled():
    assert stderr_progress("x", io.StringIO(), enabled=False) is None
    buf = io.StringIO()
    show = stderr_progress("reading", buf, enabled=True)
    show(50, 200)
    show(200, 200)
    assert " 25.0%" in buf.getvalue() and "100.0%" in buf.getvalue() and buf.getvalue().endswith("\n")


def test_encode_record_layout():
    rec = encode_record(1.5, b"\xfd\x00")
    assert rec[:8] == (1_500_000).to_bytes(8, "big") and rec[8:] == b"\xfd\x00"


def test_missing_file_is_an_oserror(tmp_path):
    with pytest.raises(OSError):
        read_tlog(Path(tmp_path / "nope.tlog"))


def test_any_single_byte_error_in_a_frame_costs_exactly_that_record(small, tmp_path):
    """CRC-16/X.25 catches every single-byte error, so the damage is located at the hit record
    and every other record is recovered (seeded random positions and values)."""
    path, data, offs, written = small
    rnd = random.Random(20261213)
    p = tmp_path / "fuzz.tlog"
    for _ in range(40):
        i = rnd.randrange(len(offs))
        end = offs[i + 1] if i + 1 < len(offs) else len(data)
        pos = rnd.randrange(offs[i] + 8, end)          # inside the frame, not the timestamp
        bad = bytearray(data)
        bad[pos] ^= rnd.randrange(1, 256)
        p.write_bytes(bytes(bad))
        tl = read_tlog(p)
        assert [d.offset for d in tl.stats.damage] == [offs[i]], (i, pos)
        assert len(tl) == len(written) - 1, (i, pos)
