"""`skyservo campaign` end to end on dask.distributed: a LocalCluster, a real `dask scheduler` with
`dask worker` processes, an interrupted campaign resumed, a worker killed mid-flight.

Every flight is a real `skyservo run` of 10 s (the wind window moved inside it). The oracles are
the flights' own files: each folder's scenario.toml is the one its (configuration, seed) resolves
to, each record's metrics are recomputed from its flight.tlog, one flight per worker process at
a time (the records' wall-clock spans), the records' worker PIDs are the worker processes the test
started, a resumed campaign leaves a finished flight's files untouched, a killed worker's flight
is flown again by the other worker and no process of the killed attempt is left.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from flightcore.config import dump_scenario, load_scenario, with_seed  # noqa: E402
from skyservo.campaign import lockstep_lost  # noqa: E402
from skyservo.campaign_spec import load_spec  # noqa: E402
from skyservo.campaign_summary import verdict_counts  # noqa: E402

# Under load (seven jobs on two cores) a 10 s flight has taken 210 s of wall time: generous bounds.
pytestmark = [pytest.mark.e2e, pytest.mark.timeout(2400)]

SKYSERVO = [sys.executable, "-m", "skyservo.cli"]
DASK = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
DASK_WORKER = [sys.executable, "-m", "distributed.cli.dask_worker"]
FLIGHT_S = 10.0
WIND = {"wind.start": 6.0, "wind.end": 9.0}
SETS = {"proof": {"outer.adaptive_law": "proof"}, "printed": {"outer.adaptive_law": "printed"},
        "same": {"outer.adaptive_law": "proof"},                                  # proof under another name
        "other": {"outer.adaptive_law": "proof", "wind.turbulence_scale": 0.5}}   # one key differs
WAIT_S = 1500.0
SETS_FLOWN = ("proof", "printed")


def write_spec(path: Path, configs=("proof", "printed"), seeds=(1, 2)) -> Path:
    lines = ['name = "e2e"', f"duration = {FLIGHT_S}", f"seeds = {list(seeds)}"]
    for c in configs:
        sets = ", ".join(f'"{k}" = {v!r}' if not isinstance(v, str) else f'"{k}" = "{v}"'
                         for k, v in {**SETS[c], **WIND}.items())
        lines += ["[[config]]", f'name = "{c}"', f"set = {{ {sets} }}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def env() -> dict:
    return {k: v for k, v in os.environ.items() if k != "CI"}


def exit_code(root: Path) -> int:
    """What the campaign must exit with: 0 when every flight's verdict is ok, else 1."""
    return 0 if all(r["verdict"] == "ok" for r in records(root).values()) else 1


def campaign(*args: str, timeout_s: float = WAIT_S) -> subprocess.CompletedProcess:
    return subprocess.run([*SKYSERVO, "campaign", *args], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=timeout_s, env=env())


