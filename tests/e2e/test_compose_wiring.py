"""docker-compose.yml: shape, and its service command lines run as local processes.

No Docker engine exists on CI machines, so the wiring is checked without one: each service's
``sh -c`` command from the compose file runs as a local process with the compose environment,
service names mapped to 127.0.0.1 and the fixed container ports replaced by free ones.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import yaml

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


# --------------------------------------------------------------------------------------------
# The image, without a Docker engine: the Dockerfile parsed into instructions, the image's
# /opt/skyservo tree rebuilt from its COPY instructions, and the entry point run from that tree.


def dockerfile_instructions(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) in order: comments dropped, backslash continuations joined."""
    out, buf = [], ""
    for raw in text.splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if line.startswith("#"):  # a comment inside a continued instruction
            continue
        if line.endswith("\\"):
            buf += line[:-1].rstrip() + " "
            continue
        buf += line
        if buf:
            word, _, rest = buf.partition(" ")
            out.append((word.upper(), rest.strip()))
        buf = ""
    assert not buf, f"Dockerfile ends inside a continued instruction: {buf!r}"
    return out


def _pip_install_args(command: str) -> list[str]:
    """The targets of the first ``pip install`` in a shell command, option flags like --quiet dropped."""
    words = shlex.split(command, comments=True)
    i = next(i for i in range(len(words) - 1) if words[i] == "pip" and words[i + 1] == "install")
    args = []
    for w in words[i + 2:]:
        if w in ("&&", ";", "|"):
            break
        if w.startswith("--"):
            continue
        args.append(w)
    return args


def test_dockerfile_instruction_parser():
    text = "# c\nFROM a:1\n\nRUN x \\\n  # inner\n  && y\nENV A=1 \\\n    B=2\n"
    assert dockerfile_instructions(text) == [("FROM", "a:1"), ("RUN", "x && y"), ("ENV", "A=1 B=2")]
    assert _pip_install_args("python -m pip install --quiet -e '.[dev]' && echo") == ["-e", ".[dev]"]


def test_dockerfile_installs_as_make_venv_on_a_pinned_base():
    ins = dockerfile_instructions((ROOT / "Dockerfile").read_text())
    froms = [a for i, a in ins if i == "FROM"]
    assert len(froms) == 1 and re.fullmatch(r"python:3\.11\.\d+-slim(-\w+)?", froms[0]), froms
    runs = [(k, a) for k, (i, a) in enumerate(ins) if i == "RUN" and "pip install" in a]
    assert len(runs) == 1, runs
    (install_at, install), = runs
    make = (ROOT / "Makefile").read_text()
    venv_recipe = make[make.index("$(STAMP): pyproject.toml"):].split("\n\n", 1)[0]
    make_install = next(line for line in venv_recipe.splitlines() if "pip install" in line and "-e" in line)
    assert _pip_install_args(install) == _pip_install_args(make_install), (install, make_install)
    # the install comes after every COPY (the tree it installs is complete)
    assert max(k for k, (i, _) in enumerate(ins) if i == "COPY") < install_at
    entry = json.loads(next(a for i, a in ins if i == "ENTRYPOINT"))
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert entry[0] in scripts, f"ENTRYPOINT {entry} is not a console script of pyproject.toml"


def _image_tree(dest: Path) -> Path:
    """/opt/skyservo as the Dockerfile's COPY instructions fill it (sources relative to the repo)."""
    ins = dockerfile_instructions((ROOT / "Dockerfile").read_text())
    workdir = Path(next(a for i, a in ins if i == "WORKDIR"))
    root = dest / workdir.relative_to("/")
    root.mkdir(parents=True)
    for i, args in ins:
        if i != "COPY":
            continue
        *srcs, target = shlex.split(args)
        assert not any(s.startswith("--") for s in srcs), f"COPY flags not modelled: {args}"
        to = root / target
        for src in srcs:
            path = ROOT / src
            assert path.exists(), f"COPY {src}: not in the repository"
            if path.is_dir():
                shutil.copytree(path, to, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                to.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, to / path.name)
    return root


def test_image_tree_holds_every_package_and_runs_the_entry_point(tmp_path):
    root = _image_tree(tmp_path / "image")
    project = tomllib.loads((root / "pyproject.toml").read_text())  # copied, as pip needs it
    assert (root / project["project"]["readme"]).is_file()
    include = project["tool"]["setuptools"]["packages"]["find"]["include"]
    # Every package the repository's setuptools configuration finds is in the image.
    import setuptools

    assert set(setuptools.find_packages(ROOT, include=include)) == set(setuptools.find_packages(root, include=include))
    # The editable install puts the source root on the path; the console script's target, the
    # two roles' parsers and the default scenario must then work from the copied tree alone.
    module, _, func = project["project"]["scripts"]["skyservo"].partition(":")
    code = (
        "import sys, importlib\n"
        f"main = getattr(importlib.import_module({module!r}), {func!r})\n"
        "for role in ('plant', 'companion'):\n"
        "    sys.argv = ['skyservo', role, '--help']\n"
        "    try:\n        main()\n    except SystemExit as e:\n        assert e.code in (0, None), e.code\n"
        "from flightcore.config import load_scenario, SCENARIO_DIR\n"
        "import skyservo\n"
        "print(skyservo.__file__)\nprint(SCENARIO_DIR)\nprint(load_scenario('paper').name)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(root)}
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    pkg_file, scenario_dir, name = r.stdout.strip().splitlines()[-3:]
    assert Path(pkg_file).is_relative_to(root), f"imported {pkg_file}, not the image's tree"
    assert Path(scenario_dir).is_relative_to(root) and name == "paper"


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
