"""Pure parts of the MAVLink client: personalities, mode encodings, URLs, GUID_OPTIONS, signing keys."""

from __future__ import annotations

import pytest

from companion.offboard import (check_guided_options, classify_mode, load_signing_key, mode_command,
                                parse_mavlink_url, personality_of)
from companion.engage import Request, VehicleMode
from flightcore.errors import ConfigError


def test_personality_from_heartbeat_autopilot_field():
    assert (personality_of(12), personality_of(3), personality_of(8), personality_of(0)) == ("px4", "ardupilot", None, None)


@pytest.mark.parametrize("personality, custom_mode, kind, name", [
    ("px4", 393216, "offboard", "OFFBOARD"),            # 6 << 16
    ("px4", 50593792, "hold", "AUTO.LOITER"),           # 4 << 16 | 3 << 24 (docs/wire.md §5.1)
    ("px4", 3 << 16, "other", "POSCTL"),
    ("px4", 4 << 16 | 5 << 24, "other", "AUTO.RTL"),
    ("ardupilot", 20, "offboard", "GUIDED_NOGPS"),
    ("ardupilot", 5, "hold", "LOITER"),
    ("ardupilot", 17, "hold", "BRAKE"),
    ("ardupilot", 0, "other", "STABILIZE"),
    ("ardupilot", 9, "other", "LAND"),
])
def test_classify_mode(personality, custom_mode, kind, name):
    assert classify_mode(personality, custom_mode) == (VehicleMode(kind), name)


def test_mode_commands_round_trip_through_the_heartbeat_encoding():
    # what we request is what the heartbeat then reports
    for pers, which in (("px4", Request.OFFBOARD), ("px4", Request.HOLD), ("ardupilot", Request.OFFBOARD),
                        ("ardupilot", Request.HOLD)):
        p1, p2, p3 = mode_command(pers, which, armed=True)
        assert p1 == 129.0                                   # CUSTOM_MODE_ENABLED | SAFETY_ARMED
        custom = int(p2) << 16 | int(p3) << 24 if pers == "px4" else int(p2)
        assert classify_mode(pers, custom)[0].value == which.value
    assert mode_command("px4", Request.OFFBOARD, armed=False) == (1.0, 6.0, 0.0)
    assert mode_command("ardupilot", Request.OFFBOARD, armed=False) == (1.0, 20.0, 0.0)
    with pytest.raises(ValueError):
        mode_command("px4", Request.ARM, armed=True)


def test_parse_mavlink_url():
    u = parse_mavlink_url("udpin:0.0.0.0:14540")
    assert (u.kind.value, u.host, u.port) == ("udpin", "0.0.0.0", 14540)
    u = parse_mavlink_url("serial:/dev/ttyACM0:921600")
    assert (u.kind.value, u.device, u.baud) == ("serial", "/dev/ttyACM0", 921600)
    u = parse_mavlink_url("serial:/dev/serial/by-id/usb-PX4:57600")
    assert (u.device, u.baud) == ("/dev/serial/by-id/usb-PX4", 57600)
    assert parse_mavlink_url("tcp:127.0.0.1:5760").port == 5760
    for bad in ("serial:/dev/ttyACM0", "serial::57600", "serial:/dev/ttyS0:fast", "14540", "",
                "udpin:127.0.0.1:99999", "udpin:127.0.0.1:0", "udpout:127.0.0.1", "tcpin:0.0.0.0:5760",
                "udpin:192.0.2.1:14540"):   # a udpin address that is not this machine's
        with pytest.raises(ConfigError) as info:
            parse_mavlink_url(bad)
        assert repr(bad) in str(info.value)


def test_guid_options_bit3():
    assert check_guided_options(8.0) is None and check_guided_options(9.0) is None
    assert "bit 3" in check_guided_options(0.0) and "climb rate" in check_guided_options(7.0)
    assert "could not read" in check_guided_options(None)
    assert "not an integer" in check_guided_options(8.5)


def test_signing_key_files(tmp_path):
    key = bytes(range(200, 232))
    (tmp_path / "hex").write_text(key.hex().upper() + "\n")
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "short").write_text("abcd")
    (tmp_path / "nothex").write_text("z" * 64)
    assert load_signing_key(tmp_path / "hex") == key == load_signing_key(tmp_path / "raw")
    for name in ("short", "nothex", "missing"):
        with pytest.raises(ConfigError, match=name):
            load_signing_key(tmp_path / name)
