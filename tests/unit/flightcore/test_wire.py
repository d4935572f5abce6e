"""Wire layouts and payload round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore import wire


def test_layouts_fit_debug_float_array_and_have_unique_names():
    for layout in wire.LAYOUTS.values():
        assert len(layout.fields) <= wire.DEBUG_ARRAY_LEN and len(layout.name) <= 10
        assert len(set(layout.names)) == len(layout.names)


def test_pack_unpack_by_name():
    data = wire.TRUTH.pack({"t": 1.5, "thrust": 19.62})
    assert len(data) == 58 and data[0] == 1.5 and data[wire.TRUTH.index("thrust")] == 19.62
    assert math.isnan(data[1])
    assert wire.TRUTH.unpack(data)["thrust"] == 19.62
    with pytest.raises(KeyError, match="unknown fields"):
        wire.IBVS.pack({"bogus": 1.0})


@pytest.mark.parametrize("enc, shape", [("mono8", (48, 64)), ("bgr8", (48, 64, 3))])
def test_frame_round_trip(enc, shape, rng):
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    h = wire.FrameHeader(7, 20_000, 64, 48, enc, 52.9, 52.9, 31.5, 23.5)
    h2, img2 = wire.unpack_frame(wire.pack_frame(h, img))
    assert h2 == h and np.array_equal(img, img2)


def test_malformed_frames_are_value_errors(rng):
    img = rng.integers(0, 256, (4, 4), dtype=np.uint8)
    good = wire.pack_frame(wire.FrameHeader(1, 0, 4, 4, "mono8", 1, 1, 1, 1), img)
    for bad in (good[:10], b"XXXX" + good[4:], good[:-1]):
        with pytest.raises(ValueError):
            wire.unpack_frame(bad)
    with pytest.raises(ValueError):
        wire.pack_frame(wire.FrameHeader(1, 0, 5, 4, "mono8", 1, 1, 1, 1), img)


def test_target_round_trip():
    vals = tuple(float(i) + 0.5 for i in range(11))
    assert wire.unpack_target(wire.pack_target(123, vals)) == (123, vals)
    with pytest.raises(ValueError):
        wire.unpack_target(b"\x00" * 5)
