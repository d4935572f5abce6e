"""The doc tables written from a campaign root: benchmarks/reproduce.py rewrites only what lies
between its markers in docs/reproduction.md, from the records a campaign left (no flights here:
records are written by hand), and benchmarks/comparison.py compares laws on common seeds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from skyservo import campaign_summary as cs
from skyservo.campaign_spec import dump_spec, spec_from_table

ROOT = Path(__file__).resolve().parents[3]


def script(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def metrics(xy_conv=3.0, fov=1.0, rms_wind=0.5, torque_sat=0.01) -> dict:
    return {"duration_s": 80.0, "crashed": False, "altitude_converge_time_s": 2.0, "xy_converge_time_s": xy_conv, "fov_retention": fov,
            "target_in_view": 1.0, "target_losses": [], "yaw_err_max_rad": {"calm": 0.01, "wind": 0.04, "after": 0.02},
            "xy_err_rms_m": {"calm": 0.05, "wind": rms_wind, "after": 0.1}, "thrust_max_n": 25.0,
            "torque_max_nm": 0.02, "thrust_sat_frac": 0.0, "torque_sat_frac": torque_sat, "offboard_time_s": 78.0,
            "rtf": 3.0, "verdict": "ok", "failsafes": []}


def make_root(tmp: Path, configs: list[str], seeds: list, flights: dict) -> Path:
    root = tmp / "root"
    root.mkdir()
    spec = spec_from_table({"name": "t", "seeds": seeds, "config": [{"name": c, "title": f"title of {c}"} for c in configs]})
    (root / "spec.toml").write_text(dump_spec(spec))
    for (config, seed), m in flights.items():
        label = "paper" if seed is None else str(seed)
        folder = root / config / label
        folder.mkdir(parents=True)
        rec = {"config": config, "seed": seed, "label": label, "verdict": "ok", "rc": 0, "wall_s": 10.0, "cpu_s": 9.0,
               "metrics": m, "extra": {"xy_err_max_wind_m": 2 * m["xy_err_rms_m"]["wind"]}, "error": None}
        (folder / "record.json").write_text(json.dumps(rec))
    return root


def test_reproduce_rewrites_only_its_markers(tmp_path):
    rep = script("reproduce")
    configs = ["proof-truth-mil", "proof-truth-mil-nofilter"]
    root = make_root(tmp_path, configs, ["paper", 1, 2], {
        ("proof-truth-mil", None): metrics(), ("proof-truth-mil", 1): metrics(xy_conv=6.0),
        ("proof-truth-mil", 2): metrics(fov=0.9), ("proof-truth-mil-nofilter", None): metrics(torque_sat=0.2)})
    doc = tmp_path / "doc.md"
    before = "# Title\n\nprose *kept*\n\n<!-- reproduce:begin summary -->\nold table\n<!-- reproduce:end summary -->\n\nmore prose\n"
    doc.write_text(before)
    assert rep.main(["--root", str(root), "--doc", str(doc), "--sections", "summary,filter"]) == 0
    text = doc.read_text()
    assert text.startswith("# Title\n\nprose *kept*\n\n<!-- reproduce:begin summary -->\n| configuration |")
    assert "old table" not in text and "\n<!-- reproduce:end summary -->\n\nmore prose\n" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("| `proof-truth-mil` |"))
    assert [c.strip() for c in row.strip("|").split("|")][:6] == ["`proof-truth-mil`", "3", "0", "3/3", "2/3", "2/3"]
    assert "`proof-truth-mil-nofilter`" not in text.split("<!-- reproduce:begin filter -->")[0]
    filt = text.split("<!-- reproduce:begin filter -->")[1]
    assert "| mil (1) | on | paper |" in filt and "| mil (1) | off | paper |" in filt   # twins on the same seeds
    again = rep.main(["--root", str(root), "--doc", str(doc), "--sections", "summary,filter"])
    assert again == 0 and doc.read_text() == text                                      # idempotent


def test_replace_section_appends_a_missing_block_and_keeps_the_rest():
    assert cs.replace_section("a\n", "x", "body", "comparison") == \
        "a\n\n<!-- comparison:begin x -->\nbody\n<!-- comparison:end x -->\n"
    text = "p\n<!-- t:begin x -->\n1\n<!-- t:end x -->\nq <!-- t:begin y -->2<!-- t:end y -->\n"
    assert cs.replace_section(text, "y", "3", "t") == "p\n<!-- t:begin x -->\n1\n<!-- t:end x -->\nq <!-- t:begin y -->\n3\n<!-- t:end y -->\n"


def test_comparison_pairs_laws_on_the_seeds_all_of_them_flew(tmp_path):
    cmp_ = script("comparison")
    configs = ["proof-gust-pi2", "pid-gust-pi2"]
    root = make_root(tmp_path, configs, ["paper", 1, 2], {
        ("proof-gust-pi2", None): metrics(rms_wind=0.5), ("proof-gust-pi2", 1): metrics(rms_wind=0.4),
        ("proof-gust-pi2", 2): metrics(rms_wind=9.0),              # pid has no seed 2: left out of the comparison
        ("pid-gust-pi2", None): metrics(rms_wind=0.3), ("pid-gust-pi2", 1): metrics(rms_wind=0.5)})
    by, titles = cmp_.load(root)
    assert cmp_.common_labels(by, configs) == ["paper", "1"]
    secs = cmp_.sections(root, by, titles)
    body = secs["gust-pi2"]
    assert "the 2 seeds every law flew (paper, 1)" in body
    proof_row = next(ln for ln in body.splitlines() if ln.startswith("| ANSFT proof"))
    assert "0.450 [0.400, 0.500]" in proof_row                     # mean [min, max] of xy RMS wind, seed 2 left out
    pid_row = next(ln for ln in body.splitlines() if ln.startswith("| PID |"))
    # pid - proof: (0.3 - 0.5 + 0.5 - 0.4) / 2 = -0.05 = -11 % of 0.45; better on 1 of 2 seeds
    assert "| -0.050 (-11 %), better on 1/2 |" in pid_row
    assert "| `proof-gust-pi2` | 3 | paper, 1, 2 | ok 3 |" in secs["counts"]


@pytest.mark.parametrize("name,want", [("dob-mil-fov80-est", {"law": "dob", "turb": "mil", "cam": "fov80", "est": True}),
                                       ("proof-gust-pi2", {"law": "proof", "turb": "gust", "cam": "pi2", "est": False}),
                                       ("proof-truth-mil", None)])
def test_comparison_names(name, want):
    assert script("comparison").parse(name) == want


def test_comparison_estimate_against_truth_of_the_same_law(tmp_path):
    cmp_ = script("comparison")
    configs = ["proof-mil-pi2", "dob-mil-pi2", "proof-mil-pi2-est", "dob-mil-pi2-est"]
    root = make_root(tmp_path, configs, ["paper", 1], {
        ("proof-mil-pi2", None): metrics(rms_wind=0.8), ("proof-mil-pi2", 1): metrics(rms_wind=0.6),
        ("dob-mil-pi2", None): metrics(rms_wind=0.3), ("dob-mil-pi2", 1): metrics(rms_wind=0.2),
        ("proof-mil-pi2-est", None): metrics(rms_wind=1.0), ("proof-mil-pi2-est", 1): metrics(rms_wind=0.5),
        ("dob-mil-pi2-est", None): metrics(rms_wind=0.4)})   # the estimate group's common seeds: paper only
    by, titles = cmp_.load(root)
    body = cmp_.sections(root, by, titles)["mil-pi2"]
    cost = body.split("Estimate against truth")[1]
    proof = next(ln for ln in cost.splitlines() if ln.startswith("| ANSFT proof |"))
    dob = next(ln for ln in cost.splitlines() if ln.startswith("| ANSFT-DOB |"))
    # paper seed only: proof 1.0 - 0.8 = +0.2 = +25 % of 0.8, worse; dob 0.4 - 0.3 = +0.1 = +33 % of 0.3
    assert "| +0.200 (+25 %), better on 0/1 |" in proof
    assert "| +0.100 (+33 %), better on 0/1 |" in dob
    assert "Target motion estimated from the image (1 seeds: paper)" in body
