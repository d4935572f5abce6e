"""The paper's figures from extracted log series: pure data in, matplotlib figures out.

Figures (paper numbering): Fig. 3 drag forces; Fig. 4a 3-D path of vehicle and target, 4b POI
tracks in the virtual image plane, 4c positions vs time with the target's, 4d visual-servoing
errors, 4e adaptive gains; Fig. 5a torques, 5b roll and pitch (desired and actual), 5c thrust,
5d yaw of target and vehicle and the yaw error. Several logs overlay with a legend; the wind
window is shaded on simulation-time plots.

Readability: every time plot marks the events of :mod:`skyservo.events` (offboard engaged /
left, a marker out of view / all back, target lost (no marker) / found again, from the truth's marker
visibility, failsafes, crash) as vertical lines
(gid ``event:<run>:<kind>:<t>``, one legend entry per kind); Fig. 5a and 5c draw the scenario's
limits (``vehicle.torque_max``, ``vehicle.thrust_max``; gid ``limit:...``) when the run's scenario
is known; Fig. 4b is in millimetres on the image plane; a legend appears only with two or more
entries; overlaid runs get decreasing line widths with the first run underneath (run 1 wide
and translucent, run 2 narrower on top), so none hides another.

Each ``fig_*`` function is pure data in, figure out: it takes a list of :class:`RunData`
(extracted series) and returns ``(Figure | None, skipped)`` where ``skipped`` lists what the
logs did not allow. Every line carries a gid ``"<run label>:<series>"`` so its data can be
checked against the log. Sources: simulation truth (sim time) when present; otherwise the
vehicle's ATTITUDE, LOCAL_POSITION_NED and ATTITUDE_TARGET (time since boot).
:data:`FIGURES` lists them in order with their file stems and captions (used by
:mod:`skyservo.report`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from flightcore.config import Scenario
from skyservo.events import PLOTTED, Event, EventKind
from skyservo.metrics import Windows
from skyservo.series import LogSeries, Table

_TIME_LABEL = {"sim": "t [s] (simulation time)", "boot": "t [s] (time since boot)"}
_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
           "tab:gray", "tab:olive", "tab:cyan")


@dataclass(frozen=True)
class RunData:
    """One log's extracted series, its label, the wind window (None: do not shade), its events
    (:func:`skyservo.events.flight_events`) and its scenario (None: unknown, no limit lines)."""

    label: str
    series: LogSeries
    windows: Windows | None = None
    events: tuple[Event, ...] = ()
    scenario: Scenario | None = None


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _unwrap(a: np.ndarray) -> np.ndarray:
    """Angles [rad] made continuous across ±π over the finite samples (NaN gaps stay NaN)."""
    out = np.array(a, dtype=float)
    ok = np.isfinite(out)
    out[ok] = np.unwrap(out[ok])
    return out


def _break_jumps(x: np.ndarray, y: np.ndarray, jump: float = math.pi) -> tuple[np.ndarray, np.ndarray]:
    """Insert a NaN point where consecutive y differ by more than ``jump`` (no line across a wrap)."""
    at = np.flatnonzero(np.abs(np.diff(y)) > jump) + 1
    if not at.size:
        return x, y
    return (np.insert(np.asarray(x, float), at, 0.5 * (x[at - 1] + x[at])),
            np.insert(np.asarray(y, float), at, np.nan))


def _color(i: int) -> str:
    return _COLORS[i % len(_COLORS)]


_WIDTHS = (2.4, 1.3, 0.9, 0.7)


def _style(i: int, n: int) -> dict:
    """Line style of run i of n: its colour; with several runs the first is drawn wide and
    translucent underneath and each later one narrower on top, so an overlaid run stays visible."""
    if n <= 1:
        return {"color": _color(i), "linewidth": 1.4}
    return {"color": _color(i), "linewidth": _WIDTHS[min(i, len(_WIDTHS) - 1)], "alpha": 0.6 if i == 0 else 0.95,
            "zorder": 2 + i}


# event kind -> (colour, line style) of its marker line
_EVENT_STYLE = {
    EventKind.OFFBOARD_ENGAGED: ("tab:green", "-."),
    EventKind.OFFBOARD_LEFT: ("0.35", "-."),
    EventKind.TARGET_LOST: ("tab:red", ":"),
    EventKind.TARGET_FOUND: ("tab:cyan", ":"),
    EventKind.FAILSAFE: ("darkorange", "--"),
    EventKind.CRASH: ("black", "-"),
    EventKind.OUT_OF_VIEW: ("tab:purple", "--"),
    EventKind.BACK_IN_VIEW: ("tab:olive", "--"),
}


def _event_x(r: RunData, ev: Event) -> float | None:
    """Where an event sits on r's time axis: simulation time with truth, else time since boot
    (record time mapped through the vehicle's ATTITUDE samples)."""
    s = r.series
    if s.truth is not None:
        return ev.t_sim
    tab = s.attitude or s.local_position
    if tab is None or tab.wall is None or not len(tab):
        return None
    return float(np.interp(ev.wall_s, tab.wall, tab.t))


def _mark_events(axes: Sequence, runs: Sequence[RunData]) -> None:
    """Vertical lines for the plotted events of every run, on each axis whose data span holds
    them; one legend label per kind (on the first axis)."""
    labelled: set[EventKind] = set()
    for ax_i, ax in enumerate(axes):
        span = _data_span(ax)
        if span is None:
            continue
        for r in runs:
            for ev in r.events:
                if ev.kind not in PLOTTED:
                    continue
                x = _event_x(r, ev)
                if x is None or not span[0] <= x <= span[1]:
                    continue
                colour, ls = _EVENT_STYLE[ev.kind]
                label = None
                if ax_i == 0 and ev.kind not in labelled:
                    label = ev.kind.value
                    labelled.add(ev.kind)
                line = ax.axvline(x, color=colour, linestyle=ls, linewidth=0.9, alpha=0.8, zorder=1, label=label)
                line.set_gid(f"event:{r.label}:{ev.kind.name}:{x:.3f}")


def _new(rows: int, title: str, cols: int = 1, height: float = 2.2) -> tuple[Figure, list]:
    fig = Figure(figsize=(8.0, 1.2 + height * rows), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False).ravel().tolist()
    fig.suptitle(title)
    return fig, axes


def _plot(ax, x: np.ndarray, y: np.ndarray, gid: str, label: str, **kw) -> None:
    (line,) = ax.plot(x, y, label=label, **kw)
    line.set_gid(gid)


def _data_span(ax) -> tuple[float, float] | None:
    """(min, max) time of the samples drawn on ``ax`` with a finite value, or None."""
    lo, hi = math.inf, -math.inf
    for line in ax.get_lines():
        x, y = (np.asarray(v, float) for v in line.get_data())
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.any():
            lo, hi = min(lo, float(x[ok].min())), max(hi, float(x[ok].max()))
    return (lo, hi) if lo <= hi else None


def _shade(axes: Sequence, runs: Sequence[RunData], shaded_runs: Sequence[RunData]) -> None:
    """Shade each distinct wind window of the runs plotted in simulation time.

    The patch covers the part of the window inside the plotted data (a 15 s log is not
    stretched to a 20-60 s window); its gid names the whole window ``wind:<start>:<end>``.
    """
    spans = sorted({(r.windows.wind_start, r.windows.wind_end) for r in shaded_runs
                    if r.windows is not None and r.windows.wind_start is not None})
    labelled = False
    for ax in axes:
        data = _data_span(ax)
        if data is None:
            continue
        for lo, hi in spans:
            a, b = max(lo, data[0]), min(hi, data[1])
            if a >= b:
                continue
            patch = ax.axvspan(a, b, color="0.85", alpha=0.5, zorder=0,
                               label=None if labelled else "wind window")
            labelled = True
            patch.set_gid(f"wind:{lo}:{hi}")


def _legend(ax, **kw) -> None:
    """A legend only when it has two or more entries (a one-entry legend says nothing)."""
    handles, labels = ax.get_legend_handles_labels()
    if len(labels) >= 2:
        if len(labels) > 4 and not kw:      # a long legend goes beside the plot, not over the data
            kw = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0)}
        ax.legend(handles, labels, fontsize="small", **{"loc": "best", **kw})


