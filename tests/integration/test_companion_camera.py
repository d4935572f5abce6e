"""Camera sources over real sockets: zenoh frames (round trip, malformed payloads, silence), a dead stream URL."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from companion.camera_sources import ZenohSource, open_camera, open_zenoh
from flightcore import wire
from flightcore.errors import CameraError

pytestmark = pytest.mark.integration


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_zenoh_source_round_trip_rejects_malformed_and_keeps_order():
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    pub_session = open_zenoh(listen=endpoint)
    src = None
    try:
        src = ZenohSource(wire.camera_key(), connect=endpoint)
        pub = pub_session.declare_publisher(wire.camera_key(), congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 5.0
        while not pub.matching_status.matching:   # wait for the subscriber before the first put
            assert time.monotonic() < deadline
            time.sleep(0.01)
        rng = np.random.default_rng(7)
        images = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(3)]
        for k, img in enumerate(images):
            hdr = wire.FrameHeader(k, 20_000 * k, 64, 48, "mono8", 528.7, 528.7, 32.0, 24.0)
            pub.put(wire.pack_frame(hdr, img))
            if k == 0:
                pub.put(b"SKYF garbage")            # malformed: counted, logged, skipped
        frames = [src.read(5.0) for _ in range(3)]
        assert [f.stamp_us for f in frames] == [0, 20_000, 40_000]
        for f, img in zip(frames, images):
            np.testing.assert_array_equal(f.image, img)
            assert f.intrinsics == (528.7, 528.7, 32.0, 24.0)
        assert src.rejected == 1
        with pytest.raises(CameraError, match=r"zenoh:skyservo/1/camera/down/image.*no frame within 0.2 s"):
            src.read(0.2)
    finally:
        if src is not None:
            src.close()
        pub_session.close()


def test_zenoh_camera_without_publisher_is_an_error_naming_key_and_endpoint():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"  # nobody listens here
    src = open_camera("zenoh:skyservo/9/camera/down/image", zenoh_connect=endpoint)
    try:
        with pytest.raises(CameraError) as info:
            src.read(0.3)
    finally:
        src.close()
    assert "skyservo/9/camera/down/image" in str(info.value) and endpoint in str(info.value)


def test_unreachable_stream_url_is_a_camera_error():
    url = f"rtsp://127.0.0.1:{free_tcp_port()}/cam"   # connection refused
    with pytest.raises(CameraError, match="rtsp://127.0.0.1:.*could not be opened"):
        open_camera(url, open_timeout_s=2.0)
