"""Fly a campaign: every (configuration, seed) of a spec as one ``skyservo run`` on a Dask cluster.

``skyservo campaign SPEC.toml`` parses the spec (:mod:`skyservo.campaign_spec`), resolves every
configuration's scenario (a bad key fails here, in one line, exit 2), and submits one task per
flight to dask.distributed: a ``LocalCluster`` of ``--workers N`` worker processes with one
thread each (one flight per worker process) by default, or the cluster of ``--scheduler
tcp://host:8786`` (start its workers with ``dask worker tcp://host:8786 --nthreads 1`` on machines
that have the project installed). A task (:func:`fly_task`, on the worker) runs ``skyservo run``
into ``ROOT/<config>/<seed>/`` (its own free ports, its own folder), reads the metrics and the
per-flight extras (:func:`skyservo.campaign_summary.flight_extras`) from the flight's tlog and
returns the flight's record (and, with ``--collect tlogs``, the tlogs' bytes). A flight that
crashed, failed or timed out is a record with its verdict, not an error. A worker that dies
mid-flight is Dask's business: the scheduler gives its task to another worker (up to
``distributed.scheduler.allowed-failures`` times, then the flight's verdict is ``worker-died``);
the ``skyservo run`` of the dead worker is stopped by its parent-death signal and the retry
waits for the folder's lock.

The client writes each record to ``ROOT/<config>/<seed>/record.json`` as it arrives; ``--resume``
skips flights whose record holds a verdict of a flight that ended by itself
(:data:`~skyservo.campaign_summary.FLIGHT_VERDICTS`) after it started simulating; a run without a
single truth sample (the plant never ran) is flown again up to :data:`START_ATTEMPTS` times.
``--reuse DIR`` copies, instead of flying, a flight whose resolved scenario (seeds included, the
scenario's name aside: :func:`flight_key`) is that of a finished flight of another campaign root
(a lockstep flight is a function of its scenario); the copy's record names its source
(``reused_from``) and keeps the source's commit, host and times. At the end (and on Ctrl-C, with what
finished) it writes ``ROOT/results.csv``, ``ROOT/results.json``, ``ROOT/summary.md``,
``ROOT/box-*.png`` and ``ROOT/spec.toml`` (the resolved spec). Progress: a line per finished
flight (done/total, failures, ETA), redrawn in place on a terminal.

Exit codes: 0 every flight has a record with verdict ``ok``; 1 some flight did not end ``ok``; 2 a
bad spec, root or option; 130 interrupted.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import TextIO

from flightcore.errors import ConfigError
from flightcore.run_folder import LOCK_NAME, RunFolderError, RunFolderLock, check_out_dir, write_atomic
from skyservo import campaign_summary as cs
from skyservo.campaign_spec import CampaignSpec, Flight, check_scenarios, dump_spec, load_spec

log = logging.getLogger(__name__)

RECORD = "record.json"
LOG_NAME = "campaign.log"           # skyservo run's stdout + stderr, in the flight's folder
START_ATTEMPTS = 3                  # a run that never started simulating (no truth sample) is flown up to this often
LOCK_WAIT_S = 60.0                  # [s wall] a retried flight waits this long for a dead attempt's lock
POLL_S = 0.25                       # [s wall] between looks at a flying `skyservo run`
TERM_GRACE_S = 20.0                 # [s wall] after SIGTERM (timeout) before SIGKILL
COLLECT = ("tlogs",)
TLOGS = ("flight.tlog", "companion.tlog")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help="the campaign spec (skyservo/campaign_spec.py)")
    p.add_argument("--root", type=Path, metavar="DIR",
                   help="where the flights and results go (default: runs/campaign-<spec name>/)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="LocalCluster worker processes, one flight each (default: the number of cores)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="an existing Dask scheduler, e.g. tcp://host:8786, instead of a LocalCluster "
                        "(start workers with `dask worker ADDR --nthreads 1`)")
    p.add_argument("--worker-root", metavar="DIR",
                   help="the run root on the workers (default: --root; a shared file system, or give "
                        "--collect tlogs to get the logs back)")
    p.add_argument("--collect", choices=COLLECT, action="append", default=[],
                   help="also bring back each flight's tlogs into ROOT (metrics always come back)")
    p.add_argument("--resume", action="store_true",
                   help="continue a campaign in ROOT: skip flights whose record (record.json) says they ended "
                        "by themselves; interrupted, never-started and lost flights are flown again")
    p.add_argument("--reuse", type=Path, action="append", default=[], metavar="DIR",
                   help="copy instead of flying a flight whose resolved scenario (seeds included) is that of a "
                        "flight under DIR (another campaign's root) that ended ok or failsafe with lockstep held; "
                        "give it only for roots flown by the same flight code (the record keeps the commit that "
                        "flew it; other commits are named)")
    p.add_argument("--configs", metavar="REGEX", help="only the configurations whose name matches")
    p.add_argument("--dry-run", action="store_true", help="list the flights that would be flown, fly nothing")
    p.add_argument("--report-only", action="store_true",
                   help="fly nothing: rewrite results.csv, summary.md and the plots from the records in ROOT")
    p.add_argument("--no-progress", action="store_true",
                   help="plain lines only (also when stderr is not a terminal or CI=true)")


# ------------------------------------------------------------------------------------ worker side

@functools.lru_cache(maxsize=1)
def source_commit() -> str | None:
    """The git commit of the code this process runs ("+ changes" when the tree differs), or None."""
    here = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return None
    return (head + (" + changes" if dirty else "")) if head else None


def read_record(folder: Path) -> dict | None:
    """A folder's record.json (None when absent or unreadable)."""
    try:
        return json.loads((folder / RECORD).read_text())
    except (OSError, ValueError):
        return None


