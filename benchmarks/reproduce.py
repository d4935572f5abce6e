"""The tables of docs/reproduction.md from a campaign's results: the paper reproduction study is
the campaign spec ``campaigns/reproduction.toml`` (docs/reproduction.md §2), flown by
``skyservo campaign``; this script only reads what it wrote and rewrites the tables.

Run from the repository root:

    skyservo campaign campaigns/reproduction.toml --root runs/reproduction --workers 2 --resume
    .venv/bin/python benchmarks/reproduce.py --root runs/reproduction [--sections summary,filter] [--no-write]
    .venv/bin/python benchmarks/reproduce.py --wind          # the wind calibration table (no flights, ~1 min)

It reads ``ROOT/spec.toml`` (configuration titles and order) and every ``ROOT/<config>/<seed>/record.json``
(metrics, the per-flight extras of skyservo/campaign_summary.py, verdicts), prints the markdown tables
and rewrites them in docs/reproduction.md between ``<!-- reproduce:begin NAME -->`` /
``<!-- reproduce:end NAME -->`` markers (``--no-write`` keeps the doc). The claims and their thresholds
are skyservo/campaign_summary.py's. Configuration names are ``<law>-<target motion>-<turbulence>[-variant]``
(docs/reproduction.md §2); the tables group them by those parts.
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
from skyservo.campaign_summary import CHANNELS, CLAIMS, YAW_LIMIT_RAD  # noqa: E402

MIL_SCALE = 1.0
"""wind.turbulence_scale of the MIL-normalised von Karman turbulence (sigma_u = 2.94 m/s)."""
GUST30_SCALE = 0.2
"""wind.turbulence_scale calibrated to "a maximum of approximately 30 km/h gusts" (see ``--wind``)."""
TURBULENCE = {"mil": MIL_SCALE, "gust30": GUST30_SCALE}
"""The two turbulence levels of the main matrix."""
MAIN = re.compile(r"(proof|printed)-(truth|estimate)-(mil|gust30)")
"""Names of the main matrix (law x target motion x turbulence, command filter on, Pi v2 camera)."""
TARGET_CONFIGS = ("proof-truth-gust30", "proof-truth-mil", "proof-truth-gust30-fov80", "proof-truth-mil-fov80")
"""The target-loss study (docs/reproduction.md §7.2): proof/truth, both cameras, both turbulence levels."""
CALIBRATION_SCALES = (0.0, 0.1, 0.2, 0.25, 0.3, 0.5, 0.75, 1.0)
CALIBRATION_SEEDS = 40
GUST_STATEMENT_KMH = 30.0


# ------------------------------------------------------------------------------------------ tables

def table_summary(by_config: dict[str, list[dict]]) -> str:
    """Configuration x claim: runs passing / runs flown."""
    keys = [k for k, *_ in CLAIMS if k]
    head = ["configuration", "runs", "crashed", "alt < 5 s", "xy < 5 s", "FOV = 1", "yaw ≤ 0.05",
            "T ≤ 30 N", "τ ≤ 0.025", "k rise", "k smooth"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, recs in by_config.items():
        crashed = sum(1 for r in recs if r["metrics"].get("crashed"))
        row = [f"`{name}`", str(len(recs)), str(crashed)] + [cs.passes(recs, k) for k in keys]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def table_detail(name: str, title: str, recs: list[dict]) -> str:
    """Paper claim vs measured (mean [min, max] over seeds) for one configuration."""
    seeds = ", ".join(r["label"] for r in recs)
    lines = [f"**{title}** (`{name}`; {len(recs)} runs: {seeds})", "",
             "| paper claim | measured mean [min, max] | runs meeting it | paper seed |",
             "|---|---|---|---|"]
    paper = cs.paper_record(recs)
    lines += cs.claim_rows(recs)
    kept = [r for r in recs if r["claims"]["fov_whole_run"]]
    if kept:
        vals = [r["metrics"]["yaw_err_max_rad"].get("wind") for r in kept]
        lines.append(f"| *yaw error in wind, runs that kept the target ({len(kept)})* | "
                     f"{cs.stat(vals, '{:.3f} rad')} | {sum(v is not None and v <= YAW_LIMIT_RAD for v in vals)}/"
                     f"{len(kept)} | |")
    extra = [("xy RMS error in wind", lambda r: r["metrics"]["xy_err_rms_m"].get("wind"), "{:.3f} m"),
             ("max xy error in wind", lambda r: r["extra"].get("xy_err_max_wind_m"), "{:.3f} m"),
             ("first marker out of the image", lambda r: r["extra"].get("first_lost_t"), "{:.2f} s"),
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
            cell = cs.fmt(get(paper), fmt) if paper else "–"
            lines.append(f"| *{text}* | | | {cell} |")
        else:
            lines.append(f"| *{text}* | {cs.stat(vals, fmt)} | | {cs.fmt(get(paper), fmt) if paper else '–'} |")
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
        rms = "/".join(cs.fmt(m["xy_err_rms_m"].get(w), "{:.3f}") for w in ("calm", "wind", "after"))
        row = [f"`{name}`", cs.fmt(m.get("altitude_converge_time_s"), "{:.2f}"),
               cs.fmt(m.get("xy_converge_time_s"), "{:.2f}"), cs.fmt(m.get("fov_retention"), "{:.3f}"), rms,
               cs.fmt(m["yaw_err_max_rad"].get("wind"), "{:.3f}"), cs.fmt(m.get("thrust_max_n"), "{:.2f}"),
               cs.fmt(m.get("torque_max_nm"), "{:.4f}"), cs.fmt(m.get("torque_sat_frac"), "{:.4f}"),
               cs.fmt(m.get("offboard_time_s"), "{:.1f}"), cs.fmt(m.get("rtf"), "{:.2f}")]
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
    names = set(TARGET_CONFIGS)
    for name, recs in by_config.items():
        if name not in names:
            continue
        m = [r["metrics"] for r in recs]
        losses = [e for r in recs for e in _losses(r)]
        never = sum(1 for e in losses if e["found_s"] is None)
        re_s = _reacquire_s(recs)
        row = [f"`{name}`", str(len(recs)), cs.stat([x.get("target_in_view") for x in m], "{:.3f}"),
               f"{sum(1 for r in recs if not _losses(r))}/{len(recs)}",
               cs.stat([x.get("fov_retention") for x in m], "{:.3f}"), f"{len(losses)} ({never})",
               (f"{float(np.median(re_s)):.2f} [{max(re_s):.2f}]" if re_s else "–"),
               cs.stat([(x.get("xy_err_rms_m") or {}).get("wind") for x in m], "{:.3f}"),
               str(sum(1 for x in m if x.get("crashed")))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def table_target_paper(by_config: dict[str, list[dict]]) -> str:
    """The paper-seed run of each ``target`` configuration, with its losses."""
    from skyservo.inspect import format_losses

    head = ["configuration", "target_in_view", "fov_retention", "target_losses", "xy RMS calm / wind / after [m]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = set(TARGET_CONFIGS)
    for name, recs in by_config.items():
        paper = next((r for r in recs if r["seed"] is None), None)
        if name not in names or paper is None:
            continue
        m = paper["metrics"]
        xy = m.get("xy_err_rms_m") or {}
        row = [f"`{name}`", cs.fmt(m.get("target_in_view"), "{:.3f}"), cs.fmt(m.get("fov_retention"), "{:.3f}"),
               format_losses(_losses(paper)),
               " / ".join(cs.fmt(xy.get(w), "{:.3f}") for w in ("calm", "wind", "after"))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def table_filter(by_config: dict[str, list[dict]]) -> str:
    """Command filter on vs off, same seeds, law proof, truth."""
    head = ["turbulence", "command filter", "runs", "xy < 5 s", "xy RMS calm [m]", "max tilt before wind [rad]",
            "FOV = 1", "xy RMS wind [m]", "yaw max wind [rad]",
            "τ sat (whole run)", "τ sat (wind)", "max tilt [rad]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for turb in TURBULENCE:
        off = by_config.get(f"proof-truth-{turb}-nofilter", [])
        labels = {r["label"] for r in off}
        on = [r for r in by_config.get(f"proof-truth-{turb}", []) if r["label"] in labels]
        for flag, recs in (("on", on), ("off", off)):
            if not recs:
                continue
            row = [f"{turb} ({TURBULENCE[turb]:g})", flag, ", ".join(r["label"] for r in recs),
                   cs.passes(recs, "xy_converge"),
                   cs.stat([r["metrics"]["xy_err_rms_m"].get("calm") for r in recs], "{:.3f}"),
                   cs.stat([r["extra"].get("tilt_max_calm_rad") for r in recs], "{:.3f}"),
                   cs.passes(recs, "fov_whole_run"),
                   cs.stat([r["metrics"]["xy_err_rms_m"].get("wind") for r in recs], "{:.3f}"),
                   cs.stat([r["metrics"]["yaw_err_max_rad"].get("wind") for r in recs], "{:.3f}"),
                   cs.stat([r["metrics"].get("torque_sat_frac") for r in recs], "{:.4f}"),
                   cs.stat([r["extra"].get("torque_sat_frac_wind") for r in recs], "{:.4f}"),
                   cs.stat([r["extra"].get("tilt_max_rad") for r in recs], "{:.3f}")]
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
    """The doc with ``body`` between the ``reproduce`` markers called ``name``."""
    return cs.replace_section(text, name, body, "reproduce")


def load_records(root: Path) -> tuple[dict[str, list[dict]], dict[str, str]]:
    """Records of a campaign root grouped by configuration (spec order, paper seed first), each with
    its claim verdicts under ``claims``; and the configurations' titles."""
    from skyservo.campaign import collect_records
    from skyservo.campaign_spec import load_spec

    spec = load_spec(root / "spec.toml")
    records = []
    for r in collect_records(root, spec):
        if not r.get("metrics"):       # a flight without metrics has no row in these tables
            continue
        r = {**r, "extra": r.get("extra") or {}}
        r["claims"] = cs.claims(r["metrics"], r["extra"])
        records.append(r)
    return cs.by_config(records, [c.name for c in spec.configs]), {c.name: c.title for c in spec.configs}


