"""Paper reproduction study (docs/reproduction.md §2): a matrix of ``skyservo run`` flights, the paper's claims
checked on each, tables into docs/reproduction.md.

Run from the repository root (children inherit the niceness):

    nice -n 10 .venv/bin/python benchmarks/reproduce.py --root runs/reproduce --jobs 2 \
        [--groups main,filter] [--seeds 1-10] [--filter-seeds 1-3] [--duration 80] [--dry-run]
    .venv/bin/python benchmarks/reproduce.py --root runs/reproduce --report-only

Groups (configuration = adaptive-law reading x target motion x turbulence level x command filter):

* ``main``: law ``printed`` (Eq. 28) / ``proof`` (Eq. 49), in both loops, x target motion ``truth`` /
  ``estimate`` x turbulence ``mil`` (``wind.turbulence_scale`` = 1, MIL-normalised) / ``gust30``
  (scale :data:`GUST30_SCALE`, calibrated to the paper's "a maximum of approximately 30 km/h gusts");
  command filter on. Seeds: the paper's own (no ``--seed``) and ``--seeds``.
* ``filter``: law ``proof``, truth, both turbulence levels, ``inner.command_filter = false``; the
  filter-on twins are the ``main`` runs with the same seeds (paper + ``--filter-seeds``).
* ``fov``: the camera widened to 80 deg horizontal FOV (:data:`WIDE_SENSOR_M`; the paper gives only
  f_l) for proof/truth at both levels, proof/estimate and printed/truth at ``gust30``; ``--seeds``.
* ``mean``: laws ``printed`` / ``proof``, truth, the 1 Hz mean wind alone (scale 0), ``--seeds``.
* ``k0``: law ``printed``, truth, ``outer.x.k0 = outer.y.k0 =`` :data:`K0_PRINTED` (the paper gives
  no k(0); docs/notation.md §Adaptive-law readings), levels ``gust30`` and ``mean``, ``--seeds``.
* ``wind``: no flights; the wind statistics of :func:`wind_calibration` (max horizontal wind speed
  over the wind window, per turbulence scale, over seeds) that justify :data:`GUST30_SCALE`.

Each run goes to ``ROOT/<configuration>/<paper|sNNN>/`` (docs/architecture.md §Run folder). A run whose
``metrics.json`` exists is skipped (resumable); a folder without it is removed and flown again.
Per run the script adds ``extra.json`` (adaptive gains, saturation in the wind window, tilt, wind
and drag peaks, first loss of the target) read from ``flight.tlog``. It writes ``ROOT/results.json``
(every run's metrics, extras and claim verdicts, and the per-configuration aggregates), prints the
markdown tables and rewrites them in docs/reproduction.md between
``<!-- reproduce:begin NAME -->`` / ``<!-- reproduce:end NAME -->`` markers (``--no-write`` keeps
the doc). Runs are processes on a shared machine: RTF and wall times are noisy.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402


MIL_SCALE = 1.0
"""wind.turbulence_scale of the MIL-normalised von Karman turbulence (sigma_u = 2.94 m/s)."""
GUST30_SCALE = 0.2
"""wind.turbulence_scale calibrated to "a maximum of approximately 30 km/h gusts" (see ``wind``)."""
TURBULENCE = {"mil": MIL_SCALE, "gust30": GUST30_SCALE}
"""The two turbulence levels of the main matrix."""
LEVELS = {**TURBULENCE, "mean": 0.0}
"""Every level a configuration may use; "mean" = the 1 Hz mean wind alone, no turbulence."""
K0_PRINTED = 0.5
"""outer.x.k0 = outer.y.k0 of the ``k0`` group (2.7 / 3.5 s decoupled settling, docs/notation.md
§Adaptive-law readings)."""
LAWS = ("proof", "printed")
MOTIONS = ("truth", "estimate")
CHANNELS = ("x", "y", "z", "psi")
PRE_WIND_S = 5.0
"""The settled gains are the mean over the last PRE_WIND_S seconds before the wind starts."""
GAIN_RISE = 1.1
"""A gain "rises in wind" when its mean in the wind window is at least GAIN_RISE x its settled value."""
RISE_CHANNELS = ("x", "y", "z")
"""The channels the drag (7) acts on; (7) has no torque, so the yaw gain is reported, not judged."""
GAIN_JUMP_SMOOTH = 0.05
"""A gain history is "smooth" when no frame-to-frame step exceeds this fraction of its peak."""
THRUST_LIMIT_N = 30.0
TORQUE_LIMIT_NM = 0.025
CONVERGE_LIMIT_S = 5.0
YAW_LIMIT_RAD = 0.05
GROUPS = ("main", "filter", "fov", "mean", "k0", "wind", "target")
WIDE_SENSOR_M = (0.005102, 0.003826)
"""camera.sensor_size of the ``fov`` group: 80 deg x 64 deg at f_l = 3.04 mm (a common Gazebo camera
horizontal_fov, 1.396 rad) instead of the Raspberry Pi v2's 62.2 deg x 48.8 deg (3.68 x 2.76 mm)."""
PI2_SENSOR_M = (0.00368, 0.00276)
"""camera.sensor_size of the Raspberry Pi camera v2 (62.2 deg x 48.8 deg at f_l = 3.04 mm)."""
CALIBRATION_SCALES = (0.0, 0.1, 0.2, 0.25, 0.3, 0.5, 0.75, 1.0)
CALIBRATION_SEEDS = 40
GUST_STATEMENT_KMH = 30.0
MARK = "<!-- reproduce:{} {} -->"


