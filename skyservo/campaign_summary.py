"""A campaign's numbers: per-flight extras from a log, the paper's claims per flight, the results
table, the per-configuration summary and its box plots.

A flight's *record* (``record.json`` in its folder, what a worker returns) is a dict::

    {"config", "seed" (None = the paper's), "label", "verdict", "rc", "wall_s", "cpu_s", "host",
     "metrics" (metrics.json, None when the run left none), "extra" (:func:`flight_extras`),
     "error" (why a flight has no metrics, else None), "argv"}

Verdicts are metrics.json's (``ok``, ``failsafe``, ``crashed``, ``child-failed``, ``interrupted``,
skyservo/run.py) or the campaign's own: ``timeout`` (stopped after the spec's wall timeout),
``no-metrics`` (the run ended without a readable flight.tlog), ``worker-died`` (Dask gave up after
its retries), ``error`` (the task raised). The claims are those of docs/reproduction.md §2 ("How a
claim is judged on one run"); everything here is pure (records in, text or figures out) except
:func:`write_box_plots`, which saves PNGs.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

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
FLIGHT_VERDICTS = ("ok", "failsafe", "crashed", "child-failed", "timeout", "no-metrics")
"""Verdicts of a flight that ended by itself: --resume keeps them (``interrupted``, ``worker-died``
and ``error`` are flown again)."""
RECORD_KEYS = ("config", "seed", "label", "verdict", "rc", "wall_s", "cpu_s", "host", "error", "commit", "reused_from")


# ------------------------------------------------------------------------------ per-flight extras

def _window_mean(t: np.ndarray, x: np.ndarray, lo: float, hi: float) -> float | None:
    sel = (t >= lo) & (t < hi) & np.isfinite(x)
    return float(np.mean(x[sel])) if sel.any() else None


def _max_or_none(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None


def gain_stats(t: np.ndarray, k: np.ndarray, calm: tuple[float, float], wind: tuple[float, float]) -> dict:
    """Adaptive gain k(t) of one channel (t (N,) [s], k (N,), NaN when the law is not running).

    ``calm``/``wind``: mean k over the window ``calm`` (the settled gain, the last
    :data:`PRE_WIND_S` before the wind) and over the wind window [s]; ``rise``: wind / calm;
    ``peak`` and ``peak_t`` (whole run); ``jump``: inside the wind window, the largest
    frame-to-frame |dk| between two finite samples as a fraction of the largest k in that window
    (0 for a constant gain, None if the law did not run in the wind).
    """
    out = {"calm": _window_mean(t, k, *calm), "wind": _window_mean(t, k, *wind),
           "peak": _max_or_none(k), "peak_t": None, "rise": None, "jump": None}
    if out["peak"] is not None:
        out["peak_t"] = float(t[np.nanargmax(k)])
    kw = k[(t >= wind[0]) & (t < wind[1])]
    peak_w = _max_or_none(kw)
    if peak_w is not None:
        dk = np.diff(kw)
        dk = np.abs(dk[np.isfinite(dk)])
        out["jump"] = float(dk.max() / peak_w) if dk.size and peak_w > 0 else 0.0
    if out["calm"] and out["wind"] is not None:
        out["rise"] = out["wind"] / out["calm"]
    return out


def flight_extras(series, wind_start: float, wind_end: float) -> dict:
    """Numbers beyond metrics.json from one flight's :class:`~skyservo.series.LogSeries` (truth
    from the plant, gains from the companion's IBVS array): adaptive gains per channel
    (:func:`gain_stats`), saturation fractions inside the wind window, max tilt [rad], max
    horizontal wind [m/s] and drag [N], max xy error in the wind [m], first loss of a marker from
    the first offboard sample on [s], time of a hold request [s]."""
    from flightcore import wire

    out: dict = {}
    truth, ibvs = series.truth, series.ibvs
    if ibvs is not None and len(ibvs):
        pre = (wind_start - PRE_WIND_S, wind_start)
        out["gains"] = {ch: gain_stats(ibvs.t, ibvs[f"k_{ch}"], pre, (wind_start, wind_end)) for ch in CHANNELS}
        hold = np.flatnonzero(ibvs["state"] == wire.COMPANION_STATES.index("lost_hold"))
        out["hold_t"] = float(ibvs.t[hold[0]]) if hold.size else None
    if truth is None or not len(truth):
        return out
    t = truth.t
    wind = (t >= wind_start) & (t < wind_end)
    idx = np.flatnonzero(wind)
    for key, col in (("thrust_sat_frac_wind", "thrust_sat_steps"), ("torque_sat_frac_wind", "torque_sat_steps")):
        if idx.size >= 2:
            steps = truth["inner_steps"][idx[-1]] - truth["inner_steps"][idx[0]]
            sat = truth[col][idx[-1]] - truth[col][idx[0]]
            out[key] = float(sat / steps) if steps > 0 else None
    off = np.nan_to_num(truth["offboard"]) > 0.5
    first = np.flatnonzero(off)
    tilt = np.maximum(np.abs(truth["roll"]), np.abs(truth["pitch"]))
    xy = np.hypot(truth["pos_n"] - truth["target_pos_n"], truth["pos_e"] - truth["target_pos_e"])
    if first.size:
        after = np.arange(len(t)) >= first[0]
        lost = np.flatnonzero(after & (np.nan_to_num(truth["all_in_view"]) < 0.5))
        out["first_lost_t"] = float(t[lost[0]]) if lost.size else None
        out["tilt_max_rad"] = _max_or_none(tilt[after])
        out["tilt_max_calm_rad"] = _max_or_none(tilt[after & (t < wind_start)])
        if lost.size:
            out["xy_err_at_loss_m"] = float(xy[lost[0]])
            out["tilt_at_loss_rad"] = float(tilt[lost[0]])
        # while the law flies: from engagement to the first loss (or the end)
        i0, i1 = int(first[0]), (int(lost[0]) if lost.size else len(t) - 1)
        steps = truth["inner_steps"][i1] - truth["inner_steps"][i0]
        sat = truth["torque_sat_steps"][i1] - truth["torque_sat_steps"][i0]
        out["torque_sat_frac_tracking"] = float(sat / steps) if steps > 0 else None
    out["wind_h_max_ms"] = _max_or_none(np.hypot(truth["wind_n"], truth["wind_e"]))
    out["drag_h_max_n"] = _max_or_none(np.hypot(truth["drag_n"], truth["drag_e"]))
    out["xy_err_max_wind_m"] = _max_or_none(xy[wind])
    return out


# ------------------------------------------------------------------------------------------ claims

def _gains_rise_smooth(extra: dict) -> tuple[bool | None, bool | None]:
    g = extra.get("gains")
    if not g:
        return None, None
    rises = [g.get(ch, {}).get("rise") for ch in RISE_CHANNELS]
    jumps = [g.get(ch, {}).get("jump") for ch in CHANNELS]
    rise = None if any(r is None for r in rises) else all(r >= GAIN_RISE for r in rises)
    smooth = None if any(j is None for j in jumps) else all(j <= GAIN_JUMP_SMOOTH for j in jumps)
    return rise, smooth


def claims(m: dict | None, extra: dict) -> dict[str, bool | None]:
    """The paper's Section V claims, one verdict per flight (None: the log cannot tell; a flight
    without metrics meets none)."""
    if m is None:
        return {k: False for k in CLAIM_KEYS}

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
        "yaw_wind": le((m.get("yaw_err_max_rad") or {}).get("wind"), YAW_LIMIT_RAD),
        "thrust": le(m.get("thrust_max_n"), THRUST_LIMIT_N, 1e-4),
        "torque": le(m.get("torque_max_nm"), TORQUE_LIMIT_NM, 1e-7),
        "gains_rise": rise,
        "gains_smooth": smooth,
    }


CLAIM_KEYS = ("flown", "altitude_converge", "xy_converge", "fov_whole_run", "yaw_wind", "thrust", "torque",
              "gains_rise", "gains_smooth")
CLAIM_HEADS = {"altitude_converge": "alt < 5 s", "xy_converge": "xy < 5 s", "fov_whole_run": "FOV = 1",
               "yaw_wind": "yaw ≤ 0.05", "thrust": "T ≤ 30 N", "torque": "τ ≤ 0.025", "gains_rise": "k rise",
               "gains_smooth": "k smooth"}


def _m(key: str, sub: str | None = None) -> Callable[[dict], float | None]:
    def get(r: dict):
        m = r.get("metrics") or {}
        v = m.get(key)
        return (v or {}).get(sub) if sub is not None else v
    return get


def _x(key: str) -> Callable[[dict], float | None]:
    return lambda r: (r.get("extra") or {}).get(key)


def _gain(key: str, channels: tuple[str, ...], pick: Callable) -> Callable[[dict], float | None]:
    def get(r: dict):
        g = (r.get("extra") or {}).get("gains")
        vals = [g.get(ch, {}).get(key) for ch in channels] if g else []
        return None if not vals or any(v is None for v in vals) else pick(vals)
    return get


CLAIMS = (
    # claim key (None: a number shown with the claims, not judged), paper claim, value getter, format
    ("altitude_converge", "altitude converged < 5 s", _m("altitude_converge_time_s"), "{:.2f} s"),
    ("xy_converge", "xy converged < 5 s", _m("xy_converge_time_s"), "{:.2f} s"),
    ("fov_whole_run", "target in view all run (fov_retention = 1)", _m("fov_retention"), "{:.3f}"),
    ("yaw_wind", "yaw error in wind <= 0.05 rad", _m("yaw_err_max_rad", "wind"), "{:.3f} rad"),
    ("thrust", "thrust <= 30 N", _m("thrust_max_n"), "{:.2f} N"),
    (None, "  time at thrust limit (thrust_sat_frac)", _m("thrust_sat_frac"), "{:.4f}"),
    ("torque", "torques <= 0.025 N m", _m("torque_max_nm"), "{:.4f} N m"),
    (None, "  time at torque limit (torque_sat_frac)", _m("torque_sat_frac"), "{:.4f}"),
    (None, "  ... inside the wind window", _x("torque_sat_frac_wind"), "{:.4f}"),
    (None, "  ... from engagement until a marker first left the image", _x("torque_sat_frac_tracking"), "{:.4f}"),
    ("gains_rise", f"gains rise in wind (mean k in wind >= {GAIN_RISE:g} x settled k before it; x, y, z)",
     _gain("rise", RISE_CHANNELS, min), "{:.2f}"),
    ("gains_smooth", f"gains smooth in wind (max frame step <= {GAIN_JUMP_SMOOTH:.0%} of the wind peak, all 4)",
     _gain("jump", CHANNELS, max), "{:.3f}"),
)

METRICS = (
    # (column, label, format): the per-configuration "mean [min, max]" rows and the box plots
    ("target_in_view", "target_in_view (≥ 1 marker in the image)", "{:.3f}"),
    ("fov_retention", "fov_retention (all 4 markers)", "{:.3f}"),
    ("target_losses.count", "target losses (no marker)", "{:.1f}"),
    ("target_losses.never_found", "  ... never found again", "{:.1f}"),
    ("xy_converge_time_s", "xy converge time [s]", "{:.2f}"),
    ("altitude_converge_time_s", "altitude converge time [s]", "{:.2f}"),
    ("xy_err_rms_m.calm", "xy RMS calm [m]", "{:.3f}"),
    ("xy_err_rms_m.wind", "xy RMS in wind [m]", "{:.3f}"),
    ("xy_err_rms_m.after", "xy RMS after the wind [m]", "{:.3f}"),
    ("extra.xy_err_max_wind_m", "max xy error in wind [m]", "{:.3f}"),
    ("yaw_err_max_rad.wind", "max yaw error in wind [rad]", "{:.3f}"),
    ("thrust_max_n", "thrust peak [N]", "{:.2f}"),
    ("thrust_sat_frac", "time at the thrust limit", "{:.4f}"),
    ("torque_max_nm", "torque peak [N m]", "{:.4f}"),
    ("torque_sat_frac", "time at the torque limit", "{:.4f}"),
    ("extra.torque_sat_frac_wind", "  ... inside the wind window", "{:.4f}"),
    ("extra.tilt_max_rad", "max tilt [rad]", "{:.3f}"),
    ("offboard_time_s", "offboard time [s]", "{:.1f}"),
    ("rtf", "RTF", "{:.2f}"),
    ("wall_s", "wall time [s]", "{:.0f}"),
    ("cpu_s", "CPU time [s]", "{:.0f}"),
)
BOX_METRICS = ("target_in_view", "fov_retention", "xy_err_rms_m.wind", "extra.xy_err_max_wind_m",
               "yaw_err_max_rad.wind", "xy_converge_time_s", "thrust_max_n", "torque_sat_frac",
               "extra.torque_sat_frac_wind")


# ------------------------------------------------------------------------------------------ rows

def flatten(value, prefix: str = "") -> dict[str, object]:
    """Nested dicts as ``a.b`` columns; ``target_losses`` as count / never_found / longest span;
    ``failsafes`` as count and kinds; other lists as their length; ``unavailable`` is dropped."""
    out: dict[str, object] = {}
    if not isinstance(value, dict):
        return {prefix: value}
    for k, v in value.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k == "unavailable":
            continue
        if k == "target_losses" and isinstance(v, list):
            spans = [e["found_s"] - e["lost_s"] for e in v if e.get("found_s") is not None]
            out[f"{key}.count"] = len(v)
            out[f"{key}.never_found"] = sum(1 for e in v if e.get("found_s") is None)
            out[f"{key}.longest_found_s"] = max(spans) if spans else None
        elif k == "failsafes" and isinstance(v, list):
            out[f"{key}.count"] = len(v)
            out[f"{key}.kinds"] = " ".join(sorted({str(e.get("kind")) for e in v}))
        elif isinstance(v, dict):
            out.update(flatten(v, key))
        elif isinstance(v, list):
            out[f"{key}.count"] = len(v)
        else:
            out[key] = v
    return out


def row(record: dict) -> dict[str, object]:
    """One results.csv row: the record's own keys, every metric flattened, the extras under
    ``extra.``, and the claim verdicts under ``claim.``."""
    out: dict[str, object] = {k: record.get(k) for k in RECORD_KEYS}
    out["label"] = record.get("label")
    out.update(flatten(record.get("metrics") or {}))
    out.pop("verdict", None)
    out["verdict"] = record.get("verdict")
    out.update(flatten(record.get("extra") or {}, "extra"))
    out.update({f"claim.{k}": v for k, v in claims(record.get("metrics"), record.get("extra") or {}).items()})
    return out


def value(record: dict, column: str):
    """A numeric column of a record (None when absent or not a number)."""
    if column in ("wall_s", "cpu_s"):
        v = record.get(column)
    else:
        v = row(record).get(column)
    if isinstance(v, bool):
        return float(v)
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def _csv_cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else str(v)
    return str(v)


def results_csv(records: Sequence[dict]) -> str:
    """results.csv: one row per flight (in the given order), the union of all columns, record keys first."""
    rows = [row(r) for r in records]
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_csv_cell(r.get(c)) for c in cols])
    return buf.getvalue()


# --------------------------------------------------------------------------------------- summary

def fmt(v, form: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return form.format(v)


def stat(values: Sequence, form: str) -> str:
    """mean [min, max] of the non-None values, '(k never)' when some are None."""
    vals = [v for v in values if v is not None]
    if not vals:
        return f"never ({len(values)})" if values else "–"
    plain = form.split(" ")[0]
    text = f"{form.format(float(np.mean(vals)))} [{plain.format(min(vals))}, {plain.format(max(vals))}]"
    if len(vals) < len(values):
        text += f" ({len(values) - len(vals)} never)"
    return text


def passes(records: Sequence[dict], key: str) -> str:
    """'met / flights' of one claim."""
    verdicts = [claims(r.get("metrics"), r.get("extra") or {})[key] for r in records]
    return f"{sum(1 for v in verdicts if v)}/{len(verdicts)}"


def by_config(records: Sequence[dict], order: Sequence[str]) -> dict[str, list[dict]]:
    """Records grouped by configuration in ``order``, each sorted paper seed first, then by seed."""
    out: dict[str, list[dict]] = {}
    for name in order:
        recs = [r for r in records if r["config"] == name]
        if recs:
            out[name] = sorted(recs, key=lambda r: (r["seed"] is not None, r["seed"] or 0))
    return out


def verdict_counts(records: Sequence[dict]) -> str:
    counts: dict[str, int] = {}
    for r in records:
        counts[r.get("verdict") or "?"] = counts.get(r.get("verdict") or "?", 0) + 1
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def claims_table(groups: dict[str, list[dict]]) -> str:
    """Configuration x claim: flights meeting it / flights."""
    keys = [k for k in CLAIM_KEYS if k in CLAIM_HEADS]
    head = ["configuration", "flights", "verdicts", "crashed"] + [CLAIM_HEADS[k] for k in keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, recs in groups.items():
        crashed = sum(1 for r in recs if (r.get("metrics") or {}).get("crashed"))
        cells = [f"`{name}`", str(len(recs)), verdict_counts(recs), str(crashed)] + [passes(recs, k) for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def metrics_table(groups: dict[str, list[dict]], columns: Sequence[tuple[str, str, str]] = METRICS) -> str:
    """Metric x configuration would be too wide; one row per configuration and metric instead:
    configuration | metric | mean [min, max] | paper seed."""
    lines = ["| configuration | metric | mean [min, max] | paper seed |", "|---|---|---|---|"]
    for name, recs in groups.items():
        paper = next((r for r in recs if r["seed"] is None), None)
        for col, label, form in columns:
            vals = [value(r, col) for r in recs]
            lines.append(f"| `{name}` | {label} | {stat(vals, form)} | "
                         f"{fmt(value(paper, col), form) if paper else '–'} |")
    return "\n".join(lines)


def paper_record(recs: Sequence[dict]) -> dict | None:
    """The paper-seed flight of a configuration's records (None when it has none)."""
    return next((r for r in recs if r["seed"] is None), None)


