"""Scenario keys of the link impairment: [link] and camera.frame_drop (docs/notation.md)."""

from __future__ import annotations

import tomllib

import pytest

from flightcore.config import ConfigError, LinkParams, dump_scenario, load_scenario, scenario_from_table, with_seed
from sim.link_impairment import ImpairmentParams


def test_defaults_impair_nothing_and_the_paper_file_lists_them(paper):
    assert paper.link == LinkParams() and paper.camera.frame_drop == 0.0
    p = ImpairmentParams.from_scenario(paper)
    assert p.link_identity and p.frame_drop == 0.0
    text = (load_scenario.__globals__["SCENARIO_DIR"] / "paper.toml").read_text()
    table = tomllib.loads(text)
    assert set(table["link"]) == set(LinkParams.__dataclass_fields__) and "frame_drop" in table["camera"]


def test_overrides_reach_the_model_in_si_units():
    s = load_scenario("paper", ["link.loss=0.1", "link.delay_ms=10", "link.jitter_ms=20", "link.duplicate=0.01",
                                "link.reorder=0.02", "link.start_s=4", "link.outage_start_s=30", "link.outage_s=2",
                                "camera.frame_drop=0.05", "link.seed=9"])
    p = ImpairmentParams.from_scenario(s)
    assert (p.loss, p.delay_s, p.jitter_s, p.duplicate, p.reorder) == (0.1, 0.01, 0.02, 0.01, 0.02)
    assert (p.start_s, p.outage_start_s, p.outage_s, p.frame_drop, p.seed) == (4.0, 30.0, 2.0, 0.05, 9)
    assert scenario_from_table(tomllib.loads(dump_scenario(s))) == s    # round trip


@pytest.mark.parametrize("override, pattern", [
    ("link.loss=1.5", r"link\.loss = 1\.5 out of range, must be <= 1\.0"),
    ("link.loss=-0.1", r"link\.loss = -0\.1 out of range, must be >= 0\.0"),
    ("link.duplicate=2", r"link\.duplicate = 2\.0 out of range"),
    ("link.reorder=nan", r"link\.reorder must be finite"),
    ("link.delay_ms=-5", r"link\.delay_ms = -5\.0 out of range, must be >= 0\.0 ms"),
    ("link.jitter_ms=inf", r"link\.jitter_ms must be finite"),
    ("link.outage_s=-1", r"link\.outage_s = -1\.0 out of range"),
    ("link.start_s=-1", r"link\.start_s = -1\.0 out of range"),
    ("camera.frame_drop=1.01", r"camera\.frame_drop = 1\.01 out of range"),
    ("link.los=0.1", r"unknown key 'link\.los'"),
    ("link.loss=true", r"link\.loss must be a number"),
    ("link.seed=1.5", r"link\.seed must be an integer"),
])
def test_bad_link_values_are_errors_naming_the_key(override, pattern):
    with pytest.raises(ConfigError, match=pattern):
        load_scenario("paper", [override])


def test_mistyped_key_in_a_file_is_an_error(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[link]\nloss = 0.1\ndelay = 10\n")
    with pytest.raises(ConfigError, match=r"unknown key 'link\.delay' \(known here: delay_ms, duplicate"):
        load_scenario(f)


def test_with_seed_derives_the_link_seed_and_keeps_the_other_streams():
    paper = load_scenario("paper")
    a, b, c = with_seed(paper, 5), with_seed(paper, 5), with_seed(paper, 6)
    assert a.link.seed == b.link.seed != c.link.seed and a.link.seed != paper.link.seed
    # a prefix of the derived words: the wind and pixel-noise seeds of --seed N are as before
    import numpy as np

    words = np.random.SeedSequence(5).generate_state(5, dtype=np.uint32)
    assert a.wind.seeds == tuple(int(x) for x in words[:4]) and a.camera.noise_seed == int(words[4])
