"""Scenario loading: paper values, strict checking, overrides, round trip."""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from flightcore.config import (ConfigError, Scenario, dump_scenario, load_scenario, parse_override,
                               scenario_from_table, with_seed)


def test_paper_file_equals_dataclass_defaults(paper):
    # The file holds every number of Section V, and the defaults are the same flight.
    assert paper == Scenario()


def test_paper_values(paper):
    v = paper.vehicle
    assert (v.mass, v.inertia, v.thrust_max, v.torque_max) == (2.0, (0.0411, 0.0478, 0.0599), 30.0, 0.025)
    assert v.drag_coefficients == (0.3, 0.3, 0.5) and v.drag_areas == (0.1, 0.1, 0.2)
    assert paper.initial.position == (0.1, 0.0, -4.0)
    assert (paper.rates.outer_hz, paper.rates.inner_hz) == (50, 100)
    assert paper.wind.seeds == (23341, 23342, 23343, 23344)
    assert (paper.wind.start, paper.wind.end, paper.wind.w20, paper.wind.rho) == (20.0, 60.0, 15.0, 1.2)
    assert paper.outer.z_d == 2.5 and paper.duration == 80.0
    o, i = paper.outer, paper.inner
    assert (o.x.lambda1, o.z.lambda1, o.psi.lambda1, o.x.lambda2) == (4.0, 6.0, 6.0, 3.0)
    assert (o.x.alpha, o.z.alpha, o.psi.alpha, o.x.beta, o.psi.beta) == (0.008, 0.5, 0.05, 10.0, 5.0)
    assert (o.x.phi, o.z.phi, o.x.chi, o.x.xi) == (2.5, 2.0, 4.0, 3.0)
    assert (i.roll.lambda1, i.pitch.lambda1, i.yaw.lambda1, i.roll.lambda2) == (1.0, 0.5, 0.5, 1.2)
    assert (i.roll.alpha, i.yaw.alpha, i.roll.beta, i.pitch.beta, i.yaw.beta, i.roll.phi) == (10.0, 1.0, 0.3, 0.1, 1.0, 1.8)


def test_physics_rate_is_a_multiple_of_both_loops(paper):
    assert paper.rates.physics_hz % paper.rates.inner_hz == 0
    assert paper.rates.physics_hz % paper.rates.outer_hz == 0


def test_unknown_key_names_key_and_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[wind]\nw2O = 3\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*unknown key 'wind\.w2O'"):
        load_scenario(f)


def test_unknown_section(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[windd]\nw20 = 3\n")
    with pytest.raises(ConfigError, match="unknown key 'windd'"):
        load_scenario(f)


@pytest.mark.parametrize("text, pattern", [
    ("[wind]\nw20 = 'fast'\n", r"wind\.w20 must be a number"),
    ("[wind]\nw20 = -1.0\n", r"wind\.w20 = -1\.0 out of range"),
    ("[rates]\nouter_hz = 50.5\n", r"rates\.outer_hz must be an integer"),
    ("[vehicle]\ninertia = [0.1, 0.2]\n", r"vehicle\.inertia must have 3 values"),
    ("[vehicle]\nmass = 0.0\n", r"vehicle\.mass = 0\.0 out of range, must be > 0"),
    ("[camera]\nrenderer = 'opengl'\n", r"camera\.renderer = 'opengl' is not one of fast, pybullet"),
    ("[initial]\narmed = 1\n", r"initial\.armed must be true or false"),
    ("[outer.x]\nchi = 7.0\n", r"outer\.x\.chi/outer\.x\.xi = 2\.333 must lie in \(1, 2\)"),
    ("[rates]\nphysics_hz = 150\n", r"rates\.physics_hz = 150 must be an integer multiple"),
    ("[target]\nboard_width = 0.58\n", r"square board"),
])
def test_bad_values_are_errors_naming_the_key(tmp_path, text, pattern):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=pattern):
        load_scenario(f)


