"""Fly a scenario: the plant and the companion as two OS processes, then the metrics.

``skyservo run`` resolves the scenario (file + ``--set`` + the shortcut flags + ``--seed``),
writes it once as ``scenario.toml`` in the run folder, and starts

* ``skyservo plant --wait-for-companion`` (PyBullet, emulated autopilot, zenoh camera), and
* ``skyservo companion`` (ArUco, IBVS-ANSFT, MAVLink offboard),

talking MAVLink over UDP and zenoh over TCP on free loopback ports picked at run time, so runs
can go side by side. It listens on the plant's GCS link itself (as a ground station would) for
the progress line (simulation time, real-time factor, markers in view) and the vehicle's mode.
When the plant ends (scenario duration, crash, or a signal) the companion is stopped,
``metrics.json`` is computed from ``flight.tlog`` alone and the metrics table is printed.

A companion that ends before the plant is reported (name, exit code, last log lines); the plant
is left running until its offboard-loss failsafe shows on the GCS link (bounded by a grace
period), so the failsafe is in the tlog, then stopped. Ctrl-C or SIGTERM stops both children
with SIGINT (their logs flushed), then SIGTERM, then SIGKILL if they do not end.

Exit codes: 0 flown; 1 a child failed (its name, exit code and last log lines are printed);
2 a bad configuration (scenario key, value, file); 3 the vehicle crashed (``crashed: true`` in
the metrics); 130 interrupted (Ctrl-C); 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from flightcore import wire
from flightcore.config import Scenario, dump_scenario, load_scenario, with_seed
from flightcore.errors import ConfigError

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_CHILD_FAILED = 1
EXIT_CONFIG = 2            # raised as ConfigError, turned into 2 by skyservo.cli
EXIT_CRASHED = 3
EXIT_INTERRUPTED = 130     # 128 + SIGINT
EXIT_TERMINATED = 143      # 128 + SIGTERM
PLANT_EXIT_CRASH = 3       # skyservo.plant.EXIT_CRASH
CHILDREN = ("plant", "companion")
# Files a run writes into its folder; a previous run's are removed first (appending logs and a
# stale metrics.json would mix two runs). Nothing else in the folder is touched.
RUN_FILES = ("flight.tlog", "companion.tlog", "scenario.toml", "companion-scenario.toml", "metrics.json",
             "plant.log", "companion.log", "plant.stderr", "companion.stderr")
POLL_S = 0.05              # [s of wall time] between looks at the children and the GCS link
FAILSAFE_SETTLE_S = 1.2    # [s of wall time] after the failsafe text: its HEARTBEAT (1 Hz) is in the tlog
RCVBUF_BYTES = 4 << 20      # GCS-link socket receive buffer
FAILSAFE_TEXT = re.compile(r"^(Failsafe|Guided timeout)", re.I)   # autopilot/modes.py tick() events


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper", help="scenario name or TOML file (default: paper)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set wind.w20=10 (repeatable)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds (default: the scenario's, 80 s for paper)")
    p.add_argument("--seed", type=int, metavar="N", help="derive every random stream from this seed "
                                                         "(default: the scenario's own seeds, the paper's 23341..23344)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="the run folder itself, created if missing (default: runs/<time>-<scenario>/)")
    p.add_argument("--realtime", action="store_true", help="pace the plant to the wall clock (default: lockstep)")
    p.add_argument("--renderer", choices=("fast", "pybullet"), help="camera renderer (default: the scenario's, fast)")
    p.add_argument("--target-motion", choices=("truth", "estimate"),
                   help="kappa from the plant's target truth (SITL) or estimated from the image (default: truth)")
    p.add_argument("--personality", choices=("px4", "ardupilot"), help="emulated autopilot (default: px4)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress line (also off when stderr is not a terminal or CI=true)")
    p.epilog = ("exit codes: 0 flown; 1 a child failed; 2 bad configuration; 3 the vehicle crashed; "
                "130 interrupted (Ctrl-C); 143 terminated (SIGTERM)")


def resolve(args: argparse.Namespace) -> Scenario:
    """The fully resolved scenario of a run: file, ``--set``, shortcut flags, then ``--seed``.

    Shortcut flags win over ``--set`` of the same key (they are applied after it).
    Raises ConfigError naming a bad key, value or seed.
    """
    overrides = list(args.overrides)
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise ConfigError(f"--duration {args.duration!r} must be a positive number of seconds")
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


def progress_enabled(no_progress: bool, isatty: bool, environ: Mapping[str, str]) -> bool:
    """The progress line is shown on a terminal, unless --no-progress or CI is set (CI=true/1)."""
    return not no_progress and isatty and environ.get("CI", "").strip().lower() not in ("1", "true", "yes")


def default_out(scenario: Scenario, now: float | None = None) -> Path:
    """runs/<YYYYmmdd-HHMMSS>-<scenario name>/ (local time)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return Path("runs") / f"{stamp}-{scenario.name}"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A currently free loopback port (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class Ports:
    """Loopback ports of one run: companion link (UDP), GCS link (UDP), zenoh (TCP)."""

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


def describe_exit(rc: int | None) -> str:
    """'exit code 1' / 'killed by SIGKILL (exit code -9)' / 'still running'."""
    if rc is None:
        return "still running"
    if rc < 0:
        try:
            name = signal.Signals(-rc).name
        except ValueError:
            name = f"signal {-rc}"
        return f"killed by {name} (exit code {rc})"
    return f"exit code {rc}"


def tail(path: Path, n: int = 15) -> str:
    """The last n lines of a text file, or a note that it is missing."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return f"(no log at {path})"
    return "\n".join(lines[-n:]) if lines else f"({path.name} is empty)"


def child_report(name: str, rc: int | None, out: Path, n: int = 15) -> str:
    """What a failed child left: its name, exit code and last log lines.

    The child's stderr holds its log lines and anything the logging never saw (a traceback);
    its own log file is the fallback.
    """
    err, logf = out / f"{name}.stderr", out / f"{name}.log"
    src = err if err.exists() and err.stat().st_size > 0 else logf
    return f"{name} ended early: {describe_exit(rc)}; last lines of {src}:\n{tail(src, n)}"


# ------------------------------------------------------------------------------------------
# The GCS link, read as a ground station


def split_frames(datagram: bytes) -> list[tuple[int, int, int, bytes]]:
    """MAVLink 1/2 frames in a UDP datagram as (sysid, compid, msgid, frame bytes).

    Only the header is read (no CRC, no payload decoding); a truncated or unknown start ends
    the walk, so garbage costs nothing.
    """
    frames = []
    pos, n = 0, len(datagram)
    while pos + 8 <= n:
        magic = datagram[pos]
        if magic == 0xFD and pos + 12 <= n:
            plen, incompat = datagram[pos + 1], datagram[pos + 2]
            size = 12 + plen + (13 if incompat & 0x01 else 0)
            sysid, compid = datagram[pos + 5], datagram[pos + 6]
            msgid = datagram[pos + 7] | datagram[pos + 8] << 8 | datagram[pos + 9] << 16
        elif magic == 0xFE:
            plen = datagram[pos + 1]
            size = 8 + plen
            sysid, compid, msgid = datagram[pos + 3], datagram[pos + 4], datagram[pos + 5]
        else:
            break
        if pos + size > n:
            break
        frames.append((sysid, compid, msgid, datagram[pos:pos + size]))
        pos += size
    return frames


class Progress:
    """The plant's GCS link, read as a ground station: simulation time, markers, mode, failsafes.

    Binds a loopback UDP port itself (``port``: give it to the plant as ``--gcs udpout:...``).
    Datagrams are split by header only; the newest truth sample and every vehicle HEARTBEAT and
    STATUSTEXT are decoded, so a fast plant costs this process little CPU.

    Attributes: ``t_sim`` [s], ``markers`` (0..4), ``custom_mode`` (last vehicle HEARTBEAT),
    ``offboard`` (that heartbeat is OFFBOARD / GUIDED), ``offboard_seen`` (ever), ``texts``
    [(monotonic wall time, STATUSTEXT text)], ``wall0`` (wall time when sim time first moved).
    """

    MAX_DATAGRAMS_PER_POLL = 20000

    def __init__(self, duration: float, enabled: bool, stream: TextIO | None = None):
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self._mavlink = mavlink
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self.enabled = enabled
        self.duration = duration
        self.stream = stream if stream is not None else sys.stderr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:  # room for a burst of a fast plant between polls (capped by net.core.rmem_max)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        except OSError:
            pass
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.t_sim = 0.0
        self.markers = 0
        self.custom_mode: int | None = None
        self.offboard = False
        self.offboard_seen = False
        self.texts: list[tuple[float, str]] = []
        self.wall0: float | None = None
        self._last_print = -math.inf
        self._printed = False

    def _decode(self, frame: bytes) -> Any:
        try:
            return self._mav.decode(bytearray(frame))
        except Exception:  # a damaged frame is skipped, as a GCS does
            return None

    def poll(self) -> None:
        from skyservo import modes

        M = self._mavlink
        last_truth = None
        for _ in range(self.MAX_DATAGRAMS_PER_POLL):
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            for sysid, compid, msgid, frame in split_frames(data):
                if sysid != wire.VEHICLE_SYSID:
                    continue
                if msgid == M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY and compid == wire.TRUTH_COMPID:
                    last_truth = frame
                elif compid == wire.AUTOPILOT_COMPID and msgid in (M.MAVLINK_MSG_ID_HEARTBEAT,
                                                                   M.MAVLINK_MSG_ID_STATUSTEXT):
                    m = self._decode(frame)
                    if m is None:
                        continue
                    if msgid == M.MAVLINK_MSG_ID_STATUSTEXT:
                        self.texts.append((time.monotonic(), m.text))
                    elif modes.is_autopilot_heartbeat(m.autopilot, m.type):
                        self.custom_mode = m.custom_mode
                        self.offboard = modes.is_offboard(m.autopilot, m.type, m.base_mode, m.custom_mode)
                        self.offboard_seen |= self.offboard
        if last_truth is not None:
            m = self._decode(last_truth)
            if m is not None and m.array_id == wire.TRUTH.array_id:
                self.t_sim = float(m.data[wire.TRUTH.index("t")])
                self.markers = int(m.data[wire.TRUTH.index("markers_in_view")])
                if self.wall0 is None and self.t_sim > 0:
                    self.wall0 = time.monotonic()
        self._show()

    def failsafe_since(self, wall_monotonic: float) -> bool:
        """A failsafe STATUSTEXT arrived at or after this wall time."""
        return any(t >= wall_monotonic and FAILSAFE_TEXT.match(text) for t, text in self.texts)

    def rtf(self) -> float:
        if self.wall0 is None:
            return 0.0
        return self.t_sim / max(time.monotonic() - self.wall0, 1e-6)

    def _show(self) -> None:
        now = time.monotonic()
        if not self.enabled or now - self._last_print < 0.25:
            return
        self._last_print = now
        frac = min(1.0, self.t_sim / self.duration) if self.duration else 0.0
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        self.stream.write(f"\r[{bar}] t {self.t_sim:6.1f}/{self.duration:.0f} s  rtf {self.rtf():5.1f}  "
                          f"markers {self.markers}/4 ")
        self.stream.flush()
        self._printed = True

    def close(self) -> None:
        if self._printed:
            self.stream.write("\n")
            self.stream.flush()
        self.sock.close()


# ------------------------------------------------------------------------------------------
# Children


def _child_setup() -> Callable[[], None]:
    """A preexec_fn for the children: own process group (a terminal's Ctrl-C reaches only `run`,
    which forwards one SIGINT), and SIGTERM when `run` itself dies (Linux PR_SET_PDEATHSIG)."""
    prctl = None
    if sys.platform.startswith("linux"):
        try:
            prctl = ctypes.CDLL(None, use_errno=True).prctl   # looked up before the fork
        except (OSError, AttributeError):
            prctl = None

    def setup() -> None:
        os.setpgid(0, 0)
        if prctl is not None:
            prctl(1, int(signal.SIGTERM), 0, 0, 0)   # PR_SET_PDEATHSIG = 1

    return setup


def start_child(name: str, cmd: list[str], out: Path, env: Mapping[str, str]) -> subprocess.Popen:
    """Start one child with stdout + stderr in ``<out>/<name>.stderr`` (appended)."""
    with open(out / f"{name}.stderr", "ab") as err:
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=err, env=dict(env),
                                preexec_fn=_child_setup())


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


def failsafe_grace_s(scenario: Scenario) -> float:
    """Longest wall time to leave the plant running after the companion died [s].

    The plant keeps waiting in lockstep (``lockstep_timeout`` per frame) while the companion
    counts as streaming (a setpoint in the last second of wall time), then runs at wall-clock
    pace, so its failsafe fires COM_OF_LOSS_T (PX4) or GUID_TIMEOUT (ArduPilot) later; plus a
    HEARTBEAT period for the new mode to be logged.
    """
    ap = scenario.autopilot
    loss = ap.offboard_loss_timeout if ap.personality == "px4" else ap.guided_timeout
    return loss + 1.0 + 2.0 * ap.lockstep_timeout + 1.5


@dataclass
class RunResult:
    """The outcome of :func:`fly`.

    code : the exit code (module docstring). metrics : the metrics dict, None without a tlog.
    returncodes : the children's exit codes (the last companion's after a restart).
    failures : one report per child that failed (name, exit code, last log lines).
    """

    code: int
    metrics: dict | None
    returncodes: dict[str, int | None] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    def __iter__(self):  # ``code, metrics = fly(...)``
        return iter((self.code, self.metrics))


Hook = Callable[[dict[str, subprocess.Popen], Progress, dict[str, list[str]]], None]


def clear_run_folder(out: Path) -> list[str]:
    """Create the folder; remove a previous run's files (only the names in RUN_FILES)."""
    out.mkdir(parents=True, exist_ok=True)
    removed = []
    for name in RUN_FILES:
        p = out / name
        if p.is_file():
            p.unlink()
            removed.append(name)
    if removed:
        log.info("%s: replaced the previous run's %s", out, ", ".join(removed))
    return removed


