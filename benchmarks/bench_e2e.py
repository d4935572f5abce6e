"""End-to-end benchmark: the paper scenario in lockstep, plant and companion as two processes.

Run from the repository root:

    .venv/bin/python benchmarks/bench_e2e.py [--duration S] [--renderer fast --renderer pybullet]
        [--profile py-spy|cprofile] [--out DIR] [--json FILE] [--write docs/performance.md [--tag NAME]]

For each renderer (default: ``fast`` and ``pybullet``, 640x480, the paper scenario, 80 s, lockstep,
the scenario's seeds) it starts ``skyservo plant --wait-for-companion`` and ``skyservo companion``
exactly as ``skyservo run`` does (same command lines, :func:`skyservo.run.child_commands`), plus
``--stage-stats FILE`` so each process sums ``time.perf_counter`` intervals per stage and writes
them at exit. It prints and writes (``--json``; ``--write`` replaces the generated block named
``--tag`` inside the "## End to end" section of docs/performance.md, the rest of the file stays):

* RTF: simulated seconds per wall second of the plant's loop (after the hold at t = 0) and from
  the tlog (``skyservo.metrics``, what ``skyservo run`` reports);
* the companion's frame -> setpoint time (zenoh reception to SET_ATTITUDE_TARGET sent):
  median / p99 / max, and how often the ROI detection answered / fell back to the full frame;
* per-stage wall time in each process [ms per frame]. Plant: render, zenoh_publish (target +
  frame), physics, inner_loop, telemetry (truth + MAVLink pack/send + tlog), mavlink_rx (poll and
  parse), modes, lockstep_wait, pace. Companion: wait_frame (zenoh receive), mavlink_rx (parse),
  wait_attitude, detection, features_motion (features + relative motion), engage_law (engage
  machine + outer loop), mavlink_setpoint, mavlink_signals, setpoint_to_next_frame.

* CPU time per frame of each process's main thread and of zenoh's threads (user + system from
  /proc, Linux only) against what the cores give per frame at the measured pace.

``--profile py-spy`` attaches py-spy (``pip install py-spy`` into .venv, measurement only) to
both processes and lists the functions most often on top of the stack inside each loop;
``--profile cprofile`` runs both under cProfile (slow; the stage numbers then include its
overhead). It is a script, not a test: numbers depend on the machine and on whatever else runs
on it; compare them as ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import pstats
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flightcore import mavlink_env  # noqa: E402

mavlink_env.configure()

from flightcore.config import dump_scenario, load_scenario  # noqa: E402
from skyservo.run import Ports, child_commands, free_port, stop  # noqa: E402

SECTION = "## End to end"
CPU_SAMPLE_S = 0.1   # [s] between reads of the children's per-thread CPU times (/proc)
# py-spy stacks that belong to each process's loop (function name as py-spy prints it).
LOOPS = {"plant": ("PlantLoop.run (",), "companion": ("Companion.process (", "Companion.next_frame (")}


def thread_cpu_s(pid: int) -> dict[str, tuple[str, float]]:
    """CPU time (user + system) [s] of each thread of a process from /proc, by thread id, with
    its group: "main" (the Python main thread), "zenoh" (zenoh's runtime threads: rx-, tx-,
    net-, app-, acc-...) or "other"; {} when the process is gone."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, tuple[str, float]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        group = "main" if tid == str(pid) else ("zenoh" if re.match(r"(rx|tx|net|app|acc)-\d", comm) else "other")
        out[tid] = (group, (int(fields[11]) + int(fields[12])) / tick)
    return out


def cpu_per_frame(samples: list[tuple[float, dict]], window: tuple[float, float], frame_s: float) -> dict:
    """CPU [ms] per frame by thread group from (wall time, thread_cpu_s) samples: each thread's
    CPU between its first and last sample inside ``window`` (the loop), summed per group, over
    the time between the window's first and last samples, times the wall time of one frame
    ``frame_s``. Threads that start or end inside the window count for the part they were seen."""
    inside = [(t, c) for t, c in samples if window[0] <= t <= window[1] and c]
    if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
        return {}
    first: dict[str, tuple[str, float]] = {}
    last: dict[str, tuple[str, float]] = {}
    for _, c in inside:
        for tid, v in c.items():
            first.setdefault(tid, v)
            last[tid] = v
    span = inside[-1][0] - inside[0][0]
    out: dict[str, float] = {}
    for tid, (group, cpu1) in last.items():
        out[group] = out.get(group, 0.0) + 1e3 * (cpu1 - first[tid][1]) / span * frame_s
    return out


