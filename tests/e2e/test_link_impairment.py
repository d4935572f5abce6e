"""`skyservo run` over an impaired companion link: 10 % loss each direction, 10 ms delay, 20 ms
jitter and 5 % of the camera frames dropped (docs/reliability.md), a 10 s flight of the
paper-fov80 scenario with the wind window moved into it (5..10 s), flown twice with one seed.

Read back from the plant's flight.tlog and metrics.json: no failsafe, OFFBOARD held, all four
markers in view from the first offboard sample on, the impairment counts in plant.log, lost
setpoints and dropped frames costing no lockstep timeout, and the two runs bit-identical
(LOCAL_POSITION_NED) while lockstep held. As in tests/e2e/test_run.py, a process stalled for
longer than the plant's bounded wait (a loaded machine) ends lockstep there: the comparison
stops at the first logged timeout, and such a stall is printed (a timeout per lost setpoint,
the failure this guards against, would be dozens).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from harness import tlog_messages

pytestmark = pytest.mark.e2e

DURATION_S = 10.0
IMPAIRED = ["link.loss=0.1", "link.delay_ms=10", "link.jitter_ms=20", "camera.frame_drop=0.05",
            "wind.start=5", "wind.end=10", "wind.turbulence_scale=0.2"]
VEHICLE_COMPID = 1


def _run(out: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    args = [sys.executable, "-m", "skyservo.cli", "run", "--scenario", "paper-fov80", "--duration", str(DURATION_S),
            "--seed", "3", "--no-progress", "--out", str(out)]
    for o in IMPAIRED:
        args += ["--set", o]
    return subprocess.run(args, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300, env=env)


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    outs = []
    for name in ("a", "b"):
        out = tmp_path_factory.mktemp("impaired") / name
        proc = _run(out)
        assert proc.returncode == 0, proc.stderr[-4000:]
        outs.append(out)
    return outs


def _positions(msgs):
    return [(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz) for m in msgs
            if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcComponent() == VEHICLE_COMPID]


def test_impaired_link_no_failsafe_target_kept(flights):
    out = flights[0]
    msgs = tlog_messages(out / "flight.tlog")
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == VEHICLE_COMPID]
    assert not [t for t in texts if re.match(r"^(Failsafe|Guided timeout)", t, re.I)], texts
    m = json.loads((out / "metrics.json").read_text())
    assert m["crashed"] is False
    assert m["fov_retention"] == 1.0
    assert m["offboard_time_s"] >= DURATION_S - 2.5      # engaged after ~1.3 s and kept
    log = (out / "plant.log").read_text()
    counts = re.search(r"link impairment (\{.*\})", log)
    assert counts is not None, "the plant did not wrap the companion link"
    c = eval(counts.group(1), {})   # the dict the plant logs
    for d in ("downlink", "uplink"):
        assert c[d]["lost"] > 0 and abs(c[d]["lost"] / c[d]["offered"] - 0.1) < 0.03, c
        assert c[d]["delayed"] == c[d]["offered"] - c[d]["lost"]      # every survivor waited >= 10 ms
    assert abs(c["frames_dropped"] / (DURATION_S * 50) - 0.05) < 0.025, c
    stalls = _timeouts_ms(out)
    if stalls:
        print(f"lockstep timeouts (stalled processes) at {stalls} ms")
    assert len(stalls) <= max(1, c["uplink"]["lost"] // 20), (stalls, c["uplink"]["lost"])


def _timeouts_ms(out: Path) -> list[float]:
    return [float(x) * 1000.0 for x in re.findall(r"lockstep: no setpoint for the frame at t = ([0-9.]+) s",
                                                 (out / "plant.log").read_text())]


def test_impaired_runs_with_the_same_seed_are_bit_identical(flights):
    a, b = (_positions(tlog_messages(f / "flight.tlog")) for f in flights)
    assert len(a) == len(b) == int(DURATION_S * 50) + 1
    cut = min([math.inf] + [t - 20.0 for f in flights for t in _timeouts_ms(f)])
    if math.isfinite(cut):
        print(f"lockstep broken by a stall at {cut + 20:.0f} ms: comparing before it")
    first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y and x[0] < cut), None)
    assert first is None, f"first difference at time_boot_ms {a[first][0]}: {a[first]} != {b[first]}"
    assert cut > 5000.0, "lockstep broke in the first 5 s: nothing to compare"


PX4_OFFBOARD_MAIN = 6


def test_a_2_s_outage_fires_the_failsafe_and_the_companion_re_engages(tmp_path):
    """A total outage of the companion link from 5 to 7 s of a 14 s calm flight: the plant's
    offboard-loss failsafe fires (COM_OF_LOSS_T 1 s after the last setpoint), the vehicle holds,
    and when the link is back the companion re-engages (its STATUSTEXT, OFFBOARD again, tracking
    to the end). The run's verdict says failsafe (exit 4). On the old companion the hold after the
    outage read as a pilot takeover and OFFBOARD never came back."""
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    out = tmp_path / "outage"
    args = [sys.executable, "-m", "skyservo.cli", "run", "--scenario", "paper-fov80", "--duration", "14",
            "--no-progress", "--out", str(out), "--set", "wind.enabled=false",
            "--set", "link.outage_start_s=5", "--set", "link.outage_s=2"]
    proc = subprocess.run(args, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 4, proc.stderr[-4000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["verdict"] == "failsafe" and [f["kind"] for f in m["failsafes"]] == ["offboard_lost"]
    t_fs = m["failsafes"][0]["time_s"]
    assert 5.9 <= t_fs <= 6.1, t_fs                    # last setpoint just before 5 s, + 1 s
    msgs = tlog_messages(out / "flight.tlog")
    modes = [((hb.custom_mode >> 16) & 0xFF) for hb in msgs
             if hb.get_type() == "HEARTBEAT" and hb.get_srcComponent() == VEHICLE_COMPID]
    # OFFBOARD, then not (the failsafe hold), then OFFBOARD again: re-engaged
    runs = [k for i, k in enumerate(modes) if i == 0 or modes[i - 1] != k]
    assert runs.count(PX4_OFFBOARD_MAIN) == 2 and runs[-1] == PX4_OFFBOARD_MAIN, runs
    comp_log = (out / "companion.log").read_text()
    assert "re-engaging (1/3)" in comp_log
    assert m["offboard_time_s"] > 14.0 - 2.0 - 2.0 - 1.5   # engaged ~1.3 s, lost 5.0..~8.2 s
