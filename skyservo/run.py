"""Fly a scenario: the plant and the companion as two OS processes, then the metrics.

``skyservo run`` resolves the scenario (file + ``--set`` + the shortcut flags + ``--seed``),
writes it once as ``scenario.toml`` in the run folder, and starts

* ``skyservo plant --wait-for-companion`` (PyBullet, emulated autopilot, zenoh camera), and
* ``skyservo companion`` (ArUco, IBVS-ANSFT, MAVLink offboard),

talking MAVLink over UDP and zenoh over TCP on free loopback ports picked at run time, so runs
can go side by side. It listens on the plant's GCS link itself (as a ground station would) to
show progress. When the plant ends (scenario duration, crash, or a signal) the companion is
stopped, ``metrics.json`` is computed from ``flight.tlog`` alone and a table is printed.

Exit codes: 0 flown; 1 a child failed (its name, exit code and last log lines are printed);
3 the vehicle crashed (``crashed: true`` in the metrics); 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from flightcore import wire
from flightcore.config import Scenario, dump_scenario, load_scenario, with_seed

log = logging.getLogger(__name__)

EXIT_CHILD_FAILED = 1
EXIT_CRASHED = 3
PLANT_EXIT_CRASH = 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper", help="scenario name or TOML file (default: paper)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set wind.w20=10 (repeatable)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's, 80 s for paper)")
    p.add_argument("--seed", type=int, help="derive every random stream from this seed "
                                            "(default: the scenario's own seeds, the paper's 23341..23344)")
    p.add_argument("--out", type=Path, help="the run folder itself (default: runs/<time>-<scenario>/)")
    p.add_argument("--realtime", action="store_true", help="pace the plant to the wall clock (default: lockstep)")
    p.add_argument("--renderer", choices=("fast", "pybullet"), help="camera renderer (default: the scenario's, fast)")
    p.add_argument("--target-motion", choices=("truth", "estimate"),
                   help="kappa from the plant's target truth (SITL) or estimated from the image (default: truth)")
    p.add_argument("--personality", choices=("px4", "ardupilot"), help="emulated autopilot (default: px4)")
    p.add_argument("--no-progress", action="store_true", help="no progress line (also off when not a terminal or CI)")


def resolve(args: argparse.Namespace) -> Scenario:
    """The fully resolved scenario of a run (file, overrides, shortcut flags, seed)."""
    overrides = list(args.overrides)
    if args.duration is not None:
        overrides.append(f"duration={args.duration!r}")
    if args.renderer:
        overrides.append(f"camera.renderer={args.renderer}")
    if args.target_motion:
        overrides.append(f"outer.target_motion={args.target_motion}")
    if args.personality:
        overrides.append(f"autopilot.personality={args.personality}")
    scenario = load_scenario(args.scenario, overrides)
    if args.seed is not None:
        scenario = with_seed(scenario, args.seed)
    return scenario


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A currently free loopback port (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class Ports:
    companion: int
    gcs: int
    zenoh: int


def child_commands(out: Path, ports: Ports, realtime: bool) -> dict[str, list[str]]:
    """Command lines of the two children (the same flags docker-compose uses)."""
    base = [sys.executable, "-m", "skyservo.cli"]
    scenario = str(out / "scenario.toml")
    zenoh = f"tcp/127.0.0.1:{ports.zenoh}"
    plant = base + ["plant", "--scenario", scenario, "--mavlink", f"udpout:127.0.0.1:{ports.companion}",
                    "--gcs", f"udpout:127.0.0.1:{ports.gcs}", "--zenoh-listen", zenoh,
                    "--wait-for-companion", "--out", str(out)]
    plant.append("--realtime" if realtime else "--lockstep")
    companion = base + ["companion", "--scenario", scenario, "--mavlink", f"udpin:127.0.0.1:{ports.companion}",
                        "--camera", f"zenoh:{wire.camera_key()}", "--zenoh-connect", zenoh, "--out", str(out)]
    return {"plant": plant, "companion": companion}


def tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return f"(no log at {path})"
    return "\n".join(lines[-n:])


class Progress:
    """Reads the plant's GCS link (as a ground station) for sim time and markers seen."""

    def __init__(self, port: int, duration: float, enabled: bool):
        from pymavlink import mavutil

        self.enabled = enabled
        self.duration = duration
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        self.t_sim = 0.0
        self.markers = 0
        self.wall0 = None
        self._last_print = 0.0

    def poll(self) -> None:
        for _ in range(2000):
            m = self.conn.recv_match(blocking=False)
            if m is None:
                break
            if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.array_id == wire.TRUTH.array_id:
                self.t_sim = float(m.data[wire.TRUTH.index("t")])
                self.markers = int(m.data[wire.TRUTH.index("markers_in_view")])
                if self.wall0 is None and self.t_sim > 0:
                    self.wall0 = time.monotonic() - 1e-9
        now = time.monotonic()
        if self.enabled and now - self._last_print > 0.25:
            self._last_print = now
            rtf = self.t_sim / (now - self.wall0) if self.wall0 else 0.0
            frac = min(1.0, self.t_sim / self.duration) if self.duration else 0.0
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            sys.stderr.write(f"\r[{bar}] t {self.t_sim:6.1f}/{self.duration:.0f} s  rtf {rtf:5.1f}  "
                             f"markers {self.markers}/4 ")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
        self.conn.close()


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
    if proc.poll() is not None:
        return proc.returncode
    for sig, wait_s in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0)):
        try:
            proc.send_signal(sig)
            return proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            break
    proc.kill()
    return proc.wait()