def fly(scenario: Scenario, out: Path, realtime: bool = False, progress: bool = False,
        wall_timeout_s: float | None = None, hook: Hook | None = None,
        stream: TextIO | None = None) -> RunResult:
    """Run both processes to the end of the scenario, then compute the metrics.

    Parameters
    ----------
    scenario : the resolved scenario (written to ``out/scenario.toml`` once, read by both).
    out : the run folder (created; a previous run's files in it are replaced).
    realtime : pace the plant to the wall clock instead of lockstep.
    progress : show the progress line on ``stream``.
    wall_timeout_s : stop both after this much wall time (exit code 1); None = never.
    hook : ``hook(procs, progress, cmds)`` is called on every poll (tests kill or restart the
        companion: replacing ``procs["companion"]`` with a new process from ``cmds`` is a restart).
    stream : where reports and progress go (default sys.stderr).

    Returns a :class:`RunResult` (iterable as ``code, metrics``). KeyboardInterrupt (Ctrl-C, or
    SIGTERM turned into one by :func:`main`) stops both children with their logs flushed.
    """
    stream = stream if stream is not None else sys.stderr
    clear_run_folder(out)
    (out / "scenario.toml").write_text(dump_scenario(scenario))
    prog = Progress(scenario.duration, progress, stream)
    ports = Ports(free_port(), prog.port, free_port(socket.SOCK_STREAM))
    cmds = child_commands(out, ports, realtime)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: dict[str, subprocess.Popen] = {}
    result = RunResult(EXIT_OK, None)

    def fail(name: str, rc: int | None) -> None:
        report = child_report(name, rc, out)
        result.failures.append(report)
        result.code = EXIT_CHILD_FAILED
        stream.write(f"\nskyservo run: {report}\n")
        stream.flush()

    interrupted: BaseException | None = None
    try:
        for name in CHILDREN:
            procs[name] = start_child(name, cmds[name], out, env)
        t0 = time.monotonic()
        while True:
            prog.poll()
            if hook is not None:
                hook(procs, prog, cmds)
            if procs["plant"].poll() is not None:
                break
            comp_rc = procs["companion"].poll()
            if comp_rc is not None:
                fail("companion", comp_rc)
                _await_failsafe(procs["plant"], prog, scenario, stream)
                break
            if wall_timeout_s is not None and time.monotonic() - t0 > wall_timeout_s:
                stream.write(f"\nskyservo run: no end after {wall_timeout_s:g} s of wall time; stopping\n")
                result.code = EXIT_CHILD_FAILED
                break
            time.sleep(POLL_S)
    except KeyboardInterrupt as exc:
        interrupted = exc
    finally:
        with _signals_held():   # a second Ctrl-C must not leave a child half-stopped
            plant_rc = stop(procs["plant"]) if "plant" in procs else None
            comp_rc = stop(procs["companion"]) if "companion" in procs else None
        prog.close()
    result.returncodes = {"plant": plant_rc, "companion": comp_rc}
    if interrupted is not None:
        result.code = getattr(interrupted, "exit_code", EXIT_INTERRUPTED)
    elif result.code == EXIT_OK and plant_rc not in (0, PLANT_EXIT_CRASH, None):
        fail("plant", plant_rc)
    result.metrics = _metrics(out, scenario)
    if result.code == EXIT_OK and (plant_rc == PLANT_EXIT_CRASH or (result.metrics or {}).get("crashed")):
        result.code = EXIT_CRASHED
    if result.code == EXIT_CRASHED:
        reason = _last_line_with(out / "plant.log", "vehicle crashed")
        stream.write(f"skyservo run: {reason or 'the vehicle crashed'}\n")
    return result