def _finish(fig: Figure, axes: Sequence, xlabel: str | None) -> Figure:
    for ax in axes:
        _legend(ax)
        ax.grid(True, alpha=0.3)
    if xlabel:
        axes[-1].set_xlabel(xlabel)
    return fig


def _time_label(bases: set[str]) -> str:
    return " / ".join(_TIME_LABEL[b] for b in sorted(bases)) if bases else "t [s]"


def _columns_plot(runs: Sequence[RunData], title: str, cols: Sequence[tuple[str, str]], what: str, *,
                  table: str, need: Callable, missing: str, xlabel: str) -> tuple[Figure | None, list[str]]:
    """One subplot per column (name, y label) of each run's ``table`` series ("truth" or
    "ibvs"); runs whose table fails ``need`` (all / any over the column checks) are skipped
    with ``missing`` as the reason."""
    def usable(r: RunData) -> bool:
        tab = getattr(r.series, table)
        return tab is not None and need(tab.has(c) for c, _ in cols)

    have = [r for r in runs if usable(r)]
    skipped = [f"{r.label}: {what} ({missing})" for r in runs if r not in have]
    if not have:
        return None, skipped
    fig, axes = _new(len(cols), title)
    for ax, (col, ylabel) in zip(axes, cols):
        for i, r in enumerate(runs):
            if r in have:
                tab = getattr(r.series, table)
                _plot(ax, tab.t, tab[col], f"{r.label}:{col}", r.label, **_style(i, len(runs)))
        ax.set_ylabel(ylabel)
    _shade(axes, runs, have)
    _mark_events(axes, have)
    return fig, skipped


