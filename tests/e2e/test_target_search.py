"""A knocked-out target is found again: `skyservo run` with a short strong gust, end to end.

Calm air except a 14 m/s north gust from 8 s to 11 s (no turbulence): it pushes the vehicle ~2 m
off the target, so no marker stays in the image (truth markers_in_view = 0 from ~9.3 s). The
companion predicts the target, climbs to search and re-engages the law as soon as a marker is
back; the truth must show the loss, its end, and the target tracked again to the end of the
flight. Before the search (the companion needed all four markers, then hovered and held) the
target was never found again: target_losses would end with found_s null and the vehicle would
sit in hold ~2 m away. About 20 s of machine time on the 2-core reference machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightcore import wire

pytestmark = pytest.mark.e2e

SKYSERVO = [sys.executable, "-m", "skyservo.cli"]
GUST = ["--set", "wind.turbulence=none", "--set", "wind.mean_std=[0.0,0.0,0.0]", "--set", "wind.start=8",
        "--set", "wind.end=11", "--set", "wind.mean=[14.0,0.0,0.0]"]
DURATION_S = 24.0


@pytest.fixture(scope="module")
def knocked_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("knockout") / "run"
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    p = subprocess.run([*SKYSERVO, "run", "--out", str(out), "--duration", str(DURATION_S), "--no-progress", *GUST],
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=240, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    return out


def test_the_gust_knocks_the_target_out_and_it_is_found_again(knocked_out):
    from skyservo.series import extract_series
    from skyservo.tlog import TlogReader

    m = json.loads((knocked_out / "metrics.json").read_text())
    losses = m["target_losses"]
    assert losses, "the gust must push every marker out of the image"
    assert all(e["found_s"] is not None for e in losses), losses
    assert 8.0 < losses[0]["lost_s"] < 11.0               # during the gust
    last_found = losses[-1]["found_s"]
    assert last_found < 16.0
    series = extract_series(TlogReader(knocked_out / "flight.tlog"))
    tr = series.truth
    after = tr.t >= last_found
    assert tr["markers_in_view"][after].min() >= 1           # tracked to the end
    assert tr["offboard"][after].min() == 1.0                # never handed back to hold
    xy = np.hypot(tr["pos_n"] - tr["target_pos_n"], tr["pos_e"] - tr["target_pos_e"])
    height = tr["target_pos_d"] - tr["pos_d"]
    end = tr.t >= DURATION_S - 4.0
    assert xy[end].max() < 0.05 and np.abs(height[end] - 2.5).max() < 0.05   # back over it at z_d
    assert xy[(tr.t > 9.0) & (tr.t < 12.0)].max() > 1.5      # it really was knocked away
    # The companion said what it did: prediction, then search, then found (its IBVS signal).
    ib = series.ibvs
    stages = {wire.SEARCH_STAGES[int(s)] for s in ib["search"][np.isfinite(ib["search"])]}
    assert {"tracking", "predict", "search"} <= stages
    log = (knocked_out / "companion.log").read_text()
    assert "target lost: predicting it" in log and "target found again after" in log
