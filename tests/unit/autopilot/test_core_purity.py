"""autopilot.core (and the types it shares with the endpoint) import no I/O: no socket, select,
pymavlink or zenoh, directly or through another module (checked in a fresh interpreter)."""

from __future__ import annotations

import subprocess
import sys

FORBIDDEN = ("socket", "select", "pymavlink", "zenoh")


def test_core_imports_no_io_modules():
    code = ("import sys; import autopilot.core, autopilot.vehicle_interface, autopilot.ratelimit; "
            f"print(','.join(m for m in {FORBIDDEN!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"autopilot.core pulls in {out.stdout.strip()}"