def claim_rows(recs: Sequence[dict]) -> list[str]:
    """The paper-claim rows of a configuration's detail table: | claim | mean [min, max] |
    flights meeting it | paper seed |, one per :data:`CLAIMS` entry."""
    paper = paper_record(recs)
    return [f"| {text} | {stat([get(r) for r in recs], form)} | {passes(recs, key) if key else ''} | "
            f"{fmt(get(paper), form) if paper else '–'} |" for key, text, get, form in CLAIMS]


def config_detail(name: str, title: str, recs: Sequence[dict]) -> str:
    """One configuration: each paper claim (mean [min, max], flights meeting it, paper seed) and the
    metrics of :data:`METRICS`."""
    seeds = ", ".join(r["label"] for r in recs)
    lines = [f"**{title}** (`{name}`; {len(recs)} flights: {seeds}; {verdict_counts(recs)})", "",
             "| paper claim / metric | measured mean [min, max] | flights meeting it | paper seed |",
             "|---|---|---|---|"]
    paper = paper_record(recs)
    lines += claim_rows(recs)
    for col, label, form in METRICS:
        vals = [value(r, col) for r in recs]
        lines.append(f"| *{label}* | {stat(vals, form)} | | {fmt(value(paper, col), form) if paper else '–'} |")
    return "\n".join(lines)


