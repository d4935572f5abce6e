"""Parameter table: complete list, REAL32 round trip, range checks, effect on the scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.params import ARDUPILOT_PARAMS, COMMON_PARAMS, ParamTable, param_specs


def test_lists_are_fixed_unique_and_fit_param_id(paper):
    px4 = param_specs("px4")
    ap = param_specs("ardupilot")
    assert ap[: len(px4)] == px4  # same order: ArduPilot only appends
    assert [s.name for s in ap[len(px4):]] == ["GUID_OPTIONS", "GUID_TIMEOUT"]
    names = [s.name for s in ap]
    assert len(set(names)) == len(names)
    assert all(1 <= len(n) <= 16 for n in names)
    for name in ("COM_OF_LOSS_T", "TORQUE_MAX", "THRUST_MAX", "ATT_R_LAM1", "ATT_Y_BETA", "SR_ATT_HZ"):
        assert name in names
    with pytest.raises(ValueError, match="bogus"):
        param_specs("bogus")


def test_values_come_from_the_scenario(paper):
    t = ParamTable.for_scenario(paper, "ardupilot")
    assert t.value(t.index("COM_OF_LOSS_T")) == paper.autopilot.offboard_loss_timeout == 1.0
    assert t.value(t.index("TORQUE_MAX")) == paper.vehicle.torque_max == 0.025
    assert t.value(t.index("ATT_P_ALPHA")) == paper.inner.pitch.alpha == 10.0
    assert t.value(t.index("GUID_TIMEOUT")) == 3.0
    assert t.value(t.index("GUID_OPTIONS")) == 8.0
    assert t.index("no_such") == -1
    assert ParamTable.for_scenario(paper, "px4").index("GUID_OPTIONS") == -1


def test_set_changes_exactly_one_scenario_key(paper):
    t = ParamTable.for_scenario(paper, "px4")
    v32 = float(np.float32(0.7))  # what arrives from a REAL32 PARAM_SET
    new, err = t.set("COM_OF_LOSS_T", v32)
    assert err is None
    assert new.scenario.autopilot.offboard_loss_timeout == v32
    assert t.scenario.autopilot.offboard_loss_timeout == 1.0  # immutable
    new2, err = new.set("ATT_R_LAM2", 2.5)
    assert err is None and new2.scenario.inner.roll.lambda2 == 2.5
    assert new2.scenario.inner.pitch.lambda2 == paper.inner.pitch.lambda2
    for i, spec in enumerate(t.specs):
        if spec.name not in ("COM_OF_LOSS_T", "ATT_R_LAM2"):
            assert new2.value(i) == t.value(i), spec.name


@pytest.mark.parametrize("name,value", [
    ("TORQUE_MAX", 0.0), ("TORQUE_MAX", -1.0), ("COM_OF_LOSS_T", 61.0), ("THRUST_MAX", math.nan),
    ("SR_ATT_HZ", math.inf), ("ATT_Y_ALPHA", 0.0), ("GUID_OPTIONS", 8.5), ("GUID_OPTIONS", 70000.0),
])
def test_out_of_range_refused_value_unchanged(paper, name, value):
    t = ParamTable.for_scenario(paper, "ardupilot")
    before = t.value(t.index(name))
    new, err = t.set(name, value)
    assert new is t and err is not None and name in err
    assert new.value(new.index(name)) == before


def test_integer_param_stored_as_int(paper):
    t = ParamTable.for_scenario(paper, "ardupilot")
    new, err = t.set("GUID_OPTIONS", 0.0)
    assert err is None and new.scenario.autopilot.guided_options == 0
    assert isinstance(new.scenario.autopilot.guided_options, int)


def test_unknown_name_refused(paper):
    t = ParamTable.for_scenario(paper, "px4")
    new, err = t.set("NOPE", 1.0)
    assert new is t and "NOPE" in err


def test_every_range_contains_the_paper_value(paper):
    for spec in COMMON_PARAMS + ARDUPILOT_PARAMS:
        t = ParamTable.for_scenario(paper, "ardupilot")
        assert spec.check(t.value(t.index(spec.name))) is None, spec.name


def test_docs_wire_lists_every_parameter_and_truth_field(paper):
    from pathlib import Path

    from flightcore import wire

    text = (Path(__file__).resolve().parents[3] / "docs" / "wire.md").read_text()
    t = ParamTable.for_scenario(paper, "ardupilot")
    for i, spec in enumerate(t.specs):
        row = f"| {i} | `{spec.name}` | `{'.'.join(spec.path)}` | {t.value(i):g} |"
        assert row in text, row
    for layout in (wire.TRUTH, wire.IBVS):
        for i, (name, unit) in enumerate(layout.fields):
            assert f"| {i} | `{name}` | {unit} |" in text, (layout.name, name)
    assert f"`param_count` = {len(param_specs('px4'))} (PX4) / {len(param_specs('ardupilot'))} (ArduPilot)" in text
