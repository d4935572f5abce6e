"""Import boundaries (docs/architecture.md §Module map): the functional core imports no I/O, and the
companion deploys alone.

1. Every pure module below, imported on its own in a fresh interpreter, loads none of
   ``socket``, ``select``, ``pymavlink.mavutil``, ``zenoh`` or ``cv2`` — directly or through any
   chain of imports. A meta-path hook in the child records which module's import statement asked
   for each forbidden module; the only importers tolerated are the third-party numeric libraries
   in ``NUMERIC_CARRIERS`` (scipy's own ``import socket`` must not make sim/wind.py impure).
2. Every module of the companion package loads nothing from ``sim``, ``autopilot``,
   ``skyservo.plant`` or ``pybullet`` (same fresh-interpreter check), and no companion source file
   names them in any import statement, lazy ones included.
3. No product module imports the test scaffolding (tests/support/harness.py).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PRODUCT = ("flightcore", "sim", "autopilot", "companion", "skyservo")
FORBIDDEN_IO = ("socket", "select", "pymavlink.mavutil", "zenoh", "cv2")
NOT_IN_COMPANION = ("sim", "autopilot", "skyservo.plant", "pybullet")
# Third-party packages whose own imports may pull a forbidden module in (never our code).
NUMERIC_CARRIERS = ("scipy", "numpy")

# Modules allowed to do I/O, each with the reason; every other module of the pure packages
# below is checked.
IO_MODULES = {
    "flightcore.mavlink.transport": "UDP sockets and select (the layer's transport)",
    "flightcore.frame_bus": "the zenoh camera-frame bus",
    "flightcore.mavlink.modes": "pure tables, but built on pymavlink.mavutil's mode tables "
                                "(mode_mapping_bynumber, interpret_px4_mode, PX4_CUSTOM_*), and "
                                "mavutil imports socket/select",
}

PURE = [
    # flightcore: everything but IO_MODULES
    *sorted(m for m in (
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        for p in (ROOT / "flightcore").rglob("*.py")) if m not in IO_MODULES),
    # companion
    "companion.attitude_buffer", "companion.calibration", "companion.engage", "companion.estimator",
    "companion.features", "companion.frame_clock", "companion.ibvs", "companion.setpoint",
    # sim
    "sim.rigid_body", "sim.wind", "sim.target", "sim.camera", "sim.link_impairment", "sim.impaired_link",
    # autopilot
    "autopilot.core", "autopilot.modes", "autopilot.attitude_control", "autopilot.command_filter",
    "autopilot.position_hold", "autopilot.thrust", "autopilot.lockstep", "autopilot.vehicle_interface",
    "autopilot.ratelimit", "autopilot.params",
]

COMPANION = sorted(".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
                   for p in (ROOT / "companion").glob("*.py"))

# Child program: records, for each import of a watched module, the module whose code asked for it.
_PROBE = r"""
import importlib.util, json, sys
watched, target = json.loads(sys.argv[1]), sys.argv[2]

def _hit(name):
    return any(name == w or name.startswith(w + ".") for w in watched)

class Probe:
    def find_spec(self, name, path=None, target_=None):
        if _hit(name) and name not in sys.modules:
            # The innermost frame outside the standard library: whose code the import chain started in.
            f, by = sys._getframe(1), "?"
            while f is not None:
                mod = f.f_globals.get("__name__", "")
                if mod and mod.split(".")[0] not in sys.stdlib_module_names and not mod.startswith("_frozen"):
                    by = mod
                    break
                f = f.f_back
            events.append([name, by])
        return None

events = []
sys.meta_path.insert(0, Probe())
importlib.import_module(target)
print(json.dumps({"events": events, "loaded": sorted(m for m in sys.modules if _hit(m))}))
"""


def _probe(module: str, watched: tuple[str, ...]) -> dict:
    r = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(watched), module],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, f"importing {module} failed:\n{r.stderr[-2000:]}"
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("module", PURE)
def test_pure_module_imports_no_io(module: str) -> None:
    got = _probe(module, FORBIDDEN_IO)
    bad = [(name, by) for name, by in got["events"] if by.split(".")[0] not in NUMERIC_CARRIERS]
    assert not bad, f"{module} pulls in I/O modules (module, imported by): {bad}"


@pytest.mark.parametrize("module", COMPANION)
def test_companion_module_loads_nothing_of_the_plant(module: str) -> None:
    got = _probe(module, NOT_IN_COMPANION)
    assert not got["loaded"], f"{module} loads {got['loaded']} (via {got['events']})"


def _imported_names(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out += [(node.lineno, node.module)] + [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


def _names(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_no_companion_source_names_the_plant_in_an_import() -> None:
    bad = [f"{p.relative_to(ROOT)}:{n}: {name}" for p in sorted((ROOT / "companion").rglob("*.py"))
           for n, name in _imported_names(p) if _names(name, NOT_IN_COMPANION)]
    assert not bad, "the companion deploys alone; these imports break it:\n" + "\n".join(bad)


def test_no_product_module_imports_the_test_harness() -> None:
    bad = [f"{p.relative_to(ROOT)}:{n}: {name}" for d in PRODUCT for p in sorted((ROOT / d).rglob("*.py"))
           for n, name in _imported_names(p) if _names(name, ("harness", "tests", "autopilot.harness"))]
    assert not bad, "product code imports test scaffolding:\n" + "\n".join(bad)


def test_the_probe_sees_transitive_and_carried_imports() -> None:
    """The checks above can fail: a chain through the standard library is charged to the package that
    started it (numpy/scipy for scipy.signal's socket, our layer for mavutil's)."""
    got = _probe("scipy.signal", ("socket",))
    assert got["loaded"] == ["socket"] and got["events"][0][1].split(".")[0] in NUMERIC_CARRIERS
    got = _probe("flightcore.mavlink.modes", FORBIDDEN_IO)
    assert {name for name, _ in got["events"]} >= {"socket", "pymavlink.mavutil"}
    assert ["pymavlink.mavutil", "flightcore.mavlink.modes"] in got["events"]


def test_pybullet_is_imported_only_by_physics_and_the_pybullet_renderer() -> None:
    importers = sorted(str(p.relative_to(ROOT)) for d in PRODUCT for p in sorted((ROOT / d).rglob("*.py"))
                       if any(_names(name, ("pybullet",)) for _, name in _imported_names(p)))
    assert importers == ["sim/camera.py", "sim/physics.py"], importers
