"""``skyservo export LOG.tlog --format mcap|csv [--out PATH]``: a tlog for Foxglove or PlotJuggler.

What goes where (the layouts are docs/wire.md's, from ``flightcore.wire``):

**MCAP** (``--format mcap``, JSON messages with JSON schemas, read by Foxglove):

* ``/mavlink/<sysid>/<compid>/<MESSAGE>``: every decoded MAVLink message, one channel per message
  type and source, schema ``mavlink.<MESSAGE>`` (the message's fields; float NaN -> null).
* DEBUG_FLOAT_ARRAY is split by array: ``/mavlink/<sysid>/<compid>/DEBUG_FLOAT_ARRAY/<name>``.
  The simulation truth (array 1 from the truth component, layout ``wire.TRUTH``) and the
  companion's IBVS signals (array 10 from the companion, ``wire.IBVS``) carry one named field per
  layout entry (schema ``skyservo.SIMTRUTH`` / ``skyservo.IBVS``, units in the field
  descriptions). Any other array (a foreign log) is exported as ``raw_data`` (the 58 floats as
  received) with ``layout: "unknown (raw)"``, and said so on stderr.
* ``/tf/vehicle`` and ``/tf/target`` (``foxglove.FrameTransform``, parent ``world``, children
  ``vehicle`` / ``target``) and ``/pose/vehicle``, ``/pose/target`` (``foxglove.PoseInFrame`` in
  ``world``), so the 3D panel shows both moving. The vehicle comes from the truth when the log has
  it, else from the vehicle's LOCAL_POSITION_NED with the latest ATTITUDE (a real vehicle's log);
  the target only from the truth.
* ``/log`` (``foxglove.Log``): every STATUSTEXT, level from MAV_SEVERITY.

Frames: MAVLink and the truth are NED with body FRD; Foxglove's 3D panel draws z up. ``world`` is
therefore ENU (x east, y north, z up) and the vehicle and target frames are FLU (x forward, y left,
z up; ROS REP 103): p_ENU = (e, n, -d), R_ENU_FLU = A R_NED_FRD B with A = [[0,1,0],[1,0,0],[0,0,-1]]
(NED -> ENU) and B = diag(1, -1, -1) (FLU -> FRD). The NED values stay in the MAVLink and truth
channels.

**CSV** (``--format csv``, a folder): one file per table, the header names every column with its
unit (``x_m``, ``roll_rad``, ``vx_m_s``): ``truth.csv``, ``ibvs.csv`` (layout names),
``setpoints.csv`` (the companion's SET_ATTITUDE_TARGET: q, the Euler angles from it, thrust),
``events.csv`` (:mod:`skyservo.events`), and one ``<message>.csv`` per other message type
(``attitude.csv``, ``local_position_ned.csv``, ...; with ``_<sysid>_<compid>`` when several sources
send it). Arrays expand to ``name_0 ... name_n``; unknown DEBUG_FLOAT_ARRAYs go to
``debug_float_array.csv`` as ``raw_data_0 ... raw_data_57`` (a ``layout`` column says ``unknown
(raw)``).

Time: every row/message is stamped with its tlog record time (the log's clock): MCAP log_time
and publish_time in ns, and the Foxglove ``timestamp`` {sec, nsec}; CSV ``log_time_us`` (exact)
and ``log_time_s``. Floats are written with ``repr`` (CSV) or as JSON numbers, which read back to
the same float64 (the MAVLink float32 value, exactly).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from flightcore import wire
from flightcore.frames import euler_from_quat, quat_from_euler, quat_to_matrix
from flightcore.errors import FrameError

RAW_LAYOUT = "unknown (raw)"
WORLD_FRAME = "world"
# NED -> ENU and FLU -> FRD (see the module docstring).
_A_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_B_FRD_FLU = np.diag([1.0, -1.0, -1.0])
# MAV_SEVERITY (0 EMERGENCY .. 7 DEBUG) -> foxglove.Log level (0 UNKNOWN, 1 DEBUG, 2 INFO,
# 3 WARNING, 4 ERROR, 5 FATAL).
_LOG_LEVEL = {M.MAV_SEVERITY_EMERGENCY: 5, M.MAV_SEVERITY_ALERT: 5, M.MAV_SEVERITY_CRITICAL: 5,
              M.MAV_SEVERITY_ERROR: 4, M.MAV_SEVERITY_WARNING: 3, M.MAV_SEVERITY_NOTICE: 2,
              M.MAV_SEVERITY_INFO: 2, M.MAV_SEVERITY_DEBUG: 1}


# ------------------------------------------------------------------------------------------
# Pure conversions


def enu_position(ned: tuple[float, float, float]) -> tuple[float, float, float]:
    """NED position [m] -> ENU (east, north, up) [m]."""
    n, e, d = ned
    return (float(e), float(n), -float(d))


def matrix_to_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix (3, 3) -> unit quaternion (x, y, z, w), w >= 0 (Shepperd's method)."""
    m = np.asarray(R, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return (float(x), float(y), float(z), float(w))


def enu_flu_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Attitude (roll, pitch, yaw) [rad] of a body FRD in NED -> quaternion (x, y, z, w) of the
    body FLU frame in ENU: R_ENU_FLU = A R_NED_FRD B."""
    R = _A_ENU_NED @ quat_to_matrix(quat_from_euler(roll, pitch, yaw)) @ _B_FRD_FLU
    return matrix_to_quat(R)


def _time(us: int) -> dict:
    return {"sec": int(us // 1_000_000), "nsec": int(us % 1_000_000) * 1000}


def frame_transform(us: int, child: str, pos_ned, rpy) -> dict:
    """A foxglove.FrameTransform world (ENU) -> child (FLU) at record time ``us`` [µs]."""
    x, y, z = enu_position(pos_ned)
    qx, qy, qz, qw = enu_flu_quat(*rpy)
    return {"timestamp": _time(us), "parent_frame_id": WORLD_FRAME, "child_frame_id": child,
            "translation": {"x": x, "y": y, "z": z}, "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def pose_in_frame(us: int, pos_ned, rpy) -> dict:
    """A foxglove.PoseInFrame in ``world`` (ENU) of a body at NED position / attitude."""
    x, y, z = enu_position(pos_ned)
    qx, qy, qz, qw = enu_flu_quat(*rpy)
    return {"timestamp": _time(us), "frame_id": WORLD_FRAME,
            "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}}


def _json_value(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    if isinstance(v, (bytes, bytearray)):
        return v.decode("utf-8", "replace")
    return v


def _text(v: Any) -> str:
    s = v if isinstance(v, str) else bytes(v).decode("utf-8", "replace")
    return s.rstrip("\x00")


def message_fields(msg) -> dict:
    """A pymavlink message as {field: JSON value} (NaN -> None, char arrays as str)."""
    return {f: _json_value(getattr(msg, f)) for f in msg.get_fieldnames()}


def _json_type(v: Any, base: str) -> dict:
    if isinstance(v, str):
        return {"type": "string"}
    if isinstance(v, (list, tuple)):
        return {"type": "array", "items": _json_type(v[0] if v else 0.0, base)}
    if "float" in base or "double" in base:
        return {"type": ["number", "null"]}
    return {"type": "integer"}


def mavlink_schema(msg) -> dict:
    """JSON schema of one MAVLink message type, from pymavlink's field names, types and units."""
    props = {}
    units = getattr(msg, "fieldunits_by_name", {}) or {}
    types = dict(zip(msg.get_fieldnames(), msg.fieldtypes))
    for f in msg.get_fieldnames():
        p = _json_type(getattr(msg, f), types.get(f, ""))
        if units.get(f):
            p["description"] = f"[{units[f]}]"
        props[f] = p
    return {"title": f"mavlink.{msg.get_type()}", "type": "object", "properties": props}


def layout_schema(layout: wire.ArrayLayout) -> dict:
    props = {"time_usec": {"type": "integer", "description": "[us]"}, "array_id": {"type": "integer"},
             "name": {"type": "string"}}
    for n, unit in layout.fields:
        props[n] = {"type": ["number", "null"], "description": f"[{unit}]"}
    return {"title": f"skyservo.{layout.name}", "type": "object", "properties": props,
            "description": "DEBUG_FLOAT_ARRAY decoded with the layout of docs/wire.md"}


RAW_ARRAY_SCHEMA = {"title": "mavlink.DEBUG_FLOAT_ARRAY.raw", "type": "object", "properties": {
    "time_usec": {"type": "integer"}, "array_id": {"type": "integer"}, "name": {"type": "string"},
    "layout": {"type": "string"}, "raw_data": {"type": "array", "items": {"type": ["number", "null"]}}}}

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
FOXGLOVE_SCHEMAS = {
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT}},
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}}},
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": _TIME, "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
                       "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                       "line": {"type": "integer", "minimum": 0}}},
}


