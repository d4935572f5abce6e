"""Time series extracted from a tlog: simulation truth, companion signals, vehicle telemetry.

Pure data out of a :class:`skyservo.tlog.Tlog` (already in memory), for the metrics and the
report. Sources:

* ``truth``: DEBUG_FLOAT_ARRAY array_id 1 ("SIMTRUTH", layout ``wire.TRUTH``) from the truth
  component (compid 25); time = time_usec [s of simulation time].
* ``ibvs``: DEBUG_FLOAT_ARRAY array_id 10 (layout ``wire.IBVS``) from the companion (compid 191);
  time = time_usec = the frame stamp [s of simulation time].
* ``attitude`` (ATTITUDE), ``local_position`` (LOCAL_POSITION_NED), ``attitude_target``
  (ATTITUDE_TARGET, q -> roll_d/pitch_d/yaw_d in rad, thrust normalised 0..1): from the vehicle
  (the source of the autopilot HEARTBEAT, else the most frequent source of that message);
  time = time_boot_ms [s since boot].
* ``heartbeats``: the vehicle's HEARTBEATs with wall time [s since epoch].

Samples of truth/ibvs whose time goes backwards are dropped; of several with the same time
(the same message sent on two links, or a plant holding simulation time while it waits for the
companion) the last one is kept, so its wall time marks when simulation time moved on.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from flightcore import wire
from flightcore.errors import FrameError
from flightcore.frames import euler_from_quat
from skyservo import modes
from skyservo.tlog import Tlog


@dataclass(frozen=True)
class Table:
    """Columns sampled at times ``t`` [s]; ``time_base`` is "sim", "boot" or "wall"."""

    t: np.ndarray
    cols: dict[str, np.ndarray]
    time_base: str
    wall: np.ndarray | None = None  # wall time [s since epoch] of each sample

    def __getitem__(self, name: str) -> np.ndarray:
        return self.cols[name]

    def __contains__(self, name: str) -> bool:
        return name in self.cols

    def __len__(self) -> int:
        return len(self.t)

    def has(self, name: str) -> bool:
        """Column present with at least one finite value."""
        return name in self.cols and bool(np.isfinite(self.cols[name]).any())


@dataclass(frozen=True)
class Heartbeat:
    wall_time_s: float
    autopilot: int
    mav_type: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def mode(self) -> str:
        return modes.mode_name(self.autopilot, self.mav_type, self.base_mode, self.custom_mode)

    @property
    def armed(self) -> bool:
        return modes.is_armed(self.base_mode)

    @property
    def offboard(self) -> bool:
        return modes.is_offboard(self.autopilot, self.mav_type, self.base_mode, self.custom_mode)


@dataclass(frozen=True)
class LogSeries:
    """Everything the metrics and figures need from one log (absent sources are None)."""

    truth: Table | None = None
    ibvs: Table | None = None
    attitude: Table | None = None
    local_position: Table | None = None
    attitude_target: Table | None = None
    heartbeats: tuple[Heartbeat, ...] = ()
    vehicle: tuple[int, int] | None = None
    wall_span: tuple[float, float] | None = None
    counts: dict[str, int] = field(default_factory=dict)


def _array_table(rows: list[tuple[int, float, list[float]]], layout: wire.ArrayLayout) -> Table | None:
    """(time_usec, wall, data) rows -> Table with strictly increasing time."""
    kept: list[tuple[int, float, list[float]]] = []
    last = -1
    for tu, wall, data in rows:
        if tu > last:
            kept.append((tu, wall, data))
            last = tu
        elif tu == last:          # the same instant again (second link, or a plant holding time):
            kept[-1] = (tu, wall, data)   # keep the latest wall time, so rtf excludes the wait
    if not kept:
        return None
    n = len(layout.names)
    arr = np.array([d[:n] for _, _, d in kept], dtype=float)
    t = np.array([k[0] for k in kept], dtype=float) * 1e-6
    cols = {name: arr[:, i] for i, name in enumerate(layout.names)}
    return Table(t, cols, "sim", np.array([k[1] for k in kept]))


def _pick_source(msgs_by_src: dict[tuple[int, int], list], vehicle: tuple[int, int] | None) -> list:
    if not msgs_by_src:
        return []
    if vehicle in msgs_by_src:
        return msgs_by_src[vehicle]
    return max(msgs_by_src.values(), key=len)


def extract_series(tlog: Tlog) -> LogSeries:
    """Pull every series the tools use out of ``tlog`` (never raises on missing messages)."""
    truth_rows: list = []
    ibvs_rows: list = []
    by_type: dict[str, dict[tuple[int, int], list]] = {"ATTITUDE": {}, "LOCAL_POSITION_NED": {},
                                                        "ATTITUDE_TARGET": {}}
    hb_by_src: dict[tuple[int, int], list[Heartbeat]] = {}
    counts: Counter = Counter()
    first_wall = last_wall = None
    for rec in tlog.records:
        msg = rec.msg
        mtype = msg.get_type()
        counts[mtype] += 1
        if first_wall is None:
            first_wall = rec.wall_time_s
        last_wall = rec.wall_time_s
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "DEBUG_FLOAT_ARRAY":
            if msg.array_id == wire.TRUTH.array_id and src[1] == wire.TRUTH_COMPID:
                truth_rows.append((int(msg.time_usec), rec.wall_time_s, list(msg.data)))
            elif msg.array_id == wire.IBVS.array_id and src[1] == wire.COMPANION_COMPID:
                ibvs_rows.append((int(msg.time_usec), rec.wall_time_s, list(msg.data)))
        elif mtype == "HEARTBEAT":
            if modes.is_autopilot_heartbeat(msg.autopilot, msg.type):
                hb_by_src.setdefault(src, []).append(Heartbeat(rec.wall_time_s, msg.autopilot, msg.type,
                                                               msg.base_mode, msg.custom_mode,
                                                               msg.system_status))
        elif mtype in by_type:
            by_type[mtype].setdefault(src, []).append((rec.wall_time_s, msg))
    vehicle = max(hb_by_src, key=lambda s: (len(hb_by_src[s]), s[1] == wire.AUTOPILOT_COMPID)) if hb_by_src else None
    heartbeats = tuple(hb_by_src.get(vehicle, ())) if vehicle else ()

    att = _pick_source(by_type["ATTITUDE"], vehicle)
    attitude = _boot_table(att, {"roll": lambda m: m.roll, "pitch": lambda m: m.pitch, "yaw": lambda m: m.yaw,
                                 "rollspeed": lambda m: m.rollspeed, "pitchspeed": lambda m: m.pitchspeed,
                                 "yawspeed": lambda m: m.yawspeed})
    lpn = _pick_source(by_type["LOCAL_POSITION_NED"], vehicle)
    local_position = _boot_table(lpn, {k: (lambda m, k=k: getattr(m, k)) for k in ("x", "y", "z", "vx", "vy", "vz")})
    atg = _pick_source(by_type["ATTITUDE_TARGET"], vehicle)
    attitude_target = _attitude_target_table(atg)
    return LogSeries(
        truth=_array_table(truth_rows, wire.TRUTH),
        ibvs=_array_table(ibvs_rows, wire.IBVS),
        attitude=attitude, local_position=local_position, attitude_target=attitude_target,
        heartbeats=heartbeats, vehicle=vehicle,
        wall_span=(first_wall, last_wall) if first_wall is not None else None,
        counts=dict(counts))


def _boot_table(items: list, getters: dict) -> Table | None:
    if not items:
        return None
    t = np.array([m.time_boot_ms for _, m in items], dtype=float) * 1e-3
    cols = {k: np.array([g(m) for _, m in items], dtype=float) for k, g in getters.items()}
    return Table(t, cols, "boot", np.array([w for w, _ in items]))


def _attitude_target_table(items: list) -> Table | None:
    if not items:
        return None
    rpy = []
    for _, m in items:
        try:
            rpy.append(euler_from_quat(tuple(m.q)))
        except FrameError:  # a zero or NaN quaternion (attitude ignored by type_mask)
            rpy.append((math.nan,) * 3)
    rpy_arr = np.array(rpy, dtype=float).reshape(-1, 3)
    t = np.array([m.time_boot_ms for _, m in items], dtype=float) * 1e-3
    cols = {"roll_d": rpy_arr[:, 0], "pitch_d": rpy_arr[:, 1], "yaw_d": rpy_arr[:, 2],
            "thrust": np.array([m.thrust for _, m in items], dtype=float)}
    return Table(t, cols, "boot", np.array([w for w, _ in items]))
