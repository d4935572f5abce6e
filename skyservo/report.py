"""The paper's figures from one or more tlogs: PNGs and an index.html with the metrics table.

``skyservo report LOG.tlog [LOG2.tlog ...] [--out DIR] [--scenario F]``

The figures themselves (what each shows, how runs overlay, events and limits) are
:mod:`skyservo.figures`; this module reads the logs, draws every figure of
:data:`skyservo.figures.FIGURES` and writes the folder. ``index.html`` explains each metric in
words, lists the events, and names the logs by paths relative to itself.

Output folder: the report writes ``.report-manifest.json`` listing the files it wrote; the next
report into the same folder first removes exactly those files (stale figures do not survive, and
nothing else in the folder is touched).
"""

from __future__ import annotations

import argparse
import html
import io
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from flightcore.errors import ConfigError
from flightcore.run_folder import check_out_dir, write_atomic
from skyservo.events import Event, flight_events, statustexts
from skyservo.figures import FIGURES, RunData
from skyservo.metrics import METRIC_KEYS, NESTED, compute_metrics, resolve_windows
from skyservo.series import SeriesCollector
from skyservo.tlog import NOT_A_TLOG, TlogReader, is_tlog, stderr_progress

__all__ = ["FIGURES", "MANIFEST", "ReportResult", "RunData", "add_arguments", "main", "make_report",
           "render_index", "run_labels"]

MANIFEST = ".report-manifest.json"

@dataclass(frozen=True)
class ReportResult:
    out_dir: Path
    figures: dict[str, Path]          # stem -> PNG written
    skipped: dict[str, list[str]]     # stem -> what could not be drawn
    metrics: dict[str, dict]          # run label -> metrics


def _flat_metrics(m: dict) -> list[tuple[str, object]]:
    rows = []
    for k in METRIC_KEYS:
        if k in NESTED:
            rows.extend((f"{k}.{sub}", m[k][sub]) for sub in NESTED[k])
        else:
            rows.append((k, m[k]))
    return rows


def _cell(v: object) -> str:
    if v is None:
        return "—"
    if isinstance(v, list):   # target_losses
        from skyservo.inspect import format_losses
        return html.escape(format_losses(v))
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


#: What each metric means, in words (definitions in skyservo/metrics.py; claims in docs/reproduction.md §2).
METRIC_TEXT = {
    "duration_s": "simulated time covered by the log",
    "rtf": "real-time factor: simulated seconds per wall-clock second",
    "crashed": "did the vehicle hit the ground too fast or tilt past the crash limit",
    "offboard_time_s": "time the companion was in control (PX4 OFFBOARD / ArduPilot GUIDED)",
    "fov_retention": "share of the time, from engagement on, with all four markers in the camera image "
                     "(1 = the target never left the view)",
    "target_in_view": "share of the time, from engagement on, with at least one marker fully in the image "
                      "(enough to track: the board pose from any subset of markers)",
    "target_losses": "spans with not a single marker in the image: when the target left the view and when it "
                     "was back (never = the flight ended first)",
    "xy_converge_time_s": "time from engagement until the vehicle stays within 0.15 m of the target "
                          "horizontally (until the wind starts); the paper claims < 5 s",
    "altitude_converge_time_s": "time from engagement until the height above the target stays within 0.10 m "
                                "of z_d; the paper claims < 5 s",
    "xy_err_rms_m": "RMS horizontal distance between vehicle and target, before / during / after the wind",
    "yaw_err_max_rad": "largest heading error to the target, before / during / after the wind; the paper: "
                       "close to 0.05 rad under perturbation",
    "thrust_max_n": "largest applied thrust over every inner-loop step (limit vehicle.thrust_max)",
    "torque_max_nm": "largest applied torque on any axis (limit vehicle.torque_max)",
    "thrust_sat_frac": "fraction of inner-loop steps with the thrust at its limit",
    "torque_sat_frac": "fraction of inner-loop steps with a torque at its limit",
    "setpoint_latency_ms": "wall time from a camera frame to the setpoint computed from it (median, 99th percentile)",
}


