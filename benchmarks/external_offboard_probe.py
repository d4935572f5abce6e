"""Probe (docs/reliability.md §2): a real plant and a real companion, and a GCS that selects
OFFBOARD while the companion streams before its own request (``live``) or during a dry run
(``dry``). Prints the GCS's COMMAND_ACK and the modes the plant reports afterwards.

Run from the repository root: ``.venv/bin/python benchmarks/external_offboard_probe.py dry|live``
(about 20 s; realtime plant, fast renderer, free ports on 127.0.0.1, a temporary run folder).
"""
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from flightcore import mavlink_env  # noqa: E402
mavlink_env.configure()
from pymavlink import mavutil  # noqa: E402

from skyservo.run import free_port as free  # noqa: E402

mode = sys.argv[1] if len(sys.argv) > 1 else ""
if mode not in ("dry", "live"):
    sys.exit("usage: external_offboard_probe.py dry|live")
out = tempfile.mkdtemp(prefix=f"skyservo-ext-{mode}-")
cp, gp, zp = free(), free(), free(socket.SOCK_STREAM)
py = sys.executable
plant = subprocess.Popen([py, "-m", "skyservo.cli", "plant", "--scenario", "paper", "--mavlink", f"udpout:127.0.0.1:{cp}",
                          "--gcs", f"udpout:127.0.0.1:{gp}", "--zenoh-listen", f"tcp/127.0.0.1:{zp}", "--realtime",
                          "--renderer", "fast", "--out", out], stdout=open(f"{out}/plant.stdout", "w"), stderr=subprocess.STDOUT)
comp_cmd = [py, "-m", "skyservo.cli", "companion", "--scenario", "paper", "--set", "companion.engage_after=6",
            "--mavlink", f"udpin:127.0.0.1:{cp}", "--camera", "zenoh:skyservo/1/camera/down/image",
            "--zenoh-connect", f"tcp/127.0.0.1:{zp}", "--out", out]
if mode == "dry":
    comp_cmd.append("--dry-run")
time.sleep(3.0)
comp = subprocess.Popen(comp_cmd, stdout=open(f"{out}/companion.stdout", "w"), stderr=subprocess.STDOUT)
g = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gp}", source_system=255, source_component=190)
t0 = time.monotonic(); modes = []; ack = None; asked = None; setpoints_seen = None
try:
    while time.monotonic() - t0 < 16.0:
        m = g.recv_match(blocking=True, timeout=0.05)
        now = time.monotonic() - t0
        if asked is None and now > 6.0:
            g.mav.heartbeat_send(6, 8, 0, 0, 4)
            g.mav.command_long_send(1, 1, 176, 0, 1 | 128, 6, 0, 0, 0, 0, 0)
            asked = now
        if m is None:
            continue
        if m.get_type() == "COMMAND_ACK" and m.command == 176 and asked is not None and ack is None:
            ack = (round(now - asked, 3), m.result)
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            name = mavutil.interpret_px4_mode(m.base_mode, m.custom_mode)
            if not modes or modes[-1][1] != name:
                modes.append((round(now - (asked or now), 3) if asked else None, name))
finally:
    comp.terminate(); comp.wait(10); plant.terminate(); plant.wait(10)
print(mode, "GCS DO_SET_MODE OFFBOARD ack (s after request, MAV_RESULT):", ack)
print(mode, "plant modes (s after the GCS request):", modes)