def _truth_time_plot(runs: Sequence[RunData], title: str, cols: Sequence[tuple[str, str]],
                     what: str) -> tuple[Figure | None, list[str]]:
    """One subplot per truth column (name, y label); runs without every column are skipped."""
    fig, skipped = _columns_plot(runs, title, cols, what, table="truth", need=all, missing="needs simulation truth",
                                 xlabel=_TIME_LABEL["sim"])
    return (_finish(fig, fig.axes, _TIME_LABEL["sim"]) if fig is not None else None), skipped


def fig_drag(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 3: drag force along north, east, down [N] vs simulation time."""
    return _truth_time_plot(runs, "Fig. 3: drag forces (NED)",
                            (("drag_n", "drag x (north) [N]"), ("drag_e", "drag y (east) [N]"),
                             ("drag_d", "drag z (down) [N]")), "drag forces")


def fig_torques(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 5a: applied torques about body x, y, z [N m]."""
    fig, skipped = _columns_plot(runs, "Fig. 5a: applied torques (body FRD)",
                                 (("torque_x", "τ_x (roll) [N m]"), ("torque_y", "τ_y (pitch) [N m]"),
                                  ("torque_z", "τ_z (yaw) [N m]")), "torques", table="truth", need=all,
                                 missing="needs simulation truth", xlabel=_TIME_LABEL["sim"])
    if fig is None:
        return None, skipped
    limits = sorted({r.scenario.vehicle.torque_max for r in runs if r.scenario is not None})
    for ax in fig.axes:
        for j, lim in enumerate(limits):
            for sign in (1.0, -1.0):
                line = ax.axhline(sign * lim, color="firebrick", linewidth=0.9, linestyle=(0, (6, 3)), zorder=1,
                                  label=f"limit ±{lim:g} N m" if (j == 0 and sign > 0) else None)
                line.set_gid(f"limit:torque_max:{sign * lim:g}")
    return _finish(fig, fig.axes, _TIME_LABEL["sim"]), skipped


def _vehicle_position(r: RunData) -> tuple[Table, tuple[str, str, str]] | None:
    s = r.series
    if s.truth is not None and s.truth.has("pos_n"):
        return s.truth, ("pos_n", "pos_e", "pos_d")
    if s.local_position is not None:
        return s.local_position, ("x", "y", "z")
    return None


def fig_path3d(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 4a: 3-D path of the vehicle and of the target (north, east, altitude = −down) [m]."""
    skipped: list[str] = []
    fig = Figure(figsize=(7.0, 6.0), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    fig.suptitle("Fig. 4a: 3-D path of vehicle and target")
    drawn = False
    for i, r in enumerate(runs):
        vp = _vehicle_position(r)
        if vp is None:
            skipped.append(f"{r.label}: vehicle path (no truth, no LOCAL_POSITION_NED)")
        else:
            tab, (n, e, d) = vp
            (line,) = ax.plot(tab[n], tab[e], -tab[d], **_style(i, len(runs)), label=f"{r.label}: vehicle")
            line.set_gid(f"{r.label}:vehicle")
            drawn = True
        tr = r.series.truth
        if tr is not None and tr.has("target_pos_n"):
            (line,) = ax.plot(tr["target_pos_n"], tr["target_pos_e"], -tr["target_pos_d"], **_style(i, len(runs)),
                              linestyle="--", label=f"{r.label}: target")
            line.set_gid(f"{r.label}:target")
            drawn = True
        else:
            skipped.append(f"{r.label}: target path (needs simulation truth)")
    if not drawn:
        return None, skipped
    ax.set_xlabel("north x [m]")
    ax.set_ylabel("east y [m]")
    ax.set_zlabel("altitude −z [m]")
    _legend(ax)
    return fig, skipped


def fig_poi(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 4b: the four POI tracks in the virtual image plane [mm]; start o, end x.

    Drawn as the image is seen: n_i (to the right) across, u_i (along the heading) up, so
    "below the centre" is u < 0 as in the paper's reading of its Fig. 4b.
    """
    have = [r for r in runs if r.series.ibvs is not None and r.series.ibvs.has("u1")]
    skipped = [f"{r.label}: POI tracks (needs the companion's IBVS DEBUG_FLOAT_ARRAY)" for r in runs if r not in have]
    if not have:
        return None, skipped
    fig = Figure(figsize=(7.0, 6.0), layout="constrained")
    ax = fig.add_subplot()
    fig.suptitle("Fig. 4b: POI tracks in the virtual image plane")
    for i, r in enumerate(runs):
        if r not in have:
            continue
        ib = r.series.ibvs
        for p in range(1, 5):
            u, n = 1e3 * ib[f"u{p}"], 1e3 * ib[f"n{p}"]
            ok = np.isfinite(u) & np.isfinite(n)
            u, n = u[ok], n[ok]
            if not u.size:
                continue
            _plot(ax, n, u, f"{r.label}:poi{p}", f"{r.label}: POIs 1-4" if p == 1 else None,
                  color=_color(i), alpha=0.4 + 0.15 * p, linewidth=_style(i, len(runs))["linewidth"], zorder=2 + i)
            _plot(ax, n[:1], u[:1], f"{r.label}:poi{p}:start", "start" if (p == 1 and i == 0) else None,
                  color=_color(i), marker="o", linestyle="none")
            _plot(ax, n[-1:], u[-1:], f"{r.label}:poi{p}:end", "end" if (p == 1 and i == 0) else None,
                  color=_color(i), marker="x", linestyle="none", markersize=9)
    ax.axhline(0.0, color="0.5", linewidth=0.6, zorder=0).set_gid("image-centre:u")
    ax.axvline(0.0, color="0.5", linewidth=0.6, zorder=0).set_gid("image-centre:n")
    ax.set_xlabel("n [mm] (virtual image plane, to the right)")
    ax.set_ylabel("u [mm] (virtual image plane, along the heading)")
    ax.set_aspect("equal", adjustable="datalim")
    return _finish(fig, [ax], None), skipped


def fig_positions(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 4c: vehicle and target north, east, down [m] vs time."""
    skipped: list[str] = []
    fig, axes = _new(3, "Fig. 4c: positions (NED) of vehicle and target")
    bases: set[str] = set()
    shaded: list[RunData] = []
    for i, r in enumerate(runs):
        vp = _vehicle_position(r)
        if vp is None:
            skipped.append(f"{r.label}: vehicle position (no truth, no LOCAL_POSITION_NED)")
            continue
        tab, names = vp
        bases.add(tab.time_base)
        if tab.time_base == "sim":
            shaded.append(r)
        tr = r.series.truth
        has_target = tr is not None and tr.has("target_pos_n")
        if not has_target:
            skipped.append(f"{r.label}: target position (needs simulation truth)")
        for ax, name, tname in zip(axes, names, ("target_pos_n", "target_pos_e", "target_pos_d")):
            _plot(ax, tab.t, tab[name], f"{r.label}:vehicle_{tname[-1]}", f"{r.label}: vehicle", **_style(i, len(runs)))
            if has_target:
                _plot(ax, tr.t, tr[tname], f"{r.label}:target_{tname[-1]}", f"{r.label}: target",
                      **_style(i, len(runs)), linestyle="--")
    if not bases:
        return None, skipped
    for ax, lab in zip(axes, ("x (north) [m]", "y (east) [m]", "z (down) [m]")):
        ax.set_ylabel(lab)
    _shade(axes, runs, shaded)
    _mark_events(axes, runs)
    return _finish(fig, axes, _time_label(bases)), skipped


def _ibvs_plot(runs: Sequence[RunData], title: str, cols: Sequence[tuple[str, str]],
               what: str) -> tuple[Figure | None, list[str]]:
    """One subplot per IBVS signal column; runs with none of the columns are skipped."""
    xlabel = "t [s] (frame time = simulation time)"
    fig, skipped = _columns_plot(runs, title, cols, what, table="ibvs", need=any,
                                 missing="needs the companion's IBVS DEBUG_FLOAT_ARRAY", xlabel=xlabel)
    return (_finish(fig, fig.axes, xlabel) if fig is not None else None), skipped


def fig_errors(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 4d: visual-servoing errors e = ζd − ζ (e_x, e_y, e_z dimensionless, e_ψ rad)."""
    return _ibvs_plot(runs, "Fig. 4d: visual-servoing errors e = ζd − ζ",
                      (("e_x", "e_x [-]"), ("e_y", "e_y [-]"), ("e_z", "e_z [-]"), ("e_psi", "e_ψ [rad]")),
                      "servo errors")


def fig_gains(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 4e: adaptive gains k per channel (dimensionless)."""
    return _ibvs_plot(runs, "Fig. 4e: adaptive gains",
                      (("k_x", "k_x [-]"), ("k_y", "k_y [-]"), ("k_z", "k_z [-]"), ("k_psi", "k_ψ [-]")),
                      "adaptive gains")


def fig_roll_pitch(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 5b: roll and pitch, desired (dashed) and actual [rad]."""
    skipped: list[str] = []
    fig, axes = _new(2, "Fig. 5b: roll and pitch, desired and actual")
    bases: set[str] = set()
    shaded: list[RunData] = []
    for i, r in enumerate(runs):
        s = r.series
        if s.truth is not None and s.truth.has("roll"):
            act, des, names = s.truth, s.truth, ("roll", "pitch", "roll_d", "pitch_d")
            if not s.truth.has("roll_d"):
                des = None
            shaded.append(r)
        elif s.attitude is not None:
            act, des, names = s.attitude, s.attitude_target, ("roll", "pitch", "roll_d", "pitch_d")
        else:
            skipped.append(f"{r.label}: roll/pitch (no truth, no ATTITUDE)")
            continue
        if des is None:
            skipped.append(f"{r.label}: desired roll/pitch (no truth roll_d/pitch_d, no ATTITUDE_TARGET)")
        bases.add(act.time_base)
        for ax, a, d in zip(axes, names[:2], names[2:]):
            _plot(ax, act.t, act[a], f"{r.label}:{a}", f"{r.label}: actual", **_style(i, len(runs)))
            if des is not None:
                _plot(ax, des.t, des[d], f"{r.label}:{d}", f"{r.label}: desired", **_style(i, len(runs)), linestyle="--")
    if not bases:
        return None, skipped
    axes[0].set_ylabel("roll φ [rad]")
    axes[1].set_ylabel("pitch θ [rad]")
    _shade(axes, runs, shaded)
    _mark_events(axes, runs)
    return _finish(fig, axes, _time_label(bases)), skipped


def fig_thrust(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 5c: applied thrust [N] (truth); foreign logs: ATTITUDE_TARGET thrust (0..1) on a right axis."""
    skipped: list[str] = []
    fig, axes = _new(1, "Fig. 5c: thrust", height=3.0)
    ax = axes[0]
    ax_norm = None
    bases: set[str] = set()
    shaded: list[RunData] = []
    for i, r in enumerate(runs):
        s = r.series
        if s.truth is not None and s.truth.has("thrust"):
            _plot(ax, s.truth.t, s.truth["thrust"], f"{r.label}:thrust", f"{r.label}: applied [N]", **_style(i, len(runs)))
            bases.add("sim")
            shaded.append(r)
        elif s.attitude_target is not None and s.attitude_target.has("thrust"):
            if ax_norm is None:
                ax_norm = ax.twinx()
                ax_norm.set_ylabel("thrust setpoint, normalised [-]")
            at = s.attitude_target
            _plot(ax_norm, at.t, at["thrust"], f"{r.label}:thrust_norm", f"{r.label}: setpoint [-]",
                  **_style(i, len(runs)), linestyle=":")
            bases.add("boot")
            skipped.append(f"{r.label}: applied thrust in N (no truth; drew the normalised setpoint)")
        else:
            skipped.append(f"{r.label}: thrust (no truth, no ATTITUDE_TARGET)")
    if not bases:
        return None, skipped
    ax.set_ylabel("thrust T [N]")
    _shade(axes, runs, shaded)
    _mark_events(axes, runs)
    if shaded:
        for lim in sorted({r.scenario.vehicle.thrust_max for r in shaded if r.scenario is not None}):
            line = ax.axhline(lim, color="firebrick", linewidth=0.9, linestyle=(0, (6, 3)), zorder=1,
                              label=f"limit {lim:g} N")
            line.set_gid(f"limit:thrust_max:{lim:g}")
    if ax_norm is not None:
        _legend(ax_norm, loc="lower right")
    return _finish(fig, axes, _time_label(bases)), skipped


def fig_yaw(runs: Sequence[RunData]) -> tuple[Figure | None, list[str]]:
    """Fig. 5d: yaw of target and vehicle [rad] (unwrapped: continuous across ±π), and the yaw
    error wrap(ψ_target − ψ) [rad] in (−π, π] (no line drawn across a wrap)."""
    skipped: list[str] = []
    fig, axes = _new(2, "Fig. 5d: yaw of target and vehicle, yaw error")
    bases: set[str] = set()
    shaded: list[RunData] = []
    for i, r in enumerate(runs):
        s = r.series
        if s.truth is not None and s.truth.has("yaw") and s.truth.has("target_yaw"):
            tr = s.truth
            _plot(axes[0], tr.t, _unwrap(tr["yaw"]), f"{r.label}:yaw", f"{r.label}: vehicle", **_style(i, len(runs)))
            _plot(axes[0], tr.t, _unwrap(tr["target_yaw"]), f"{r.label}:target_yaw", f"{r.label}: target",
                  **_style(i, len(runs)), linestyle="--")
            _plot(axes[1], *_break_jumps(tr.t, _wrap(tr["target_yaw"] - tr["yaw"])), f"{r.label}:yaw_err",
                  r.label, **_style(i, len(runs)))
            bases.add("sim")
            shaded.append(r)
        elif s.attitude is not None:
            _plot(axes[0], s.attitude.t, _unwrap(s.attitude["yaw"]), f"{r.label}:yaw", f"{r.label}: vehicle",
                  **_style(i, len(runs)))
            bases.add("boot")
            skipped.append(f"{r.label}: target yaw and yaw error (need simulation truth)")
        else:
            skipped.append(f"{r.label}: yaw (no truth, no ATTITUDE)")
    if not bases:
        return None, skipped
    axes[0].set_ylabel("yaw ψ, unwrapped [rad]")
    axes[1].set_ylabel("yaw error wrap(ψ_t − ψ) [rad]")
    _shade(axes, runs, shaded)
    _mark_events(axes, runs)
    return _finish(fig, axes, _time_label(bases)), skipped


# (file stem, caption, function)
FIGURES: tuple[tuple[str, str, Callable[[Sequence[RunData]], tuple[Figure | None, list[str]]]], ...] = (
    ("fig3_drag", "Fig. 3: drag forces x, y, z", fig_drag),
    ("fig4a_path3d", "Fig. 4a: 3-D path of vehicle and target", fig_path3d),
    ("fig4b_poi", "Fig. 4b: POI tracks in the virtual image plane", fig_poi),
    ("fig4c_positions", "Fig. 4c: positions vs time with the target's", fig_positions),
    ("fig4d_errors", "Fig. 4d: visual-servoing errors", fig_errors),
    ("fig4e_gains", "Fig. 4e: adaptive gains", fig_gains),
    ("fig5a_torques", "Fig. 5a: torques", fig_torques),
    ("fig5b_roll_pitch", "Fig. 5b: roll and pitch, desired and actual", fig_roll_pitch),
    ("fig5c_thrust", "Fig. 5c: thrust", fig_thrust),
    ("fig5d_yaw", "Fig. 5d: yaw of target and vehicle, yaw error", fig_yaw),
)