def known_layout(msg) -> wire.ArrayLayout | None:
    """The documented layout of a DEBUG_FLOAT_ARRAY (truth from the truth component, IBVS from the
    companion), or None for an array this project does not define."""
    comp = msg.get_srcComponent()
    if msg.array_id == wire.TRUTH.array_id and comp == wire.TRUTH_COMPID:
        return wire.TRUTH
    if msg.array_id == wire.IBVS.array_id and comp == wire.COMPANION_COMPID:
        return wire.IBVS
    return None


def decoded_array(msg, layout: wire.ArrayLayout) -> dict:
    out = {"time_usec": int(msg.time_usec), "array_id": int(msg.array_id), "name": _text(msg.name)}
    out.update({k: _json_value(v) for k, v in layout.unpack(msg.data).items()})
    return out


def raw_array(msg) -> dict:
    return {"time_usec": int(msg.time_usec), "array_id": int(msg.array_id), "name": _text(msg.name),
            "layout": RAW_LAYOUT, "raw_data": _json_value(list(msg.data))}


def array_topic_name(msg) -> str:
    """The last topic level of a DEBUG_FLOAT_ARRAY: its name (non-word characters as "_"), or
    ``id<array_id>`` for an empty name."""
    return re.sub(r"[^A-Za-z0-9_]", "_", _text(msg.name)) or f"id{msg.array_id}"