def sections_of(by: dict[str, list[dict]], titles: dict[str, str]) -> dict[str, str]:
    """The tables, by marker name."""
    out: dict[str, str] = {}
    if not by:
        return out
    out["summary"] = table_summary({k: v for k, v in by.items() if not k.endswith("-nofilter")})
    out["paper-seed"] = table_paper_seed(by)
    for turb in TURBULENCE:
        parts = [table_detail(n, titles[n], recs) for n, recs in by.items()
                 if MAIN.fullmatch(n) and n.endswith("-" + turb)]
        if parts:
            out[f"detail-{turb}"] = "\n\n".join(parts)
    parts = [table_detail(n, titles[n], recs) for n, recs in by.items()
             if not MAIN.fullmatch(n) and not n.endswith("-nofilter")]
    if parts:
        out["detail-variants"] = "\n\n".join(parts)
    if any(n.endswith("-nofilter") for n in by):
        out["filter"] = table_filter(by)
    if any(n in by for n in TARGET_CONFIGS):
        out["target"] = table_target(by)
        out["target-paper"] = table_target_paper(by)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, help="a campaign root of campaigns/reproduction.toml (skyservo campaign --root)")
    p.add_argument("--wind", action="store_true", help="also the wind calibration table (no flights)")
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "reproduction.md")
    p.add_argument("--no-write", action="store_true", help="print the tables, leave the doc alone")
    p.add_argument("--sections", default="", help="write only these tables (comma list; default all)")
    p.add_argument("--tag", default="", help="suffix of the marker names, e.g. 'head' -> filter-head")
    a = p.parse_args(argv)
    if a.root is None and not a.wind:
        p.error("give --root (a campaign root) and/or --wind")
    sections: dict[str, str] = {}
    if a.root is not None:
        if not (a.root / "spec.toml").is_file():
            print(f"reproduce: {a.root} holds no spec.toml: not a campaign root", file=sys.stderr)
            return 2
        by, titles = load_records(a.root)
        sections.update(sections_of(by, titles))
    if a.wind:
        sections["wind"] = table_wind(wind_calibration())
    if a.sections:
        keep = {x.strip() for x in a.sections.split(",")}
        sections = {k: v for k, v in sections.items() if k in keep}
    if a.tag:
        sections = {f"{k}-{a.tag}": v for k, v in sections.items()}
    for name, body in sections.items():
        print(f"\n## {name}\n\n{body}")
    if not a.no_write and sections:
        text = a.doc.read_text()
        for name, body in sections.items():
            text = replace_section(text, name, body)
        a.doc.write_text(text)
        print(f"\nwrote {len(sections)} tables into {a.doc}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
