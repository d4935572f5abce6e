"""flightcore.mavlink.signing: the key file rules, the timestamp epoch, signature checks."""

from __future__ import annotations

import pytest

from flightcore import mavlink_env

mavlink_env.configure()

from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from flightcore.errors import ConfigError  # noqa: E402
from flightcore.mavlink.framing import iter_frames  # noqa: E402
from flightcore.mavlink.signing import (frame_signing_timestamp, load_signing_key, signature_ok,  # noqa: E402
                                        signing_timestamp)

KEY = bytes(range(1, 33))


@pytest.mark.parametrize("content", [KEY, KEY.hex().encode(), KEY.hex().upper().encode() + b"\n",
                                     b"  " + " ".join(f"{b:02x}" for b in KEY).encode() + b"\r\n",
                                     b"\n".join(KEY.hex()[i:i + 16].encode() for i in range(0, 64, 16))])
def test_raw_and_hex_keys_with_any_whitespace(tmp_path, content):
    p = tmp_path / "key"
    p.write_bytes(content)
    assert load_signing_key(p) == KEY


def test_bad_files_name_the_file_and_what_was_found(tmp_path):
    p = tmp_path / "key"
    p.write_bytes(b"abc\n")
    with pytest.raises(ConfigError, match=r"--signing-key '.*key': expected 32 raw bytes or 64 hex characters, found 4 bytes"):
        load_signing_key(p)
    p.write_bytes(b"z" * 64)
    with pytest.raises(ConfigError, match=r"not hexadecimal \(found 'z'\)"):
        load_signing_key(p)
    with pytest.raises(ConfigError, match="cannot read it"):
        load_signing_key(tmp_path / "missing", "--key")


def test_signing_timestamp_epoch_is_2015():
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.5) == 150000   # 10 µs units


class _Sink:
    buf = b""

    def write(self, b):
        self.buf = bytes(b)


def test_signature_check_agrees_with_pymavlink_signer():
    sink = _Sink()
    mav = M.MAVLink(sink, 1, 1)
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 5000
    mav.send(M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    (fr,) = iter_frames(sink.buf)
    assert signature_ok(fr, KEY) and not signature_ok(fr, bytes(32))
    assert frame_signing_timestamp(fr) == 5000
    bad = bytearray(sink.buf)
    bad[-1] ^= 1
    assert not signature_ok(next(iter_frames(bytes(bad))), KEY)