def unit_suffix(unit: str) -> str:
    """A unit as a column-name suffix: 'm/s' -> 'm_s', 'rad' -> 'rad', 'N m' -> 'N_m', '-' -> ''."""
    if unit in ("", "-", "enum"):
        return ""
    return re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9]", "_", unit.replace("^", ""))).strip("_")


def column(name: str, unit: str) -> str:
    suf = unit_suffix(unit)
    if not suf or name.endswith(f"_{suf}") or (suf == "us" and name.endswith("_usec")):
        return name
    return f"{name}_{suf}"


# ------------------------------------------------------------------------------------------
# The walk over a log: one pass, shared by both formats


@dataclass
class ExportSummary:
    """What an export wrote: counts per channel/table, raw arrays, vehicle pose source."""

    path: Path
    counts: dict[str, int] = field(default_factory=dict)
    raw_arrays: dict[str, int] = field(default_factory=dict)    # "sys/comp/array_id name" -> count
    vehicle_source: str = ""
    records: int = 0


class _Walker:
    """Iterates records, calls ``emit(topic, schema_name, schema, log_time_us, dict)``."""

    def __init__(self, emit: Callable[[str, str, dict, int, dict], None], has_truth: bool) -> None:
        self.emit = emit
        self.has_truth = has_truth
        self.last_attitude: dict[tuple[int, int], tuple[float, float, float]] = {}
        self.raw: dict[str, int] = {}

    def add(self, rec) -> None:
        msg = rec.msg
        us = int(round(rec.wall_time_s * 1e6))
        mtype = msg.get_type()
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        base = f"/mavlink/{sysid}/{compid}/{mtype}"
        if mtype == "DEBUG_FLOAT_ARRAY":
            layout = known_layout(msg)
            topic = f"{base}/{array_topic_name(msg)}"
            if layout is not None:
                values = decoded_array(msg, layout)
                self.emit(topic, f"skyservo.{layout.name}", layout_schema(layout), us, values)
                if layout is wire.TRUTH:
                    self._truth_poses(us, values)
            else:
                key = f"{sysid}/{compid} array_id {msg.array_id} '{_text(msg.name)}'"
                self.raw[key] = self.raw.get(key, 0) + 1
                self.emit(topic, "mavlink.DEBUG_FLOAT_ARRAY.raw", RAW_ARRAY_SCHEMA, us, raw_array(msg))
            return
        self.emit(base, f"mavlink.{mtype}", None, us, msg)
        if mtype == "ATTITUDE":
            self.last_attitude[(sysid, compid)] = (msg.roll, msg.pitch, msg.yaw)
        elif mtype == "LOCAL_POSITION_NED" and not self.has_truth:
            rpy = self.last_attitude.get((sysid, compid))
            if rpy is not None:
                pos = (msg.x, msg.y, msg.z)
                self.emit("/tf/vehicle", "foxglove.FrameTransform", FOXGLOVE_SCHEMAS["foxglove.FrameTransform"],
                          us, frame_transform(us, "vehicle", pos, rpy))
                self.emit("/pose/vehicle", "foxglove.PoseInFrame", FOXGLOVE_SCHEMAS["foxglove.PoseInFrame"],
                          us, pose_in_frame(us, pos, rpy))
        elif mtype == "STATUSTEXT":
            self.emit("/log", "foxglove.Log", FOXGLOVE_SCHEMAS["foxglove.Log"], us,
                      {"timestamp": _time(us), "level": _LOG_LEVEL.get(int(msg.severity), 0),
                       "message": _text(msg.text), "name": f"mavlink/{sysid}/{compid}", "file": "", "line": 0})

    def _truth_poses(self, us: int, v: dict) -> None:
        def f(k):
            x = v[k]
            return math.nan if x is None else x

        vpos, vrpy = (f("pos_n"), f("pos_e"), f("pos_d")), (f("roll"), f("pitch"), f("yaw"))
        tpos, trpy = (f("target_pos_n"), f("target_pos_e"), f("target_pos_d")), (0.0, 0.0, f("target_yaw"))
        for child, pos, rpy in (("vehicle", vpos, vrpy), ("target", tpos, trpy)):
            if not all(math.isfinite(x) for x in (*pos, *rpy)):
                continue
            self.emit(f"/tf/{child}", "foxglove.FrameTransform", FOXGLOVE_SCHEMAS["foxglove.FrameTransform"],
                      us, frame_transform(us, child, pos, rpy))
            self.emit(f"/pose/{child}", "foxglove.PoseInFrame", FOXGLOVE_SCHEMAS["foxglove.PoseInFrame"],
                      us, pose_in_frame(us, pos, rpy))