def test_partial_file_keeps_defaults(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[outer.x]\nalpha = 0.1\n")
    s = load_scenario(f)
    assert s.outer.x.alpha == 0.1 and s.outer.x.lambda1 == 4.0 and s.outer.y.alpha == 0.008


def test_overrides_go_through_the_same_checks():
    s = scenario_from_table({}, "t", ["wind.w20=10", "camera.renderer=pybullet", "outer.adaptive_law=printed",
                                      "initial.position=[0, 0, -3]"])
    assert s.wind.w20 == 10.0 and s.camera.renderer == "pybullet" and s.outer.adaptive_law == "printed"
    assert s.initial.position == (0.0, 0.0, -3.0)
    with pytest.raises(ConfigError, match=r"unknown key 'wind\.w2'"):
        scenario_from_table({}, "t", ["wind.w2=10"])
    with pytest.raises(ConfigError, match=r"wind\.w20 = -3\.0 out of range"):
        scenario_from_table({}, "t", ["wind.w20=-3"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_override("wind.w20")
    with pytest.raises(ConfigError, match="is a table"):
        scenario_from_table({}, "t", ["wind=3"])


def test_dump_round_trips_exactly():
    s = scenario_from_table({}, "t", ["wind.w20=7.25", "outer.psi.k0=0.5", "autopilot.personality=ardupilot"])
    back = scenario_from_table(tomllib.loads(dump_scenario(s)), "dump")
    assert back == s


def test_with_seed_derives_every_stream_deterministically():
    a, b, c = with_seed(Scenario(), 1), with_seed(Scenario(), 1), with_seed(Scenario(), 2)
    assert a == b and a.wind.seeds != c.wind.seeds and a.camera.noise_seed != c.camera.noise_seed
    assert a.wind.seeds != Scenario().wind.seeds
    assert a.link.seed != c.link.seed and a.link.seed != Scenario().link.seed
    assert dataclasses.replace(a, wind=Scenario().wind, camera=Scenario().camera, link=Scenario().link) == Scenario()
    with pytest.raises(ConfigError):
        with_seed(Scenario(), -1)


def test_unknown_scenario_name():
    with pytest.raises(ConfigError, match="is not a known scenario"):
        load_scenario("papr")


def test_scenario_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "paper").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_scenario("paper") == Scenario()
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(ConfigError, match="not a file"):
        load_scenario("dir.toml")


# ------------------------------------------------------------------------------------------
# Bad configuration: one ConfigError naming the value, before anything is opened


@pytest.mark.parametrize("name", ["x/../../../../escaped", "a\x00b", "", ".hidden", "a b", "x" * 65, "..", "é"])
def test_a_scenario_name_must_be_a_safe_slug(name):
    # The name builds the default run folder runs/<time>-<name>/: a '/' or '..' there wrote a run
    # outside runs/, a NUL crashed the folder creation.
    with pytest.raises(ConfigError, match=r"name = .* must be 1\.\.64 letters"):
        load_scenario("paper", [f"name={_toml_str(name)}"])


@pytest.mark.parametrize("name", ["paper", "paper-fov80", "a.b_c-1", "x" * 64, "_x"])
def test_safe_scenario_names_are_accepted(name):
    assert load_scenario("paper", [f"name={_toml_str(name)}"]).name == name


def _toml_str(s: str) -> str:
    return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}" for c in s) + '"'


def test_a_non_utf8_scenario_file_is_one_config_error(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=r"not UTF-8 text \(byte 0xe9 at offset 11\)"):
        load_scenario(p)


def test_set_into_a_key_that_holds_a_plain_value_is_a_config_error(tmp_path):
    # The file sets the table `wind` to a number; --set into it crashed with a TypeError.
    p = tmp_path / "s.toml"
    p.write_text("wind = 3\n")
    with pytest.raises(ConfigError, match=r"'wind' is set to 3, not a table"):
        load_scenario(p, ["wind.mean_std=[1,1,1]"])
    with pytest.raises(ConfigError, match=r"'wind' is a table"):
        load_scenario("paper", ["wind=3", "wind.mean_std=[1,1,1]"])
    with pytest.raises(ConfigError, match=r"wind must be a table, got 3"):
        load_scenario(p)


@pytest.mark.parametrize("dictionary,ids,ok", [("DICT_4X4_50", [0, 1, 2, 49], True),
                                               ("DICT_4X4_50", [0, 1, 2, 50], False),
                                               ("DICT_6X6_50", [10, 60, 2, 3], False),
                                               ("DICT_ARUCO_ORIGINAL", [0, 1, 2, 999], True)])
def test_marker_ids_must_exist_in_the_scenarios_aruco_dictionary(dictionary, ids, ok):
    sets = [f'target.dictionary="{dictionary}"', f"target.marker_ids={ids}"]
    if ok:
        assert list(load_scenario("paper", sets).target.marker_ids) == ids
    else:
        with pytest.raises(ConfigError, match=rf"not in {dictionary} \(ids 0\.\.49\)"):
            load_scenario("paper", sets)


def test_a_builtin_name_wins_over_a_file_of_that_name_in_the_working_directory(tmp_path, monkeypatch, paper):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").write_text('name = "impostor"\nduration = 1.0\n')
    assert load_scenario("paper") == paper
    # ... and a path reads the file: a '/' in it, or a .toml suffix
    assert load_scenario("./paper").name == "impostor"
    (tmp_path / "mine.toml").write_text('name = "mine"\n')
    assert load_scenario("mine.toml").name == "mine"
    with pytest.raises(ConfigError, match=r"'mine' is not a known scenario .*give a file as a path"):
        load_scenario("mine")