def records(root: Path) -> dict[str, dict]:
    return {f"{p.parent.parent.name}/{p.parent.name}": json.loads(p.read_text()) for p in root.glob("*/*/record.json")}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, what: str, timeout_s: float = WAIT_S, proc: subprocess.Popen | None = None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: the process ended first ({proc.returncode}): {proc.stderr.read()[-3000:]}")
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def processes_mentioning(text: str) -> list[int]:
    """PIDs of live processes whose command line contains ``text``."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next((ln for ln in (p / "status").read_text().splitlines() if ln.startswith("State:")), "")
        except OSError:
            continue
        if text in cmd and "zombie" not in state:
            out.append(int(p.name))
    return out


def check_flights(root: Path, want: set[str]) -> dict[str, dict]:
    """Every wanted flight has a record carrying its run's own verdict, whose folder holds the
    scenario its (config, seed) resolves to and whose metrics are those of its flight.tlog; at
    least one flight reached its end, and each that did has the extras of a full flight.

    A flight may fail by itself (the record is then a row with its verdict and why): under load
    (seven jobs on two cores) `skyservo run` has called flights child-failed whose plant was slow
    to start (the companion's 60 s heartbeat wait) or to exit (3 s); docs/comparison.md §Verdicts.
    """
    from skyservo.metrics import compute_metrics

    recs = records(root)
    assert set(recs) == want
    reached = 0
    for key, rec in recs.items():
        config, label = key.split("/")
        folder = root / config / label
        assert (rec["config"], rec["label"], rec["seed"]) == (config, label, int(label))
        assert rec["verdict"] == json.loads((folder / "metrics.json").read_text())["verdict"]
        assert (rec["verdict"] == "ok") == (rec["rc"] == 0) and (rec["error"] is None) == (rec["verdict"] == "ok")
        if rec["verdict"] != "ok":
            assert rec["error"].startswith("skyservo run: FAILED (exit 1)"), rec["error"]
        sets = [f"{k}={v}" for k, v in {**SETS[config], **WIND}.items()] + [f"duration={FLIGHT_S}"]
        scenario = with_seed(load_scenario("paper", sets), int(label))
        assert (folder / "scenario.toml").read_text() == dump_scenario(scenario)
        again = compute_metrics(folder / "flight.tlog", scenario)
        got = {k: v for k, v in rec["metrics"].items() if k not in ("failsafes", "verdict")}
        assert got == json.loads(json.dumps(again))
        assert rec["cpu_s"] > 0.5 and rec["wall_s"] > 1.0
        if rec["metrics"]["duration_s"] is not None and abs(rec["metrics"]["duration_s"] - FLIGHT_S) < 0.05:
            reached += 1
            assert rec["metrics"]["crashed"] is False
            assert rec["extra"]["gains"]["x"]["wind"] is not None        # the extras read the IBVS gains
    assert reached >= 1, {k: r["error"] for k, r in recs.items()}
    return recs


def check_outputs(root: Path, recs: dict[str, dict], spec: Path) -> None:
    rows = list(csv.DictReader((root / "results.csv").open()))
    assert sorted(f"{r['config']}/{r['label']}" for r in rows) == sorted(recs)
    for r in rows:
        rec = recs[f"{r['config']}/{r['label']}"]
        assert float(r["xy_err_rms_m.calm"]) == rec["metrics"]["xy_err_rms_m"]["calm"]
        assert r["verdict"] == rec["verdict"] and float(r["wall_s"]) == rec["wall_s"]
    summary = (root / "summary.md").read_text()
    configs = sorted({k.split("/")[0] for k in recs})
    n = {c: sum(1 for k in recs if k.startswith(c + "/")) for c in configs}
    for c in configs:
        verdicts = verdict_counts([v for k, v in recs.items() if k.startswith(c + "/")])
        assert any(ln.startswith(f"| `{c}` | {n[c]} | {verdicts} | 0 |") for ln in summary.splitlines()), summary
    pngs = sorted(root.glob("box-*.png"))
    assert {p.name for p in pngs} >= {"box-xy_err_rms_m-wind.png", "box-target_in_view.png"}
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    resolved = load_spec(root / "spec.toml")
    assert [f.key for f in resolved.flights()] == [f.key for f in load_spec(spec).flights()]


def spans_by_pid(recs: dict[str, dict]) -> dict[int, list[tuple[float, float]]]:
    out: dict[int, list[tuple[float, float]]] = {}
    for rec in recs.values():
        out.setdefault(rec["pid"], []).append((rec["started"], rec["ended"]))
    return out


def test_local_cluster_two_configs_two_seeds(tmp_path):
    spec = write_spec(tmp_path / "spec.toml")
    root = tmp_path / "root"
    r = campaign(str(spec), "--root", str(root), "--workers", "2")
    assert r.returncode == exit_code(root), r.stderr[-3000:]
    want = {f"{c}/{s}" for c in ("proof", "printed") for s in (1, 2)}
    recs = check_flights(root, want)
    check_outputs(root, recs, spec)
    spans = spans_by_pid(recs)
    assert len(spans) == 2                                  # both worker processes flew
    for pid, s in spans.items():                            # one flight per worker process at a time
        s.sort()
        assert all(a[1] <= b[0] for a, b in zip(s, s[1:])), (pid, s)
    first = [s[0] for s in spans.values()]
    assert max(a for a, _ in first) < min(b for _, b in first)   # the two workers flew side by side
    # handed out seed-major: both seed-1 flights start before either seed-2 flight
    assert max(recs[f"{c}/1"]["started"] for c in SETS_FLOWN) < min(recs[f"{c}/2"]["started"] for c in SETS_FLOWN)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("campaign: ")]
    assert [ln.split(",")[0] for ln in lines] == [f"campaign: {i}/4 done" for i in range(1, 5)]
    assert "\r" not in r.stderr                             # plain lines when stderr is not a terminal
    # a root with flights is not flown over without --resume
    again = campaign(str(spec), "--root", str(root), "--workers", "1", timeout_s=120)
    assert again.returncode == 2 and "give --resume" in again.stderr and len(again.stderr.strip().splitlines()) == 1
    # --reuse: a flight of another campaign with the same resolved scenario is copied, not flown
    spec2 = write_spec(tmp_path / "spec2.toml", configs=("same", "other"))
    root2 = tmp_path / "root2"
    copied = {s for s in (1, 2) if recs[f"proof/{s}"]["verdict"] in ("ok", "failsafe")
              and not lockstep_lost(root / "proof" / str(s))}            # what is the flight's own
    dry = campaign(str(spec2), "--root", str(root2), "--reuse", str(root), "--dry-run", timeout_s=120)
    assert dry.returncode == 0, dry.stderr
    said = dry.stderr.splitlines()
    assert sorted(ln for ln in said if ln.startswith("reuse ")) == sorted(
        f"reuse {root / 'proof' / str(s)} -> {root2 / 'same' / str(s)}" for s in copied)
    flown = sorted(ln.split("--out ")[1].split()[0] for ln in said if ln.startswith("skyservo run "))
    assert flown == sorted([str(root2 / "other" / "1"), str(root2 / "other" / "2")]
                           + [str(root2 / "same" / str(s)) for s in (1, 2) if s not in copied])
    r2 = campaign(str(spec2), "--root", str(root2), "--reuse", str(root), "--configs", "^same$", "--workers", "1")
    assert r2.returncode == exit_code(root2), r2.stderr[-3000:]
    assert (f"{len(copied)} flights copied from {root} (--reuse)" in r2.stderr) == bool(copied), r2.stderr
    recs2 = check_flights(root2, {"same/1", "same/2"})
    rows = {r["label"]: r for r in csv.DictReader((root2 / "results.csv").open())}
    for s in (1, 2):
        rec, folder = recs2[f"same/{s}"], root2 / "same" / str(s)
        assert rec["argv"][rec["argv"].index("--out") + 1] == str(folder)
        if s in copied:
            src = root / "proof" / str(s)
            assert rec["reused_from"] == rows[str(s)]["reused_from"] == str(src)
            assert (folder / "flight.tlog").read_bytes() == (src / "flight.tlog").read_bytes()
            assert rec["metrics"] == recs[f"proof/{s}"]["metrics"] and rec["pid"] == recs[f"proof/{s}"]["pid"]
        else:
            assert rec.get("reused_from") is None


@pytest.fixture
def scheduler(tmp_path):
    """A `dask scheduler` on 127.0.0.1 (free port) that ends by itself when idle; workers are
    added with ``start_worker()`` (`dask worker --no-nanny`, one thread) and die with it."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    sched = subprocess.Popen([*DASK, "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                              "--idle-timeout", "600"], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=open(tmp_path / "scheduler.log", "wb"), env=env())
    procs.append(sched)

    def start_worker(name: str) -> subprocess.Popen:
        w = subprocess.Popen([*DASK_WORKER, address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                              "--host", "127.0.0.1", "--name", name, "--death-timeout", "30"],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=open(tmp_path / f"worker-{name}.log", "wb"), env=env())
        procs.append(w)
        wait_for(lambda: "Registered to" in (tmp_path / f"worker-{name}.log").read_text(errors="replace"),
                 f"worker {name} registered", 120, w)
        return w

    try:
        yield address, start_worker
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_scheduler_and_workers_as_separate_processes(tmp_path, scheduler):
    address, start_worker = scheduler
    workers = [start_worker("a"), start_worker("b")]
    spec = write_spec(tmp_path / "spec.toml")
    root = tmp_path / "root"
    r = campaign(str(spec), "--root", str(root), "--scheduler", address, "--collect", "tlogs")
    assert r.returncode == exit_code(root), r.stderr[-3000:]
    assert f"on 2 workers of {address}" in r.stderr
    recs = check_flights(root, {f"{c}/{s}" for c in ("proof", "printed") for s in (1, 2)})
    check_outputs(root, recs, spec)
    assert {rec["pid"] for rec in recs.values()} == {w.pid for w in workers}
    assert all(w.poll() is None for w in workers)           # the campaign leaves the cluster running