def finished(record: dict | None) -> bool:
    """A record of a flight that ended by itself after it started simulating (--resume keeps it)."""
    return record is not None and record.get("verdict") in cs.FLIGHT_VERDICTS and not never_started(record.get("metrics"))


def never_started(metrics: dict | None) -> bool:
    """A run that ended without one truth sample (the plant never simulated: e.g. the companion
    gave up waiting for its heartbeat while a loaded machine started the plant). Not a result of
    the configuration: flown again (up to START_ATTEMPTS)."""
    return metrics is None or metrics.get("duration_s") is None


def _wait_for_lock(folder: Path, wait_s: float) -> bool:
    """True once nobody holds the folder's run lock (a dead attempt's `skyservo run` stopping)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            with RunFolderLock(folder):
                return True
        except RunFolderError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.5)


def _wait(proc: subprocess.Popen, timeout_s: float) -> tuple[int, float | None, bool]:
    """Wait for ``proc`` (os.wait4, for the CPU time of it and its reaped children); after
    ``timeout_s`` SIGTERM it, then SIGKILL its group. Returns (exit code, CPU s, timed out)."""
    t0 = time.monotonic()
    timed_out, term_at = False, None
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return proc.returncode, usage.ru_utime + usage.ru_stime, timed_out
        now = time.monotonic()
        if not timed_out and now - t0 > timeout_s:
            timed_out, term_at = True, now
            proc.send_signal(signal.SIGTERM)
        elif term_at is not None and now - term_at > TERM_GRACE_S:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            term_at = None
        time.sleep(POLL_S)


def _record_from_folder(task: dict, folder: Path, rc: int | None, wall_s: float | None, cpu_s: float | None,
                        timed_out: bool) -> dict:
    metrics = None
    error = None
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except FileNotFoundError:
        error = "no metrics.json (no readable flight.tlog)"
    except (OSError, ValueError) as exc:
        error = f"metrics.json unreadable: {exc}"
    extra: dict = {}
    if metrics is not None and (folder / "flight.tlog").exists():
        try:
            extra = _extras(folder)
        except Exception as exc:   # a damaged log: the metrics still count
            error = f"extras: {type(exc).__name__}: {exc}"
    if timed_out:
        verdict = "timeout"
        error = f"no end after {task['timeout_s']:g} s of wall time" + (f"; {error}" if error else "")
    elif metrics is None:
        verdict = "no-metrics"
    else:
        verdict = metrics.get("verdict") or "no-metrics"
    if verdict != "ok":
        said = _last_words(folder / LOG_NAME)
        error = "; ".join(x for x in (error, said) if x) or None
    return {"config": task["config"], "seed": task["seed"], "label": task["label"], "verdict": verdict, "rc": rc,
            "wall_s": wall_s, "cpu_s": cpu_s, "host": socket.gethostname(), "pid": os.getpid(),
            "commit": source_commit(), "argv": task["argv"], "metrics": metrics, "extra": extra, "error": error}


def _last_words(path: Path) -> str | None:
    """The last line of a `skyservo run` log that says how it ended."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return None
    said = [ln for ln in lines if ln.startswith("skyservo run:")]
    return (said or lines or [None])[-1]


