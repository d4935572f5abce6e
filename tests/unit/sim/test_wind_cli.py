"""`skyservo wind`: CSV layout and content against the model, resolved scenario, seeds, bad values."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from flightcore.config import load_scenario, replace, with_seed
from flightcore.errors import ConfigError
from sim import wind_cli
from sim.wind import WindModel
from skyservo import cli

HEADER = "t,gate,mean_x,mean_y,mean_z,gust_x,gust_y,gust_z,wind_x,wind_y,wind_z,drag_x,drag_y,drag_z"


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    wind_cli.add_arguments(parser)
    return parser.parse_args(list(argv))


def _read(path):
    with open(path) as fh:
        header = fh.readline().strip()
    return header, np.loadtxt(path, delimiter=",", skiprows=1)


def test_csv_matches_the_model_and_eq7_for_a_vehicle_at_rest(tmp_path):
    out = tmp_path / "w.csv"
    # GIVEN the paper scenario, 70 s at 20 Hz
    assert wind_cli.main(_args("--duration", "70", "--dt", "0.05", "--out", str(out))) == 0
    header, data = _read(out)
    assert header == HEADER
    assert data.shape == (1401, 14)
    t, gate, mean, gust, wind, drag = data[:, 0], data[:, 1], data[:, 2:5], data[:, 5:8], data[:, 8:11], data[:, 11:]
    np.testing.assert_allclose(t, np.arange(1401) * 0.05, atol=1e-9)
    # THEN the columns are the model's, to the printed 9 digits
    scenario = load_scenario("paper")
    model = WindModel(scenario.wind, 0.05, 70.0)
    np.testing.assert_allclose(mean, model.mean, rtol=1e-8)
    np.testing.assert_allclose(gust, model.gust, rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(gate, ((t >= 20.0 - 1e-9) & (t <= 60.0 + 1e-9)).astype(float))
    np.testing.assert_allclose(wind, gate[:, None] * (mean + gust), rtol=1e-7, atol=1e-7)
    # drag (7) at rest: +1/2 rho c eps w|w|, zero outside the window
    k = 0.5 * 1.2 * np.array([0.3 * 0.1, 0.3 * 0.1, 0.5 * 0.2])
    np.testing.assert_allclose(drag, k * wind * np.abs(wind), rtol=1e-7, atol=1e-9)
    assert np.all(drag[gate == 0.0] == 0.0)
    assert not np.any(np.signbit(data[gate == 0.0][:, 8:]))  # no "-0" in the file
    # and the resolved scenario sits next to it, with the exported duration
    resolved = load_scenario(tmp_path / "w.scenario.toml")
    assert resolved == replace(scenario, duration=70.0)


def test_seed_and_overrides_reach_the_model_and_the_resolved_scenario(tmp_path):
    out = tmp_path / "seeded.csv"
    assert wind_cli.main(_args("--duration", "30", "--dt", "0.1", "--seed", "7",
                               "--set", "wind.w20=5", "--set", "wind.start=0", "--out", str(out))) == 0
    resolved = load_scenario(tmp_path / "seeded.scenario.toml")
    expected = with_seed(load_scenario("paper", ["wind.w20=5", "wind.start=0"]), 7)
    assert resolved.wind == expected.wind and resolved.duration == 30.0
    _, data = _read(out)
    model = WindModel(expected.wind, 0.1, 30.0)
    np.testing.assert_allclose(data[:, 5:8], model.gust, rtol=1e-8, atol=1e-12)
    assert np.all(data[:, 1][data[:, 0] <= 30.0] == 1.0)
    # a different seed gives a different gust history
    paper = WindModel(load_scenario("paper", ["wind.w20=5"]).wind, 0.1, 30.0)
    assert not np.allclose(data[:, 5:8], paper.gust)


def test_disabled_wind_exports_zeros(tmp_path):
    out = tmp_path / "calm.csv"
    assert wind_cli.main(_args("--duration", "5", "--set", "wind.enabled=false", "--out", str(out))) == 0
    _, data = _read(out)
    assert data.shape == (501, 14)
    np.testing.assert_array_equal(data[:, 1:], 0.0)


@pytest.mark.parametrize("argv, names", [
    (["--dt", "0"], "--dt"),
    (["--dt", "nan"], "--dt"),
    (["--duration", "-3"], "--duration"),
    (["--duration", "1", "--dt", "2"], "--dt"),
    (["--duration", "100000", "--dt", "0.01"], "10000001 samples"),
    (["--set", "wind.w20=-3"], "wind.w20"),
    (["--set", "wind.turbulence=gusty"], "wind.turbulence"),
    (["--set", "wind.nonsense=1"], "wind.nonsense"),
    (["--seed", "-1"], "--seed"),
    (["--out", "wind.txt"], "--out"),
])
def test_bad_values_raise_config_error_naming_them(tmp_path, argv, names):
    if "--out" not in argv:
        argv = [*argv, "--out", str(tmp_path / "x.csv")]
    with pytest.raises(ConfigError, match=names.replace(".", r"\.")):
        wind_cli.main(_args(*argv))
    assert not (tmp_path / "x.csv").exists()


def test_dispatcher_runs_wind_and_exits_2_on_a_bad_value(tmp_path, capsys):
    assert cli.main(["wind", "--duration", "2", "--out", str(tmp_path / "ok.csv")]) == 0
    assert (tmp_path / "ok.csv").read_text().splitlines()[0] == HEADER
    assert (tmp_path / "ok.scenario.toml").exists()
    assert cli.main(["wind", "--dt", "-1", "--out", str(tmp_path / "x.csv")]) == 2
    assert "--dt" in capsys.readouterr().err
