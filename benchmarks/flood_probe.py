"""Floods and hijack against a running ``skyservo plant``: what comes back and what gets logged.

Starts ``python -m skyservo.cli plant`` (no camera, no zenoh, --realtime) with its two links on
free loopback ports, then, as the companion: 2000 PARAM_SETs with different unknown names,
2000 SET_MODEs with different unknown custom modes, and 2000 64-byte junk datagrams from
another local port. Prints, per phase, the STATUSTEXTs that reached the companion and GCS
links, the plant.log growth in bytes, and the datagrams the junk sender received back (the
reply-address hijack: must stay 0). Then the SYS_STATUS counters. docs/wire.md §8 has the rules;
the figures go in the reliability notes.

    .venv/bin/python benchmarks/flood_probe.py            # this tree
    PYTHONPATH=/tmp/old .venv/bin/python benchmarks/flood_probe.py   # another checkout
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = "ardupilotmega"
from pymavlink import mavutil  # noqa: E402

N = 2000


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def drain(conn, counts: dict, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
            if m.get_type() == "SYS_STATUS":
                counts["_sys_status"] = m


def main() -> int:
    out = Path(tempfile.mkdtemp(prefix="flood-probe-"))
    p_comp, p_gcs = free_port(), free_port()
    comp = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_comp}", source_system=1, source_component=191)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_gcs}", source_system=255, source_component=190)
    cmd = [sys.executable, "-m", "skyservo.cli", "plant", "--scenario", "paper", "--set", "wind.enabled=false",
           "--renderer", "none", "--zenoh-listen", "none", "--realtime", "--duration", "300",
           "--mavlink", f"udpout:127.0.0.1:{p_comp}", "--gcs", f"udpout:127.0.0.1:{p_gcs}", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = out / "plant.log"
    try:
        if comp.recv_match(type="HEARTBEAT", blocking=True, timeout=60) is None:
            print("no heartbeat from the plant")
            return 1
        comp.mav.heartbeat_send(18, 8, 0, 0, 4)
        c_cnt, g_cnt = {}, {}
        drain(comp, c_cnt, 1.0)
        drain(gcs, g_cnt, 0.2)
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk.bind(("127.0.0.1", 0))
        junk.setblocking(False)
        plant_addr = next(iter(comp.clients))   # the plant's companion-link socket
        phases = {
            "param_set": lambda i: comp.mav.param_set_send(1, 1, f"BOGUS{i:05d}".encode(), 1.0, 9),
            "set_mode": lambda i: comp.mav.set_mode_send(1, 1, 1000 + i),
            "junk": lambda i: junk.sendto(bytes(64), plant_addr),
        }
        print(f"| phase ({N} each) | STATUSTEXT sent (flight.tlog) | received companion | received GCS "
              "| plant.log bytes | datagrams to junk sender |")
        print("|---|---|---|---|---|---|")
        rows = []
        for name, send in phases.items():
            size0 = log.stat().st_size if log.exists() else 0
            t0 = time.time()
            c_cnt, g_cnt = {}, {}
            for i in range(N):
                send(i)
                if i % 50 == 0:
                    drain(comp, c_cnt, 0.0)
                    drain(gcs, g_cnt, 0.0)
                time.sleep(0.0005)
            drain(comp, c_cnt, 1.5)
            drain(gcs, g_cnt, 0.2)
            got_junk = 0
            while True:
                try:
                    junk.recvfrom(65535)
                    got_junk += 1
                except BlockingIOError:
                    break
            size1 = log.stat().st_size if log.exists() else 0
            rows.append((name, t0, time.time(), c_cnt.get("STATUSTEXT", 0), g_cnt.get("STATUSTEXT", 0),
                         size1 - size0, got_junk))
        c_cnt = {}
        drain(comp, c_cnt, 1.5)
        st = c_cnt.get("_sys_status")
        if st is not None:
            print(f"SYS_STATUS: errors_comm={st.errors_comm} drop_rate_comm={st.drop_rate_comm} "
                  f"errors_count1..4={st.errors_count1},{st.errors_count2},{st.errors_count3},{st.errors_count4}")
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
    texts = []
    tl = mavutil.mavlink_connection(str(out / "flight.tlog"))
    while (m := tl.recv_match(type="STATUSTEXT")) is not None:
        texts.append(m._timestamp)
    for name, t0, t1, c, g, dlog, got_junk in rows:
        sent = sum(1 for t in texts if t0 <= t < t1)
        print(f"| {name} | {sent} | {c} | {g} | {dlog} | {got_junk} |")
    print(f"plant.log total {log.stat().st_size if log.exists() else 0} bytes ({out})")
    tail = log.read_text().splitlines()[-3:] if log.exists() else []
    for line in tail:
        print("  " + line[:200])
    return 0


if __name__ == "__main__":
    sys.exit(main())
