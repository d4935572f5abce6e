"""Camera frames in zenoh shared memory: plant FramePublisher -> companion ZenohSource over a real
loopback session. Bit-exact round trips (SHM, SHM disabled at the subscriber, bytes fallback),
the fallback counters, and malformed SHM payloads counted and logged."""

from __future__ import annotations

import logging
import socket
import time

import numpy as np
import pytest

from flightcore.frame_bus import FramePublisher
from companion.camera_sources import ZenohSource
from flightcore import wire

pytestmark = pytest.mark.integration


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def subscriber_session(endpoint: str, shm: bool):
    import zenoh

    cfg = wire.zenoh_peer_config(connect=endpoint)
    if not shm:
        cfg.insert_json5("transport/shared_memory/enabled", "false")
    return zenoh.open(cfg)


def wait_matching(pub: FramePublisher) -> None:
    deadline = time.monotonic() + 5.0
    while not pub.matching:
        assert time.monotonic() < deadline, "no subscriber matched within 5 s"
        time.sleep(0.01)


def frames(rng, sizes):
    """(header, image) per (w, h, encoding): distinct seq, stamp and intrinsics per frame."""
    out = []
    for k, (w, h, enc) in enumerate(sizes):
        shape = (h, w) if enc == "mono8" else (h, w, 3)
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        out.append((wire.FrameHeader(k, 20_000 * k + 3, w, h, enc, 500.0 + k, 501.5 + k, w / 2, h / 2 - 0.5), img))
    return out


def publish_and_read(pub: FramePublisher, src: ZenohSource, sent) -> list:
    """Publish every (header, image) once the subscriber matches; the frames it reads back."""
    wait_matching(pub)
    for hdr, img in sent:
        pub.publish_frame(hdr, img)
    return [src.read(5.0) for _ in sent]


def assert_same(frame, hdr, img):
    assert (frame.seq, frame.stamp_us) == (hdr.seq, hdr.stamp_us)
    assert frame.intrinsics == (hdr.fx, hdr.fy, hdr.cx, hdr.cy)
    assert frame.image.shape == img.shape and frame.image.dtype == np.uint8
    assert frame.image.tobytes() == img.tobytes()


# the frame sizes change mid-stream (the provider is re-created for the larger bgr8 frame)
SIZES = [(640, 480, "mono8"), (64, 48, "mono8"), (640, 480, "bgr8"), (640, 480, "mono8")]


@pytest.mark.parametrize("sub_shm", [True, False], ids=["sub-shm", "sub-shm-disabled"])
def test_shm_frames_arrive_bit_exact_with_and_without_shm_at_the_subscriber(sub_shm, rng):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    sent = frames(rng, SIZES)
    with FramePublisher(endpoint) as pub:
        session = subscriber_session(endpoint, sub_shm)
        src = ZenohSource(wire.camera_key(), connect=endpoint, session=session)
        try:
            got = publish_and_read(pub, src, sent)
        finally:
            src.close()
            session.close()
        assert (pub.frames, pub.shm_frames, pub.shm_fallbacks) == (4, 4, 0)
    for frame, (hdr, img) in zip(got, sent):
        assert_same(frame, hdr, img)
    # with SHM disabled the subscriber got plain network bytes: zenoh fell back by itself
    assert src.shm_frames == (4 if sub_shm else 0)
    assert src.rejected == 0 and src.dropped == 0