def render_index(labels: Sequence[str], metrics: dict[str, dict], figures: dict[str, Path],
                 skipped: dict[str, list[str]], sources: dict[str, str],
                 events: dict[str, Sequence[Event]] | None = None) -> str:
    """index.html text: metrics table (runs as columns) with each metric explained, unavailable
    reasons, events table, figures (by file name: relative to index.html), skipped."""
    head = "".join(f"<th>{html.escape(lb)}</th>" for lb in labels)
    rows = []
    for i, (key, _) in enumerate(_flat_metrics(metrics[labels[0]])):
        cells = "".join(f"<td>{_cell(_flat_metrics(metrics[lb])[i][1])}</td>" for lb in labels)
        text = METRIC_TEXT.get(key.split(".")[0], "")
        rows.append(f"<tr><th>{html.escape(key)}</th>{cells}<td class='what'>{html.escape(text)}</td></tr>")
    out = ["<!doctype html><html><head><meta charset='utf-8'><title>skyservo report</title>",
           "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
           "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}td.what,td.l{text-align:left}"
           "img{max-width:100%}</style></head><body>",
           "<h1>skyservo report</h1>", "<h2>Logs</h2><ul>"]
    out += [f"<li>{html.escape(lb)}: {html.escape(sources[lb])}</li>" for lb in labels]
    out += ["</ul><h2>Metrics</h2>", f"<table><tr><th>metric</th>{head}<th>what it says</th></tr>", *rows, "</table>"]
    reasons = [(lb, k, why) for lb in labels for k, why in metrics[lb]["unavailable"].items()]
    if reasons:
        out.append("<h3>Unavailable metrics</h3><ul>")
        out += [f"<li>{html.escape(lb)}: <code>{html.escape(k)}</code>: {html.escape(why)}</li>"
                for lb, k, why in reasons]
        out.append("</ul>")
    if events:
        out.append("<h2>Events</h2><p>Simulation time where the log has truth; the vertical lines on the time "
                   "plots mark offboard engaged / left, target lost / found (not all four markers in the image), "
                   "failsafes (STATUSTEXT of severity WARNING or worse) and crashes; the wind window is shaded.</p>")
        out.append("<table><tr><th>run</th><th>t [s]</th><th>event</th><th>detail</th></tr>")
        for lb in labels:
            for ev in events.get(lb, ()):
                t = "—" if ev.t_sim is None else f"{ev.t_sim:.2f}"
                out.append(f"<tr><td class='l'>{html.escape(lb)}</td><td>{t}</td><td class='l'>"
                           f"{html.escape(ev.kind.value)}</td><td class='l'>{html.escape(ev.detail)}</td></tr>")
        out.append("</table>")
    out.append("<h2>Figures</h2>")
    for stem, caption, _ in FIGURES:
        out.append(f"<h3>{html.escape(caption)}</h3>")
        if stem in figures:
            out.append(f"<img src='{html.escape(figures[stem].name)}' alt='{html.escape(caption)}'>")
        else:
            out.append("<p>not drawn: nothing in the logs supports it</p>")
        if skipped.get(stem):
            out.append("<p>skipped:</p><ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in skipped[stem]) + "</ul>")
    out.append("</body></html>")
    return "\n".join(out)


def _remove_previous(out_dir: Path) -> list[str]:
    """Remove the files a previous report listed in its manifest (only those, only plain file
    names inside out_dir); returns the names removed."""
    manifest = out_dir / MANIFEST
    if not manifest.is_file():
        return []
    try:
        names = json.loads(manifest.read_text(encoding="utf-8")).get("files", [])
    except (ValueError, AttributeError):
        return []
    removed = []
    for name in names:
        if not isinstance(name, str) or Path(name).name != name or name in ("", ".", ".."):
            continue                                      # never outside the folder
        p = out_dir / name
        if p.is_file():
            p.unlink()
            removed.append(name)
    manifest.unlink()
    return removed


def make_report(runs: Sequence[RunData], metrics: dict[str, dict], out_dir: Path,
                sources: dict[str, str] | None = None, dpi: int = 100) -> ReportResult:
    """Draw every figure of :data:`FIGURES`, write PNGs, index.html and the manifest into
    ``out_dir`` after removing what the previous report there wrote."""
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_previous(out_dir)
    figures: dict[str, Path] = {}
    skipped: dict[str, list[str]] = {}
    for stem, _, fn in FIGURES:
        fig, skip = fn(runs)
        skipped[stem] = skip
        if fig is not None:
            path = out_dir / f"{stem}.png"
            png = io.BytesIO()
            fig.savefig(png, dpi=dpi, format="png")
            write_atomic(path, png.getvalue())
            figures[stem] = path
    labels = [r.label for r in runs]
    text = render_index(labels, metrics, figures, skipped, sources or {lb: lb for lb in labels},
                        {r.label: r.events for r in runs})
    write_atomic(out_dir / "index.html", text)
    written = sorted([p.name for p in figures.values()] + ["index.html"])
    write_atomic(out_dir / MANIFEST, json.dumps({"written_by": "skyservo report", "files": written}, indent=1) + "\n")
    return ReportResult(out_dir, figures, skipped, metrics)


def _log_name(log: Path, out_dir: Path) -> str:
    """How index.html names a log: its path relative to the report folder; a log in another tree
    (nothing in common but the root) by its run folder and file name only, so no machine's
    temporary or home paths end up in a report that is shared."""
    a, b = os.path.abspath(log), os.path.abspath(out_dir)
    if os.path.commonpath([a, b]) == os.path.abspath(os.sep):
        return f"{Path(a).parent.name}/{Path(a).name} (outside the report's folder tree)"
    return os.path.relpath(a, b)


def run_labels(paths: Sequence[Path]) -> list[str]:
    """Short unique labels: the run folder's name for flight.tlog, else the file stem; clashes
    become ``folder/stem`` (two runs' companion.tlog), then get ``#n``."""
    raw = [p.parent.name if p.stem == "flight" and p.parent.name else p.stem for p in paths]
    raw = [lb if raw.count(lb) == 1 or not p.parent.name else f"{p.parent.name}/{p.stem}"
           for lb, p in zip(raw, paths)]
    return [lb if raw.count(lb) == 1 else f"{lb}#{i + 1}" for i, lb in enumerate(raw)]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", type=Path, help="one or more tlogs (overlaid)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: report/ next to the first log)")
    parser.add_argument("--scenario", default=None,
                        help="scenario for the metric windows of every log; default: scenario.toml beside each log")


