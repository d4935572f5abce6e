"""A real MAVLink client: headless MAVProxy on the plant's GCS link.

MAVProxy lives in its own venv (``make mavproxy-venv``; the Makefile exports
SKYSERVO_MAVPROXY=<venv>/bin/mavproxy.py for ``make test``). It must detect the vehicle, decode
the mode and download every parameter the plant announces, without timeouts (MAVFTP is
NAK'd at once, so MAVProxy falls back to PARAM_REQUEST_LIST immediately).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from skyservo.run import free_port

from autopilot.params import param_specs

pytestmark = pytest.mark.e2e
MAVPROXY = os.environ.get("SKYSERVO_MAVPROXY")
SKYSERVO = [sys.executable, "-m", "skyservo.cli"]


def _free_udp_port() -> int:
    return free_port()


def _wait_for(path: Path, text: str, proc, timeout_s: float) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        out = path.read_text(errors="replace") if path.exists() else ""
        if text in out:
            return out
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    return path.read_text(errors="replace") if path.exists() else ""


@pytest.mark.skipif(not MAVPROXY, reason="SKYSERVO_MAVPROXY is not set (run `make test`, which builds "
                                         ".venv-mavproxy and exports the path to mavproxy.py)")
@pytest.mark.parametrize("personality,mode", [("px4", "Mode LOITER"), ("ardupilot", "Mode LOITER")])
def test_mavproxy_sees_mode_and_downloads_every_parameter(tmp_path, personality, mode):
    gcs, comp = _free_udp_port(), _free_udp_port()
    plant = subprocess.Popen(
        [*SKYSERVO, "plant", "--gcs", f"udpout:127.0.0.1:{gcs}", "--mavlink", f"udpout:127.0.0.1:{comp}",
         "--zenoh-listen", "none", "--renderer", "none", "--duration", "120", "--personality", personality,
         "--out", str(tmp_path / "plant")],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    state = tmp_path / "mavproxy"
    state.mkdir()
    out = state / "out.txt"
    try:
        with open(out, "w") as f:
            mp = subprocess.Popen(
                [MAVPROXY, f"--master=udpin:127.0.0.1:{gcs}", "--non-interactive",
                 f"--state-basedir={state}", f"--logfile={state / 'mp.tlog'}"],
                stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT, cwd=state)
        n = len(param_specs(personality))
        text = _wait_for(out, f"Saved {n} parameters", mp, 60.0)
        mp.send_signal(signal.SIGINT)
        try:
            mp.wait(20)
        except subprocess.TimeoutExpired:
            mp.kill()
            mp.wait()
    finally:
        plant.send_signal(signal.SIGTERM)
        rc = plant.wait(30)
    assert "Detected vehicle 1:1" in text, text
    assert mode in text, text
    assert f"Received {n} parameters" in text and f"Saved {n} parameters" in text, text
    assert "timed out" not in text.lower() and "timeout" not in text.lower(), text
    saved = {}
    for line in (state / "mav.parm").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            k, v = line.split()[:2]
            saved[k] = float(v)
    assert set(saved) == {s.name for s in param_specs(personality)}
    assert saved["COM_OF_LOSS_T"] == 1.0 and saved["TORQUE_MAX"] == pytest.approx(0.025)
    assert rc == 0
