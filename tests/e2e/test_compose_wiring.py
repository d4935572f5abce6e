"""docker-compose.yml: shape, and its service command lines run as local processes.

No Docker engine exists on CI machines, so the wiring is checked without one: each service's
``sh -c`` command from the compose file runs as a local process with the compose environment,
service names mapped to 127.0.0.1 and the fixed container ports replaced by free ones.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"


def load_compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_shape():
    d = load_compose()
    services = d["services"]
    assert {"plant", "companion", "gcs"} <= set(services)
    assert services["gcs"].get("profiles") == ["gcs"], "gcs must be optional (a profile)"
    assert "sitl" in d["networks"] and d["networks"]["sitl"]["driver"] == "bridge"
    for name in ("plant", "companion"):
        s = services[name]
        assert s["networks"] == ["sitl"] and "./runs:/runs" in s["volumes"]
        assert s["build"] == "." and "command" in s and "environment" in s
    plant_env = services["plant"]["environment"]
    # The plant sends its companion link to the service name, as PX4 SITL sends to 14540.
    assert "companion:14540" in plant_env["COMPANION_URL"]
    assert "plant:7447" in services["companion"]["environment"]["ZENOH_CONNECT"]
    assert "--wait-for-companion" in services["plant"]["command"][0]
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11\.\d+-slim", dockerfile, re.M), "pinned slim Python 3.11 base"
    assert "pip install -e '.[dev]'" in dockerfile, "installed the same way as make venv"


_VAR = re.compile(r"\$\{(\w+):-([^}]*)\}")


def _env_for(service: dict, overrides: dict[str, str]) -> dict[str, str]:
    env = {}
    for key, value in service["environment"].items():
        value = str(value)
        env[key] = overrides.get(key, _VAR.sub(lambda m: os.environ.get(m.group(1), m.group(2)), value))
    return env


def _localise(url: str, ports: dict[int, int]) -> str:
    for svc in ("companion", "plant", "gcs", "0.0.0.0"):
        url = url.replace(f"{svc}:", "127.0.0.1:")
    for old, new in ports.items():
        url = re.sub(rf":{old}\b", f":{new}", url)
    return url


@pytest.mark.e2e
def test_compose_commands_close_the_loop_as_local_processes(tmp_path):
    from skyservo.run import free_port
    import socket

    if shutil.which("skyservo", path=str(Path(sys.executable).parent)) is None:
        pytest.fail("the skyservo console script is not installed next to the test interpreter")
    d = load_compose()
    ports = {14540: free_port(), 14550: free_port(), 7447: free_port(socket.SOCK_STREAM)}
    scenario = tmp_path / "short.toml"
    # The paper scenario, shortened: same code path as `docker compose up`.
    scenario.write_text((ROOT / "scenarios" / "paper.toml").read_text().replace("duration = 80.0", "duration = 6.0"))
    run_dir = tmp_path / "runs" / "compose"
    procs = {}
    path = str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")
    try:
        for name in ("companion", "plant"):  # compose order: plant depends_on companion
            svc = d["services"][name]
            env = _env_for(svc, {"SCENARIO": str(scenario), "RUN_DIR": str(run_dir)})
            env = {k: _localise(v, ports) if ":" in v else v for k, v in env.items()}
            cmd = svc["command"][0].replace("$$", "$")
            full_env = {**os.environ, **env, "PATH": path}
            procs[name] = subprocess.Popen(["sh", "-c", cmd], env=full_env, stdin=subprocess.DEVNULL,
                                           stdout=open(tmp_path / f"{name}.out", "wb"), stderr=subprocess.STDOUT)
        rc = procs["plant"].wait(timeout=240)
        out = (tmp_path / "plant.out").read_text(errors="replace")
        assert rc == 0, f"plant exited {rc}:\n{out[-3000:]}"
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    from flightcore import mavlink_env  # noqa: F401  (configured by conftest)
    from pymavlink import mavutil

    tlog = run_dir / "flight.tlog"
    assert tlog.exists(), f"no flight.tlog in {run_dir}"
    m = mavutil.mavlink_connection(str(tlog))
    setpoints, offboard = 0, False
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        if msg.get_type() == "SET_ATTITUDE_TARGET" and msg.get_srcComponent() == 191:
            setpoints += 1
        if (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1
                and msg.custom_mode == 6 << 16):
            offboard = True
    # 6 s at 50 Hz = 300 frames; the loop closed if the companion answered (nearly) every one
    # and the vehicle went to OFFBOARD.
    assert setpoints >= 250, f"only {setpoints} setpoints from the companion"
    assert offboard, "the vehicle never reported OFFBOARD"