def main(args: argparse.Namespace) -> int:
    from skyservo.inspect import progress_enabled, scenario_for_log

    missing = [str(p) for p in args.logs if not p.is_file()]
    if missing:
        print(f"skyservo report: no such file: {', '.join(missing)}", file=sys.stderr)
        return 2
    out_dir = args.out or args.logs[0].parent / "report"
    try:
        out_dir = check_out_dir(out_dir)
    except ConfigError as exc:
        print(f"skyservo report: {exc}", file=sys.stderr)
        return 2
    labels = run_labels(args.logs)
    runs, metrics, sources = [], {}, {}
    for label, path in zip(labels, args.logs):
        scenario = scenario_for_log(path, args.scenario)
        reader = TlogReader(path, progress=stderr_progress(f"reading {path.name}", sys.stderr,
                                                           progress_enabled(sys.stderr)))
        collector, texts = SeriesCollector(), []
        for rec in reader:
            collector.add(rec)
            if rec.msg.get_type() == "STATUSTEXT":
                texts.extend(statustexts([rec]))
        if not is_tlog(reader.stats):
            print(f"skyservo report: {path}: {NOT_A_TLOG}", file=sys.stderr)
            return 2
        series = collector.result()
        windows = resolve_windows(series, scenario)
        runs.append(RunData(label, series, windows, tuple(flight_events(series, texts)), scenario))
        metrics[label] = compute_metrics(series, scenario)
        rel = _log_name(path, out_dir)
        note = f"{rel} ({sum(series.counts.values())} messages; windows and z_d: {windows.source}"
        if reader.stats.damage:
            first = reader.stats.damage[0]
            note += f"; {len(reader.stats.damage)} damaged region(s), first at byte {first.offset}"
        sources[label] = note + ")"
    try:
        result = make_report(runs, metrics, out_dir, sources)
    except OSError as exc:   # a full disk or a folder that went away: one line, nothing half-written
        print(f"skyservo report: {exc}", file=sys.stderr)
        return 1
    print(f"report: {len(result.figures)} figures and index.html in {out_dir}")
    for stem, items in result.skipped.items():
        for item in items:
            print(f"  {stem}: skipped {item}")
    return 0