def _extras(folder: Path) -> dict:
    import tomllib

    from skyservo.series import extract_series
    from skyservo.tlog import TlogReader

    wind = tomllib.loads((folder / "scenario.toml").read_text())["wind"]
    series = extract_series(TlogReader(str(folder / "flight.tlog")))
    return cs.flight_extras(series, float(wind["start"]), float(wind["end"]))


def fly_task(task: dict) -> dict:
    """One flight on a worker: ``task`` = {config, seed, label, root, argv (after ``skyservo``),
    timeout_s, collect}. Returns the flight's record (+ ``files``: name -> bytes with collect).

    A folder whose record says the flight ended by itself is returned as it is (a retried task
    whose first attempt finished); a folder whose metrics.json ended by itself is recorded without
    flying; anything else is flown again from scratch (``--overwrite``)."""
    folder = Path(task["root"]) / task["config"] / task["label"]
    folder.mkdir(parents=True, exist_ok=True)
    if not _wait_for_lock(folder, LOCK_WAIT_S):
        return {**_record_from_folder(task, folder, None, None, None, False), "verdict": "error",
                "error": f"run folder {folder} stayed locked for {LOCK_WAIT_S:g} s"}
    rec = read_record(folder)
    if not finished(rec):
        try:
            old = json.loads((folder / "metrics.json").read_text())
        except (OSError, ValueError):
            old = None
        if old is not None and old.get("verdict") in cs.FLIGHT_VERDICTS and not never_started(old):
            rec = _record_from_folder(task, folder, None, None, None, False)
        else:
            for attempt in range(1, START_ATTEMPTS + 1):
                rec = {**_fly(task, folder), "attempts": attempt}
                if not never_started(rec.get("metrics")):
                    break
        write_atomic(folder / RECORD, json.dumps(rec, indent=1) + "\n")
    if task.get("collect"):
        rec = {**rec, "files": {n: (folder / n).read_bytes() for n in TLOGS if (folder / n).exists()}}
    return rec


def _fly(task: dict, folder: Path) -> dict:
    from skyservo.supervise import child_setup

    (folder / RECORD).unlink(missing_ok=True)
    argv = [sys.executable, "-m", "skyservo.cli", *task["argv"], "--overwrite"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    started, t0 = time.time(), time.monotonic()
    with open(folder / LOG_NAME, "wb") as out:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env,
                                preexec_fn=child_setup())   # own group, SIGTERM when this worker dies
        rc, cpu, timed_out = _wait(proc, task["timeout_s"])
    rec = _record_from_folder(task, folder, rc, time.monotonic() - t0, cpu, timed_out)
    return {**rec, "started": started, "ended": time.time()}


# ------------------------------------------------------------------------------------ client side

def make_task(flight: Flight, root: Path, timeout_s: float, collect: bool) -> dict:
    folder = root / flight.config.name / flight.label
    return {"config": flight.config.name, "seed": flight.seed, "label": flight.label, "root": str(root),
            "argv": ["run", *flight.run_args(folder)], "timeout_s": timeout_s, "collect": collect}


# A lockstep flight is a function of its resolved scenario (seeds included): the same scenario
# flown by the same flight code gives the same flight, every metric equal but the wall-clock ones
# (rtf, setpoint_latency_ms), as long as lockstep held (docs/reproduction.md §2). "ok" and
# "failsafe" are verdicts of the flight itself (skyservo/supervise.py classify: a child failure
# outranks them); "crashed" outranks a child failure, so it may hide one, and child-failed,
# timeout and no-metrics can be the machine's: those are flown again.
REUSABLE_VERDICTS = ("ok", "failsafe")
REUSE_NEEDS = ("scenario.toml", "metrics.json", "flight.tlog")
LOCKSTEP_LOST = "lockstep: no "     # the plant's / companion's warning when a lockstep wait ran out (wall time)