def summary_md(spec, records: Sequence[dict], total: int) -> str:
    """summary.md of a campaign: what was flown, the claims table, each configuration's detail."""
    groups = by_config(records, [c.name for c in spec.configs])
    titles = {c.name: c.title for c in spec.configs}
    failed = [r for r in records if r.get("verdict") != "ok"]
    lines = [f"# Campaign `{spec.name}`", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    lines += [f"{len(records)} of {total} flights have a result ({len(failed)} not `ok`: "
              f"{verdict_counts(failed) or 'none'}). Claims as in docs/reproduction.md §2 (how a claim is "
              "judged on one run); numbers are mean [min, max] over the flights of a configuration.", "",
              "## Claims met", "", claims_table(groups), ""]
    for name, recs in groups.items():
        lines += [f"## {name}", "", config_detail(name, titles.get(name, name), recs), ""]
    if failed:
        lines += ["## Flights that did not end `ok`", "", "| flight | verdict | rc | why |", "|---|---|---|---|"]
        for r in failed:
            why = (r.get("error") or "").replace("|", "\\|").replace("\n", " ")[:200]
            lines.append(f"| `{r['config']}/{r['label']}` | {r.get('verdict')} | {r.get('rc')} | {why} |")
        lines.append("")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------- box plots

def box_figure(groups: dict[str, list[dict]], column: str, label: str):
    """A matplotlib Figure: one horizontal box per configuration of a column's values (flights
    without the value are left out and counted in the tick label); None when no value exists."""
    from matplotlib.figure import Figure

    names = list(groups)
    data = [[v for v in (value(r, column) for r in groups[n]) if v is not None] for n in names]
    if not any(data):
        return None
    fig = Figure(figsize=(7.5, 1.2 + 0.32 * len(names)))
    ax = fig.add_subplot(1, 1, 1)
    ticks = [f"{n} ({len(d)}/{len(groups[n])})" if len(d) < len(groups[n]) else n for n, d in zip(names, data)]
    pos = [i for i, d in enumerate(data) if d]
    import matplotlib

    horizontal = {"orientation": "horizontal"} if tuple(int(x) for x in matplotlib.__version__.split(".")[:2]) >= (3, 10) \
        else {"vert": False}
    ax.boxplot([data[i] for i in pos], positions=pos, widths=0.6, showmeans=True, **horizontal,
               meanprops={"marker": "D", "markersize": 4})
    for i in pos:   # every flight as a dot, so two seeds are not mistaken for a distribution
        ax.plot(data[i], np.full(len(data[i]), i) + 0.25, ".", color="0.3", markersize=3)
    ax.set_yticks(range(len(names)), ticks, fontsize=7)
    ax.set_ylim(len(names) - 0.5, -0.5)
    ax.set_xlabel(label)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def write_box_plots(groups: dict[str, list[dict]], folder: Path, columns: Sequence[str] = BOX_METRICS) -> list[Path]:
    """``box-<column>.png`` per column of :data:`BOX_METRICS` that has values; returns the files."""
    labels = {c: label for c, label, _ in METRICS}
    out = []
    for col in columns:
        fig = box_figure(groups, col, labels.get(col, col))
        if fig is None:
            continue
        path = folder / f"box-{col.replace('extra.', '').replace('.', '-')}.png"
        fig.savefig(path, dpi=110)
        out.append(path)
    return out


# ------------------------------------------------------------------------------------ doc tables

def replace_section(text: str, name: str, body: str, tag: str = "reproduce") -> str:
    """Put ``body`` between the markers ``<!-- TAG:begin NAME -->`` / ``<!-- TAG:end NAME -->``
    (appended at the end when absent); everything outside them is kept byte for byte."""
    begin, end = f"<!-- {tag}:begin {name} -->", f"<!-- {tag}:end {name} -->"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _: block, text, count=1)
    return text.rstrip() + "\n\n" + block + "\n"
