"""The functional core imports without PyBullet, OpenCV, zenoh or sockets to a MAVLink peer.

Each pure module is imported in a fresh interpreter where ``pybullet``, ``cv2`` and ``zenoh``
are blocked (``sys.modules[name] = None`` makes any import of them fail), so a stray import in
the core fails here the day it lands.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

CORE_MODULES = [
    "flightcore.config", "flightcore.frames", "flightcore.sliding_mode", "flightcore.state",
    "flightcore.wire", "flightcore.errors",
    "sim.wind", "sim.rigid_body", "sim.link_impairment", "sim.impaired_link",
    "autopilot.attitude_control", "autopilot.command_filter", "autopilot.modes",
    "autopilot.position_hold", "autopilot.thrust", "autopilot.lockstep", "autopilot.params",
    "companion.features", "companion.ibvs", "companion.estimator", "companion.setpoint",
    "companion.engage", "companion.attitude_buffer",
]

BLOCKED = ("pybullet", "cv2", "zenoh")


@pytest.mark.parametrize("module", CORE_MODULES)
def test_core_module_imports_without_io_libraries(module):
    code = (f"import sys\nfor n in {BLOCKED!r}: sys.modules[n] = None\n"
            f"import {module}\n"
            f"bad = [n for n in {BLOCKED!r} if sys.modules.get(n) is not None]\n"
            "assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"{module} pulls in an I/O library:\n{r.stderr[-2000:]}"


def test_pybullet_is_imported_only_by_physics_and_the_pybullet_renderer():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    importers = sorted(str(p.relative_to(root)) for pkg in ("flightcore", "sim", "autopilot", "companion", "skyservo")
                       for p in (root / pkg).rglob("*.py") if "import pybullet" in p.read_text())
    assert importers == ["sim/camera.py", "sim/physics.py"], importers