def _has_truth(records: list) -> bool:
    return any(r.msg.get_type() == "DEBUG_FLOAT_ARRAY" and known_layout(r.msg) is wire.TRUTH for r in records)


def _say_raw(raw: dict[str, int], stream=None) -> None:
    stream = stream or sys.stderr
    for key, n in raw.items():
        print(f"skyservo export: DEBUG_FLOAT_ARRAY {key} has no documented layout: "
              f"exported raw ({n} messages, field 'raw_data')", file=stream)


# ------------------------------------------------------------------------------------------
# MCAP


def export_mcap(records: list, out: Path, stream=None) -> ExportSummary:
    """Write ``records`` (a list of :class:`skyservo.tlog.Record`) as an MCAP file for Foxglove."""
    from mcap.writer import CompressionType, Writer

    summary = ExportSummary(out, records=len(records))
    has_truth = _has_truth(records)
    summary.vehicle_source = "truth" if has_truth else "LOCAL_POSITION_NED + ATTITUDE"
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    seq: dict[str, int] = {}
    with open(out, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD if _has_zstd() else CompressionType.LZ4
                        if _has_lz4() else CompressionType.NONE)
        writer.start(profile="", library="skyservo export")

        def emit(topic: str, schema_name: str, schema: dict | None, us: int, payload) -> None:
            if topic not in channels:
                if schema_name not in schemas:
                    body = schema if schema is not None else mavlink_schema(payload)
                    schemas[schema_name] = writer.register_schema(
                        name=schema_name, encoding="jsonschema", data=json.dumps(body).encode())
                channels[topic] = writer.register_channel(topic=topic, message_encoding="json",
                                                          schema_id=schemas[schema_name])
                seq[topic] = 0
            data = payload if isinstance(payload, dict) else message_fields(payload)
            ns = us * 1000
            writer.add_message(channel_id=channels[topic], log_time=ns, publish_time=ns, sequence=seq[topic],
                               data=json.dumps(data, allow_nan=False, separators=(",", ":")).encode())
            seq[topic] += 1

        walker = _Walker(emit, has_truth)
        for rec in records:
            walker.add(rec)
        writer.finish()
    summary.counts = dict(seq)
    summary.raw_arrays = walker.raw
    _say_raw(walker.raw, stream)
    return summary


