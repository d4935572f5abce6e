"""`skyservo plant` as an OS process: outputs, exit codes, signals, a tlog that survives SIGKILL."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness import tlog_messages
from skyservo.run import free_port

pytestmark = pytest.mark.e2e
SKYSERVO = [sys.executable, "-m", "skyservo.cli"]


def _free_udp_port() -> int:
    return free_port()


def _plant(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*SKYSERVO, "plant", "--gcs", "none", "--mavlink", f"udpout:127.0.0.1:{_free_udp_port()}",
         "--zenoh-listen", "none", "--renderer", "none", "--out", str(out), "--set", "wind.enabled=false",
         *extra],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_messages(path: Path, proc, n_bytes: int = 20000, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        if path.exists() and path.stat().st_size > n_bytes:
            return
        time.sleep(0.1)
    raise AssertionError(f"{path} did not grow past {n_bytes} bytes")


def test_runs_to_duration_and_writes_outputs(tmp_path):
    p = _plant(tmp_path / "run", "--duration", "1.0")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    out = tmp_path / "run"
    assert (out / "scenario.toml").read_text().count("[autopilot]") == 1
    assert "duration reached" in (out / "plant.log").read_text()
    msgs = tlog_messages(out / "flight.tlog")
    att = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
    assert att[0] == 0 and att[-1] == 1000 and len(att) == 51    # 50 Hz of sim time, both ends


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_signals_stop_cleanly_with_the_tlog_flushed(tmp_path, sig, code):
    p = _plant(tmp_path, "--duration", "300")
    _wait_for_messages(tmp_path / "flight.tlog", p)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "closed with" in (tmp_path / "plant.log").read_text()
    assert len([m for m in tlog_messages(tmp_path / "flight.tlog") if m.get_type() == "HEARTBEAT"]) >= 1


def test_sigkill_leaves_a_readable_tlog(tmp_path):
    p = _plant(tmp_path, "--duration", "300")
    _wait_for_messages(tmp_path / "flight.tlog", p)
    p.kill()
    p.communicate(timeout=60)
    path = tmp_path / "flight.tlog"
    data = path.read_bytes()
    msgs = tlog_messages(path)
    assert len(msgs) > 100
    # every byte belongs to a whole record (8-byte stamp + frame): one write(2) per record
    assert sum(8 + len(m.get_msgbuf()) for m in msgs) == len(data)


def test_crash_stops_with_exit_3_and_a_clear_message(tmp_path):
    # disarmed at 4 m: the vehicle falls and hits the ground far above the crash speed
    p = _plant(tmp_path, "--set", "initial.armed=false", "--duration", "30")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 3, err
    assert "crashed" in err
    texts = [m.text for m in tlog_messages(tmp_path / "flight.tlog") if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("CRASH") for t in texts)


def test_bad_key_is_a_config_error(tmp_path):
    p = _plant(tmp_path, "--set", "autopilot.no_such_key=1")
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "no_such_key" in err