def markers(tag: str) -> tuple[str, str]:
    """Begin / end comments around one generated block (one block per --tag)."""
    return f"<!-- bench_e2e:begin {tag} -->", f"<!-- bench_e2e:end {tag} -->"


def _profiled(cmd: list[str], prof: Path) -> list[str]:
    """The same command line under cProfile (``python -m cProfile -o PROF -m skyservo.cli ...``)."""
    assert cmd[1:3] == ["-m", "skyservo.cli"], cmd
    return [cmd[0], "-m", "cProfile", "-o", str(prof)] + cmd[1:]


def fly_once(renderer: str, duration: float, out: Path, profile: str | None, overrides: list[str],
             wall_timeout_s: float) -> dict:
    """One lockstep flight; returns the numbers of both processes."""
    sc = load_scenario("paper", [f"duration={duration!r}", f"camera.renderer={renderer}", *overrides])
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.toml").write_text(dump_scenario(sc))
    ports = Ports(free_port(), free_port(), free_port(socket.SOCK_STREAM))
    cmds = child_commands(out, ports, realtime=False)
    procs: dict[str, subprocess.Popen] = {}
    spies: list[subprocess.Popen] = []
    stats = {name: out / f"{name}-stages.json" for name in cmds}
    for name, p in stats.items():
        p.unlink(missing_ok=True)
    cpu_samples: list[tuple[float, dict]] = []
    plant_end = None
    wall0 = time.monotonic()
    try:
        for name in ("plant", "companion"):
            cmd = cmds[name] + ["--stage-stats", str(stats[name])]
            if profile == "cprofile":
                cmd = _profiled(cmd, out / f"{name}.prof")
            with open(out / f"{name}.stderr", "wb") as err:
                procs[name] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=err,
                                               env=dict(os.environ, PYTHONUNBUFFERED="1"))
            if profile == "py-spy":
                spy = Path(sys.executable).with_name("py-spy")
                spies.append(subprocess.Popen([str(spy), "record", "--pid", str(procs[name].pid), "--rate", "1000",
                                               "--nonblocking", "--format", "raw", "-o", str(out / f"{name}.spy")],
                                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                              stderr=subprocess.DEVNULL))
        while procs["plant"].poll() is None:
            if procs["companion"].poll() not in (None, 0):
                raise RuntimeError(f"companion died (exit {procs['companion'].returncode}); see {out}")
            if time.monotonic() - wall0 > wall_timeout_s:
                raise RuntimeError(f"no end after {wall_timeout_s:.0f} s of wall time; see {out}")
            cpu_samples.append((time.monotonic(), {n: thread_cpu_s(pr.pid) for n, pr in procs.items()}))
            time.sleep(CPU_SAMPLE_S)
        plant_end = time.monotonic()
    finally:
        for name in ("plant", "companion"):
            if name in procs:
                stop(procs[name])
        for spy in spies:
            try:
                spy.wait(30)
            except subprocess.TimeoutExpired:
                stop(spy)
    wall = time.monotonic() - wall0
    from skyservo.metrics import compute_metrics

    metrics = compute_metrics(out / "flight.tlog", sc)
    res = {"renderer": renderer, "duration_s": duration, "wall_s": wall, "rtf_tlog": metrics.get("rtf"),
           "offboard_time_s": metrics.get("offboard_time_s"), "fov_retention": metrics.get("fov_retention"),
           "plant_exit": procs["plant"].returncode, "out": str(out)}
    for name, p in stats.items():
        res[name] = json.loads(p.read_text()) if p.exists() else None
    pl = res.get("plant") or {}
    if plant_end is not None and pl.get("loop_s") and pl.get("frames"):
        # The plant's loop ended within one sample of plant_end; its start is loop_s earlier.
        window = (plant_end - pl["loop_s"], plant_end)
        frame_s = pl["loop_s"] / pl["frames"]
        res["cpu_ms_per_frame"] = {
            name: cpu_per_frame([(t, c.get(name, {})) for t, c in cpu_samples], window, frame_s)
            for name in ("plant", "companion")}
        res["cpu_frame_wall_ms"] = 1e3 * frame_s
    if profile == "cprofile":
        res["profile"] = {name: top_functions(out / f"{name}.prof") for name in cmds}
    elif profile == "py-spy":
        res["profile"] = {name: top_sampled(out / f"{name}.spy", loop_marker=LOOPS[name]) for name in cmds}
    return res


