"""The plant's MAVLink endpoint: the only MAVLink I/O of the plant process.

Two full UDP links (companion, GCS), MAVLink 2, sysid 1 / compid 1 for vehicle messages and
compid :data:`flightcore.wire.TRUTH_COMPID` for simulation truth. Every message sent or
received goes into the tlog once. Incoming bytes are parsed robustly: random bytes, bad CRCs,
truncated frames, unknown message ids, non-finite fields and (with a signing key) unsigned or
wrongly signed messages are dropped and counted, never raised. Decisions that belong to the
vehicle (arming, modes, what a setpoint means) are delegated to a :class:`VehicleHandler`;
this module only speaks the protocol. Telemetry is scheduled by simulation time; HEARTBEAT and
SYS_STATUS also keep a 1 Hz wall-clock pace while the simulation waits.

Wire reference: docs/wire.md.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightcore import wire
from flightcore.mavlink_pack import MessagePacker
from flightcore.state import VehicleState
from autopilot.params import MAV_PARAM_TYPE_REAL32, ParamTable
from autopilot.tlog import TlogWriter

log = logging.getLogger(__name__)

M = mavlink
FORCE_MAGIC = 21196
# SET_ATTITUDE_TARGET type_mask bits
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE = 1, 2, 4
THROTTLE_IGNORE, ATTITUDE_IGNORE = 64, 128

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY)
# Health additionally carries GEOFENCE ("not breached"), as ArduPilot reports it without a fence;
# clients such as MAVProxy announce "fence breach" when that health bit is clear.
HEALTH = SENSORS | M.MAV_SYS_STATUS_GEOFENCE
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

# Streams scheduled by simulation time: message id -> default-rate key in AutopilotParams
# (or a fixed rate in Hz).
STREAM_RATE_KEYS: dict[int, str | float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    M.MAVLINK_MSG_ID_ATTITUDE: "attitude_hz",
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "attitude_hz",
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "position_hz",
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: "attitude_target_hz",
    M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: "truth_hz",
    M.MAVLINK_MSG_ID_WIND_COV: "truth_hz",
}
# Sent in this order at each tick (one datagram per link): the attitude first.
STREAM_ORDER = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
                M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, M.MAVLINK_MSG_ID_WIND_COV,
                M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS,
                M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_SYSTEM_TIME,
                M.MAVLINK_MSG_ID_HOME_POSITION)
#: The simulation-truth streams (component TRUTH_COMPID) and the vehicle's own, as STREAM_ORDER orders them.
TRUTH_STREAMS = (M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, M.MAVLINK_MSG_ID_WIND_COV)
VEHICLE_STREAMS = tuple(m for m in STREAM_ORDER if m not in TRUTH_STREAMS)
WALL_KEEPALIVE_S = 1.0
MAX_DATAGRAM = 1400         # telemetry of one tick goes out in datagrams of at most this many bytes
MAX_DEFERRED = 1024         # messages held for a later release at most (then all are handled)
_SET_ATTITUDE_TARGET = M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
STATUSTEXT_REPEAT_S = 1.0   # an identical STATUSTEXT is not repeated within this much wall time

# MAVFTP opcodes / errors (mavlink-devguide en/services/ftp.md)
FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 9


# ------------------------------------------------------------------------------------------
# Values exchanged with the vehicle side


@dataclass(frozen=True)
class AttitudeSetpoint:
    """A validated SET_ATTITUDE_TARGET.

    stamp_ms : time_boot_ms of the message (the companion's frame stamp, sim ms).
    q : desired attitude NED->FRD (w, x, y, z), unit. thrust_norm : raw thrust field (0..1 PX4;
    ArduPilot: climb-rate command unless GUID_OPTIONS bit 3). yaw_rate_ff : body yaw rate feed
    forward [rad/s] or None. link : index of the link it came on. wall_time : reception [s].
    """

    stamp_ms: int
    q: tuple[float, float, float, float]
    thrust_norm: float
    yaw_rate_ff: float | None
    type_mask: int
    src_system: int
    src_component: int
    link: int
    wall_time: float


@dataclass(frozen=True)
class VehicleSnapshot:
    """What the telemetry streams report, at simulation time ``state.t``.

    base_mode/custom_mode/autopilot/system_status : HEARTBEAT fields.
    landed_state : MAV_LANDED_STATE. target_q / target_rates / target_thrust_norm : the
    attitude target the inner loop is following (ATTITUDE_TARGET). home : NED [m].
    """

    state: VehicleState
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    landed_state: int
    target_q: tuple[float, float, float, float]
    target_rates: tuple[float, float, float]
    target_thrust_norm: float
    home: tuple[float, float, float]


class VehicleHandler(Protocol):
    """The vehicle side of the endpoint (autopilot core). Results are MAV_RESULT values."""

    def snapshot(self) -> VehicleSnapshot: ...
    def command_arm(self, arm: bool, force: bool) -> tuple[int, str]: ...
    def command_mode(self, base_mode: int, custom_mode: int) -> tuple[int, str]: ...
    def command_land(self) -> tuple[int, str]: ...
    def setpoint(self, sp: AttitudeSetpoint) -> bool: ...
    def set_params(self, table: ParamTable) -> None: ...
    @property
    def params(self) -> ParamTable: ...


@dataclass
class Counters:
    """Receive-side counters (cumulative). Reported in SYS_STATUS, see docs/wire.md."""

    rx_messages: int = 0          # whole, valid messages handled
    rx_bad: int = 0               # bad prefix/CRC/length/truncated (pymavlink bad_data)
    rx_unknown: int = 0           # valid frame, unknown message id
    rx_nonfinite: int = 0         # NaN/inf in a field we use
    rx_signing: int = 0           # unsigned or wrongly signed while signing is on
    rx_handler_errors: int = 0    # a handler raised (logged; never propagated)
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0   # bad quaternion / thrust / unsupported type_mask
    setpoints_ignored: int = 0    # addressed to another system/component
    commands: int = 0

    @property
    def dropped(self) -> int:
        return self.rx_bad + self.rx_unknown + self.rx_nonfinite + self.rx_signing + self.rx_handler_errors


# ------------------------------------------------------------------------------------------
# Transport


class UdpLink:
    """A UDP MAVLink link from a URL ``udpout:HOST:PORT`` (send there, answer whoever replies)
    or ``udpin:HOST:PORT`` (listen there, answer the last sender)."""

    def __init__(self, url: str, name: str) -> None:
        self.url, self.name = url, name
        try:
            kind, host, port_s = url.split(":")
            port = int(port_s)
        except ValueError:
            raise ValueError(f"--{name} {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT") from None
        if kind not in ("udpout", "udpin", "udp"):
            raise ValueError(f"--{name} {url!r}: only udpout: and udpin: links are supported")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self._target = (host, port)
        self._resolved_at = -math.inf
        if kind == "udpout":
            local = "127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0"
            self.sock.bind((local, 0))
            self.dest: tuple[str, int] | None = None
            self._resolve()
        else:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((host, port))
            self.dest = None
            self._target = None
        self.send_errors = 0

    def _resolve(self) -> None:
        """Resolve the udpout host once (retried at most once a second while it fails, e.g. a
        docker-compose service name that is not up yet)."""
        now = time.monotonic()
        if self._target is None or now - self._resolved_at < 1.0:
            return
        self._resolved_at = now
        try:
            self.dest = (socket.gethostbyname(self._target[0]), self._target[1])
        except OSError as exc:
            log.warning("--%s %s: cannot resolve %s yet (%s)", self.name, self.url, self._target[0], exc)

    def send(self, buf: bytes) -> None:
        if self.dest is None:
            self._resolve()
            if self.dest is None:
                return
        try:
            self.sock.sendto(buf, self.dest)
        except OSError:  # peer not listening (ICMP refused) or buffer full: UDP semantics
            self.send_errors += 1

    def recv(self) -> list[bytes]:
        out = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from an earlier send
                continue
            self.dest = addr
            self._target = None   # answer whoever replies from now on
            out.append(data)
        return out

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()


class _Sink:
    """File-like object handed to pymavlink encoders: collects the last packed buffer."""

    def __init__(self) -> None:
        self.buf = b""

    def write(self, buf: bytes) -> None:
        self.buf = bytes(buf)


def _signing_timestamp(wall: float) -> int:
    """MAVLink signing timestamp: 10 µs units since 2015-01-01 00:00 UTC."""
    return int((wall - 1420070400.0) * 1e5)


class _LinkCodec:
    """Per-link MAVLink state: parser, vehicle encoder (1/1), truth encoder (1/TRUTH_COMPID)."""

    def __init__(self, link: UdpLink, index: int, key: bytes | None, clock: Callable[[], float]) -> None:
        self.link, self.index = link, index
        self.sink = _Sink()
        self.mav = M.MAVLink(self.sink, wire.VEHICLE_SYSID, wire.AUTOPILOT_COMPID)
        self.mav.robust_parsing = True
        self.truth = M.MAVLink(self.sink, wire.VEHICLE_SYSID, wire.TRUTH_COMPID)
        if key is not None:
            for m in (self.mav, self.truth):
                m.signing.secret_key = key
                m.signing.sign_outgoing = True
                m.signing.link_id = index
                m.signing.timestamp = _signing_timestamp(clock())
                m.signing.allow_unsigned_callback = lambda _mav, _msgid: False

    def pack(self, msg, truth: bool = False) -> bytes:
        (self.truth if truth else self.mav).send(msg)
        return self.sink.buf


def load_signing_key(path: str) -> bytes:
    """Read a signing key file: 32 raw bytes, or 64 hex characters (whitespace ignored).

    Raises ValueError naming the file when it is neither.
    """
    with open(path, "rb") as f:
        data = f.read()
    if len(data) == 32:
        return data
    text = data.decode("ascii", errors="replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    raise ValueError(f"signing key {path!r}: expected 32 raw bytes or 64 hex characters, got {len(data)} bytes")


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


# ------------------------------------------------------------------------------------------
# The endpoint


@dataclass
class _Streams:
    next_due: dict[int, float] = field(default_factory=dict)       # msg id -> sim time
    interval_override: dict[int, float] = field(default_factory=dict)  # msg id -> s (<0 off)


class MavlinkEndpoint:
    """All MAVLink I/O of the plant.

    links : transports (index 0 = companion link, 1 = GCS link by convention).
    handler : the vehicle side. rates : callable returning the current AutopilotParams (its
    *_hz fields set the stream rates, so a PARAM_SET takes effect at once). truth : callable
    returning (truth values by TRUTH field name, total wind NED) at the current tick.
    """

    def __init__(self, links: list[UdpLink], handler: VehicleHandler, tlog: TlogWriter | None,
                 rates: Callable[[], object], truth: Callable[[], tuple[dict, tuple]],
                 personality: str, signing_key: bytes | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.handler = handler
        self.tlog = tlog
        self._rates = rates
        self._truth = truth
        self.personality = personality
        self.clock = clock
        self.codecs = [_LinkCodec(link, i, signing_key, clock) for i, link in enumerate(links)]
        self.signing = signing_key is not None
        self.counters = Counters()
        self._streams = _Streams()
        self._last_keepalive_wall = -math.inf
        self._last_keepalive_sim = -math.inf
        self._said: set[str] = set()
        self._statustext_id = 0
        self._truth_cache: tuple[float, tuple[dict, tuple]] | None = None
        self._last_text: dict[str, float] = {}
        self.statustext_suppressed = 0
        self._t = 0.0
        self._deferred: deque = deque()   # (codec, message) parsed, not yet handled (see poll)
        self.rx_by_link = [0] * len(self.codecs)   # valid messages handled per link
        self._batch: list[list[bytes]] | None = None   # per link, while send_due collects a tick
        self._packers: dict[type, MessagePacker] = {}
        self._batch_log: list[bytes] = []   # tlog records of the tick being collected
        self._truth_name = wire.TRUTH.name.encode()
        self._handlers: dict[str, Callable] = {
            "HEARTBEAT": lambda m, c: None,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "REQUEST_DATA_STREAM": lambda m, c: None,
        }
        self._commands: dict[int, Callable] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_NAV_LAND: lambda p, c: self.handler.command_land(),
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                lambda p, c: self._cmd_request_message((M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0), c),
            M.MAV_CMD_GET_HOME_POSITION:
                lambda p, c: self._cmd_request_message((M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0), c),
            M.MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda p, c: (M.MAV_RESULT_UNSUPPORTED, ""),
        }

    # ---------------------------------------------------------------- sending

    def _emit(self, msg, codec: _LinkCodec | None = None, truth: bool = False) -> None:
        """Send a pymavlink message to one link (codec) or to all; the tlog gets it once."""
        self._emit_bufs(codec, lambda c: c.pack(msg, truth))

    def _emit_fields(self, msg_class: type, fields: tuple, codec: _LinkCodec | None = None,
                     truth: bool = False) -> None:
        """As :meth:`_emit` for a message given by class and fields: the payload is packed once
        for all links (flightcore.mavlink_pack); signed links take pymavlink's path."""
        if self.signing:
            self._emit(msg_class(*fields), codec, truth)
            return
        pk = self._packers.get(msg_class)
        if pk is None:
            pk = self._packers[msg_class] = MessagePacker(msg_class)
        payload = pk.payload(*fields)

        def frame(c: _LinkCodec) -> bytes:
            mav = c.truth if truth else c.mav
            buf = pk.frame(payload, mav.seq, mav.srcSystem, mav.srcComponent)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(buf)
            return buf

        self._emit_bufs(codec, frame)

    def _emit_bufs(self, codec: _LinkCodec | None, pack: Callable[[_LinkCodec], bytes]) -> None:
        targets = [codec] if codec is not None else self.codecs
        logged = False
        batch = self._batch
        for c in targets:
            buf = pack(c)
            if batch is None:
                c.link.send(buf)
            else:
                batch[c.index].append(buf)
            if not logged and self.tlog is not None:
                if batch is None:
                    self.tlog.write(buf, self.clock())
                else:
                    self._batch_log.append(buf)
                logged = True

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to all links; longer than 50 characters -> MAVLink 2 chunks (id, chunk_seq)."""
        now = self.clock()
        if self._last_text.get(text, -math.inf) > now - STATUSTEXT_REPEAT_S:
            self.statustext_suppressed += 1   # the same text within a second: flood guard
            return
        self._last_text[text] = now
        if len(self._last_text) > 256:
            self._last_text.clear()
        log.log(logging.WARNING if severity <= M.MAV_SEVERITY_WARNING else logging.INFO, "STATUSTEXT %s", text)
        data = text.encode("utf-8", errors="replace")
        if len(data) <= 50:
            self._emit(M.MAVLink_statustext_message(severity, data, 0, 0))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a full last chunk needs an empty terminator chunk
        for seq, chunk in enumerate(chunks[:256]):
            self._emit(M.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq))

    def statustext_once(self, key: str, severity: int, text: str) -> None:
        if key not in self._said:
            self._said.add(key)
            self.statustext(severity, text)

    def _msg_for(self, msg_id: int, snap: VehicleSnapshot) -> tuple[type, tuple] | None:
        """One vehicle message by id from the snapshot: (pymavlink class, constructor fields),
        or None if it is not streamable."""
        s = snap.state
        ms = int(round(s.t * 1000.0))
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            return M.MAVLink_attitude_message, (ms, *s.euler, *s.omega_B)
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return M.MAVLink_attitude_quaternion_message, (ms, *s.quat, *s.omega_B, (0.0, 0.0, 0.0, 0.0))
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return M.MAVLink_local_position_ned_message, (ms, *s.pos, *s.vel)
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return M.MAVLink_attitude_target_message, (ms, 0, tuple(snap.target_q), *snap.target_rates,
                                                       snap.target_thrust_norm)
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return M.MAVLink_heartbeat_message, (M.MAV_TYPE_QUADROTOR, snap.autopilot, snap.base_mode,
                                                 snap.custom_mode, snap.system_status, 3)
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            c = self.counters
            total = c.rx_messages + c.dropped
            drop_rate = int(round(10000 * c.dropped / total)) if total else 0
            u16 = lambda v: min(int(v), 65535)  # noqa: E731
            return M.MAVLink_sys_status_message, (SENSORS, SENSORS, HEALTH, 0, 16800, -1, 100,
                                                  drop_rate, u16(c.dropped), u16(c.rx_nonfinite),
                                                  u16(c.setpoints_rejected), u16(c.rx_signing),
                                                  u16(c.rx_unknown))
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message, (M.MAV_VTOL_STATE_UNDEFINED, snap.landed_state)
        if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return M.MAVLink_system_time_message, (int(self.clock() * 1e6), ms)
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            h = snap.home
            return M.MAVLink_home_position_message, (0, 0, 0, h[0], h[1], h[2], (1.0, 0.0, 0.0, 0.0),
                                                     0.0, 0.0, 0.0, int(s.t * 1e6))
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            ver = (1 << 24 | 15 << 16 | 0 << 8 | 255) if self.personality == "px4" else (4 << 24 | 5 << 16 | 0 << 8 | 255)
            return M.MAVLink_autopilot_version_message, (CAPABILITIES, ver, 0, 0, 0, (0,) * 8, (0,) * 8,
                                                         (0,) * 8, 0, 0, 1, (0,) * 18)
        return None

    def _send_by_id(self, msg_id: int, snap: VehicleSnapshot, codec: _LinkCodec | None = None) -> bool:
        if msg_id == M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY or msg_id == M.MAVLINK_MSG_ID_WIND_COV:
            if self._truth_cache is None or self._truth_cache[0] != snap.state.t:
                self._truth_cache = (snap.state.t, self._truth())
            values, wind_total = self._truth_cache[1]
            t_us = int(round(snap.state.t * 1e6))
            if msg_id == M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY:
                self._emit_fields(M.MAVLink_debug_float_array_message,
                                  (t_us, self._truth_name, wire.TRUTH.array_id, wire.TRUTH.pack(values)),
                                  codec, truth=True)
            else:
                self._emit_fields(M.MAVLink_wind_cov_message,
                                  (t_us, *wind_total, 0.0, 0.0, -snap.state.pos[2], 0.0, 0.0), codec, truth=True)
            return True
        built = self._msg_for(msg_id, snap)
        if built is None:
            return False
        self._emit_fields(*built, codec)
        return True

    def _interval(self, msg_id: int) -> float:
        """Current interval [s] of a stream (inf = off)."""
        if msg_id in self._streams.interval_override:
            v = self._streams.interval_override[msg_id]
            return math.inf if v < 0 else v
        key = STREAM_RATE_KEYS[msg_id]
        hz = key if isinstance(key, float) else float(getattr(self._rates(), key))
        return math.inf if hz <= 0 else 1.0 / hz

    def send_due(self, snap: VehicleSnapshot, streams: tuple[int, ...] = STREAM_ORDER) -> int:
        """Send every stream of ``streams`` (message ids, in that order) due at simulation time
        ``snap.state.t``, in one datagram per link; returns the number sent. The plant loop
        sends the vehicle streams and the truth streams in two calls around the camera frame."""
        self._batch = [[] for _ in self.codecs]
        self._batch_log = []
        try:
            return self._send_due(snap, streams)
        finally:
            batch, self._batch = self._batch, None
            self._flush(batch)   # the datagrams first: the companion waits for them, the log does not
            if self.tlog is not None:
                self.tlog.write_many(self._batch_log, self.clock())

    def _flush(self, batch: list[list[bytes]]) -> None:
        """Send each link's collected messages, several per datagram (as PX4 does), in order."""
        for c, bufs in zip(self.codecs, batch):
            out, size = [], 0
            for buf in bufs:
                if out and size + len(buf) > MAX_DATAGRAM:
                    c.link.send(b"".join(out))
                    out, size = [], 0
                out.append(buf)
                size += len(buf)
            if out:
                c.link.send(b"".join(out))

    def _send_due(self, snap: VehicleSnapshot, streams: tuple[int, ...]) -> int:
        t = snap.state.t
        self._t = t
        sent = 0
        eps = 1e-9
        for msg_id in streams:
            due = self._streams.next_due.get(msg_id, -math.inf)
            if t + eps < due:
                continue
            interval = self._interval(msg_id)
            if math.isinf(interval):
                self._streams.next_due[msg_id] = t + 1.0  # re-check once per second of sim time
                continue
            # keep a fixed grid (no drift): next = due + k*interval > t
            nxt = t + interval if math.isinf(due) or due < t - interval else due + interval
            self._streams.next_due[msg_id] = nxt
            if msg_id in (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS):
                self._last_keepalive_wall = self.clock()
            self._send_by_id(msg_id, snap)
            sent += 1
        return sent

    def keepalive(self, snap: VehicleSnapshot) -> bool:
        """HEARTBEAT + SYS_STATUS if a second of wall time passed without them (the sim waits)."""
        now = self.clock()
        if now - self._last_keepalive_wall < WALL_KEEPALIVE_S:
            return False
        self._last_keepalive_wall = now
        self._send_by_id(M.MAVLINK_MSG_ID_HEARTBEAT, snap)
        self._send_by_id(M.MAVLINK_MSG_ID_SYS_STATUS, snap)
        return True

    def send_truth_now(self, snap: VehicleSnapshot) -> None:
        """Truth DEBUG_FLOAT_ARRAY + HEARTBEAT at once (the last record before a crash exit)."""
        self._send_by_id(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, snap)
        self._send_by_id(M.MAVLINK_MSG_ID_HEARTBEAT, snap)

    def heartbeat_now(self) -> None:
        """An immediate HEARTBEAT (after an arm or mode change)."""
        self._send_by_id(M.MAVLINK_MSG_ID_HEARTBEAT, self.handler.snapshot())

    # ---------------------------------------------------------------- receiving

    def poll(self, timeout_s: float = 0.0, release_ms: int | None = None) -> int:
        """Read everything waiting on the links (wait up to ``timeout_s`` for the first
        datagram) and handle it. Returns the number of valid messages handled.

        release_ms None: handle every message now. An integer (lockstep): handle messages in
        arrival order up to and including the last SET_ATTITUDE_TARGET stamped <= release_ms
        (or more than 1 s ahead of it: not a frame stamp); hold the rest for a later poll. The
        plant thereby handles what the companion sent for frame k (mode requests, then the
        setpoint) at one fixed point of simulation time however the datagrams race the loop.
        """
        if timeout_s > 0:
            try:
                select.select([c.link for c in self.codecs], [], [], timeout_s)
            except (OSError, ValueError):
                pass
        pending = self._deferred
        for c in self.codecs:
            for data in c.link.recv():
                for m in self._parse(c, data):
                    pending.append((c, m))
        if not pending:
            return 0
        if release_ms is None or len(pending) > MAX_DEFERRED:
            count = len(pending)
        else:
            count = 0
            for i, (_, m) in enumerate(pending):
                if m.get_msgId() == _SET_ATTITUDE_TARGET:
                    stamp = getattr(m, "time_boot_ms", None)
                    if isinstance(stamp, int) and (stamp <= release_ms or stamp > release_ms + 1000):
                        count = i + 1
        n = 0
        for _ in range(count):
            c, m = pending.popleft()
            n += self._dispatch(c, m)
        return n

    @property
    def deferred(self) -> int:
        """Messages parsed and held for a later :meth:`poll` release."""
        return len(self._deferred)

    def _parse(self, codec: _LinkCodec, data: bytes) -> list:
        try:
            return codec.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink internal error on garbage: count, reset the parser
            self.counters.rx_bad += 1
            codec.mav.buf = bytearray()
            codec.mav.buf_index = 0
            log.debug("parser error %s", exc)
            return []

    def feed(self, codec: _LinkCodec, data: bytes) -> int:
        """Parse one datagram's bytes on a link and dispatch the messages; never raises."""
        n = 0
        for m in self._parse(codec, data):
            n += self._dispatch(codec, m)
        return n

    def _dispatch(self, codec: _LinkCodec, m) -> int:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            reason = getattr(m, "reason", "")
            if "signature" in reason:
                self.counters.rx_signing += 1
                self.statustext_once("signing", M.MAV_SEVERITY_WARNING,
                                     "signing: dropped unsigned/badly signed msgs")
            else:
                self.counters.rx_bad += 1
            return 0
        if mtype.startswith("UNKNOWN"):
            self.counters.rx_unknown += 1
            return 0
        if self.tlog is not None:
            self.tlog.write(m.get_msgbuf(), self.clock())
        handler = self._handlers.get(mtype)
        self.counters.rx_messages += 1
        self.rx_by_link[codec.index] += 1
        if handler is None:
            return 1
        try:
            handler(m, codec)
        except Exception as exc:  # a malformed field we did not foresee: count, never crash
            self.counters.rx_handler_errors += 1
            log.warning("error handling %s from %d/%d: %s", mtype, m.get_srcSystem(), m.get_srcComponent(), exc)
        return 1

    @staticmethod
    def _for_us(target_system: int, target_component: int) -> bool:
        return target_system in (0, wire.VEHICLE_SYSID) and target_component in (0, wire.AUTOPILOT_COMPID)

    # commands -----------------------------------------------------------------

    def _on_command_long(self, m, codec: _LinkCodec) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m.command, params, m, codec)

    def _on_command_int(self, m, codec: _LinkCodec) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(m.command, params, m, codec)

    def _command(self, command: int, params: tuple, m, codec: _LinkCodec) -> None:
        self.counters.commands += 1
        fn = self._commands.get(command)
        if fn is None:
            result, reason = M.MAV_RESULT_UNSUPPORTED, ""
        else:
            result, reason = fn(params, codec)
        ack = M.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self._emit(ack, codec)
        if reason:
            self.statustext(M.MAV_SEVERITY_WARNING if result else M.MAV_SEVERITY_INFO, reason)
        if result == M.MAV_RESULT_ACCEPTED and command in (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE,
                                                           M.MAV_CMD_NAV_LAND):
            self.heartbeat_now()

    def _bad_params(self, *vals: float) -> bool:
        if _finite(*vals):
            return False
        self.counters.rx_nonfinite += 1
        return True

    def _cmd_arm(self, p: tuple, codec) -> tuple[int, str]:
        if self._bad_params(p[0], p[1]) or p[0] not in (0.0, 1.0):
            return M.MAV_RESULT_DENIED, ""
        return self.handler.command_arm(p[0] == 1.0, int(p[1]) == FORCE_MAGIC)

    def mode_from_command(self, base_mode: float, main: float, sub: float) -> int:
        """DO_SET_MODE params -> custom_mode (PX4: main<<16 | sub<<24; ArduPilot: mode number)."""
        if self.personality == "px4":
            return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24
        return int(main)

    def _cmd_set_mode(self, p: tuple, codec) -> tuple[int, str]:
        if self._bad_params(p[0], p[1], p[2]) or not 0 <= p[1] < 2**31 or not 0 <= p[2] < 256:
            return M.MAV_RESULT_DENIED, ""
        if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED, "mode: only custom modes are supported"
        return self.handler.command_mode(int(p[0]), self.mode_from_command(p[0], p[1], p[2]))

    def _on_set_mode(self, m, codec) -> None:
        if m.target_system not in (0, wire.VEHICLE_SYSID):
            return
        result, reason = self.handler.command_mode(m.base_mode, m.custom_mode)
        if reason:
            self.statustext(M.MAV_SEVERITY_WARNING, reason)
        if result == M.MAV_RESULT_ACCEPTED:
            self.heartbeat_now()

    def _cmd_set_interval(self, p: tuple, codec) -> tuple[int, str]:
        if self._bad_params(p[0], p[1]):
            return M.MAV_RESULT_DENIED, ""
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in STREAM_RATE_KEYS:
            return M.MAV_RESULT_DENIED, ""
        if interval_us == 0:
            self._streams.interval_override.pop(msg_id, None)
        else:
            self._streams.interval_override[msg_id] = -1.0 if interval_us < 0 else interval_us * 1e-6
        self._streams.next_due.pop(msg_id, None)
        return M.MAV_RESULT_ACCEPTED, ""

    def _cmd_request_message(self, p: tuple, codec) -> tuple[int, str]:
        if self._bad_params(p[0]):
            return M.MAV_RESULT_DENIED, ""
        msg_id = int(p[0])
        snap = self.handler.snapshot()
        if msg_id == M.MAVLINK_MSG_ID_PARAM_VALUE:
            return M.MAV_RESULT_DENIED, ""
        if self._send_by_id(msg_id, snap, codec):
            return M.MAV_RESULT_ACCEPTED, ""
        return M.MAV_RESULT_DENIED, ""

    # setpoints ------------------------------------------------------------------

    def _on_set_attitude_target(self, m, codec: _LinkCodec) -> None:
        c = self.counters
        if not self._for_us(m.target_system, m.target_component):
            c.setpoints_ignored += 1
            return
        q = tuple(float(v) for v in m.q)
        mask = int(m.type_mask)
        if not _finite(*q, m.thrust):
            c.rx_nonfinite += 1
            c.setpoints_rejected += 1
            return
        if mask & (ATTITUDE_IGNORE | THROTTLE_IGNORE) or not (mask & IGNORE_ROLL_RATE and mask & IGNORE_PITCH_RATE):
            c.setpoints_rejected += 1
            self.statustext_once(f"mask{mask}", M.MAV_SEVERITY_WARNING,
                                 f"SET_ATTITUDE_TARGET type_mask {mask} unsupported")
            return
        norm = math.sqrt(sum(v * v for v in q))
        tol = float(getattr(self._rates(), "quaternion_tolerance", 1e-3))
        if abs(1.0 - norm) > tol:
            c.setpoints_rejected += 1
            self.statustext_once("qnorm", M.MAV_SEVERITY_WARNING, f"SET_ATTITUDE_TARGET |q|={norm:.4f} rejected")
            return
        yaw_ff = None
        if not mask & IGNORE_YAW_RATE:
            if not _finite(m.body_yaw_rate):
                c.rx_nonfinite += 1
                c.setpoints_rejected += 1
                return
            yaw_ff = float(m.body_yaw_rate)
        qn = tuple(v / norm for v in q)
        sp = AttitudeSetpoint(int(m.time_boot_ms), qn, float(m.thrust), yaw_ff, mask,
                              m.get_srcSystem(), m.get_srcComponent(), codec.index, self.clock())
        if self.handler.setpoint(sp):
            c.setpoints_accepted += 1
        else:
            c.setpoints_rejected += 1

    # parameters -----------------------------------------------------------------

    def _param_value(self, table: ParamTable, i: int):
        spec = table.specs[i]
        return M.MAVLink_param_value_message(spec.name.encode(), table.value(i), MAV_PARAM_TYPE_REAL32,
                                             table.count, i)

    def _on_param_request_list(self, m, codec) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        table = self.handler.params
        for i in range(table.count):
            self._emit(self._param_value(table, i), codec)

    def _on_param_request_read(self, m, codec) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        table = self.handler.params
        i = m.param_index if m.param_index >= 0 else table.index(_param_name(m.param_id))
        if 0 <= i < table.count:
            self._emit(self._param_value(table, i), codec)

    def _on_param_set(self, m, codec) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        table = self.handler.params
        name = _param_name(m.param_id)
        i = table.index(name)
        if i < 0:
            self.statustext(M.MAV_SEVERITY_WARNING, f"{name[:16]} refused: unknown parameter")
            return
        value = float(m.param_value)
        if not math.isfinite(value):
            self.counters.rx_nonfinite += 1
        new, reason = table.set(name, value)
        if reason is None:
            self.handler.set_params(new)
            table = new
            log.info("param %s set to %g", name, table.value(i))
        self._emit(self._param_value(table, i))  # broadcast: current (possibly unchanged) value
        if reason is not None:
            self.statustext(M.MAV_SEVERITY_WARNING, reason)

    # misc services ----------------------------------------------------------------

    def _on_timesync(self, m, codec) -> None:
        if m.tc1 != 0:
            return
        now_ns = max(1, int(round(self._t * 1e9)))  # tc1 = 0 would read as a request
        self._emit(M.MAVLink_timesync_message(now_ns, m.ts1), codec)

    def _on_ping(self, m, codec) -> None:
        if m.target_system == 0 and m.target_component == 0:
            self._emit(M.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()), codec)

    def _on_mission_request_list(self, m, codec) -> None:
        if not self._for_us(m.target_system, m.target_component):
            return
        self._emit(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                   getattr(m, "mission_type", 0)), codec)

    def _on_ftp(self, m, codec) -> None:
        """Answer every MAVFTP request with a NAK (no FTP server), so clients fall back at once."""
        if m.target_system not in (0, wire.VEHICLE_SYSID) or m.target_component not in (0, wire.AUTOPILOT_COMPID):
            return
        req = bytes(m.payload)
        seq = int.from_bytes(req[0:2], "little")
        session, opcode = req[2], req[3]
        payload = bytearray(251)
        payload[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        payload[2] = session
        payload[3] = FTP_NAK
        payload[4] = 1              # size of data
        payload[5] = opcode         # req_opcode
        payload[12] = FTP_ERR_UNKNOWN_COMMAND
        self._emit(M.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(),
                                                            list(payload)), codec)

    def close(self) -> None:
        for c in self.codecs:
            c.link.close()


def _param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", errors="replace")
    return str(pid).split("\x00", 1)[0]
