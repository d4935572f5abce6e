"""Fuzz the companion link: >= 100 000 random, mutated, truncated, unknown-id and NaN frames.

The plant must keep running, stay armed in its mode, answer commands and parameter requests,
and count what it dropped. Bytes go to the plant in bounded batches; after each batch the test
waits until the plant's parser has consumed every byte (so no datagram is lost in the kernel
and the counts are exact).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from harness import recv as harness_recv
from harness import PlantThread
from flightcore.config import load_scenario

pytestmark = pytest.mark.integration
M = mavutil.mavlink
N_FRAMES = 100_000
HOVER = 2.0 * 9.81 / 30.0
NAN = math.nan


def _encoder():
    return mavlink.MAVLink(None, 1, 191)


def _valid_pool(enc) -> list[bytes]:
    """Harmless valid frames to mutate and truncate (no state-changing commands)."""
    msgs = [
        enc.heartbeat_encode(18, 8, 0, 0, 4),
        enc.set_attitude_target_encode(1000, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, HOVER),
        enc.attitude_encode(10, 0.1, 0.2, 0.3, 0, 0, 0),
        enc.param_request_read_encode(1, 1, b"TORQUE_MAX", -1),
        enc.timesync_encode(0, 12345),
        enc.ping_encode(1, 2, 0, 0),
        enc.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0),
        enc.debug_float_array_encode(5, b"IBVS", 10, [0.5] * 58),
        enc.statustext_encode(6, b"hello"),
    ]
    return [bytes(m.pack(enc)) for m in msgs]


def _nan_frames(enc) -> list[bytes]:
    """Valid frames (good CRC) whose used fields are NaN/inf: each must be counted non-finite."""
    msgs = [
        enc.set_attitude_target_encode(1000, 1, 1, 7, [NAN, 0.0, 0.0, 0.0], 0, 0, 0, HOVER),
        enc.set_attitude_target_encode(1000, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, math.inf),
        enc.command_long_encode(1, 1, 400, 0, NAN, 0, 0, 0, 0, 0, 0),          # arm/disarm NaN
        enc.command_long_encode(1, 1, 176, 0, 29.0, NAN, 0, 0, 0, 0, 0),       # mode NaN
        enc.param_set_encode(1, 1, b"COM_OF_LOSS_T", NAN, 9),
    ]
    return [bytes(m.pack(enc)) for m in msgs]


def _unknown_frame(rng) -> bytes:
    """A MAVLink 2 frame with an unassigned message id (0xABCDE) and a random payload/CRC."""
    n = int(rng.integers(1, 40))
    msgid = 0xABCDE
    hdr = bytes([0xFD, n, 0, 0, int(rng.integers(256)), 1, 191, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])
    return hdr + rng.integers(0, 256, n + 2, dtype=np.uint8).tobytes()


def _fuzz_frames(rng, n: int) -> tuple[list[bytes], dict[str, int]]:
    enc = _encoder()
    pool = _valid_pool(enc)
    nan = _nan_frames(enc)
    kinds = rng.choice(5, size=n, p=[0.4, 0.25, 0.15, 0.1, 0.1])
    frames, counts = [], {"random": 0, "mutated": 0, "truncated": 0, "unknown": 0, "nan": 0}
    for k in kinds:
        if k == 0:
            frames.append(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes())
            counts["random"] += 1
        elif k == 1:
            f = bytearray(pool[int(rng.integers(len(pool)))])
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(1, len(f)))          # keep the magic byte: exercise CRC checks
                f[i] ^= 1 << int(rng.integers(8))
            frames.append(bytes(f))
            counts["mutated"] += 1
        elif k == 2:
            f = pool[int(rng.integers(len(pool)))]
            frames.append(f[: int(rng.integers(1, len(f)))])
            counts["truncated"] += 1
        elif k == 3:
            frames.append(_unknown_frame(rng))
            counts["unknown"] += 1
        else:
            frames.append(nan[int(rng.integers(len(nan)))])
            counts["nan"] += 1
    return frames, counts


def _recv(conn, mtype, cond=lambda m: True, n=20000):
    return harness_recv(conn, mtype, cond, n)


def _drain(conn, limit: int = 1_000_000) -> None:
    for _ in range(limit):
        if conn.recv_match(blocking=False) is None:
            return


def _wait_consumed(h, total: int) -> None:
    mav = h.loop.endpoint.links[0].parser
    for _ in range(3000):
        if mav.total_bytes_received >= total:
            return
        time.sleep(0.01)
    raise AssertionError(f"plant consumed {mav.total_bytes_received} of {total} bytes")


def cnt_ok(h, counts) -> bool:
    """After the garbage phase: drops counted for most garbage frames (a truncated or
    length-mutated frame swallows the next bytes, so counts are bounds, not equalities)."""
    cnt = h.loop.endpoint.counters
    garbage = counts["mutated"] + counts["truncated"] + counts["unknown"]
    assert cnt.rx_bad + cnt.rx_unknown >= garbage // 2
    assert 0 < cnt.rx_nonfinite <= counts["nan"]
    assert cnt.rx_handler_errors == 0
    return True


def test_fuzz_leaves_the_plant_running_armed_and_answering(rng):
    frames, counts = _fuzz_frames(rng, N_FRAMES)
    sc = load_scenario("paper", ["wind.enabled=false", "duration=600.0"])
    with PlantThread(sc, max_wall_s=300.0) as h:
        c = h.companion
        hb0 = _recv(c, "HEARTBEAT")
        sent_bytes = 0
        i = 0
        while i < len(frames):
            for _ in range(64):              # one batch: 64 datagrams of 24 frames
                if i >= len(frames):
                    break
                data = b"".join(frames[i:i + 24])
                c.write(data)
                sent_bytes += len(data)
                i += 24
            _wait_consumed(h, sent_bytes)
            c.recv_match(blocking=False)   # keep our own socket drained a little
            assert h.alive
        assert cnt_ok(h, counts)
        # flush: 300 zero bytes complete any partial frame, then exact counting on clean frames
        c.write(bytes(300))
        sent_bytes += 300
        _wait_consumed(h, sent_bytes)
        before = dict(vars(h.loop.endpoint.counters))
        enc = _encoder()
        nan = _nan_frames(enc)
        clean = [nan[j % len(nan)] for j in range(1000)] + [_unknown_frame(rng) for _ in range(1000)]
        for j in range(0, len(clean), 20):
            data = b"".join(clean[j:j + 20])
            c.write(data)
            sent_bytes += len(data)
            _wait_consumed(h, sent_bytes)
        after = vars(h.loop.endpoint.counters)
        assert after["rx_nonfinite"] - before["rx_nonfinite"] == 1000
        assert after["rx_unknown"] - before["rx_unknown"] == 1000
        assert after["setpoints_rejected"] - before["setpoints_rejected"] == 400  # 2 of 5 kinds
        # Our own socket queued telemetry while we only wrote: drain it, or the answers may be
        # dropped by a full receive buffer. Then ask as a GCS does over UDP (the parameter and
        # command protocols retry a lost request; 3 tries).
        _drain(c)
        pv = ack = None
        for _ in range(3):
            c.mav.param_request_read_send(1, 1, b"TORQUE_MAX", -1)
            pv = _recv(c, "PARAM_VALUE", lambda m: m.param_id == "TORQUE_MAX")
            if pv is not None:
                break
        assert pv is not None and pv.param_value == pytest.approx(0.025)
        for _ in range(3):
            c.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = _recv(c, "COMMAND_ACK", lambda m: m.command == 31999)
            if ack is not None:
                break
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
        hb = _recv(c, "HEARTBEAT")
        assert hb.base_mode & 128 and hb.custom_mode == hb0.custom_mode   # armed, same mode
        st = _recv(c, "SYS_STATUS")
        cnt = h.loop.endpoint.counters
        print(f"fuzz: {N_FRAMES} frames ({counts}), {sent_bytes} bytes; counters {vars(cnt)}; "
              f"SYS_STATUS errors_comm={st.errors_comm} drop_rate_comm={st.drop_rate_comm}")
        assert st.errors_comm == min(cnt.dropped, 65535) and st.errors_comm > 0
        assert st.drop_rate_comm > 0 and st.errors_count1 == min(cnt.rx_nonfinite, 65535)
        assert cnt.rx_handler_errors == 0
        assert h.alive