def _last_line_with(path: Path, word: str) -> str | None:
    """The text from ``word`` to the end of the last line of a log that contains it."""
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if word in ln]
    except OSError:
        return None
    return lines[-1][lines[-1].index(word):] if lines else None


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM ignored for the block (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _await_failsafe(plant: subprocess.Popen, prog: Progress, scenario: Scenario, stream: TextIO) -> None:
    """Leave the plant running until its failsafe shows on the GCS link (then one more heartbeat
    period), it ends, or the grace period passes; nothing to wait for if it never was in offboard."""
    if not prog.offboard_seen:
        return
    t_dead = time.monotonic()
    deadline = t_dead + failsafe_grace_s(scenario)
    seen = False
    while plant.poll() is None and time.monotonic() < deadline:
        prog.poll()
        if not seen and prog.failsafe_since(t_dead):
            seen = True
            deadline = min(deadline, time.monotonic() + FAILSAFE_SETTLE_S)
        time.sleep(POLL_S)
    stream.write("skyservo run: the plant's failsafe " + ("showed" if seen else "did not show within the grace period")
                 + "; stopping the plant\n")


def _metrics(out: Path, scenario: Scenario) -> dict | None:
    tlog = out / "flight.tlog"
    if not tlog.exists():
        return None
    from skyservo.metrics import compute_metrics

    try:
        metrics = compute_metrics(tlog, scenario)
    except Exception as exc:  # a damaged log must not hide the run's outcome
        log.error("could not compute metrics from %s: %s", tlog, exc)
        return None
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def format_metrics(m: dict) -> str:
    """A two-column table of the metrics (nested windows flattened as ``key.sub``)."""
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


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C but with exit code 143."""

    exit_code = EXIT_TERMINATED


def _on_sigterm(_signum, _frame):
    raise Terminated()


def main(args: argparse.Namespace) -> int:
    scenario = resolve(args)
    out = args.out if args.out is not None else default_out(scenario)
    progress = progress_enabled(args.no_progress, sys.stderr.isatty(), os.environ)
    print(f"skyservo run: scenario {scenario.name}, {scenario.duration:g} s, "
          f"{scenario.autopilot.personality}, renderer {scenario.camera.renderer}, "
          f"target motion {scenario.outer.target_motion}, law {scenario.outer.adaptive_law}"
          f"{', realtime' if args.realtime else ', lockstep'}; folder {out}", file=sys.stderr)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        result = fly(scenario, out, realtime=args.realtime, progress=progress)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if result.metrics is not None:
        print(format_metrics(result.metrics), flush=True)
    verdict = {EXIT_OK: "done", EXIT_CRASHED: "the vehicle CRASHED", EXIT_INTERRUPTED: "interrupted",
               EXIT_TERMINATED: "terminated"}.get(result.code, "FAILED")
    print(f"skyservo run: {verdict} (exit {result.code}); logs and metrics in {out}", file=sys.stderr)
    return result.code
