"""The tables and figures of docs/comparison.md from a campaign of ``campaigns/comparison.toml``.

Run from the repository root:

    skyservo campaign campaigns/comparison.toml --root runs/comparison --workers 2 --resume
    .venv/bin/python benchmarks/comparison.py --root runs/comparison [--no-write]

Configuration names are ``<law>-<turbulence>-<camera>[-est]`` (campaigns/comparison.toml): law
``proof`` / ``printed`` (ANSFT readings), ``pid``, ``stsmc``, ``dob`` (ANSFT + disturbance observer);
turbulence ``gust`` (scale 0.2) / ``mil`` (1.0); camera ``pi2`` / ``fov80``; ``-est`` = target
motion estimated from the image. Per (turbulence, camera) group the laws are compared on the
seeds that *every* law of the group has flown (a campaign stopped early has more seeds for some),
paired by seed. The script rewrites the tables between ``<!-- comparison:begin NAME -->`` /
``<!-- comparison:end NAME -->`` markers, saves the box plots and the paper-seed time series of
the laws overlaid under ``docs/figures/comparison/``.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from skyservo import campaign_summary as cs  # noqa: E402

LAWS = ("proof", "printed", "pid", "stsmc", "dob")
LAW_NAMES = {"proof": "ANSFT proof", "printed": "ANSFT printed", "pid": "PID", "stsmc": "STSMC",
             "dob": "ANSFT-DOB"}
TURBULENCE = {"gust": "gust-calibrated (0.2)", "mil": "MIL (1.0)"}
CAMERAS = {"pi2": "Pi v2 (62°)", "fov80": "80° camera"}
NAME = re.compile(r"(?P<law>[a-z]+)-(?P<turb>gust|mil)-(?P<cam>pi2|fov80)(?P<est>-est)?")
COLUMNS = (
    # column, header, format, better ("lo" / "hi")
    ("target_in_view", "target_in_view", "{:.3f}", "hi"),
    ("fov_retention", "fov_retention", "{:.3f}", "hi"),
    ("xy_err_rms_m.wind", "xy RMS wind [m]", "{:.3f}", "lo"),
    ("extra.xy_err_max_wind_m", "max xy error wind [m]", "{:.3f}", "lo"),
    ("yaw_err_max_rad.wind", "max yaw error wind [rad]", "{:.3f}", "lo"),
    ("torque_sat_frac", "τ at limit (run)", "{:.4f}", "lo"),
    ("extra.torque_sat_frac_wind", "τ at limit (wind)", "{:.4f}", "lo"),
    ("thrust_max_n", "thrust peak [N]", "{:.2f}", "lo"),
)
CLAIM_COLS = ("altitude_converge", "xy_converge", "fov_whole_run", "yaw_wind", "thrust", "torque", "gains_rise",
              "gains_smooth")
FIG_DIR = ROOT / "docs" / "figures" / "comparison"


def parse(name: str) -> dict | None:
    m = NAME.fullmatch(name)
    return None if m is None else {"law": m["law"], "turb": m["turb"], "cam": m["cam"], "est": bool(m["est"])}


def load(root: Path) -> tuple[dict[str, list[dict]], dict[str, str]]:
    """Records of flights that started simulating, by configuration (spec order), and the titles."""
    from skyservo.campaign import collect_records, never_started
    from skyservo.campaign_spec import load_spec

    spec = load_spec(root / "spec.toml")
    recs = [r for r in collect_records(root, spec) if not never_started(r.get("metrics"))]
    return cs.by_config(recs, [c.name for c in spec.configs]), {c.name: c.title for c in spec.configs}


def common_labels(by: dict[str, list[dict]], names: list[str]) -> list[str]:
    """Seed labels every configuration of ``names`` has flown, in flight order."""
    sets = [{r["label"] for r in by.get(n, [])} for n in names]
    if not sets or not all(sets):
        return []
    keep = set.intersection(*sets)
    return [r["label"] for r in by[names[0]] if r["label"] in keep]


def group_names(by: dict[str, list[dict]], turb: str, cam: str, est: bool = False) -> list[str]:
    return [n for n in by if (p := parse(n)) and p["turb"] == turb and p["cam"] == cam and p["est"] == est]


def table_group(by: dict[str, list[dict]], names: list[str], labels: list[str]) -> str:
    """One (turbulence, camera) group on common seeds: claims met and the metrics, mean [min, max]."""
    head = (["law", "flights"] + [cs.CLAIM_HEADS[k] for k in CLAIM_COLS] + [h for _, h, _, _ in COLUMNS])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n in names:
        recs = [r for r in by[n] if r["label"] in labels]
        p = parse(n)
        law = LAW_NAMES.get(p["law"], p["law"]) + (" (estimate)" if p["est"] else "")
        cells = [f"{law} `{n}`", str(len(recs))] + [cs.passes(recs, k) for k in CLAIM_COLS]
        cells += [cs.stat([cs.value(r, c) for r in recs], f) for c, _, f, _ in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_cells(by: dict[str, list[dict]], name: str, ref_recs: dict[str, dict]) -> list[str]:
    """``name`` against the reference records (label -> record), column by column: the mean
    seed-by-seed difference (and in % of the reference's mean), and on how many seeds it is better."""
    cells = []
    for col, _, form, better in COLUMNS:
        pairs = [(cs.value(r, col), cs.value(ref_recs[r["label"]], col)) for r in by[name] if r["label"] in ref_recs]
        pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
        if not pairs:
            cells.append("–")
            continue
        d = np.array([a - b for a, b in pairs])
        wins = sum(1 for a, b in pairs if (a < b if better == "lo" else a > b))
        base = float(np.mean([b for _, b in pairs]))
        rel = f" ({100 * float(np.mean(d)) / base:+.0f} %)" if abs(base) > 1e-12 else ""
        cells.append(f"{form.replace('{:', '{:+').format(float(np.mean(d)))}{rel}, better on {wins}/{len(pairs)}")
    return cells


def table_paired(by: dict[str, list[dict]], names: list[str], labels: list[str], ref: str) -> str:
    """Each law against ``ref`` (ANSFT proof) seed by seed: mean difference and how many seeds it is better on."""
    ref_recs = {r["label"]: r for r in by[ref] if r["label"] in labels}
    head = ["law vs " + LAW_NAMES[parse(ref)["law"]]] + [h for _, h, _, _ in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n in names:
        if n != ref:
            lines.append("| " + " | ".join([LAW_NAMES.get(parse(n)["law"], n)] + paired_cells(by, n, ref_recs)) + " |")
    return "\n".join(lines)


def table_estimate_cost(by: dict[str, list[dict]], est_names: list[str], labels: list[str]) -> str:
    """Each ``-est`` configuration against the same law with the target motion from the truth,
    seed by seed on ``labels``: what estimating the target's motion from the image costs."""
    head = ["law: estimate vs truth"] + [h for _, h, _, _ in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n in est_names:
        truth = n.removesuffix("-est")
        if truth not in by:
            continue
        ref_recs = {r["label"]: r for r in by[truth] if r["label"] in labels}
        lines.append("| " + " | ".join([LAW_NAMES.get(parse(n)["law"], n)] + paired_cells(by, n, ref_recs)) + " |")
    return "\n".join(lines)


def table_counts(by: dict[str, list[dict]], titles: dict[str, str]) -> str:
    """Every configuration: flights with metrics, their seeds, verdicts."""
    lines = ["| configuration | flights | seeds | verdicts |", "|---|---|---|---|"]
    for n, recs in by.items():
        lines.append(f"| `{n}` | {len(recs)} | {', '.join(r['label'] for r in recs)} | {cs.verdict_counts(recs)} |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------- figures

def paper_runs(root: Path, by: dict[str, list[dict]], names: list[str]):
    """RunData of the paper-seed flight of each configuration (label = the law)."""
    from flightcore.config import load_scenario
    from skyservo.figures import RunData
    from skyservo.metrics import resolve_windows
    from skyservo.series import extract_series
    from skyservo.tlog import TlogReader

    runs = []
    for n in names:
        if not any(r["label"] == "paper" for r in by.get(n, [])):
            continue
        folder = root / n / "paper"
        scenario = load_scenario(str(folder / "scenario.toml"))
        series = extract_series(TlogReader(str(folder / "flight.tlog")))
        runs.append(RunData(LAW_NAMES.get(parse(n)["law"], n), series, resolve_windows(series, scenario), (), scenario))
    return runs


def fig_xy_error(runs, title: str):
    """Horizontal vehicle-target distance vs time [m], the laws overlaid, the wind window shaded."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 3.2))
    ax = fig.add_subplot(1, 1, 1)
    tops = []
    for i, r in enumerate(runs):
        t = r.series.truth
        if t is None:
            continue
        xy = np.hypot(t["pos_n"] - t["target_pos_n"], t["pos_e"] - t["target_pos_e"])
        crashed = t.has("crashed") and bool(np.nanmax(t["crashed"]) > 0.5)
        label = r.label + (f" (crashed at {t.t[np.flatnonzero(t['crashed'] > 0.5)[0]]:.1f} s)" if crashed else "")
        ax.plot(t.t, xy, label=label, lw=2.2 - 0.3 * i, alpha=0.85, ls=":" if crashed else "-")
        if not crashed:
            tops.append(float(np.nanmax(xy)))
    if tops:   # a crash's divergence would flatten the others: the scale is the flying laws'
        ax.set_ylim(0.0, 1.15 * max(tops))
    w = runs[0].windows if runs else None
    if w is not None and w.wind_start is not None:
        ax.axvspan(w.wind_start, w.wind_end, color="0.9", zorder=0)
    ax.set_xlabel("t [s] (simulation time)")
    ax.set_ylabel("xy error [m]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def write_figures(root: Path, by: dict[str, list[dict]], out: Path, groups: list[tuple[str, str]]) -> list[Path]:
    from skyservo.figures import fig_positions, fig_thrust, fig_torques

    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    files = cs.write_box_plots(by, out)
    for turb, cam in groups:
        names = group_names(by, turb, cam)
        runs = paper_runs(root, by, names)
        if not runs:
            continue
        stem = f"paper-{turb}-{cam}"
        title = f"paper seed, {TURBULENCE[turb]} turbulence, {CAMERAS[cam]}"
        figs = [("xy", fig_xy_error(runs, title))]
        for tag, make in (("positions", fig_positions), ("torques", fig_torques), ("thrust", fig_thrust)):
            fig, _ = make(runs)
            if fig is not None:
                figs.append((tag, fig))
        for tag, fig in figs:
            path = out / f"{stem}-{tag}.png"
            fig.savefig(path, dpi=100)
            files.append(path)
    return files


def sections(root: Path, by: dict[str, list[dict]], titles: dict[str, str]) -> dict[str, str]:
    out = {"counts": table_counts(by, titles)}
    for turb in TURBULENCE:
        for cam in CAMERAS:
            names = group_names(by, turb, cam)
            if not names:
                continue
            labels = common_labels(by, names)
            seeds = ", ".join(labels) or "none"
            body = [f"{TURBULENCE[turb]} turbulence, {CAMERAS[cam]}, truth target motion; the {len(labels)} seeds "
                    f"every law flew ({seeds}):", "", table_group(by, names, labels)]
            ref = next((n for n in names if parse(n)["law"] == "proof"), None)
            if ref is not None and len(names) > 1 and labels:
                body += ["", "Paired by seed against ANSFT proof (difference of the means; seeds where the law is better):",
                         "", table_paired(by, names, labels, ref)]
            est = group_names(by, turb, cam, est=True)
            if est:
                el = common_labels(by, est)
                body += ["", f"Target motion estimated from the image ({len(el)} seeds: {', '.join(el) or 'none'}):", "",
                         table_group(by, est, el)]
                if el:
                    body += ["", "Estimate against truth, the same law, paired by seed (difference of the means; seeds "
                                 "where the estimate is better):", "", table_estimate_cost(by, est, el)]
            out[f"{turb}-{cam}"] = "\n".join(body)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, required=True, help="a campaign root of campaigns/comparison.toml")
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "comparison.md")
    p.add_argument("--figures", type=Path, default=FIG_DIR)
    p.add_argument("--no-write", action="store_true", help="print the tables; leave the doc and figures alone")
    a = p.parse_args(argv)
    if not (a.root / "spec.toml").is_file():
        print(f"comparison: {a.root} holds no spec.toml: not a campaign root", file=sys.stderr)
        return 2
    by, titles = load(a.root)
    secs = sections(a.root, by, titles)
    for name, body in secs.items():
        print(f"\n## {name}\n\n{body}")
    if a.no_write:
        return 0
    files = write_figures(a.root, by, a.figures, [(t, c) for t in TURBULENCE for c in CAMERAS])
    text = a.doc.read_text() if a.doc.exists() else "# Comparison\n"
    for name, body in secs.items():
        text = cs.replace_section(text, name, body, "comparison")
    a.doc.write_text(text)
    print(f"\nwrote {len(secs)} tables into {a.doc} and {len(files)} figures into {a.figures}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