def test_bytes_path_when_shm_is_off_or_no_buffer_is_free(rng, caplog):
    """shm=False: bytes only, no fallback counted. A full provider (the subscriber still holds the
    previous frames' buffers): bytes for that frame, counted, logged once; later frames go back
    to SHM once buffers are released. Every frame arrives intact either way."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    sent = frames(rng, [(320, 240, "mono8")] * 5)
    with FramePublisher(endpoint, shm=False) as pub:
        src = ZenohSource(wire.camera_key(), connect=endpoint)
        try:
            wait_matching(pub)
            for hdr, img in sent[:2]:
                pub.publish_frame(hdr, img)
            got = [src.read(5.0) for _ in range(2)]
        finally:
            src.close()
        assert (pub.frames, pub.shm_frames, pub.shm_fallbacks) == (2, 0, 0)
    for frame, (hdr, img) in zip(got, sent):
        assert_same(frame, hdr, img)

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    held: list = []   # a subscriber that keeps every sample's payload (and so its SHM buffer)
    with FramePublisher(endpoint, shm_capacity_frames=2) as pub:
        session = subscriber_session(endpoint, True)
        sub = session.declare_subscriber(wire.camera_key(), lambda s: held.append(s.payload))
        try:
            wait_matching(pub)
            caplog.set_level(logging.WARNING, logger="flightcore.frame_bus")
            for k, (hdr, img) in enumerate(sent[:4]):
                pub.publish_frame(hdr, img)
                deadline = time.monotonic() + 5.0
                while len(held) < k + 1:
                    assert time.monotonic() < deadline
                    time.sleep(0.005)
            # two buffers held, the third and fourth frames found none free
            assert (pub.shm_frames, pub.shm_fallbacks) == (2, 2)
            assert [p.as_shm() is not None for p in held[:2]] == [True, True]
            warnings = [r for r in caplog.records if "not shared memory" in r.getMessage()]
            assert len(warnings) == 1 and "allocation of 76856 bytes failed" in warnings[0].getMessage()
            # the held buffers were not overwritten by later frames
            for payload, (hdr, img) in zip(held, sent):
                h2, img2 = wire.unpack_frame(payload.to_bytes())
                assert h2 == hdr and img2.tobytes() == img.tobytes()
            held.clear()          # released: the provider reclaims them (garbage collection)
            pub.publish_frame(*sent[4])
            deadline = time.monotonic() + 5.0
            while not held:
                assert time.monotonic() < deadline
                time.sleep(0.005)
            assert (pub.shm_frames, pub.shm_fallbacks) == (3, 2) and held[0].as_shm() is not None
            h2, img2 = wire.unpack_frame(held[0].to_bytes())
            assert h2 == sent[4][0] and img2.tobytes() == sent[4][1].tobytes()
        finally:
            sub.undeclare()
            session.close()


def test_no_shm_provider_means_bytes_for_every_frame(rng, caplog, monkeypatch):
    import zenoh
    from zenoh import shm

    class NoProvider:
        @classmethod
        def default_backend(cls, layout):
            raise zenoh.ZError("cannot create /dev/shm segment")

    monkeypatch.setattr(shm, "ShmProvider", NoProvider)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    sent = frames(rng, [(64, 48, "mono8"), (64, 48, "bgr8"), (64, 48, "mono8")])
    caplog.set_level(logging.WARNING, logger="flightcore.frame_bus")
    with FramePublisher(endpoint) as pub:
        src = ZenohSource(wire.camera_key(), connect=endpoint)
        try:
            got = publish_and_read(pub, src, sent)
        finally:
            src.close()
        assert (pub.frames, pub.shm_frames, pub.shm_fallbacks) == (3, 0, 3)
    for frame, (hdr, img) in zip(got, sent):
        assert_same(frame, hdr, img)
    msgs = [r.getMessage() for r in caplog.records if "not shared memory" in r.getMessage()]
    assert len(msgs) == 1 and "cannot create /dev/shm segment" in msgs[0]


def test_malformed_shm_payloads_are_counted_logged_and_skipped(rng, caplog):
    import zenoh
    from zenoh import shm

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    (hdr, img), = frames(rng, [(64, 48, "mono8")])
    good = wire.pack_frame(hdr, img)
    provider = shm.ShmProvider.default_backend(1 << 16)

    def in_shm(data: bytes):
        buf = provider.alloc(len(data))
        buf[:] = data
        return buf

    pub_session = zenoh.open(wire.zenoh_peer_config(listen=endpoint))
    src = ZenohSource(wire.camera_key(), connect=endpoint)
    try:
        pub = pub_session.declare_publisher(wire.camera_key(), congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 5.0
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        caplog.set_level(logging.WARNING, logger="companion.camera_sources")
        pub.put(in_shm(good[:-1]))                 # one pixel byte short
        pub.put(in_shm(b"SKYG" + good[4:]))        # wrong magic
        pub.put(in_shm(good[:30]))                 # shorter than the header
        pub.put(in_shm(good))
        frame = src.read(5.0)
        assert_same(frame, hdr, img)
        assert src.rejected == 3 and src.shm_frames == 4
        msgs = [r.getMessage() for r in caplog.records if "rejected frame" in r.getMessage()]
        assert len(msgs) == 3
        assert "3071 pixel bytes, header says 3072" in msgs[0]
        assert "magic b'SKYG'" in msgs[1]
        assert "30 bytes is shorter than the header" in msgs[2]
    finally:
        src.close()
        pub_session.close()