def top_functions(prof: Path, n: int = 12) -> list[tuple[str, float, int]]:
    """(function, own time [s], calls) of the n functions with the most own time."""
    if not prof.exists():
        return []
    st = pstats.Stats(str(prof))
    rows = []
    for (file, line, func), (cc, nc, tt, ct, callers) in st.stats.items():  # type: ignore[attr-defined]
        short = re.sub(r".*/(site-packages|lib/python3\.\d+|main)/", "", file)
        rows.append((f"{short}:{line}({func})", tt, nc))
    rows.sort(key=lambda r: -r[1])
    return rows[:n]


def top_sampled(raw: Path, n: int = 15, loop_marker: tuple[str, ...] = ()) -> list[tuple[str, float, int]]:
    """(function, share of the busy samples, samples) of the n functions most often on top of
    the stack in a py-spy raw (collapsed) profile (idle samples are not recorded)."""
    if not raw.exists():
        return []
    own: dict[str, int] = {}
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        if loop_marker and not any(mark in stack for mark in loop_marker):
            continue  # start-up, imports, shutdown
        top = stack.split(";")[-1]
        top = re.sub(r"\(/.*/(site-packages|lib/python3\.\d+|main)/", "(", top)
        own[top] = own.get(top, 0) + int(count)
        total += int(count)
    rows = sorted(own.items(), key=lambda kv: -kv[1])[:n]
    return [(func, cnt / max(1, total), cnt) for func, cnt in rows]


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"`nproc` = {os.cpu_count()}, CPU {cpu}; Python {platform.python_version()}; "
            f"1-min load average {load:.2f} at the start")


def print_result(r: dict) -> None:
    print(f"\n== renderer {r['renderer']}: {r['duration_s']:g} s simulated in {r['wall_s']:.1f} s of wall time "
          f"(tlog rtf {r['rtf_tlog']:.2f}), offboard {r['offboard_time_s']}, fov {r['fov_retention']}")
    for name in ("plant", "companion"):
        s = r.get(name)
        if not s:
            print(f"  {name}: no stage statistics")
            continue
        frames = max(1, s.get("frames", 1))
        extra = "".join(f", {k} {v:.3g}" for k, v in s.items() if k not in ("frames", "stages_s", "loop_s"))
        print(f"  {name}: {frames} frames, loop {s.get('loop_s', 0):.2f} s{extra}")
        for stage, sec in sorted(s["stages_s"].items(), key=lambda kv: -kv[1]):
            print(f"    {stage:<24} {1e3 * sec / frames:8.3f} ms/frame  ({sec:7.2f} s)")
    cpu = r.get("cpu_ms_per_frame")
    if cpu:
        total = sum(sum(g.values()) for g in cpu.values())
        parts = ", ".join(f"{n} {g}: {v:.2f}" for n, groups in cpu.items() for g, v in sorted(groups.items()))
        print(f"  CPU per frame [ms]: {parts}; total {total:.2f} of {os.cpu_count()} x "
              f"{r['cpu_frame_wall_ms']:.2f} ms of wall time per frame")
    for name, rows in (r.get("profile") or {}).items():
        print(f"  profile {name} (own time; cProfile: seconds, calls; py-spy: share, samples):")
        for func, tt, nc in rows:
            print(f"    {tt:7.3f} {nc:9d}  {func}")


def rtf_plant(r: dict) -> float:
    """Simulated seconds per wall second of the plant loop (after the hold at t = 0)."""
    s = r.get("plant") or {}
    return s.get("sim_s", 0.0) / s["loop_s"] if s.get("loop_s") else float("nan")


