"""skyservo.campaign without a cluster: which flights --reuse copies, and what a copy holds.

Oracles: the key of a flight is its resolved scenario with the name neutral (the 80-degree
scenario file is the paper scenario with the 80-degree sensor, so the two keys are equal; another
seed or one key changed gives another key); only flights that ended by themselves with their own
verdict, not paced to the wall clock and with their files are copied; a copy is the source's
files byte for byte under this flight's record.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from flightcore.config import dump_scenario, load_scenario, with_seed
from flightcore.errors import ConfigError
from skyservo.campaign import (add_arguments, copy_flight, flight_key, lockstep_lost, main, make_task,
                               reusable_flights, reuse_plan)
from skyservo.campaign_spec import check_scenarios, load_spec

FOV80_SENSOR = "camera.sensor_size=[0.005102, 0.003826]"


def test_flight_key_is_the_scenario_without_its_name():
    paper = load_scenario("paper")
    assert flight_key(load_scenario("paper-fov80")) == flight_key(load_scenario("paper", [FOV80_SENSOR]))
    assert load_scenario("paper-fov80").name != paper.name
    assert flight_key(paper) != flight_key(load_scenario("paper", ["wind.turbulence_scale=0.5"]))
    assert flight_key(with_seed(paper, 1)) != flight_key(with_seed(paper, 2))
    assert flight_key(with_seed(paper, 3)) == flight_key(with_seed(load_scenario("paper"), 3))


def fake_flight(folder: Path, scenario, verdict="ok", argv=("run", "--scenario", "paper"), tlog=True) -> Path:
    folder.mkdir(parents=True)
    metrics = {"duration_s": 10.0, "verdict": verdict, "xy_err_rms_m": {"calm": 0.01}}
    (folder / "scenario.toml").write_text(dump_scenario(scenario))
    (folder / "metrics.json").write_text(json.dumps(metrics))
    if tlog:
        (folder / "flight.tlog").write_bytes(b"\x00tlog" + folder.name.encode())
    (folder / "plant.log").write_text("plant\n")
    (folder / ".skyservo.lock").write_text("")
    (folder / "record.json").write_text(json.dumps({
        "config": folder.parent.name, "seed": None, "label": folder.name, "verdict": verdict, "argv": list(argv),
        "metrics": metrics, "extra": {"x": 1}, "commit": "abc", "pid": 7, "wall_s": 3.0, "cpu_s": 2.0}))
    return folder


def test_reuse_copies_only_own_verdicts_of_the_same_scenario(tmp_path):
    other = tmp_path / "other"
    s1 = with_seed(load_scenario("paper", ["duration=10.0"]), 1)
    fov = with_seed(load_scenario("paper-fov80", ["duration=10.0"]), 1)
    fake_flight(other / "a" / "1", s1)
    fake_flight(other / "fov" / "1", fov, verdict="failsafe")
    fake_flight(other / "crash" / "1", fov, verdict="crashed")          # may hide a child failure
    lost = fake_flight(other / "lost" / "5", with_seed(load_scenario("paper", ["duration=10.0"]), 5))
    (lost / "companion.log").write_text("x\nWARNING lockstep: no truth for the frame at t = 3.020 s after 5.000 s\n")
    fake_flight(other / "b" / "2", with_seed(load_scenario("paper", ["duration=10.0"]), 2), verdict="child-failed")
    fake_flight(other / "c" / "3", with_seed(load_scenario("paper", ["duration=10.0"]), 3), argv=("run", "--realtime"))
    fake_flight(other / "d" / "4", with_seed(load_scenario("paper", ["duration=10.0"]), 4), tlog=False)
    index = reusable_flights([other])
    assert sorted(index.values()) == [other / "a" / "1", other / "fov" / "1"]
    assert lockstep_lost(lost) and not lockstep_lost(other / "a" / "1")

    spec_path = tmp_path / "spec.toml"
    spec_path.write_text('name = "t"\nduration = 10.0\nseeds = [1, 2, 3, 4]\n'
                         '[[config]]\nname = "same"\n'
                         '[[config]]\nname = "cam"\n'
                         f'set = {{ "camera.sensor_size" = [0.005102, 0.003826] }}\n'
                         '[[config]]\nname = "windier"\nset = { "wind.turbulence_scale" = 0.5 }\n')
    spec = load_spec(spec_path)
    root = tmp_path / "root"
    plan = reuse_plan(spec.flights(), check_scenarios(spec), index, root)
    assert plan == {"same/1": other / "a" / "1", "cam/1": other / "fov" / "1"}
    # a flight is never copied onto itself (its own folder in the index: --resume's business)
    own = tmp_path / "own.toml"
    own.write_text('name = "own"\nduration = 10.0\nseeds = [1]\n[[config]]\nname = "a"\n')
    own_spec = load_spec(own)
    assert reuse_plan(own_spec.flights(), check_scenarios(own_spec), index, other) == {}
    assert reuse_plan(own_spec.flights(), check_scenarios(own_spec), index, root) == {"a/1": other / "a" / "1"}

    flight = next(f for f in spec.flights() if f.key == "cam/1")
    dest = root / "cam" / "1"
    dest.mkdir(parents=True)
    (dest / "companion.tlog").write_bytes(b"stale")            # a previous attempt's file goes
    rec = copy_flight(plan["cam/1"], make_task(flight, root, 60.0, False))
    assert sorted(p.name for p in dest.iterdir()) == ["flight.tlog", "metrics.json", "plant.log", "record.json",
                                                       "scenario.toml"]
    for name in ("flight.tlog", "metrics.json", "plant.log", "scenario.toml"):
        assert (dest / name).read_bytes() == (other / "fov" / "1" / name).read_bytes()
    src = json.loads((other / "fov" / "1" / "record.json").read_text())
    assert rec == json.loads((dest / "record.json").read_text())
    assert (rec["config"], rec["label"], rec["seed"], rec["reused_from"]) == ("cam", "1", 1, str(other / "fov" / "1"))
    assert rec["argv"][rec["argv"].index("--out") + 1] == str(dest)
    assert {k: rec[k] for k in ("verdict", "metrics", "extra", "commit", "pid", "wall_s", "cpu_s")} == \
        {k: src[k] for k in ("verdict", "metrics", "extra", "commit", "pid", "wall_s", "cpu_s")}


REPO = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("argv, says", [
    (["--workers", "0"], "--workers 0 must be >= 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "cannot go with --scheduler"),
    (["--configs", "("], "not a regular expression"),
    (["--configs", "^nothing$"], "matches none of proof-gust-pi2"),
    (["--reuse", "{tmp}/absent"], "{tmp}/absent': not a folder"),
    (["--root", "{tmp}", "--reuse", "{tmp}"], "is --root itself"),
])
def test_bad_options_are_one_clear_error(tmp_path, argv, says):
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args([str(REPO / "campaigns" / "comparison.toml"), "--dry-run",
                         *(a.replace("{tmp}", str(tmp_path)) for a in argv)])
    with pytest.raises(ConfigError) as err:
        main(args)
    assert says.replace("{tmp}", str(tmp_path)) in str(err.value)
