"""Link-impairment study (docs/reliability.md): ``skyservo run`` flights with the ``[link]``
impairments and ``camera.frame_drop``, the figures read back from each run's flight.tlog.

Run from the repository root, one flight after another (lockstep is deterministic, so the
figures do not depend on the machine's load):

    .venv/bin/python benchmarks/link_impairment.py --root runs/impair [--cases clean,impaired,outage]
        [--sweep 0.1,0.2,0.3,0.4,0.5,0.6] [--duration 80] [--scenario paper-fov80]
    .venv/bin/python benchmarks/link_impairment.py --root runs/impair --report-only

Cases: ``clean`` (no impairment), ``impaired`` (10 % loss, 10 ms delay, 20 ms jitter, 5 % frame
drop), ``outage`` (a 2 s total outage from t = 30 s, in the wind), ``loss<L>`` (loss L alone, per
``--sweep``; with ``--sweep-start S`` from S s on, ``loss<L>_from<S>s``). A run whose metrics.json exists is not flown again. Per run: failsafes (vehicle
STATUSTEXT ``Failsafe``/``Guided timeout`` with their simulation times), OFFBOARD entries and
whether OFFBOARD was re-entered after the first failsafe, fov_retention, xy_err_rms_m.wind and
offboard_time_s from metrics.json, and the plant's link-impairment counts from plant.log.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

IMPAIRED = ["link.loss=0.1", "link.delay_ms=10", "link.jitter_ms=20", "camera.frame_drop=0.05"]
OUTAGE = ["link.outage_start_s=30", "link.outage_s=2"]
PX4_OFFBOARD = 6 << 16
VEHICLE_COMPID, TRUTH_COMPID = 1, 25


def cases(names: list[str], sweep: list[float], start_s: float = 0.0) -> dict[str, list[str]]:
    table = {"clean": [], "impaired": IMPAIRED, "outage": OUTAGE}
    out = {n: table[n] for n in names if n in table}
    for loss in sweep:
        if start_s > 0:
            out[f"loss{round(loss * 100):02d}_from{start_s:g}s"] = [f"link.loss={loss}", f"link.start_s={start_s:g}"]
        else:
            out[f"loss{round(loss * 100):02d}"] = [f"link.loss={loss}"]
    return out


def fly(root: Path, name: str, overrides: list[str], scenario: str, duration: float) -> Path:
    out = root / name
    if (out / "metrics.json").is_file():
        return out
    cmd = [sys.executable, "-m", "skyservo.cli", "run", "--scenario", scenario, "--duration", str(duration),
           "--out", str(out), "--no-progress"]
    for o in overrides:
        cmd += ["--set", o]
    print(" ".join(cmd[1:]), flush=True)
    subprocess.run(cmd, check=False, stdin=subprocess.DEVNULL)
    return out


def summarise(out: Path) -> dict:
    """Failsafes, OFFBOARD entries and re-entry, metrics and impairment counts of one run folder."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    t = 0.0
    failsafes: list[float] = []
    offboard_entries: list[float] = []
    mode = None
    while (m := log.recv_match()) is not None:
        typ = m.get_type()
        if typ == "DEBUG_FLOAT_ARRAY" and m.get_srcComponent() == TRUTH_COMPID:
            t = m.time_usec * 1e-6
        elif m.get_srcComponent() != VEHICLE_COMPID:
            continue
        elif typ == "STATUSTEXT" and re.match(r"^(Failsafe|Guided timeout)", m.text, re.I):
            failsafes.append(round(t, 2))
        elif typ == "HEARTBEAT":
            if m.custom_mode == PX4_OFFBOARD and mode != PX4_OFFBOARD:
                offboard_entries.append(round(t, 2))
            mode = m.custom_mode
    metrics = json.loads((out / "metrics.json").read_text())
    counts = None
    for line in (out / "plant.log").read_text().splitlines():
        if "link impairment" in line:
            counts = line.split("link impairment ", 1)[1]
    timeouts = len(re.findall(r"lockstep: no setpoint", (out / "plant.log").read_text()))
    return {"failsafes": failsafes, "offboard_entries": offboard_entries,
            "reengaged": bool(failsafes) and any(e > failsafes[0] for e in offboard_entries),
            "fov_retention": metrics.get("fov_retention"), "xy_rms_wind": (metrics.get("xy_err_rms_m") or {}).get("wind"),
            "offboard_time_s": metrics.get("offboard_time_s"), "crashed": metrics.get("crashed"),
            "rtf": metrics.get("rtf"), "lockstep_timeouts_logged": timeouts, "impairment": counts}


def main() -> int:
    from flightcore.mavlink_env import configure

    configure()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--cases", default="clean,impaired,outage")
    p.add_argument("--sweep", default="", help="comma-separated loss fractions, e.g. 0.1,0.2,0.3")
    p.add_argument("--sweep-start", type=float, default=0.0, metavar="S",
                   help="the sweep's loss applies from S s of sim time on (link.start_s; after the engage)")
    p.add_argument("--scenario", default="paper-fov80")
    p.add_argument("--duration", type=float, default=80.0)
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args()
    sweep = [float(x) for x in a.sweep.split(",") if x]
    todo = cases([c for c in a.cases.split(",") if c], sweep, a.sweep_start)
    results = {}
    for name, overrides in todo.items():
        out = a.root / name if a.report_only else fly(a.root, name, overrides, a.scenario, a.duration)
        if (out / "metrics.json").is_file():
            results[name] = {"set": overrides, **summarise(out)}
    a.root.mkdir(parents=True, exist_ok=True)
    old = json.loads((a.root / "results.json").read_text()) if (a.root / "results.json").is_file() else {}
    (a.root / "results.json").write_text(json.dumps({**old, **results}, indent=1))
    print("| case | --set | failsafes [s] | re-engaged | fov_retention | xy RMS wind [m] | offboard [s] |")
    print("|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {' '.join(r['set']) or '-'} | {r['failsafes'] or 'none'} | {r['reengaged']} | "
              f"{r['fov_retention']} | {r['xy_rms_wind']} | {r['offboard_time_s']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