# ----------------------------------------------------------------------------------------- matrix

@dataclasses.dataclass(frozen=True)
class Config:
    """One configuration of the study; ``name`` is its folder under the root."""

    law: str
    motion: str
    turbulence: str
    command_filter: bool = True
    k0_xy: float | None = None
    wide_fov: bool = False

    @property
    def name(self) -> str:
        return (f"{self.law}-{self.motion}-{self.turbulence}" + ("" if self.command_filter else "-nofilter")
                + ("" if self.k0_xy is None else f"-k0xy{self.k0_xy:g}") + ("-fov80" if self.wide_fov else ""))

    def sets(self) -> list[str]:
        """``--set`` overrides of the paper scenario."""
        out = [f"outer.adaptive_law={self.law}", f"inner.adaptive_law={self.law}",
               f"wind.turbulence_scale={LEVELS[self.turbulence]}",
               f"inner.command_filter={'true' if self.command_filter else 'false'}"]
        if self.k0_xy is not None:
            out += [f"outer.x.k0={self.k0_xy}", f"outer.y.k0={self.k0_xy}"]
        # The camera always explicitly: the study's names say which one, whatever the paper default.
        sensor = WIDE_SENSOR_M if self.wide_fov else PI2_SENSOR_M
        out += [f"camera.sensor_size=[{sensor[0]},{sensor[1]}]"]
        return out


@dataclasses.dataclass(frozen=True)
class Run:
    """One flight: a configuration, a seed (None = the paper's own seeds) and a duration [s]."""

    config: Config
    seed: int | None
    duration: float

    @property
    def label(self) -> str:
        return "paper" if self.seed is None else f"s{self.seed:03d}"

    def folder(self, root: Path) -> Path:
        return root / self.config.name / self.label

    def argv(self, root: Path, skyservo: str) -> list[str]:
        cmd = [skyservo, "run", "--scenario", "paper", "--duration", f"{self.duration:g}",
               "--target-motion", self.config.motion, "--out", str(self.folder(root)), "--no-progress"]
        for s in self.config.sets():
            cmd += ["--set", s]
        if self.seed is not None:
            cmd += ["--seed", str(self.seed)]
        return cmd


def parse_seeds(text: str) -> list[int]:
    """"1-10,15" -> [1, ..., 10, 15]; "" -> []."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise SystemExit(f"bad seed list item {part!r} (want N or N-M)")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise SystemExit(f"bad seed range {part!r}: {hi} < {lo}")
        out += range(lo, hi + 1)
    return out


def main_configs() -> list[Config]:
    return [Config(law, motion, turb) for turb in TURBULENCE for law in LAWS for motion in MOTIONS]


def filter_configs() -> list[Config]:
    return [Config("proof", "truth", turb, command_filter=False) for turb in TURBULENCE]


def mean_configs() -> list[Config]:
    return [Config(law, "truth", "mean") for law in LAWS]


def k0_configs() -> list[Config]:
    return [Config("printed", "truth", turb, k0_xy=K0_PRINTED) for turb in ("gust30", "mean")]


def fov_configs() -> list[Config]:
    return [Config("proof", "truth", "gust30", wide_fov=True), Config("proof", "truth", "mil", wide_fov=True),
            Config("proof", "estimate", "gust30", wide_fov=True), Config("printed", "truth", "gust30", wide_fov=True)]


def target_configs() -> list[Config]:
    """The target-loss study (docs/reproduction.md §7.2): proof/truth, both cameras, both turbulence levels."""
    return [Config("proof", "truth", turb, wide_fov=wide) for wide in (False, True) for turb in TURBULENCE]


def all_configs() -> list[Config]:
    return main_configs() + fov_configs() + mean_configs() + k0_configs() + filter_configs()


def build_matrix(groups: set[str], seeds: list[int], filter_seeds: list[int], duration: float) -> list[Run]:
    """Runs in the order they are flown: the paper seeds first, then seeds in increasing order;
    within one seed the configurations of ``main`` then ``filter``."""
    order: list[int | None] = [None] + sorted(set(seeds) | set(filter_seeds))
    runs: list[Run] = []
    for seed in order:
        if "main" in groups and (seed is None or seed in seeds or seed in filter_seeds):
            for c in main_configs():
                # filter-only seeds need just the filter-on twins of the filter group
                if seed is None or seed in seeds or (c.law == "proof" and c.motion == "truth"):
                    runs.append(Run(c, seed, duration))
        if "filter" in groups and (seed is None or seed in filter_seeds):
            runs += [Run(c, seed, duration) for c in filter_configs()]
        for group, configs in (("fov", fov_configs()), ("mean", mean_configs()), ("k0", k0_configs()),
                               ("target", target_configs())):
            if group in groups and (seed is None or seed in seeds):
                runs += [Run(c, seed, duration) for c in configs if c not in {r.config for r in runs if r.seed == seed}]
    return runs


# ------------------------------------------------------------------------------------------ flying

def fly(run: Run, root: Path, skyservo: str, timeout_s: float, src: Path | None = None) -> dict:
    """Fly one run unless its metrics.json exists; returns {label, rc, wall_s, skipped}.

    ``src``: a source tree (e.g. ``git archive`` of one commit) the flight imports instead of the
    working tree: the child runs with PYTHONPATH=src and cwd=src, so every run of a study uses
    the same code while the working tree changes.
    """
    folder = run.folder(root)
    if (folder / "metrics.json").exists():
        return {"run": f"{run.config.name}/{run.label}", "skipped": True}
    if folder.exists():
        shutil.rmtree(folder)       # an interrupted run: fly it again from scratch
    folder.parent.mkdir(parents=True, exist_ok=True)
    argv = run.argv(root, skyservo)
    t0 = time.monotonic()
    log_path = folder.parent / f"{run.label}.run.log"
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with log_path.open("w") as log:
        try:
            rc = subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT, timeout=timeout_s, env=env,
                                cwd=str(src) if src is not None else None).returncode
        except subprocess.TimeoutExpired:
            rc = -1
    wall = time.monotonic() - t0
    if folder.exists():
        info = {"argv": argv, "rc": rc, "wall_s": wall, "src": str(src) if src else None,
                "src_commit": _commit_of(src)}
        (folder / "run.json").write_text(json.dumps(info, indent=1))
        shutil.move(str(log_path), folder / "run.log")
    return {"run": f"{run.config.name}/{run.label}", "rc": rc, "wall_s": wall, "skipped": False}


def _commit_of(src: Path | None) -> str | None:
    """The commit a source tree was exported from (its SOURCE_COMMIT file), else the working tree's HEAD."""
    if src is not None:
        marker = src / "SOURCE_COMMIT"
        return marker.read_text().strip() if marker.exists() else None
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return None
    return (head + " (+ working tree)") if head else None


