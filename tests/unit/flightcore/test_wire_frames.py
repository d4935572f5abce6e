"""Camera-frame payloads: the documented byte layout (docs/wire.md §10.1), pack_frame_into."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from flightcore import wire


def documented_payload(seq, stamp_us, w, h, code, ch, fx, fy, cx, cy, pixels: bytes) -> bytes:
    """The layout exactly as docs/wire.md §10.1 tabulates it, field by field at its offset."""
    hdr = bytearray(56)
    hdr[0:4] = b"SKYF"
    struct.pack_into("<H", hdr, 4, 1)
    struct.pack_into("<B", hdr, 6, code)
    struct.pack_into("<B", hdr, 7, ch)
    struct.pack_into("<I", hdr, 8, seq)
    struct.pack_into("<q", hdr, 12, stamp_us)
    struct.pack_into("<H", hdr, 20, w)
    struct.pack_into("<H", hdr, 22, h)
    struct.pack_into("<4d", hdr, 24, fx, fy, cx, cy)
    return bytes(hdr) + pixels


@pytest.mark.parametrize("enc, code, ch", [("mono8", 0, 1), ("bgr8", 1, 3)])
def test_pack_frame_matches_the_documented_layout(enc, code, ch, rng):
    shape = (48, 64) if ch == 1 else (48, 64, 3)
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    h = wire.FrameHeader(2**32 + 5, -7_000, 64, 48, enc, 528.7, 529.1, 31.5, 23.25)
    expected = documented_payload(5, -7_000, 64, 48, code, ch, 528.7, 529.1, 31.5, 23.25, img.tobytes())
    assert wire.FRAME_HEADER_SIZE == 56
    assert wire.frame_size(h) == len(expected) == 56 + 64 * 48 * ch
    assert wire.pack_frame_header(h) == expected[:56]
    assert wire.pack_frame(h, img) == expected
    # a non-contiguous view of the same pixels packs to the same bytes
    wide = np.zeros((48, 128) + shape[2:], np.uint8)
    wide[:, ::2] = img
    assert not wide[:, ::2].flags.c_contiguous
    assert wire.pack_frame(h, wide[:, ::2]) == expected


def test_pack_frame_into_a_larger_buffer_writes_the_same_bytes_and_leaves_the_rest(rng):
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    h = wire.FrameHeader(9, 180_000, 64, 48, "bgr8", 52.9, 52.9, 31.5, 23.5)
    n = wire.frame_size(h)
    buf = bytearray(b"\xa5" * (n + 10))
    assert wire.pack_frame_into(buf, h, img) == n
    assert bytes(buf[:n]) == wire.pack_frame(h, img)
    assert buf[n:] == b"\xa5" * 10
    h2, img2 = wire.unpack_frame(bytes(buf[:n]))
    assert h2 == h and np.array_equal(img2, img)
    # a memoryview slice and a numpy array are buffers too
    arr = np.zeros(n, np.uint8)
    wire.pack_frame_into(memoryview(arr), h, img)
    assert arr.tobytes() == wire.pack_frame(h, img)


def test_pack_frame_into_rejects_small_read_only_buffers_and_wrong_images(rng):
    img = rng.integers(0, 256, (4, 4), dtype=np.uint8)
    h = wire.FrameHeader(1, 0, 4, 4, "mono8", 1, 1, 1, 1)
    with pytest.raises(ValueError, match="71 bytes cannot hold a 72-byte frame"):
        wire.pack_frame_into(bytearray(71), h, img)
    with pytest.raises(ValueError, match=r"\(read-only\)"):
        wire.pack_frame_into(bytes(72), h, img)
    buf = bytearray(72)
    with pytest.raises(ValueError, match=r"image shape \(4, 4\) uint8 does not match header \(4, 5\)"):
        wire.pack_frame_into(buf, wire.FrameHeader(1, 0, 5, 4, "mono8", 1, 1, 1, 1), img)
    with pytest.raises(ValueError, match="float64"):
        wire.pack_frame_into(buf, h, img.astype(float))
    assert buf == bytearray(72)  # nothing written on a rejection


def test_unpack_frame_reads_any_buffer_without_copying(rng):
    img = rng.integers(0, 256, (4, 6), dtype=np.uint8)
    h = wire.FrameHeader(3, 60_000, 6, 4, "mono8", 1, 2, 3, 4)
    buf = bytearray(wire.pack_frame(h, img))
    h2, img2 = wire.unpack_frame(buf)
    assert h2 == h and np.array_equal(img2, img)
    buf[-1] ^= 0xFF  # the image is a view into the payload
    assert img2[-1, -1] == img[-1, -1] ^ 0xFF