def flight_key(scenario) -> str:
    """What decides a lockstep flight: the resolved scenario as TOML with its name neutral (the
    name only names a default run folder, so ``paper-fov80`` and ``paper`` with the same
    camera fly the same flight)."""
    from dataclasses import replace

    from flightcore.config import dump_scenario

    return dump_scenario(replace(scenario, name="flight"))


def reusable_flights(roots: list[Path]) -> dict[str, Path]:
    """flight_key -> folder of every flight under the campaign roots that can be copied: its
    record ended by itself with a REUSABLE_VERDICTS verdict, it was not paced to the wall clock
    (--realtime), lockstep held throughout (no LOCKSTEP_LOST warning in its plant.log or
    companion.log), and its scenario.toml, metrics.json and flight.tlog are there. The first root
    listing a key wins; a scenario.toml that no longer loads is skipped with a warning."""
    from flightcore.config import load_scenario

    index: dict[str, Path] = {}
    for root in roots:
        for path in sorted(root.glob(f"*/*/{RECORD}")):
            folder = path.parent
            rec = read_record(folder)
            if (not finished(rec) or rec.get("verdict") not in REUSABLE_VERDICTS
                    or "--realtime" in (rec.get("argv") or [])):
                continue
            if not all((folder / n).is_file() for n in REUSE_NEEDS) or lockstep_lost(folder):
                continue
            try:
                key = flight_key(load_scenario(folder / "scenario.toml"))
            except ConfigError as exc:
                log.warning("--reuse: %s skipped: %s", folder, exc)
                continue
            index.setdefault(key, folder)
    return index


def lockstep_lost(folder: Path) -> bool:
    """Did a lockstep wait of this flight run out (its plant.log or companion.log says so)?"""
    for name in ("plant.log", "companion.log"):
        try:
            if LOCKSTEP_LOST in (folder / name).read_text(errors="replace"):
                return True
        except OSError:
            pass
    return False


def reuse_plan(flights: list[Flight], scenarios: dict, index: dict[str, Path], root: Path) -> dict[str, Path]:
    """Flight key -> the folder to copy it from, for each flight of ``flights`` whose resolved
    scenario (``scenarios``: config name -> Scenario without seed, :func:`check_scenarios`) has
    a reusable flight in ``index`` other than its own folder. --realtime flights are never copied."""
    from flightcore.config import with_seed

    plan = {}
    for f in flights:
        if f.config.realtime:
            continue
        scenario = scenarios[f.config.name]
        if f.seed is not None:
            scenario = with_seed(scenario, f.seed)
        src = index.get(flight_key(scenario))
        if src is not None and src.resolve() != (root / f.config.name / f.label).resolve():
            plan[f.key] = src
    return plan


def copy_flight(src: Path, task: dict) -> dict:
    """Copy a finished flight's folder ``src`` into the task's folder and return its record: the
    source record (metrics, extras, verdict, the commit, host, wall and CPU time of the flight
    that flew it) under this task's config, seed, label and argv, with ``reused_from`` = src."""
    import shutil

    folder = Path(task["root"]) / task["config"] / task["label"]
    folder.mkdir(parents=True, exist_ok=True)
    with RunFolderLock(folder):
        keep = (RECORD, LOCK_NAME)
        for old in folder.iterdir():
            if old.is_file() and old.name not in keep:
                old.unlink()
        # metrics.json last: a copy cut short leaves no folder that fly_task would take for finished
        for item in sorted(src.iterdir(), key=lambda f: (f.name == "metrics.json", f.name)):
            if item.is_file() and item.name not in keep:
                shutil.copy2(item, folder / item.name)
        rec = {**(read_record(src) or {}), "config": task["config"], "seed": task["seed"], "label": task["label"],
               "argv": task["argv"], "reused_from": str(src)}
        write_atomic(folder / RECORD, json.dumps(rec, indent=1) + "\n")
    return rec