def _has_zstd() -> bool:
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return False
    return True


def _has_lz4() -> bool:
    try:
        import lz4  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------------------------------------------------
# CSV


def _flatten(fields: dict, units: dict[str, str]) -> tuple[list[str], list]:
    """{field: value} -> (column names with units, values); lists expand to name_0..name_n."""
    cols, vals = [], []
    for f, v in fields.items():
        unit = units.get(f, "")
        if isinstance(v, list):
            for i, x in enumerate(v):
                cols.append(column(f"{f}_{i}", unit))
                vals.append(x)
        else:
            cols.append(column(f, unit))
            vals.append(v)
    return cols, vals


def _csv_cell(v: Any) -> Any:
    if v is None:
        return "nan"
    if isinstance(v, float):
        return repr(v)
    return v


class _CsvTables:
    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self._files: dict[str, tuple[Any, Any, list[str]]] = {}
        self.counts: dict[str, int] = {}

    def row(self, name: str, cols: list[str], vals: list) -> None:
        if name not in self._files:
            fh = open(self.out_dir / f"{name}.csv", "w", newline="", encoding="utf-8")
            w = csv.writer(fh)
            w.writerow(cols)
            self._files[name] = (fh, w, cols)
            self.counts[name] = 0
        fh, w, header = self._files[name]
        if cols != header:
            raise ValueError(f"{name}.csv: columns changed from {header[:4]}... to {cols[:4]}...")
        w.writerow([_csv_cell(v) for v in vals])
        self.counts[name] += 1

    def close(self) -> None:
        for fh, _, _ in self._files.values():
            fh.close()


_TIME_COLS = ["log_time_us", "log_time_s"]


