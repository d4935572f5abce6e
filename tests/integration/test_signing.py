"""MAVLink 2 signing: signed companion messages accepted, unsigned / wrongly signed dropped and
counted, one STATUSTEXT; the plant signs what it sends."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from harness import recv as harness_recv
from harness import PlantThread, send_setpoint
from flightcore.mavlink.signing import load_signing_key
from flightcore.config import load_scenario
from flightcore.frames import quat_from_euler

pytestmark = pytest.mark.integration
M = mavutil.mavlink
HOVER = 2.0 * 9.81 / 30.0
KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))


def test_key_file_formats(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(str(raw)) == KEY
    assert load_signing_key(str(hexf)) == KEY
    bad = tmp_path / "bad.key"
    bad.write_bytes(b"short")
    with pytest.raises(ValueError, match="bad.key.*32 raw bytes or 64 hex"):
        load_signing_key(str(bad))


def _recv(conn, mtype, cond=lambda m: True, n=5000):
    return harness_recv(conn, mtype, cond, n)


def test_signed_accepted_unsigned_and_wrong_key_dropped():
    sc = load_scenario("paper", ["wind.enabled=false"])
    with PlantThread(sc, signing_key=KEY) as h:
        c = h.companion
        c.setup_signing(KEY, sign_outgoing=True)
        hb = _recv(c, "HEARTBEAT")      # verified against KEY by pymavlink, else it is dropped
        assert hb is not None and c.mav.signing.goodsig_count >= 1
        assert hb.get_header().incompat_flags & 1   # MAVLINK_IFLAG_SIGNED
        q = quat_from_euler(0.0, 0.0, 0.0)
        t = _recv(c, "ATTITUDE").time_boot_ms
        for _ in range(10):
            send_setpoint(c, t, q, HOVER)              # signed
        c.mav.signing.sign_outgoing = False
        for _ in range(20):
            send_setpoint(c, t, q, HOVER)              # unsigned
        c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)   # unsigned command: no ACK
        c.mav.signing.sign_outgoing = True
        c.mav.signing.secret_key = OTHER
        for _ in range(20):
            send_setpoint(c, t, q, HOVER)              # signed with the wrong key
        c.mav.signing.secret_key = KEY
        texts = []
        acks = []
        for _ in range(300):
            m = c.recv_match(blocking=True, timeout=5)
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            if m.get_type() == "COMMAND_ACK":
                acks.append(m)
            cnt = h.loop.endpoint.counters
            if cnt.rx_signing >= 41 and m.get_type() == "ATTITUDE":
                break
        assert (cnt.setpoints_accepted, cnt.rx_signing) == (10, 41)
        assert acks == []
        assert sum("signing" in t for t in texts) == 1   # said once
        # a signed command still works afterwards
        c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = _recv(c, "COMMAND_ACK", lambda m: m.command == 400)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        st = _recv(c, "SYS_STATUS")
        assert st.errors_count3 == 41 and st.errors_comm >= 41