class ProgressLine:
    """``campaign: 12/40 done, 1 not ok, 3 skipped; 2 flying; ETA 14 min`` after each flight; on a
    terminal the line is redrawn in place, else one plain line per event."""

    def __init__(self, total: int, skipped: int, tty: bool, stream: TextIO, copied: int = 0):
        self.total, self.skipped, self.tty, self.stream = total, skipped, tty, stream
        self.copied = copied            # of the skipped, copied by --reuse (the rest resumed)
        self.done, self.bad, self.t0 = skipped, 0, time.monotonic()

    def eta_s(self) -> float | None:
        """Remaining flights x wall time per flight flown so far (None before the first)."""
        flown = self.done - self.skipped
        if flown <= 0:
            return None
        return (self.total - self.done) * (time.monotonic() - self.t0) / flown

    def text(self, last: str = "") -> str:
        eta = self.eta_s()
        eta_text = "ETA ?" if eta is None else f"ETA {eta / 60:.0f} min" if eta >= 90 else f"ETA {eta:.0f} s"
        elapsed = time.monotonic() - self.t0
        return (f"campaign: {self.done}/{self.total} done, {self.bad} not ok"
                + (f", {self.skipped - self.copied} resumed" if self.skipped - self.copied else "")
                + (f", {self.copied} copied" if self.copied else "")
                + f"; {elapsed / 60:.1f} min, {eta_text}" + (f"; {last}" if last else ""))

    def update(self, record: dict) -> None:
        self.done += 1
        if record.get("verdict") != "ok":
            self.bad += 1
        wall = record.get("wall_s")
        last = f"{record['config']}/{record['label']} {record.get('verdict')}" + (
            f" ({wall:.0f} s)" if isinstance(wall, (int, float)) else "")
        self.show(last)

    def show(self, last: str = "") -> None:
        line = self.text(last)
        if self.tty:
            self.stream.write("\r\x1b[K" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _progress_tty(no_progress: bool, stream: TextIO) -> bool:
    from skyservo.run import progress_enabled

    return progress_enabled(no_progress, stream.isatty(), os.environ)


def _check_root(root: Path, spec: CampaignSpec, resume: bool) -> None:
    """A root with records needs --resume; a resumed root's configurations must be flown as before."""
    check_out_dir(root, "--root")
    if not root.exists():
        return
    records = list(root.glob(f"*/*/{RECORD}"))
    if records and not resume:
        raise ConfigError(f"--root {str(root)!r} already holds {len(records)} flown flights; give --resume to "
                          "continue that campaign, or another --root")
    old_path = root / "spec.toml"
    if resume and old_path.exists():
        try:
            old = load_spec(old_path)
        except ConfigError as exc:
            raise ConfigError(f"--root {str(root)!r}: its spec.toml does not parse ({exc})") from None
        for c in spec.configs:
            if c.name in {o.name for o in old.configs}:
                before = old.config(c.name)
                if before.run_args() != c.run_args():
                    raise ConfigError(f"config {c.name!r} is not the one flown in {root} (spec.toml there: "
                                      f"{' '.join(before.run_args())}); rename it or use another --root")


def _merged_spec_text(root: Path, spec: CampaignSpec) -> str:
    """The resolved spec, keeping configurations and seeds an earlier run of ROOT flew that this
    spec no longer lists (their records stay in the results)."""
    from dataclasses import replace

    old_path = root / "spec.toml"
    if not old_path.exists():
        return dump_spec(spec)
    old = load_spec(old_path)
    names = {c.name for c in spec.configs}
    merged = []
    for c in spec.configs:
        if c.name in {o.name for o in old.configs}:
            seeds = list(c.seeds) + [s for s in old.config(c.name).seeds if s not in c.seeds]
            c = replace(c, seeds=tuple(seeds))
        merged.append(c)
    merged += [o for o in old.configs if o.name not in names]
    return dump_spec(replace(spec, configs=tuple(merged)))


def collect_records(root: Path, spec: CampaignSpec) -> list[dict]:
    """Every record under ROOT of the spec's flights (seed-major order)."""
    out = []
    for f in spec.flights():
        rec = read_record(root / f.config.name / f.label)
        if rec is not None:
            out.append(rec)
    return out


def write_outputs(root: Path, spec: CampaignSpec, records: list[dict], total: int) -> None:
    """results.csv, results.json, summary.md, box-*.png in ROOT."""
    write_atomic(root / "results.csv", cs.results_csv(records))
    write_atomic(root / "results.json", json.dumps({"campaign": spec.name, "flights": total, "records": records},
                                                   indent=1) + "\n")
    write_atomic(root / "summary.md", cs.summary_md(spec, records, total))
    groups = cs.by_config(records, [c.name for c in spec.configs])
    for old in root.glob("box-*.png"):
        old.unlink()
    cs.write_box_plots(groups, root)


def _client(args: argparse.Namespace):
    """A dask.distributed Client: of ``--scheduler``, else of a new LocalCluster on 127.0.0.1."""
    from distributed import Client, LocalCluster

    if not getattr(args, "verbose", False):   # distributed logs every worker and client at INFO
        logging.getLogger("distributed").setLevel(logging.WARNING)
    if args.scheduler:
        return Client(args.scheduler, timeout="30s"), None
    n = args.workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _store(root: Path, rec: dict) -> None:
    """The client's copy of a record (and collected files) in ROOT/<config>/<seed>/."""
    folder = root / rec["config"] / rec["label"]
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in (rec.pop("files", None) or {}).items():
        target = folder / name
        if not (target.exists() and target.stat().st_size == len(data)):
            write_atomic(target, data)
    write_atomic(folder / RECORD, json.dumps(rec, indent=1) + "\n")


def _lost(task: dict, exc: BaseException) -> dict:
    """The record of a flight whose task never returned (Dask gave up on it, or it raised)."""
    from distributed import KilledWorker

    verdict = "worker-died" if isinstance(exc, KilledWorker) else "error"
    return {"config": task["config"], "seed": task["seed"], "label": task["label"], "verdict": verdict, "rc": None,
            "wall_s": None, "cpu_s": None, "host": None, "argv": task["argv"], "metrics": None, "extra": {},
            "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:300]}


def _copy_planned(flights: list[Flight], plan: dict[str, Path], root: Path, spec: CampaignSpec,
                  sources: list[Path], stream: TextIO) -> None:
    """Copy ``flights`` from their sources in ``plan`` (--reuse) into ROOT and say so, naming the
    commits that flew them when they are not this code's (--reuse is for roots flown by the same
    flight code)."""
    if not flights:
        return
    commits = {str(copy_flight(plan[f.key], make_task(f, root, spec.timeout_s, False)).get("commit")) for f in flights}
    print(f"campaign {spec.name}: {len(flights)} flights copied from {', '.join(map(str, sources))} (--reuse)",
          file=stream, flush=True)
    other = sorted(c for c in commits if c != str(source_commit()))
    if other:
        print(f"campaign {spec.name}: copied flights were flown by {', '.join(other)}, this code is "
              f"{source_commit()}: check that their flight code is this one (git diff)", file=stream, flush=True)


def run_campaign(args: argparse.Namespace, spec: CampaignSpec, root: Path, stream: TextIO,
                 scenarios: dict | None = None) -> int:
    """Fly (or copy, --reuse) every flight of the spec that ROOT lacks; ``scenarios``: config name
    -> resolved Scenario (:func:`check_scenarios`), needed with --reuse."""
    flights = spec.flights()
    if args.configs:
        flights = [f for f in flights if re.search(args.configs, f.config.name)]
    worker_root = Path(args.worker_root) if args.worker_root else root
    todo = [f for f in flights if not (args.resume and finished(read_record(root / f.config.name / f.label)))]
    plan = reuse_plan(todo, scenarios, reusable_flights(args.reuse), root) if args.reuse else {}
    if args.dry_run:
        for f in todo:
            if f.key in plan:
                print(f"reuse {plan[f.key]} -> {root / f.config.name / f.label}", file=stream)
            else:
                print("skyservo " + " ".join(make_task(f, worker_root, spec.timeout_s, False)["argv"]), file=stream)
        print(f"campaign: {len(todo) - len(plan)} of {len(flights)} flights to fly"
              + (f", {len(plan)} to copy (--reuse)" if args.reuse else ""), file=stream)
        return 0
    root.mkdir(parents=True, exist_ok=True)
    write_atomic(root / "spec.toml", _merged_spec_text(root, spec))
    interrupted = False
    try:
        _copy_planned([f for f in todo if f.key in plan], plan, root, spec, args.reuse, stream)
    except KeyboardInterrupt:
        interrupted = True
        stream.write("\ncampaign: interrupted while copying (--reuse)\n")
    todo = [f for f in todo if f.key not in plan]
    resumed = len(flights) - len(todo) - len(plan)
    tasks = [] if interrupted else [make_task(f, worker_root, spec.timeout_s, bool(args.collect)) for f in todo]
    progress = ProgressLine(len(flights), len(flights) - len(todo), _progress_tty(args.no_progress, stream), stream,
                            copied=len(plan))
    if tasks:
        from distributed import as_completed

        client, cluster = _client(args)
        copied_text = f", {len(plan)} copied" if plan else ""
        try:
            print(f"campaign {spec.name}: {len(tasks)} flights to fly ({resumed} resumed{copied_text}) on "
                  f"{len(client.scheduler_info()['workers'])} workers of {client.scheduler.address}; root {root}",
                  file=stream, flush=True)
            # As many flights in the cluster as it has worker threads, handed out in spec order
            # (seed-major), so a campaign stopped early has whole seeds. (Submitting every flight
            # at once with Dask priorities did not keep that order: on 2026-12-17 the scheduler
            # flew seeds 10-12 of some configurations before seeds 4-9 of others.)
            pending = list(tasks)
            futures: dict = {}
            running = as_completed()

            def hand_out() -> None:
                free = max(1, sum(client.nthreads().values())) - len(futures)
                for _ in range(min(free, len(pending))):
                    t = pending.pop(0)
                    fut = client.submit(fly_task, t, key=f"flight-{t['config']}-{t['label']}-{time.time_ns()}",
                                        pure=False)
                    futures[fut] = t
                    running.add(fut)

            hand_out()
            for fut in running:
                task = futures.pop(fut)
                try:
                    rec = fut.result()
                except Exception as exc:   # KilledWorker after Dask's retries, or a task that raised
                    rec = _lost(task, exc)
                _store(root, rec)
                progress.update(rec)
                hand_out()
        except KeyboardInterrupt:
            interrupted = True
            stream.write("\ncampaign: interrupted; stopping the flights in progress\n")
        finally:
            progress.close()
            try:
                client.close()
                if cluster is not None:
                    cluster.close()
            except Exception:   # the cluster going down with the interruption
                pass
    records = collect_records(root, spec)
    write_outputs(root, spec, records, len(spec.flights()))
    bad = [r for r in records if r.get("verdict") != "ok"]
    print(f"campaign {spec.name}: {len(records)}/{len(spec.flights())} flights have a result, {len(bad)} not ok; "
          f"results in {root / 'results.csv'}, {root / 'summary.md'}", file=stream)
    if interrupted:
        return 130
    return 1 if bad or len(records) < len(flights) else 0


def main(args: argparse.Namespace) -> int:
    spec = load_spec(args.spec)
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers} must be >= 1")
    if args.workers is not None and args.scheduler:
        raise ConfigError("--workers starts a LocalCluster; it cannot go with --scheduler (the cluster's workers fly)")
    if args.configs:
        try:
            pattern = re.compile(args.configs)
        except re.error as exc:
            raise ConfigError(f"--configs {args.configs!r}: not a regular expression ({exc})") from None
        if not any(pattern.search(c.name) for c in spec.configs):
            raise ConfigError(f"--configs {args.configs!r} matches none of {', '.join(c.name for c in spec.configs)}")
    root = (args.root if args.root is not None else Path("runs") / f"campaign-{spec.name}").absolute()
    if args.report_only:
        if not root.is_dir():
            raise ConfigError(f"--root {str(root)!r} does not exist: nothing to report")
        records = collect_records(root, spec)
        write_outputs(root, spec, records, len(spec.flights()))
        print(f"campaign {spec.name}: {len(records)}/{len(spec.flights())} flights reported into {root}", file=sys.stderr)
        return 0
    if args.configs:
        from dataclasses import replace
        scenarios = check_scenarios(replace(spec, configs=tuple(c for c in spec.configs if pattern.search(c.name))))
    else:
        scenarios = check_scenarios(spec)
    args.reuse = [other.absolute() for other in args.reuse]
    for other in args.reuse:
        if not other.is_dir():
            raise ConfigError(f"--reuse {str(other)!r}: not a folder (a campaign's root)")
        if other == root:
            raise ConfigError(f"--reuse {str(other)!r} is --root itself; --resume keeps its flights")
    if not args.dry_run:
        _check_root(root, spec, args.resume)
    if not args.dry_run:
        import distributed  # noqa: F401  (a missing extra: the one-line message before anything starts)
    previous = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)   # `kill PID` of a nohup'ed campaign
    try:
        return run_campaign(args, spec, root, sys.stderr, scenarios)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _sigterm_as_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