# ------------------------------------------------------------------------------------- per-run numbers

def _window_mean(t: np.ndarray, x: np.ndarray, lo: float, hi: float) -> float | None:
    sel = (t >= lo) & (t < hi) & np.isfinite(x)
    return float(np.mean(x[sel])) if sel.any() else None


def _max_or_none(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None


def gain_stats(t: np.ndarray, k: np.ndarray, calm: tuple[float, float], wind: tuple[float, float]) -> dict:
    """Adaptive gain k(t) of one channel (NaN when the law is not running).

    ``calm``/``wind``: mean k over the window ``calm`` (the settled gain, the last
    :data:`PRE_WIND_S` before the wind) and over the wind window [s];
    ``rise``: wind / calm; ``peak`` and ``peak_t`` (whole run); ``jump``: inside the wind window,
    the largest frame-to-frame |dk| between two finite samples as a fraction of the largest k in
    that window (0 for a constant gain, None if the law did not run in the wind).
    """
    out = {"calm": _window_mean(t, k, *calm), "wind": _window_mean(t, k, *wind),
           "peak": _max_or_none(k), "peak_t": None, "rise": None, "jump": None}
    if out["peak"] is not None:
        out["peak_t"] = float(t[np.nanargmax(k)])
    in_wind = (t >= wind[0]) & (t < wind[1])
    kw = k[in_wind]
    peak_w = _max_or_none(kw)
    if peak_w is not None:
        dk = np.diff(kw)
        dk = np.abs(dk[np.isfinite(dk)])
        out["jump"] = float(dk.max() / peak_w) if dk.size and peak_w > 0 else 0.0
    if out["calm"] and out["wind"] is not None:
        out["rise"] = out["wind"] / out["calm"]
    return out


def run_extras(flight_tlog: Path, wind_start: float, wind_end: float) -> dict:
    """Numbers beyond metrics.json from one flight.tlog (truth from the plant, gains from the
    companion's IBVS array): adaptive gains per channel (:func:`gain_stats`), saturation fractions
    inside the wind window, max tilt, max horizontal wind [m/s] and drag [N], first loss of the
    target from the first offboard sample on [s], time of a hold request [s]."""
    from flightcore import wire
    from skyservo.series import extract_series
    from skyservo.tlog import TlogReader

    s = extract_series(TlogReader(str(flight_tlog)))
    out: dict = {}
    truth, ibvs = s.truth, s.ibvs
    if ibvs is not None and len(ibvs):
        pre = (wind_start - PRE_WIND_S, wind_start)
        out["gains"] = {ch: gain_stats(ibvs.t, ibvs[f"k_{ch}"], pre, (wind_start, wind_end))
                        for ch in CHANNELS}
        hold = np.flatnonzero(ibvs["state"] == wire.COMPANION_STATES.index("lost_hold"))
        out["hold_t"] = float(ibvs.t[hold[0]]) if hold.size else None
    if truth is None or not len(truth):
        return out
    t = truth.t
    wind = (t >= wind_start) & (t < wind_end)
    for key, col in (("thrust_sat_frac_wind", "thrust_sat_steps"), ("torque_sat_frac_wind", "torque_sat_steps")):
        idx = np.flatnonzero(wind)
        if idx.size >= 2:
            steps = truth["inner_steps"][idx[-1]] - truth["inner_steps"][idx[0]]
            sat = truth[col][idx[-1]] - truth[col][idx[0]]
            out[key] = float(sat / steps) if steps > 0 else None
    off = np.nan_to_num(truth["offboard"]) > 0.5
    first = np.flatnonzero(off)
    if first.size:
        after = np.arange(len(t)) >= first[0]
        lost = np.flatnonzero(after & (np.nan_to_num(truth["all_in_view"]) < 0.5))
        tilt = np.maximum(np.abs(truth["roll"]), np.abs(truth["pitch"]))
        out["first_lost_t"] = float(t[lost[0]]) if lost.size else None
        out["tilt_max_rad"] = _max_or_none(tilt[after])
        out["tilt_max_calm_rad"] = _max_or_none(tilt[after & (t < wind_start)])
    xy = np.hypot(truth["pos_n"] - truth["target_pos_n"], truth["pos_e"] - truth["target_pos_e"])
    if out.get("first_lost_t") is not None:
        i = int(lost[0])
        out["xy_err_at_loss_m"] = float(xy[i])
        out["tilt_at_loss_rad"] = float(tilt[i])
    if first.size:  # while the IBVS law flies: from engagement to the first loss (or the end)
        i0, i1 = int(first[0]), (int(lost[0]) if out.get("first_lost_t") is not None else len(t) - 1)
        steps = truth["inner_steps"][i1] - truth["inner_steps"][i0]
        sat = truth["torque_sat_steps"][i1] - truth["torque_sat_steps"][i0]
        out["torque_sat_frac_tracking"] = float(sat / steps) if steps > 0 else None
    out["wind_h_max_ms"] = _max_or_none(np.hypot(truth["wind_n"], truth["wind_e"]))
    out["drag_h_max_n"] = _max_or_none(np.hypot(truth["drag_n"], truth["drag_e"]))
    out["xy_err_max_wind_m"] = _max_or_none(xy[wind])
    return out


def _wind_window(scenario_toml: Path) -> tuple[float, float]:
    """wind.start / wind.end [s] of a run, from the resolved scenario.toml in its folder."""
    import tomllib

    wind = tomllib.loads(scenario_toml.read_text())["wind"]
    return float(wind["start"]), float(wind["end"])


def load_run(run: Run, root: Path, recompute: bool = False) -> dict | None:
    """metrics + extras (+ run.json) of a flown run, extras cached in extra.json; None if not flown."""
    folder = run.folder(root)
    mpath = folder / "metrics.json"
    if not mpath.exists():
        return None
    metrics = json.loads(mpath.read_text())
    xpath = folder / "extra.json"
    if xpath.exists() and not recompute:
        extra = json.loads(xpath.read_text())
    else:
        start, end = _wind_window(folder / "scenario.toml")
        extra = run_extras(folder / "flight.tlog", start, end) if (folder / "flight.tlog").exists() else {}
        xpath.write_text(json.dumps(extra, indent=1))
    info = json.loads((folder / "run.json").read_text()) if (folder / "run.json").exists() else {}
    rec = {"config": run.config.name, "seed": run.seed, "label": run.label, "metrics": metrics,
           "extra": extra, "rc": info.get("rc"), "wall_s": info.get("wall_s")}
    rec["claims"] = claims(metrics, extra)
    return rec


# ------------------------------------------------------------------------------------------ claims

def _gains_rise_smooth(extra: dict) -> tuple[bool | None, bool | None]:
    g = extra.get("gains")
    if not g:
        return None, None
    rises = [g[ch]["rise"] for ch in RISE_CHANNELS]
    jumps = [g[ch]["jump"] for ch in CHANNELS]
    rise = None if any(r is None for r in rises) else all(r >= GAIN_RISE for r in rises)
    smooth = None if any(j is None for j in jumps) else all(j <= GAIN_JUMP_SMOOTH for j in jumps)
    return rise, smooth


def claims(m: dict, extra: dict) -> dict[str, bool | None]:
    """The paper's Section V claims, one verdict per run (None: the log cannot tell)."""
    def le(v, lim, tol=0.0):
        return None if v is None else bool(v <= lim + tol)
    alt, xy = m.get("altitude_converge_time_s"), m.get("xy_converge_time_s")
    rise, smooth = _gains_rise_smooth(extra)
    fov = m.get("fov_retention")
    return {
        "flown": not m.get("crashed", True),
        "altitude_converge": alt is not None and alt < CONVERGE_LIMIT_S,
        "xy_converge": xy is not None and xy < CONVERGE_LIMIT_S,
        "fov_whole_run": None if fov is None else bool(fov >= 1.0 - 1e-12),
        "yaw_wind": le(m.get("yaw_err_max_rad", {}).get("wind"), YAW_LIMIT_RAD),
        "thrust": le(m.get("thrust_max_n"), THRUST_LIMIT_N, 1e-4),
        "torque": le(m.get("torque_max_nm"), TORQUE_LIMIT_NM, 1e-7),
        "gains_rise": rise,
        "gains_smooth": smooth,
    }


CLAIMS = (
    # key, paper claim, value getter, format
    ("altitude_converge", "altitude converged < 5 s",
     lambda r: r["metrics"].get("altitude_converge_time_s"), "{:.2f} s"),
    ("xy_converge", "xy converged < 5 s", lambda r: r["metrics"].get("xy_converge_time_s"), "{:.2f} s"),
    ("fov_whole_run", "target in view all run (fov_retention = 1)",
     lambda r: r["metrics"].get("fov_retention"), "{:.3f}"),
    ("yaw_wind", "yaw error in wind <= 0.05 rad", lambda r: r["metrics"]["yaw_err_max_rad"].get("wind"), "{:.3f} rad"),
    ("thrust", "thrust <= 30 N", lambda r: r["metrics"].get("thrust_max_n"), "{:.2f} N"),
    (None, "  time at thrust limit (thrust_sat_frac)", lambda r: r["metrics"].get("thrust_sat_frac"), "{:.4f}"),
    ("torque", "torques <= 0.025 N m", lambda r: r["metrics"].get("torque_max_nm"), "{:.4f} N m"),
    (None, "  time at torque limit (torque_sat_frac)", lambda r: r["metrics"].get("torque_sat_frac"), "{:.4f}"),
    (None, "  ... inside the wind window", lambda r: r["extra"].get("torque_sat_frac_wind"), "{:.4f}"),
    (None, "  ... while tracking (engagement to first loss)",
     lambda r: r["extra"].get("torque_sat_frac_tracking"), "{:.4f}"),
    ("gains_rise", f"gains rise in wind (mean k in wind >= {GAIN_RISE:g} x settled k before it; x, y, z)",
     lambda r: _min_gain(r, "rise", RISE_CHANNELS), "{:.2f}"),
    ("gains_smooth", f"gains smooth in wind (max frame step <= {GAIN_JUMP_SMOOTH:.0%} of the wind peak, all 4)",
     lambda r: _max_gain(r, "jump"), "{:.3f}"),
)


def _min_gain(rec: dict, key: str, channels: tuple[str, ...] = CHANNELS) -> float | None:
    g = rec["extra"].get("gains")
    vals = [g[ch][key] for ch in channels] if g else []
    return None if not vals or any(v is None for v in vals) else min(vals)


def _max_gain(rec: dict, key: str) -> float | None:
    g = rec["extra"].get("gains")
    vals = [g[ch][key] for ch in CHANNELS] if g else []
    return None if not vals or any(v is None for v in vals) else max(vals)


# ------------------------------------------------------------------------------------------ tables

def _fmt(v, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return fmt.format(v)


def _stat(values: list, fmt: str) -> str:
    """mean [min, max] of the non-None values, 'n of N' when some are None (never reached)."""
    vals = [v for v in values if v is not None]
    if not vals:
        return f"never ({len(values)})"
    plain = fmt.split(" ")[0]  # the number format without its unit
    text = f"{fmt.format(float(np.mean(vals)))} [{plain.format(min(vals))}, {plain.format(max(vals))}]"
    if len(vals) < len(values):
        text += f" ({len(values) - len(vals)} never)"
    return text


def _passes(recs: list[dict], key: str) -> str:
    verdicts = [r["claims"][key] for r in recs]
    return f"{sum(1 for v in verdicts if v)}/{len(verdicts)}"


def config_title(name: str) -> str:
    c = _config_by_name(name)
    if c is None:
        return name
    turb = {"mil": f"MIL turbulence (scale {MIL_SCALE:g})",
            "gust30": f"gust-calibrated turbulence (scale {GUST30_SCALE:g})",
            "mean": "mean wind only (scale 0)"}[c.turbulence]
    law = "printed Eq. (28)" if c.law == "printed" else "proof Eq. (49)"
    return (f"{law}, target motion {c.motion}, {turb}" + ("" if c.command_filter else ", no command filter")
            + ("" if c.k0_xy is None else f", outer.x.k0 = outer.y.k0 = {c.k0_xy:g}")
            + (", 80° camera (sensor 5.10 x 3.83 mm)" if c.wide_fov else ""))


def _config_by_name(name: str) -> Config | None:
    for c in all_configs():
        if c.name == name:
            return c
    return None


def table_summary(by_config: dict[str, list[dict]]) -> str:
    """Configuration x claim: runs passing / runs flown."""
    keys = [k for k, *_ in CLAIMS if k]
    head = ["configuration", "runs", "crashed", "alt < 5 s", "xy < 5 s", "FOV = 1", "yaw ≤ 0.05",
            "T ≤ 30 N", "τ ≤ 0.025", "k rise", "k smooth"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, recs in by_config.items():
        crashed = sum(1 for r in recs if r["metrics"].get("crashed"))
        row = [f"`{name}`", str(len(recs)), str(crashed)] + [_passes(recs, k) for k in keys]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def table_detail(name: str, recs: list[dict]) -> str:
    """Paper claim vs measured (mean [min, max] over seeds) for one configuration."""
    seeds = ", ".join(r["label"] for r in recs)
    lines = [f"**{config_title(name)}** (`{name}`; {len(recs)} runs: {seeds})", "",
             "| paper claim | measured mean [min, max] | runs meeting it | paper seed |",
             "|---|---|---|---|"]
    paper = next((r for r in recs if r["seed"] is None), None)
    for key, text, get, fmt in CLAIMS:
        vals = [get(r) for r in recs]
        row = [text, _stat(vals, fmt), _passes(recs, key) if key else "",
               _fmt(get(paper), fmt) if paper else "–"]
        lines.append("| " + " | ".join(row) + " |")
    kept = [r for r in recs if r["claims"]["fov_whole_run"]]
    if kept:
        vals = [r["metrics"]["yaw_err_max_rad"].get("wind") for r in kept]
        lines.append(f"| *yaw error in wind, runs that kept the target ({len(kept)})* | "
                     f"{_stat(vals, '{:.3f} rad')} | {sum(v is not None and v <= YAW_LIMIT_RAD for v in vals)}/"
                     f"{len(kept)} | |")
    extra = [("xy RMS error in wind", lambda r: r["metrics"]["xy_err_rms_m"].get("wind"), "{:.3f} m"),
             ("max xy error in wind", lambda r: r["extra"].get("xy_err_max_wind_m"), "{:.3f} m"),
             ("first loss of the target", lambda r: r["extra"].get("first_lost_t"), "{:.2f} s"),
             ("xy error at that moment", lambda r: r["extra"].get("xy_err_at_loss_m"), "{:.3f} m"),
             ("tilt at that moment", lambda r: r["extra"].get("tilt_at_loss_rad"), "{:.3f} rad"),
             ("max tilt", lambda r: r["extra"].get("tilt_max_rad"), "{:.3f} rad"),
             ("max horizontal wind", lambda r: r["extra"].get("wind_h_max_ms"), "{:.2f} m/s"),
             ("max horizontal drag", lambda r: r["extra"].get("drag_h_max_n"), "{:.2f} N"),
             ("k_x settled → mean in wind", lambda r: _g(r, "x"), "{}"),
             ("k_z settled → mean in wind", lambda r: _g(r, "z"), "{}"),
             ("RTF", lambda r: r["metrics"].get("rtf"), "{:.2f}")]
    for ch in CHANNELS:
        extra.insert(-1, (f"k_{ch} rise (mean in wind / settled)",
                          lambda r, ch=ch: (r["extra"].get("gains") or {}).get(ch, {}).get("rise"), "{:.2f}"))
    for text, get, fmt in extra:
        vals = [get(r) for r in recs]
        if fmt == "{}":
            cell = _fmt(get(paper), fmt) if paper else "–"
            lines.append(f"| *{text}* | | | {cell} |")
        else:
            lines.append(f"| *{text}* | {_stat(vals, fmt)} | | {_fmt(get(paper), fmt) if paper else '–'} |")
    return "\n".join(lines)


def _g(rec: dict, ch: str) -> str | None:
    g = rec["extra"].get("gains")
    if not g or g[ch]["calm"] is None:
        return None
    w = g[ch]["wind"]
    return f"{g[ch]['calm']:.4f} → {'–' if w is None else f'{w:.4f}'}"


def table_paper_seed(by_config: dict[str, list[dict]]) -> str:
    """The paper-seed run of every configuration, the metrics of docs/architecture.md §Run folder."""
    head = ["configuration", "alt conv [s]", "xy conv [s]", "FOV", "xy RMS calm/wind/after [m]",
            "yaw max wind [rad]", "T max [N]", "τ max [N m]", "τ sat", "offboard [s]", "RTF"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, recs in by_config.items():
        r = next((x for x in recs if x["seed"] is None), None)
        if r is None:
            continue
        m = r["metrics"]
        rms = "/".join(_fmt(m["xy_err_rms_m"].get(w), "{:.3f}") for w in ("calm", "wind", "after"))
        row = [f"`{name}`", _fmt(m.get("altitude_converge_time_s"), "{:.2f}"),
               _fmt(m.get("xy_converge_time_s"), "{:.2f}"), _fmt(m.get("fov_retention"), "{:.3f}"), rms,
               _fmt(m["yaw_err_max_rad"].get("wind"), "{:.3f}"), _fmt(m.get("thrust_max_n"), "{:.2f}"),
               _fmt(m.get("torque_max_nm"), "{:.4f}"), _fmt(m.get("torque_sat_frac"), "{:.4f}"),
               _fmt(m.get("offboard_time_s"), "{:.1f}"), _fmt(m.get("rtf"), "{:.2f}")]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _losses(rec: dict) -> list[dict]:
    return rec["metrics"].get("target_losses") or []


def _reacquire_s(recs: list[dict]) -> list[float]:
    return [e["found_s"] - e["lost_s"] for r in recs for e in _losses(r) if e["found_s"] is not None]


def table_target(by_config: dict[str, list[dict]]) -> str:
    """The target-loss study (group ``target``): per configuration, the truth's target_in_view,
    fov_retention, target_losses (count, never found, time to re-acquire) and the wind-phase xy RMS."""
    head = ["configuration", "runs", "target_in_view mean [min, max]", "runs never without a marker",
            "fov_retention mean [min, max]", "losses (never found)", "re-acquired after [s] median [max]",
            "xy RMS wind [m] mean [min, max]", "crashed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = {c.name for c in target_configs()}
    for name, recs in by_config.items():
        if name not in names:
            continue
        m = [r["metrics"] for r in recs]
        losses = [e for r in recs for e in _losses(r)]
        never = sum(1 for e in losses if e["found_s"] is None)
        re_s = _reacquire_s(recs)
        row = [f"`{name}`", str(len(recs)), _stat([x.get("target_in_view") for x in m], "{:.3f}"),
               f"{sum(1 for r in recs if not _losses(r))}/{len(recs)}",
               _stat([x.get("fov_retention") for x in m], "{:.3f}"), f"{len(losses)} ({never})",
               (f"{float(np.median(re_s)):.2f} [{max(re_s):.2f}]" if re_s else "–"),
               _stat([(x.get("xy_err_rms_m") or {}).get("wind") for x in m], "{:.3f}"),
               str(sum(1 for x in m if x.get("crashed")))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def table_target_paper(by_config: dict[str, list[dict]]) -> str:
    """The paper-seed run of each ``target`` configuration, with its losses."""
    from skyservo.inspect import format_losses

    head = ["configuration", "target_in_view", "fov_retention", "target_losses", "xy RMS calm / wind / after [m]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = {c.name for c in target_configs()}
    for name, recs in by_config.items():
        paper = next((r for r in recs if r["seed"] is None), None)
        if name not in names or paper is None:
            continue
        m = paper["metrics"]
        xy = m.get("xy_err_rms_m") or {}
        row = [f"`{name}`", _fmt(m.get("target_in_view"), "{:.3f}"), _fmt(m.get("fov_retention"), "{:.3f}"),
               format_losses(_losses(paper)),
               " / ".join(_fmt(xy.get(w), "{:.3f}") for w in ("calm", "wind", "after"))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def table_filter(by_config: dict[str, list[dict]]) -> str:
    """Command filter on vs off, same seeds, law proof, truth."""
    head = ["turbulence", "command filter", "runs", "xy < 5 s", "xy RMS calm [m]", "max tilt before wind [rad]",
            "FOV = 1", "xy RMS wind [m]", "yaw max wind [rad]",
            "τ sat (whole run)", "τ sat (wind)", "max tilt [rad]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for turb in TURBULENCE:
        off = by_config.get(Config("proof", "truth", turb, False).name, [])
        labels = {r["label"] for r in off}
        on = [r for r in by_config.get(Config("proof", "truth", turb).name, []) if r["label"] in labels]
        for flag, recs in (("on", on), ("off", off)):
            if not recs:
                continue
            row = [f"{turb} ({TURBULENCE[turb]:g})", flag, ", ".join(sorted(r["label"] for r in recs)),
                   _passes(recs, "xy_converge"),
                   _stat([r["metrics"]["xy_err_rms_m"].get("calm") for r in recs], "{:.3f}"),
                   _stat([r["extra"].get("tilt_max_calm_rad") for r in recs], "{:.3f}"),
                   _passes(recs, "fov_whole_run"),
                   _stat([r["metrics"]["xy_err_rms_m"].get("wind") for r in recs], "{:.3f}"),
                   _stat([r["metrics"]["yaw_err_max_rad"].get("wind") for r in recs], "{:.3f}"),
                   _stat([r["metrics"].get("torque_sat_frac") for r in recs], "{:.4f}"),
                   _stat([r["extra"].get("torque_sat_frac_wind") for r in recs], "{:.4f}"),
                   _stat([r["extra"].get("tilt_max_rad") for r in recs], "{:.3f}")]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ wind calibration

def wind_calibration(scales=CALIBRATION_SCALES, n_seeds: int = CALIBRATION_SEEDS, dt: float = 0.01) -> dict:
    """Max over the wind window of the horizontal wind speed |(w_N, w_E)| and of the larger
    horizontal component max(|w_N|, |w_E|) [km/h], for the paper seeds and seeds 1..n_seeds,
    per turbulence scale (the model `skyservo wind` exports, sim.wind.WindModel)."""
    from flightcore.config import load_scenario, with_seed
    from sim.wind import WindModel

    base = load_scenario("paper", [])
    out = {"seeds": n_seeds, "window_s": [base.wind.start, base.wind.end], "rows": []}
    for scale in scales:
        mag, comp, mean_mag = [], [], []
        for seed in [None, *range(1, n_seeds + 1)]:
            sc = load_scenario("paper", [f"wind.turbulence_scale={scale}"])
            if seed is not None:
                sc = with_seed(sc, seed)
            m = WindModel(sc.wind, dt, sc.duration)
            g = (m.t >= sc.wind.start) & (m.t <= sc.wind.end)
            w, mean = np.asarray(m.wind)[g], np.asarray(m.mean)[g]
            mag.append(3.6 * float(np.hypot(w[:, 0], w[:, 1]).max()))
            comp.append(3.6 * float(np.abs(w[:, :2]).max()))
            mean_mag.append(3.6 * float(np.hypot(mean[:, 0], mean[:, 1]).max()))
        out["rows"].append({"scale": scale, "paper_mag_kmh": mag[0], "paper_comp_kmh": comp[0],
                            "mag_kmh": mag[1:], "comp_kmh": comp[1:], "mean_only_mag_kmh": mean_mag[1:]})
    return out


def table_wind(cal: dict) -> str:
    n = cal["seeds"]
    head = ["turbulence_scale", "σ_u [m/s]", "paper seeds: max ‖w_h‖ [km/h]", "paper seeds: max component [km/h]",
            f"{n} seeds: max ‖w_h‖ median [min, max]", f"{n} seeds: max component median [min, max]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    from flightcore.config import load_scenario
    from sim.wind import mil_low_altitude

    w = load_scenario("paper", []).wind
    sigma_u = mil_low_altitude(w.altitude, w.w20, w.altitude_floor)[3]

    def med(xs: list[float]) -> str:
        return f"{np.median(xs):.1f} [{min(xs):.1f}, {max(xs):.1f}]"

    for row in cal["rows"]:
        lines.append(f"| {row['scale']:g} | {sigma_u * row['scale']:.2f} | {row['paper_mag_kmh']:.1f} | "
                     f"{row['paper_comp_kmh']:.1f} | {med(row['mag_kmh'])} | {med(row['comp_kmh'])} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------- doc writing

def replace_section(text: str, name: str, body: str) -> str:
    """Put ``body`` between the begin/end markers called ``name`` (appended at the end if absent)."""
    begin, end = MARK.format("begin", name), MARK.format("end", name)
    block = f"{begin}\n{body.rstrip()}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _: block, text, count=1)
    return text.rstrip() + "\n\n" + block + "\n"


def aggregate(records: list[dict]) -> dict[str, list[dict]]:
    by: dict[str, list[dict]] = {}
    for c in all_configs():
        recs = [r for r in records if r["config"] == c.name]
        if recs:
            by[c.name] = sorted(recs, key=lambda r: (r["seed"] is not None, r["seed"] or 0))
    return by


def summarise(by: dict[str, list[dict]]) -> dict:
    """Per configuration: for each claim the pass count, and mean/min/max of its number."""
    out = {}
    for name, recs in by.items():
        entry = {"runs": [r["label"] for r in recs]}
        for key, text, get, _ in CLAIMS:
            vals = [v for v in (get(r) for r in recs) if v is not None]
            entry[text.strip()] = {"pass": (sum(1 for r in recs if r["claims"][key]) if key else None),
                                   "n": len(recs), "reached": len(vals),
                                   "mean": float(np.mean(vals)) if vals else None,
                                   "min": float(min(vals)) if vals else None,
                                   "max": float(max(vals)) if vals else None}
        out[name] = entry
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", default="runs/reproduce", help="output root (default runs/reproduce)")
    p.add_argument("--jobs", type=int, default=1, help="flights side by side (default 1)")
    p.add_argument("--groups", default="main,filter,wind", help=f"comma list of {', '.join(GROUPS)}")
    p.add_argument("--seeds", default="1-10", help="seeds besides the paper's for main (default 1-10)")
    p.add_argument("--filter-seeds", default="1-3", help="seeds besides the paper's for filter (default 1-3)")
    p.add_argument("--configs", default="", help="only configurations whose name matches this regex")
    p.add_argument("--duration", type=float, default=80.0, help="simulated seconds per run (default 80)")
    p.add_argument("--timeout", type=float, default=900.0, help="wall seconds before a run is killed")
    p.add_argument("--doc", default=str(ROOT / "docs" / "reproduction.md"))
    p.add_argument("--no-write", action="store_true", help="print the tables, leave the doc alone")
    p.add_argument("--report-only", action="store_true", help="fly nothing, tabulate what exists")
    p.add_argument("--dry-run", action="store_true", help="list the runs that would be flown")
    p.add_argument("--src", default=None, help="fly this source tree (git archive of a commit, with a "
                   "SOURCE_COMMIT file) instead of the working tree")
    p.add_argument("--sections", default="", help="write only these tables (comma list; default all)")
    p.add_argument("--tag", default="", help="suffix of the marker names, e.g. 'head' -> filter-head")
    p.add_argument("--recompute-extras", action="store_true", help="re-read every flight.tlog (extra.json)")
    a = p.parse_args(argv)

    groups = {g.strip() for g in a.groups.split(",") if g.strip()}
    unknown = groups - set(GROUPS)
    if unknown:
        raise SystemExit(f"unknown group(s) {sorted(unknown)}; want {', '.join(GROUPS)}")
    if a.jobs < 1:
        raise SystemExit(f"--jobs {a.jobs} must be >= 1")
    root = Path(a.root).resolve()
    if a.src:  # the tables read logs and the wind model with the same code the runs flew
        sys.path.insert(0, str(Path(a.src).resolve()))
    runs = build_matrix(groups, parse_seeds(a.seeds), parse_seeds(a.filter_seeds), a.duration)
    if a.configs:
        runs = [r for r in runs if re.search(a.configs, r.config.name)]
    skyservo = str(Path(sys.executable).with_name("skyservo"))
    if a.dry_run:
        todo = [r for r in runs if not (r.folder(root) / "metrics.json").exists()]
        for r in todo:
            print(" ".join(r.argv(root, skyservo)))
        print(f"{len(todo)} of {len(runs)} runs to fly", file=sys.stderr)
        return 0

    if not a.report_only:
        t0 = time.monotonic()
        with concurrent.futures.ThreadPoolExecutor(max_workers=a.jobs) as pool:
            src = Path(a.src).resolve() if a.src else None
            futs = [pool.submit(fly, r, root, skyservo, a.timeout, src) for r in runs]
            for i, f in enumerate(concurrent.futures.as_completed(futs), 1):
                res = f.result()
                if not res["skipped"]:
                    print(f"[{i}/{len(runs)} {time.monotonic() - t0:7.0f} s] {res['run']}: rc {res['rc']}, "
                          f"{res['wall_s']:.0f} s", file=sys.stderr, flush=True)

    # all runs ever flown under the root (any seeds), not just this invocation's matrix
    every = build_matrix(set(GROUPS), parse_seeds("1-999"), parse_seeds("1-999"), a.duration)
    records = [rec for rec in (load_run(r, root, a.recompute_extras) for r in every if r.folder(root).exists()) if rec]
    by = aggregate(records)
    sections: dict[str, str] = {}
    if by:
        sections["summary"] = table_summary({k: v for k, v in by.items() if _config_by_name(k).command_filter})
        sections["paper-seed"] = table_paper_seed(by)
        main = {c.name for c in main_configs()}
        for turb in TURBULENCE:
            parts = [table_detail(n, recs) for n, recs in by.items()
                     if n in main and _config_by_name(n).turbulence == turb]
            if parts:
                sections[f"detail-{turb}"] = "\n\n".join(parts)
        variants = {c.name for c in fov_configs() + mean_configs() + k0_configs()}
        parts = [table_detail(n, recs) for n, recs in by.items() if n in variants]
        if parts:
            sections["detail-variants"] = "\n\n".join(parts)
        sections["filter"] = table_filter(by)
        if any(n in by for n in (c.name for c in target_configs())):
            sections["target"] = table_target(by)
            sections["target-paper"] = table_target_paper(by)
    results = {"root": str(root), "runs": records, "summary": summarise(by)}
    if "wind" in groups:
        cal = wind_calibration()
        results["wind_calibration"] = cal
        sections["wind"] = table_wind(cal)
    if a.sections:
        keep = {x.strip() for x in a.sections.split(",")}
        sections = {k: v for k, v in sections.items() if k in keep}
    if a.tag:
        sections = {f"{k}-{a.tag}": v for k, v in sections.items()}
    root.mkdir(parents=True, exist_ok=True)
    (root / "results.json").write_text(json.dumps(results, indent=1))
    for name, body in sections.items():
        print(f"\n## {name}\n\n{body}")
    if not a.no_write and sections:
        doc = Path(a.doc)
        text = doc.read_text()
        for name, body in sections.items():
            text = replace_section(text, name, body)
        doc.write_text(text)
        print(f"\nwrote {len(sections)} tables into {doc}; results in {root / 'results.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