def export_csv(records: list, out_dir: Path, stream=None) -> ExportSummary:
    """Write ``records`` as one CSV per table into ``out_dir`` (created)."""
    from skyservo.events import flight_events, statustexts
    from skyservo.series import extract_series

    out_dir.mkdir(parents=True, exist_ok=True)
    summary = ExportSummary(out_dir, records=len(records))
    sources: dict[str, set] = {}
    for r in records:
        m = r.msg
        if m.get_type() != "DEBUG_FLOAT_ARRAY":
            sources.setdefault(m.get_type(), set()).add((m.get_srcSystem(), m.get_srcComponent()))
    tables = _CsvTables(out_dir)
    raw: dict[str, int] = {}
    try:
        for rec in records:
            msg = rec.msg
            us = int(round(rec.wall_time_s * 1e6))
            t = [us, us / 1e6]
            mtype = msg.get_type()
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if mtype == "DEBUG_FLOAT_ARRAY":
                layout = known_layout(msg)
                if layout is not None:
                    vals = decoded_array(msg, layout)
                    units = {n: u for n, u in layout.fields}
                    units["time_usec"] = "us"
                    cols, v = _flatten(vals, units)
                    tables.row("truth" if layout is wire.TRUTH else "ibvs", _TIME_COLS + cols, t + v)
                else:
                    key = f"{src[0]}/{src[1]} array_id {msg.array_id} '{_text(msg.name)}'"
                    raw[key] = raw.get(key, 0) + 1
                    cols, v = _flatten(raw_array(msg), {"time_usec": "us"})
                    tables.row("debug_float_array", _TIME_COLS + ["sysid", "compid"] + cols,
                               t + [src[0], src[1]] + v)
                continue
            if mtype == "SET_ATTITUDE_TARGET":
                try:
                    rpy = euler_from_quat(tuple(msg.q))
                except FrameError:
                    rpy = (math.nan,) * 3
                cols = ["sysid", "compid", "time_boot_ms", "type_mask", "q_w", "q_x", "q_y", "q_z",
                        "roll_d_rad", "pitch_d_rad", "yaw_d_rad", "body_roll_rate_rad_s", "body_pitch_rate_rad_s",
                        "body_yaw_rate_rad_s", "thrust_norm"]
                tables.row("setpoints", _TIME_COLS + cols,
                           t + [src[0], src[1], msg.time_boot_ms, msg.type_mask, *msg.q, *rpy, msg.body_roll_rate,
                                msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust])
            name = mtype.lower() if len(sources.get(mtype, ())) <= 1 else f"{mtype.lower()}_{src[0]}_{src[1]}"
            cols, v = _flatten(message_fields(msg), getattr(msg, "fieldunits_by_name", {}) or {})
            tables.row(name, _TIME_COLS + ["sysid", "compid"] + cols, t + [src[0], src[1]] + v)
        series = extract_series(records)
        for ev in flight_events(series, statustexts(records)):
            us = int(round(ev.wall_s * 1e6))
            tables.row("events", _TIME_COLS + ["t_sim_s", "kind", "detail"],
                       [us, us / 1e6, math.nan if ev.t_sim is None else ev.t_sim, ev.kind.value, ev.detail])
    finally:
        tables.close()
    summary.counts = tables.counts
    summary.raw_arrays = raw
    _say_raw(raw, stream)
    return summary


# ------------------------------------------------------------------------------------------
# Command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="the tlog to export (ours, MAVProxy's, QGroundControl's)")
    parser.add_argument("--format", choices=("mcap", "csv"), required=True,
                        help="mcap: one file for Foxglove; csv: a folder of tables (PlotJuggler, spreadsheets)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output file (mcap) or folder (csv); default: LOG.mcap / LOG_csv/ next to the log")
    parser.add_argument("--no-progress", action="store_true", help="no progress line on stderr")


def main(args: argparse.Namespace) -> int:
    from skyservo.inspect import progress_enabled
    from skyservo.tlog import TlogReader, stderr_progress

    if not args.log.is_file():
        print(f"skyservo export: no such file: {args.log}", file=sys.stderr)
        return 2
    out = args.out or (args.log.with_suffix(".mcap") if args.format == "mcap"
                       else args.log.with_name(args.log.stem + "_csv"))
    if args.format == "mcap" and out.is_dir():
        print(f"skyservo export: --out {out} is a folder; mcap needs a file name", file=sys.stderr)
        return 2
    if args.format == "csv" and out.exists() and not out.is_dir():
        print(f"skyservo export: --out {out} is a file; csv needs a folder", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    show = not args.no_progress and progress_enabled(sys.stderr)
    reader = TlogReader(args.log, progress=stderr_progress(f"reading {args.log.name}", sys.stderr, show))
    records = list(reader)
    if not records:
        print(f"skyservo export: {args.log}: no MAVLink records (not a tlog?)", file=sys.stderr)
        return 1
    if args.format == "mcap" and not out.parent.is_dir():
        print(f"skyservo export: --out {out}: folder {out.parent} does not exist", file=sys.stderr)
        return 2
    if reader.stats.damage:
        print(f"skyservo export: {len(reader.stats.damage)} damaged region(s) skipped "
              f"({reader.stats.damaged_bytes} bytes)", file=sys.stderr)
    summary = export_mcap(records, out) if args.format == "mcap" else export_csv(records, out)
    dt = time.perf_counter() - t0
    n = sum(summary.counts.values())
    what = "channels" if args.format == "mcap" else "tables"
    print(f"export: {len(records)} records -> {n} messages in {len(summary.counts)} {what}: {out} ({dt:.1f} s)")
    return 0