def test_a_killed_workers_flight_is_flown_by_another(tmp_path, scheduler):
    address, start_worker = scheduler
    a = start_worker("a")
    spec = write_spec(tmp_path / "spec.toml", configs=("proof",), seeds=(1, 2))
    root = tmp_path / "root"
    proc = subprocess.Popen([*SKYSERVO, "campaign", str(spec), "--root", str(root), "--scheduler", address],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env())
    try:
        def flying():
            for f in root.glob("proof/*/flight.tlog"):
                if f.stat().st_size > 20000 and not (f.parent / "record.json").exists():
                    return f.parent
            return None
        folder = wait_for(flying, "worker a in flight", proc=proc)
        attempt = processes_mentioning(str(folder))
        assert attempt                                      # skyservo run, plant, companion of a's attempt
        b = start_worker("b")
        killed_at = time.time()
        a.send_signal(signal.SIGKILL)
        a.wait(10)
        out, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == exit_code(root), err[-3000:]
    recs = check_flights(root, {"proof/1", "proof/2"})
    killed = recs[f"proof/{folder.name}"]
    assert killed["pid"] == b.pid and killed["started"] > killed_at
    assert not [p for p in attempt if p in processes_mentioning(str(folder))]   # nothing of a's attempt is left


def test_resume_after_an_interruption_reflies_nothing_finished(tmp_path):
    spec = write_spec(tmp_path / "spec.toml", configs=("proof",), seeds=(1, 2))
    root = tmp_path / "root"
    proc = subprocess.Popen([*SKYSERVO, "campaign", str(spec), "--root", str(root), "--workers", "1"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env())
    try:
        wait_for(lambda: (root / "proof/1/record.json").exists(), "the first flight's record", proc=proc)
        wait_for(lambda: (root / "proof/2/flight.tlog").exists(), "the second flight started", proc=proc)
        first = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (root / "proof/1").iterdir()}
        record1 = (root / "proof/1/record.json").read_text()
        interrupted_at = time.time()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err[-3000:]
    rows = list(csv.DictReader((root / "results.csv").open()))
    assert [(r["config"], r["label"]) for r in rows] == [("proof", "1")]       # what finished is reported
    assert not (root / "proof/2/record.json").exists()
    wait_for(lambda: not processes_mentioning(str(root / "proof/2")), "the interrupted flight's processes gone", 30)
    r = campaign(str(spec), "--root", str(root), "--workers", "1", "--resume")
    assert r.returncode == exit_code(root), r.stderr[-3000:]
    assert "1 flights to fly (1 resumed)" in r.stderr
    recs = check_flights(root, {"proof/1", "proof/2"})
    assert (root / "proof/1/record.json").read_text() == record1
    assert {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (root / "proof/1").iterdir()} == first
    assert recs["proof/2"]["started"] > interrupted_at