def default_out(scenario: Scenario) -> Path:
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.name}"


def fly(scenario: Scenario, out: Path, realtime: bool = False, progress: bool = False,
        wall_timeout_s: float | None = None, hook=None) -> tuple[int, dict | None]:
    """Run both processes to the end of the scenario; returns (exit code, metrics or None).

    ``hook(procs, progress, cmds)``, if given, is called on every poll (tests use it to kill or
    restart the companion mid-flight). When the companion dies, the plant is left running for a
    grace period (offboard-loss timeout plus the lockstep idle detection, in wall time) so its
    failsafe is recorded in the tlog, then stopped.
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.toml").write_text(dump_scenario(scenario))
    ports = Ports(free_port(), free_port(), free_port(socket.SOCK_STREAM))
    cmds = child_commands(out, ports, realtime)
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    prog = Progress(ports.gcs, scenario.duration, progress)
    procs: dict[str, subprocess.Popen] = {}
    code = 0
    interrupted = False
    try:
        for name in ("plant", "companion"):
            with open(out / f"{name}.stderr", "wb") as err:
                procs[name] = subprocess.Popen(cmds[name], stdin=subprocess.DEVNULL, stdout=err, stderr=err, env=env)
        t0 = time.monotonic()
        while True:
            prog.poll()
            if hook is not None:
                hook(procs, prog, cmds)
            plant_rc = procs["plant"].poll()
            comp_rc = procs["companion"].poll()
            if plant_rc is not None:
                break
            if comp_rc is not None and comp_rc != 0:
                print(f"\nskyservo run: companion exited with code {comp_rc}; last log lines:\n"
                      f"{tail(out / 'companion.log') if (out / 'companion.log').exists() else tail(out / 'companion.stderr')}",
                      file=sys.stderr)
                code = EXIT_CHILD_FAILED
                grace = scenario.autopilot.offboard_loss_timeout + scenario.autopilot.guided_timeout + 2.5
                t_dead = time.monotonic()
                while procs["plant"].poll() is None and time.monotonic() - t_dead < grace:
                    prog.poll()
                    time.sleep(0.05)
                break
            if wall_timeout_s is not None and time.monotonic() - t0 > wall_timeout_s:
                print(f"\nskyservo run: no end after {wall_timeout_s:.0f} s of wall time; stopping", file=sys.stderr)
                code = EXIT_CHILD_FAILED
                break
            time.sleep(0.05)
    except KeyboardInterrupt:
        interrupted = True
        code = 130
    finally:
        plant_rc = stop(procs["plant"]) if "plant" in procs else None
        if "companion" in procs:
            stop(procs["companion"])
        prog.close()
    if not interrupted and code == 0 and plant_rc not in (0, PLANT_EXIT_CRASH):
        print(f"skyservo run: plant exited with code {plant_rc}; last log lines:\n"
              f"{tail(out / 'plant.log') if (out / 'plant.log').exists() else tail(out / 'plant.stderr')}",
              file=sys.stderr)
        code = EXIT_CHILD_FAILED
    metrics = None
    tlog = out / "flight.tlog"
    if tlog.exists():
        from skyservo.metrics import compute_metrics

        try:
            metrics = compute_metrics(tlog, scenario)
        except Exception as exc:  # a damaged log must not hide the run's outcome
            log.error("could not compute metrics from %s: %s", tlog, exc)
        if metrics is not None:
            (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
            if metrics.get("crashed") and code == 0:
                code = EXIT_CRASHED
    if plant_rc == PLANT_EXIT_CRASH and code == 0:
        code = EXIT_CRASHED
    return code, metrics


def format_metrics(m: dict) -> str:
    """A two-column table of the metrics (nested windows flattened)."""
    rows = []
    for key in sorted(k for k in m if k != "unavailable"):
        v = m[key]
        if isinstance(v, dict):
            for sub, x in v.items():
                rows.append((f"{key}.{sub}", x))
        else:
            rows.append((key, v))

    def fmt(x):
        if x is None:
            return "null"
        if isinstance(x, bool):
            return str(x).lower()
        if isinstance(x, float):
            return f"{x:.4g}" if math.isfinite(x) else str(x)
        return str(x)

    width = max(len(k) for k, _ in rows) if rows else 10
    return "\n".join(f"{k:<{width}}  {fmt(v)}" for k, v in rows)


def main(args: argparse.Namespace) -> int:
    scenario = resolve(args)
    out = args.out or default_out(scenario)
    progress = not args.no_progress and sys.stderr.isatty() and os.environ.get("CI", "").lower() not in ("1", "true")
    print(f"skyservo run: scenario {scenario.name}, {scenario.duration:g} s, "
          f"{scenario.autopilot.personality}, renderer {scenario.camera.renderer}, "
          f"target motion {scenario.outer.target_motion}, law {scenario.outer.adaptive_law}; folder {out}",
          file=sys.stderr)
    code, metrics = fly(scenario, out, realtime=args.realtime, progress=progress)
    if metrics is not None:
        print(format_metrics(metrics))
    print(f"skyservo run: {'done' if code == 0 else 'FAILED (exit %d)' % code}; logs and metrics in {out}",
          file=sys.stderr)
    return code
