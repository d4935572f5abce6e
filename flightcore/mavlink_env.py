"""pymavlink reads MAVLINK20 / MAVLINK_DIALECT from the environment when it is first imported.

Entry points (the ``skyservo`` console script, ``python -m companion``, the test conftest) call
:func:`configure` once, before anything imports pymavlink. Nowhere else sets these variables.
The wire carries only common-dialect messages; ardupilotmega is a superset of common, so the
same dialect also decodes PX4 and ArduPilot logs.
"""

from __future__ import annotations

import os
import sys

DIALECT = "ardupilotmega"


def configure() -> None:
    """Select MAVLink 2 and the ardupilotmega dialect; fail loudly if pymavlink came first."""
    if "pymavlink.mavutil" in sys.modules and os.environ.get("MAVLINK20") != "1":
        raise RuntimeError("pymavlink was imported before flightcore.mavlink_env.configure(): "
                           "MAVLink 2 would not be selected")
    os.environ["MAVLINK20"] = "1"
    os.environ["MAVLINK_DIALECT"] = DIALECT
