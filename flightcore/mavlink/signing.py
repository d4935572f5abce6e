"""MAVLink 2 signing: the key file, the signing timestamp, a signature check.

Key file (docs/wire.md §9): 32 raw bytes, or 64 hexadecimal characters with any whitespace
anywhere (line breaks, spaces between byte pairs). Anything else is a :class:`ConfigError`
naming the file and what was found.

Signature (MAVLink 2 signing): 13 bytes after the CRC — link_id (1), timestamp (6, LE, 10 µs
units since 2015-01-01 00:00 UTC), then the first 6 bytes of SHA-256(key + every frame byte
before those 6).
"""

from __future__ import annotations

import hashlib
import hmac
from pathlib import Path

from flightcore.errors import ConfigError
from flightcore.mavlink.framing import SIGNATURE_LEN, Frame

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400.0   # 2015-01-01 00:00:00 UTC


def signing_timestamp(wall_time_s: float) -> int:
    """MAVLink signing timestamp of a Unix wall time [s]: 10 µs units since 2015-01-01 UTC."""
    return int((wall_time_s - SIGNING_EPOCH_UNIX_S) * 1e5)


def parse_signing_key(data: bytes, source: str) -> bytes:
    """The 32-byte key held by ``data`` (raw or hex with whitespace); ConfigError naming ``source``."""
    if len(data) == KEY_LEN:
        return bytes(data)
    text = "".join(data.decode("ascii", errors="replace").split())
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text)
        except ValueError:
            bad = next((c for c in text if c not in "0123456789abcdefABCDEF"), "?")
            raise ConfigError(f"{source}: 64 characters but not hexadecimal (found {bad!r})") from None
    raise ConfigError(f"{source}: expected 32 raw bytes or 64 hex characters, found {len(data)} bytes"
                      f" ({len(text)} non-whitespace characters)")


def load_signing_key(path: str | Path, option: str = "--signing-key") -> bytes:
    """Read a signing key file (see module doc). ConfigError names the option, the file and what
    was found (unreadable, wrong length, not hex)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{option} {str(p)!r}: cannot read it: {exc.strerror or exc}") from None
    return parse_signing_key(data, f"{option} {str(p)!r}")


def signature_ok(frame: Frame, key: bytes) -> bool:
    """True when a signed MAVLink 2 frame carries a valid signature for ``key`` (the replay
    window — timestamps — is not checked here; see :class:`SignatureCheck`)."""
    if not frame.signed or len(frame.data) < SIGNATURE_LEN:
        return False
    h = hashlib.sha256()
    h.update(key)
    h.update(frame.data[:-6])
    return hmac.compare_digest(h.digest()[:6], frame.data[-6:])


def frame_signing_timestamp(frame: Frame) -> int:
    """The 48-bit signing timestamp of a signed frame."""
    return int.from_bytes(frame.data[-12:-6], "little")