def markdown(results: list[dict], header: str, command: str, tag: str = "main") -> str:
    """The generated part of the "End to end" section."""
    begin, end = markers(tag)
    out = [begin, "", f"Generated by `{command}`. {header}", "",
           "| renderer | simulated [s] | wall [s] | RTF (plant loop) | RTF (tlog) | frame -> setpoint median / p99 / max [ms]"
           " | lockstep timeouts | ROI hits / fallbacks |",
           "|---|---:|---:|---:|---:|---|---:|---|"]
    for r in results:
        c, pl = r.get("companion") or {}, r.get("plant") or {}
        out.append(f"| {r['renderer']} | {r['duration_s']:g} | {r['wall_s']:.1f} | {rtf_plant(r):.1f} | "
                   f"{r['rtf_tlog']:.1f} | {c.get('frame_to_setpoint_ms_median', float('nan')):.2f} / "
                   f"{c.get('frame_to_setpoint_ms_p99', float('nan')):.2f} / "
                   f"{c.get('frame_to_setpoint_ms_max', float('nan')):.1f} | {pl.get('lockstep_timeouts', 0)} | "
                   f"{c.get('roi_hits', 0)} / {c.get('roi_fallbacks', 0)} |")
    cpu_rows = [r for r in results if r.get("cpu_ms_per_frame")]
    if cpu_rows:
        out += ["", "CPU time per frame during the loop [ms] (user + system, per thread from /proc, sampled every "
                f"{CPU_SAMPLE_S:g} s; zenoh = its runtime threads) against the wall time of a frame "
                f"times the {os.cpu_count()} cores:", "",
                "| renderer | plant main | plant zenoh | companion main | companion zenoh | other | total "
                "| wall per frame x cores | used |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in cpu_rows:
            c = r["cpu_ms_per_frame"]
            pm, pz = c["plant"].get("main", 0.0), c["plant"].get("zenoh", 0.0)
            cm, cz = c["companion"].get("main", 0.0), c["companion"].get("zenoh", 0.0)
            other = c["plant"].get("other", 0.0) + c["companion"].get("other", 0.0)
            total = pm + pz + cm + cz + other
            avail = r["cpu_frame_wall_ms"] * (os.cpu_count() or 1)
            out.append(f"| {r['renderer']} | {pm:.2f} | {pz:.2f} | {cm:.2f} | {cz:.2f} | {other:.2f} | {total:.2f} "
                       f"| {avail:.2f} | {100 * total / avail:.0f} % |")
    for r in results:
        for name in ("plant", "companion"):
            st = r.get(name)
            if not st:
                continue
            frames = max(1, st.get("frames", 1))
            out += ["", f"{r['renderer']}, {name} ({frames} frames, loop {st['loop_s']:.2f} s of wall time):", "",
                    "| stage | ms per frame | share of the loop |", "|---|---:|---:|"]
            for stage, sec in sorted(st["stages_s"].items(), key=lambda kv: -kv[1]):
                out.append(f"| {stage} | {1e3 * sec / frames:.3f} | {100 * sec / st['loop_s']:.0f} % |")
        for name, rows in (r.get("profile") or {}).items():
            out += ["", f"{r['renderer']}, {name}: top functions by own time (py-spy samples of the loop):", "",
                    "| function | share | samples |", "|---|---:|---:|"]
            out += [f"| `{f}` | {100 * share:.1f} % | {n} |" for f, share, n in rows]
    out += ["", end]
    return "\n".join(out)


def write_section(path: Path, generated: str, tag: str = "main") -> None:
    """Replace this tag's generated block inside "## End to end" (append it if missing)."""
    text = path.read_text() if path.exists() else "# Performance\n"
    begin, end = markers(tag)
    if begin in text and end in text:
        a, b = text.index(begin), text.index(end) + len(end)
        text = text[:a] + generated + text[b:]
    elif SECTION in text:  # at the end of the section (before the next "## " heading, if any)
        i = text.index(SECTION) + len(SECTION)
        nxt = text.find("\n## ", i)
        j = len(text) if nxt < 0 else nxt + 1
        text = text[:j].rstrip("\n") + "\n\n" + generated + "\n" + ("\n" + text[j:] if nxt >= 0 else "")
    else:
        text = text.rstrip("\n") + f"\n\n{SECTION}\n\n{generated}\n"
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=80.0, help="simulated seconds (default: 80, the full run)")
    p.add_argument("--renderer", action="append", choices=("fast", "pybullet"),
                   help="renderer(s) to run (default: fast and pybullet)")
    p.add_argument("--profile", choices=("cprofile", "py-spy"), help="profile both processes (py-spy: "
                   "sampling, attach by pid, needs `pip install py-spy` in the venv; cprofile: deterministic, slow)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, default=Path("/tmp/bench_e2e"), help="run folders go here")
    p.add_argument("--json", type=Path, help="write all results as JSON here")
    p.add_argument("--write", type=Path, metavar="MD", help="rewrite the generated block of the "
                   "'## End to end' section of this file (docs/performance.md)")
    p.add_argument("--tag", default="main", help="name of the generated block --write replaces (default: main)")
    p.add_argument("--wall-timeout", type=float, default=1800.0, help="give up a run after this many s")
    args = p.parse_args(argv)
    results = []
    header = machine()
    print(header)
    for renderer in args.renderer or ["fast", "pybullet"]:
        r = fly_once(renderer, args.duration, args.out / renderer, args.profile, args.overrides, args.wall_timeout)
        print_result(r)
        results.append(r)
    if args.json:
        args.json.write_text(json.dumps({"machine": header, "results": results}, indent=1) + "\n")
    if args.write:
        cmd = "python benchmarks/bench_e2e.py " + " ".join(argv if argv is not None else sys.argv[1:])
        write_section(args.write, markdown(results, header, cmd.strip(), args.tag), args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())
