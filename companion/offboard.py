"""The companion's MAVLink client: the only MAVLink I/O of the companion (one adapter).

What it does on the wire (DESIGN §4, reference/mavlink-and-peers.md §2.4, §2.6, §2.7, §4):

* sends HEARTBEAT at 1 Hz of wall time (type ONBOARD_CONTROLLER 18, autopilot INVALID 8) from
  sysid 1 / compid 191, and TIMESYNC requests at 1 Hz (the offset maps autopilot time onto the
  companion clock on a drone); answers TIMESYNC requests;
* waits for the autopilot heartbeat (sysid 1, compid 1) and learns the personality from it
  (autopilot 12 -> px4, 3 -> ardupilot) unless one is forced;
* SET_ATTITUDE_TARGET (type_mask 7: body rates ignored, thrust always sent; q NED -> FRD),
  DEBUG_FLOAT_ARRAY with a documented layout, STATUSTEXT;
* DO_SET_MODE (176) for offboard / hold and COMPONENT_ARM_DISARM (400); a COMMAND_ACK counts
  only if both its command and its target ids (ours, or 0/0 from an autopilot without the
  MAVLink 2 extension fields) match — routers forward ACKs meant for others;
* PARAM_REQUEST_READ by name (GUID_OPTIONS on ArduPilot);
* records every message it sends and receives in a tlog (8-byte big-endian microseconds of
  wall time, then the raw packet: the format of pymavlink/MAVProxy tlogs);
* MAVLink 2 signing of outgoing messages with a 32-byte key (file: 32 raw bytes or 64 hex
  characters, as the plant reads it); unsigned incoming messages are dropped;
* link loss: no autopilot heartbeat for ``heartbeat_timeout_s`` marks the link lost; a
  connection that raises (unplugged serial port) is reopened every ``reopen_after_s``.

Messages this client does not consume itself (ATTITUDE, LOCAL_POSITION_NED, ...) are returned
by :meth:`OffboardClient.poll` for the app. On an unsigned UDP link, messages
whose id is in ``LinkConfig.skip_msg_ids`` or that come from the simulation-truth component
are written to the tlog as received but not decoded (nobody here reads them; decoding a
58-float DEBUG_FLOAT_ARRAY costs more than the rest of a frame's telemetry). pymavlink must have been imported after
``flightcore.mavlink_env.configure()`` (the entry points do that).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from flightcore import wire
from flightcore.errors import ConfigError, LinkTimeout

from companion.attitude_buffer import TimesyncEstimate, timesync_update
from companion.engage import MavResult, Request, VehicleMode, VehicleView

log = logging.getLogger(__name__)

MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
TYPE_MASK_ATTITUDE_THRUST = 7  # ignore body roll, pitch, yaw rates

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
            8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
PX4_OFFBOARD = (6, 0)
PX4_HOLD = (4, 3)          # AUTO.LOITER ("Hold")
AP_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
            7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS", 21: "SMART_RTL"}
AP_OFFBOARD = 20           # GUIDED_NOGPS: attitude + thrust only
AP_HOLD = 5                # LOITER
AP_HOLD_MODES = frozenset({2, 4, 5, 16, 17})  # modes in which the vehicle holds by itself
GUID_OPTIONS_THRUST_BIT = 8  # bit 3: SET_ATTITUDE_TARGET thrust is thrust, not climb rate

#: Telemetry the companion never reads (logged raw, not decoded): SYS_STATUS 1, SYSTEM_TIME 2,
#: ATTITUDE_QUATERNION 31, ATTITUDE_TARGET 83, WIND_COV 231, HOME_POSITION 242,
#: EXTENDED_SYS_STATE 245, DEBUG_FLOAT_ARRAY 350.
SKIP_MSG_IDS = frozenset({1, 2, 31, 83, 231, 242, 245, 350})
_MAVLINK2_STX = 0xFD
_MAVLINK2_OVERHEAD = 12  # header 10 + CRC 2 (unsigned)
_TLOG_STAMP = struct.Struct(">Q")
#: Telemetry stamped with its tick: time_boot_ms (uint32) first in the payload (ATTITUDE,
#: ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ATTITUDE_TARGET) or, from the truth component,
#: time_usec (uint64) first (DEBUG_FLOAT_ARRAY, WIND_COV).
_STAMPED_MS = frozenset({30, 31, 32, 83})
_STAMPED_US = frozenset({350, 231})


#: Telemetry stamped this far beyond the frame is not a lockstep peer's next tick: read it anyway.
NOT_LOCKSTEP_MS = 1000


def _same_tick(data: bytes, until_ms: int) -> bool:
    """True when every message of the datagram is tick-stamped telemetry stamped <= until_ms, or
    more than NOT_LOCKSTEP_MS after it (whole unsigned MAVLink 2 frames only): it may be read
    for the frame being processed."""
    i, n = 0, len(data)
    if not n:
        return False
    while i < n:
        if n - i < _MAVLINK2_OVERHEAD or data[i] != _MAVLINK2_STX or data[i + 2] != 0:
            return False
        size = _MAVLINK2_OVERHEAD + data[i + 1]
        if size > n - i:
            return False
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        payload = data[i + 10:i + size - 2].ljust(8, b"\0")
        if msgid in _STAMPED_MS:
            stamp_ms = int.from_bytes(payload[:4], "little")
        elif msgid in _STAMPED_US and data[i + 6] == wire.TRUTH_COMPID:
            stamp_ms = int.from_bytes(payload[:8], "little") // 1000
        else:
            return False
        if until_ms < stamp_ms <= until_ms + NOT_LOCKSTEP_MS:
            return False
        i += size
    return True


# ------------------------------------------------------------------------------------------
# Pure helpers


def personality_of(autopilot: int) -> str | None:
    """HEARTBEAT.autopilot -> "px4" / "ardupilot" / None (anything else)."""
    return {MAV_AUTOPILOT_PX4: "px4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}.get(int(autopilot))


def classify_mode(personality: str, custom_mode: int) -> tuple[VehicleMode, str]:
    """HEARTBEAT.custom_mode -> (kind, name); kind is OFFBOARD, HOLD or OTHER.

    PX4: custom_mode = main << 16 | sub << 24; OFFBOARD is main 6, Hold is AUTO(4).LOITER(3).
    ArduPilot: custom_mode = mode number; GUIDED_NOGPS (20) is our offboard; ALT_HOLD, GUIDED,
    LOITER, POSHOLD and BRAKE hold by themselves.
    """
    cm = int(custom_mode)
    if personality == "px4":
        main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"MODE{main}")
        if main == 4:
            name += "." + PX4_AUTO_SUB.get(sub, str(sub))
        if main == PX4_OFFBOARD[0]:
            return VehicleMode.OFFBOARD, name
        if (main, sub) == PX4_HOLD:
            return VehicleMode.HOLD, name
        return VehicleMode.OTHER, name
    name = AP_MODES.get(cm, f"MODE{cm}")
    if cm == AP_OFFBOARD:
        return VehicleMode.OFFBOARD, name
    if cm in AP_HOLD_MODES:
        return VehicleMode.HOLD, name
    return VehicleMode.OTHER, name


def mode_command(personality: str, which: Request, armed: bool) -> tuple[float, float, float]:
    """DO_SET_MODE (param1, param2, param3) for Request.OFFBOARD or Request.HOLD."""
    base = float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0))
    if which not in (Request.OFFBOARD, Request.HOLD):
        raise ValueError(f"not a mode request: {which!r}")
    if personality == "px4":
        main, sub = PX4_OFFBOARD if which is Request.OFFBOARD else PX4_HOLD
        return base, float(main), float(sub)
    return base, float(AP_OFFBOARD if which is Request.OFFBOARD else AP_HOLD), 0.0


_NET_SCHEMES = frozenset({"udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin"})


def parse_mavlink_url(url: str) -> tuple[str, dict[str, Any]]:
    """A --mavlink URL -> (pymavlink device, extra kwargs). ``serial:DEVICE:BAUD`` -> (DEVICE, baud)."""
    if url.startswith("serial:"):
        rest = url[len("serial:"):]
        dev, sep, baud = rest.rpartition(":")
        if not sep or not dev or not baud.isdigit() or int(baud) <= 0:
            raise ConfigError(f"--mavlink {url!r}: expected serial:DEVICE:BAUD, e.g. serial:/dev/ttyACM0:921600")
        return dev, {"baud": int(baud)}
    if not url or ":" not in url:
        raise ConfigError(f"--mavlink {url!r}: expected a pymavlink connection string such as "
                          "udpin:0.0.0.0:14540, tcp:HOST:PORT or serial:DEVICE:BAUD")
    scheme, _, rest = url.partition(":")
    if scheme in _NET_SCHEMES:
        host, sep, port = rest.rpartition(":")
        if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ConfigError(f"--mavlink {url!r}: expected {scheme}:HOST:PORT with a port in 1..65535")
    return url, {}


def load_signing_key(path: str | Path) -> bytes:
    """A signing key file as the plant reads it: 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"--signing-key {str(p)!r}: cannot read it: {exc}") from None
    if len(data) == 32:
        return data
    text = "".join(data.decode("ascii", errors="replace").split())
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError(f"--signing-key {str(p)!r}: expected 32 raw bytes or 64 hex characters, "
                          f"got {len(data)} bytes")
    return key


# ------------------------------------------------------------------------------------------
# The client


@dataclass(frozen=True)
class LinkConfig:
    """How to reach the autopilot.

    url : pymavlink connection string (or serial:DEVICE:BAUD).
    autopilot : "auto" (learn from the heartbeat), "px4" or "ardupilot".
    signing_key : 32-byte MAVLink 2 signing secret, or None.
    tlog_path : file for the companion's tlog, or None.
    heartbeat_timeout_s : autopilot heartbeat silence after which the link counts as lost [s].
    reopen_after_s : wait before reopening a connection that raised [s].
    """

    url: str = f"udpin:0.0.0.0:{wire.COMPANION_PORT}"
    autopilot: str = "auto"
    signing_key: bytes | None = None
    tlog_path: Path | None = None
    heartbeat_timeout_s: float = 3.0
    reopen_after_s: float = 1.0
    target_system: int = wire.VEHICLE_SYSID
    target_component: int = wire.AUTOPILOT_COMPID
    source_system: int = wire.VEHICLE_SYSID
    source_component: int = wire.COMPANION_COMPID
    skip_msg_ids: frozenset[int] = SKIP_MSG_IDS


#: The mode an accepted DO_SET_MODE puts the vehicle in, by request and personality.
_ASSUMED = {Request.OFFBOARD: {"px4": (VehicleMode.OFFBOARD, "OFFBOARD"), "ardupilot": (VehicleMode.OFFBOARD, "GUIDED_NOGPS")},
            Request.HOLD: {"px4": (VehicleMode.HOLD, "AUTO.LOITER"), "ardupilot": (VehicleMode.HOLD, "LOITER")}}


@dataclass
class _Pending:
    which: Request
    sent_s: float


class OffboardClient:
    """MAVLink client of one autopilot. Use as a context manager or call open()/close().

    ``clock`` returns wall (monotonic) seconds and is only used for the 1 Hz heartbeat, link
    monitoring and blocking waits; the engage logic runs on frame time elsewhere.
    """

    def __init__(self, cfg: LinkConfig, clock: Callable[[], float] = time.monotonic) -> None:
        if cfg.autopilot not in ("auto", "px4", "ardupilot"):
            raise ConfigError(f"--autopilot {cfg.autopilot!r} is not one of auto, px4, ardupilot")
        self.cfg = cfg
        self._clock = clock
        self._conn: Any = None
        self._tlog: Any = None
        self._reopen_at = math.inf
        self._last_hb_sent = -math.inf
        self._last_ts_sent = -math.inf
        self._ts_outstanding: dict[int, float] = {}
        self.timesync = TimesyncEstimate()
        self.personality: str | None = None if cfg.autopilot == "auto" else cfg.autopilot
        self.last_heartbeat_s = -math.inf
        self.heartbeat: Any = None
        self._link_lost_logged = False
        self._mode: tuple[VehicleMode, str] = (VehicleMode.UNKNOWN, "")
        self._assumed_mode: tuple[VehicleMode, str] | None = None
        self._pending: dict[int, _Pending] = {}
        self._offboard_ack: int | None = None
        self.acks: list[tuple[int, int]] = []  # (command, result) of matched ACKs, in order
        self.foreign_acks = 0
        self.params: dict[str, float] = {}
        self.sent = 0
        self.received = 0
        self._backlog: list[Any] = []  # vehicle messages drained by the blocking helpers
        self._statustext_id = 0
        self.skipped = 0   # datagrams logged without decoding (skip_msg_ids, truth component)
        self.through_ms: int | None = None   # newest autopilot ATTITUDE stamp read under poll(until_ms)
        self._packers: dict[type, Any] = {}  # flightcore.mavlink_pack.MessagePacker by message class
        self._decoders: dict[int, Any] = {}  # flightcore.mavlink_pack.MessageDecoder by message id
        self._dialect: Any = None             # pymavlink's ardupilotmega module, set on connect

    # -- lifecycle --------------------------------------------------------------------------

    def open(self) -> "OffboardClient":
        if self.cfg.tlog_path is not None and self._tlog is None:
            Path(self.cfg.tlog_path).parent.mkdir(parents=True, exist_ok=True)
            self._tlog = open(self.cfg.tlog_path, "ab")
        self._connect()
        return self

    def _connect(self) -> None:
        from pymavlink import mavutil

        device, kwargs = parse_mavlink_url(self.cfg.url)
        try:
            self._conn = mavutil.mavlink_connection(
                device, source_system=self.cfg.source_system, source_component=self.cfg.source_component,
                autoreconnect=True, **kwargs)
        except (OSError, ValueError) as exc:
            raise LinkTimeout(f"cannot open MAVLink connection {self.cfg.url!r}: {exc}") from None
        if self._conn.WIRE_PROTOCOL_VERSION != "2.0":
            raise RuntimeError("pymavlink is not in MAVLink 2 mode: call flightcore.mavlink_env.configure() "
                               "before importing pymavlink")
        from pymavlink.dialects.v20 import ardupilotmega

        self._dialect = ardupilotmega   # message classes for the per-frame sends
        if self.cfg.signing_key is not None:
            self._conn.setup_signing(self.cfg.signing_key, sign_outgoing=True, allow_unsigned_callback=None)
        else:
            from flightcore.mavlink_pack import MessageDecoder

            self._decoders = {int(c.id): MessageDecoder(c) for c in (ardupilotmega.MAVLink_attitude_message,
                                                                       ardupilotmega.MAVLink_local_position_ned_message)}
        self._reopen_at = math.inf
        log.info("MAVLink connection %s open (sysid %d compid %d%s)", self.cfg.url, self.cfg.source_system,
                 self.cfg.source_component, ", signing" if self.cfg.signing_key else "")

    def close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def __enter__(self) -> "OffboardClient":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _link_failed(self, exc: BaseException) -> None:
        log.warning("MAVLink connection %s failed (%s); reopening in %.1f s", self.cfg.url, exc,
                    self.cfg.reopen_after_s)
        try:
            if self._conn is not None:
                self._conn.close()
        except OSError:
            pass
        self._conn = None
        self._reopen_at = self._clock() + self.cfg.reopen_after_s

    # -- sending ----------------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        if self._conn is None:
            return
        try:
            self._conn.mav.send(msg)
        except OSError as exc:
            self._link_failed(exc)
            return
        self.sent += 1
        self._log_tlog(msg)

    def _log_tlog(self, msg: Any) -> None:
        if self._tlog is not None:
            self._log_raw(msg.get_msgbuf())

    def _log_raw(self, buf: bytes) -> None:
        if self._tlog is not None:
            usec = int(time.time() * 1e6) & ~3
            self._tlog.write(_TLOG_STAMP.pack(usec) + bytes(buf))

    def send_heartbeat(self) -> None:
        mav = self._mav
        if mav is not None:
            self._send(mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                            MAV_STATE_ACTIVE))
            self._last_hb_sent = self._clock()

    def _send_fields(self, msg_class: type, fields: tuple) -> None:
        """Send a message given by class and constructor fields: packed by
        flightcore.mavlink_pack (same bytes as pymavlink, a third of the cost) on an unsigned
        link, by pymavlink when signing."""
        conn = self._conn
        if conn is None:
            return
        if self.cfg.signing_key is not None:
            self._send(msg_class(*fields))
            return
        pk = self._packers.get(msg_class)
        if pk is None:
            from flightcore.mavlink_pack import MessagePacker   # imports pymavlink: after configure()

            pk = self._packers[msg_class] = MessagePacker(msg_class)
        mav = conn.mav
        buf = pk.frame(pk.payload(*fields), mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        try:
            conn.write(buf)
        except OSError as exc:
            self._link_failed(exc)
            return
        self.sent += 1
        self._log_raw(buf)

    def send_attitude_target(self, time_boot_ms: int, q: tuple[float, float, float, float], thrust_norm: float) -> None:
        """SET_ATTITUDE_TARGET: q NED -> FRD (w, x, y, z), thrust 0..1, type_mask 7."""
        if self._conn is None:
            return
        self._send_fields(self._dialect.MAVLink_set_attitude_target_message, (
            int(time_boot_ms) & 0xFFFFFFFF, self.cfg.target_system, self.cfg.target_component,
            TYPE_MASK_ATTITUDE_THRUST, tuple(float(c) for c in q), 0.0, 0.0, 0.0, float(thrust_norm)))

    def send_debug_array(self, layout: wire.ArrayLayout, time_usec: int, values: dict[str, float]) -> None:
        """DEBUG_FLOAT_ARRAY packed by field name (``layout.pack``)."""
        if self._conn is None:
            return
        self._send_fields(self._dialect.MAVLink_debug_float_array_message,
                          (int(time_usec), layout.name.encode(), layout.array_id, layout.pack(values)))

    def send_statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT; texts over 50 characters go out as MAVLink 2 chunks (shared id, chunk_seq 0, 1, ...)."""
        mav = self._mav
        if mav is None:
            return
        raw = text.encode("ascii", "replace")
        if len(raw) <= 50:
            self._send(mav.statustext_encode(int(severity), raw))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a chunk shorter than 50 characters ends the text
        for seq, chunk in enumerate(chunks):
            self._send(mav.statustext_encode(int(severity), chunk, self._statustext_id, seq))

    def request_mode(self, which: Request) -> None:
        """DO_SET_MODE to Request.OFFBOARD (OFFBOARD / GUIDED_NOGPS) or Request.HOLD (AUTO.LOITER / LOITER)."""
        if self.personality is None:
            raise RuntimeError("request_mode before the autopilot personality is known")
        armed = bool(self.heartbeat is not None and self.heartbeat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        p1, p2, p3 = mode_command(self.personality, which, armed)
        self._command(MAV_CMD_DO_SET_MODE, (p1, p2, p3), which)
        log.info("DO_SET_MODE %s (p1=%g p2=%g p3=%g)", which.value, p1, p2, p3)

    def arm(self) -> None:
        self._command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0, 0.0), Request.ARM)
        log.info("COMPONENT_ARM_DISARM arm")

    def _command(self, command: int, params: tuple[float, float, float], which: Request) -> None:
        mav = self._mav
        if mav is None:
            return
        self._pending[command] = _Pending(which, self._clock())
        self._send(mav.command_long_encode(self.cfg.target_system, self.cfg.target_component, command, 0,
                                           params[0], params[1], params[2], 0.0, 0.0, 0.0, 0.0))

    def request_param(self, name: str) -> None:
        mav = self._mav
        if mav is not None:
            self._send(mav.param_request_read_encode(self.cfg.target_system, self.cfg.target_component,
                                                     name.encode(), -1))

    @property
    def _mav(self) -> Any:
        return None if self._conn is None else self._conn.mav

    # -- receiving --------------------------------------------------------------------------

    def poll(self, max_messages: int = 1000, until_ms: int | None = None) -> list[Any]:
        """Drain what has arrived (non-blocking); returns the vehicle messages not consumed here.

        until_ms (lockstep, UDP): once the autopilot's ATTITUDE stamped >= until_ms has been read,
        read further datagrams only while they hold nothing but telemetry stamped <= until_ms
        (LOCAL_POSITION_NED of the same tick, ...); the rest stays in the socket for a later
        poll. The plant sends a tick's telemetry before its answers to the companion (COMMAND_ACK,
        HEARTBEAT of a new mode), so what frame k sees of the vehicle is the same in every run.
        """
        self._maintain()
        out, self._backlog = self._backlog, []
        if self._udp_fast_path():
            self._poll_datagrams(max_messages, out, until_ms)
            return out
        for _ in range(max_messages):
            if self._conn is None:
                break
            try:
                msg = self._conn.recv_msg()
            except OSError as exc:
                self._link_failed(exc)
                break
            if msg is None:
                break
            self._accept(msg, out)
        return out

    def _accept(self, msg: Any, out: list[Any]) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        self.received += 1
        self._log_tlog(msg)
        if self._handle(msg, mtype):
            out.append(msg)

    def _udp_fast_path(self) -> bool:
        """True for an unsigned pymavlink UDP connection (one datagram per read)."""
        c = self._conn
        return c is not None and self.cfg.signing_key is None and hasattr(c, "udp_server")

    def reset_bound(self) -> None:
        """Forget the until_ms progress (the frame stamps started over)."""
        self.through_ms = None

    def _poll_datagrams(self, max_messages: int, out: list[Any], until_ms: int | None = None) -> None:
        """Read datagrams (``mavudp.recv``: one per call, "" when none): skip-listed messages
        (whole unsigned MAVLink 2 frames, one or several per datagram) go to the tlog raw, the rest through the pymavlink parser, as ``recv_msg``
        would, without its per-message bookkeeping (nothing here reads it)."""
        conn = self._conn
        skip = self.cfg.skip_msg_ids
        for _ in range(max_messages):
            if until_ms is not None and self.through_ms is not None and self.through_ms >= until_ms:
                try:
                    peek = conn.port.recv(65535, socket.MSG_PEEK)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    peek = b""   # let recv() below report a real error
                if peek and not _same_tick(peek, until_ms):
                    return
            try:
                data = conn.recv()
            except OSError as exc:
                self._link_failed(exc)
                return
            if not data:
                return
            n = len(data)
            i = 0
            first = len(out)
            while i < n:  # a datagram may carry several messages (the plant batches a tick's telemetry)
                size = _MAVLINK2_OVERHEAD + data[i + 1] if n - i >= _MAVLINK2_OVERHEAD else 0
                whole = 0 < size <= n - i and data[i] == _MAVLINK2_STX and data[i + 2] == 0
                if whole:
                    msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                    if data[i + 6] == wire.TRUTH_COMPID or msgid in skip:
                        self.received += 1
                        self.skipped += 1
                        self._log_raw(data[i:i + size])
                        i += size
                        continue
                    dec = self._decoders.get(msgid)
                    m = dec.decode(data[i:i + size]) if dec is not None else None
                    if m is not None:   # the per-frame telemetry: decoded without the parser
                        self._accept(m, out)
                        i += size
                        continue
                # anything else (needed, signed, MAVLink 1, garbage): the pymavlink parser, up to
                # the next whole unsigned MAVLink 2 frame boundary when there is one
                end = i + size if whole else n
                self._parse_into(conn, data[i:end], out)
                i = end
            if until_ms is not None:
                stamps = [m.time_boot_ms for m in out[first:] if m.get_type() == "ATTITUDE"]
                if stamps and max(stamps) >= until_ms:
                    self.through_ms = max(stamps)
                    continue   # more of the same tick may follow (peeked first)

    def _parse_into(self, conn: Any, chunk: bytes, out: list[Any]) -> None:
        try:
            msgs = conn.mav.parse_buffer(chunk) or []
        except Exception as exc:  # pymavlink on garbage: drop the bytes, reset the parser
            log.debug("MAVLink parse error: %s", exc)
            conn.mav.buf = bytearray()
            conn.mav.buf_index = 0
            return
        for msg in msgs:
            self._accept(msg, out)

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until MAVLink data is waiting (or timeout_s passes); True if readable."""
        fd = getattr(self._conn, "fd", None) if self._conn is not None else None
        if fd is None:
            time.sleep(max(0.0, min(timeout_s, 0.001)))
            return False
        try:
            return bool(select.select([fd], [], [], max(0.0, timeout_s))[0])
        except (OSError, ValueError):
            return False

    def _maintain(self) -> None:
        now = self._clock()
        if self._conn is None:
            if now >= self._reopen_at:
                try:
                    self._connect()
                except LinkTimeout as exc:
                    log.warning("%s", exc)
                    self._reopen_at = now + self.cfg.reopen_after_s
            return
        if now - self._last_hb_sent >= 1.0:
            self.send_heartbeat()
        if now - self._last_ts_sent >= 1.0:
            ts1 = time.monotonic_ns()
            self._ts_outstanding = {k: v for k, v in self._ts_outstanding.items() if now - v < 5.0}
            self._ts_outstanding[ts1] = now
            self._send(self._conn.mav.timesync_encode(0, ts1))
            self._last_ts_sent = now
        if self.connected is False and self.heartbeat is not None and not self._link_lost_logged:
            log.warning("autopilot link lost: no heartbeat for %.1f s", now - self.last_heartbeat_s)
            self._link_lost_logged = True

    def _from_autopilot(self, msg: Any) -> bool:
        return (msg.get_srcSystem() == self.cfg.target_system
                and msg.get_srcComponent() == self.cfg.target_component)

    def _handle(self, msg: Any, mtype: str) -> bool:
        if mtype == "TIMESYNC":
            self._on_timesync(msg)
            return False
        if not self._from_autopilot(msg):
            return False  # truth (compid 25), GCS, other companions: not vehicle data
        if mtype == "HEARTBEAT":
            self._on_heartbeat(msg)
            return False
        if mtype == "COMMAND_ACK":
            self._on_ack(msg)
            return False
        if mtype == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            self.params[name.rstrip("\x00")] = float(msg.param_value)
            return False
        if mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            log.info("autopilot: %s", text.rstrip("\x00"))
            return False
        return True

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.type in (MAV_TYPE_ONBOARD_CONTROLLER, MAV_TYPE_GCS) or msg.autopilot == MAV_AUTOPILOT_INVALID:
            return  # a GCS or a companion using the autopilot's ids: not the vehicle
        learned = personality_of(msg.autopilot)
        if self.cfg.autopilot == "auto":
            if learned is None:
                if self.personality is None:
                    log.warning("heartbeat from autopilot type %d: neither PX4 (12) nor ArduPilot (3); "
                                "pass --autopilot px4|ardupilot", msg.autopilot)
                return
            if learned != self.personality:
                log.info("autopilot personality: %s (HEARTBEAT.autopilot = %d)", learned, msg.autopilot)
            self.personality = learned
        elif learned is not None and learned != self.cfg.autopilot and self.heartbeat is None:
            log.warning("--autopilot %s forced, but the heartbeat says %s", self.cfg.autopilot, learned)
        first = self.heartbeat is None or self._link_lost_logged
        if first:
            log.info("autopilot heartbeat from %d/%d", msg.get_srcSystem(), msg.get_srcComponent())
        self._link_lost_logged = False
        self.heartbeat = msg
        if first:
            self.send_heartbeat()  # udpin now knows where the autopilot is: introduce ourselves at once
        self.last_heartbeat_s = self._clock()
        self._mode = classify_mode(self.personality or "px4", msg.custom_mode)
        self._assumed_mode = None

    def _on_ack(self, msg: Any) -> None:
        tgt = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        ours = tgt == (self.cfg.source_system, self.cfg.source_component) or tgt == (0, 0)
        pending = self._pending.get(msg.command)
        if not ours or pending is None:
            self.foreign_acks += 1
            log.debug("ignoring COMMAND_ACK %d result %d for %s", msg.command, msg.result, tgt)
            return
        if msg.result != MavResult.IN_PROGRESS:  # a final ACK follows
            del self._pending[msg.command]
        self.acks.append((int(msg.command), int(msg.result)))
        log.info("COMMAND_ACK %d (%s): result %d", msg.command, pending.which.value, msg.result)
        if msg.command == MAV_CMD_DO_SET_MODE:
            if pending.which is Request.OFFBOARD:
                self._offboard_ack = int(msg.result)
            if msg.result == MavResult.ACCEPTED and pending.which in _ASSUMED:
                # The heartbeat may lag the ACK: believe the new mode until the next heartbeat.
                self._assumed_mode = _ASSUMED[pending.which][self.personality or "px4"]

    def _on_timesync(self, msg: Any) -> None:
        now_ns = time.monotonic_ns()
        if msg.tc1 == 0:
            if self._from_autopilot(msg) and self._mav is not None:
                self._send(self._mav.timesync_encode(now_ns, msg.ts1))
            return
        if msg.ts1 in self._ts_outstanding:
            del self._ts_outstanding[msg.ts1]
            self.timesync = timesync_update(self.timesync, int(msg.tc1), int(msg.ts1), now_ns)

    # -- state ------------------------------------------------------------------------------

    @property
    def pending_commands(self) -> int:
        """Commands sent and not yet acknowledged."""
        return len(self._pending)

    @property
    def connected(self) -> bool:
        return self.heartbeat is not None and self._clock() - self.last_heartbeat_s < self.cfg.heartbeat_timeout_s

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat is not None and self.heartbeat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    def mode(self) -> tuple[str, str]:
        """(kind, name) of the vehicle mode as last known; ("unknown", "") while not connected."""
        if not self.connected:
            return VehicleMode.UNKNOWN, ""
        return self._assumed_mode or self._mode

    def view(self) -> VehicleView:
        """The vehicle as the engage machine sees it; consumes the pending offboard ACK result."""
        kind, name = self.mode()
        ack, self._offboard_ack = self._offboard_ack, None
        return VehicleView(connected=self.connected, mode=kind, mode_name=name, armed=self.armed, offboard_ack=ack)

    # -- blocking helpers (start-up only) ---------------------------------------------------

    def wait_heartbeat(self, timeout_s: float, sleep: Callable[[float], None] = time.sleep,
                       report_every_s: float = 5.0) -> None:
        """Block until an autopilot heartbeat with a known personality arrives; LinkTimeout after timeout_s."""
        start = self._clock()
        next_report = start
        while True:
            self._keep(self.poll())
            if self.heartbeat is not None and self.personality is not None:
                return
            now = self._clock()
            if now >= next_report:
                log.info("waiting for the autopilot heartbeat (sysid %d compid %d) on %s%s",
                         self.cfg.target_system, self.cfg.target_component, self.cfg.url,
                         " (signed messages only)" if self.cfg.signing_key else "")
                next_report = now + report_every_s
            if now - start >= timeout_s:
                raise LinkTimeout(f"no autopilot heartbeat (sysid {self.cfg.target_system} compid "
                                  f"{self.cfg.target_component}) on {self.cfg.url} within {timeout_s:g} s")
            sleep(0.01)

    def _keep(self, msgs: list[Any], limit: int = 2000) -> None:
        """Hold vehicle messages drained while blocking, for the next :meth:`poll` (newest kept)."""
        self._backlog = (self._backlog + msgs)[-limit:]

    def read_param(self, name: str, timeout_s: float = 3.0, tries: int = 3,
                   sleep: Callable[[float], None] = time.sleep) -> float | None:
        """PARAM_REQUEST_READ by name; the value, or None if the autopilot never answered."""
        self.params.pop(name, None)
        for _ in range(tries):
            self.request_param(name)
            deadline = self._clock() + timeout_s / tries
            while self._clock() < deadline:
                self._keep(self.poll())
                if name in self.params:
                    return self.params[name]
                sleep(0.005)
        return None


def check_guided_options(value: float | None) -> str | None:
    """ArduPilot: why GUIDED_NOGPS must not be used with this GUID_OPTIONS, or None if it is fine."""
    if value is None:
        return "could not read GUID_OPTIONS from the autopilot; not engaging GUIDED_NOGPS"
    if not math.isfinite(value) or int(value) != value:
        return f"GUID_OPTIONS = {value!r} is not an integer bit mask; not engaging GUIDED_NOGPS"
    if not int(value) & GUID_OPTIONS_THRUST_BIT:
        return (f"GUID_OPTIONS = {int(value)} has bit 3 (thrust as thrust, 8) off: SET_ATTITUDE_TARGET "
                "thrust would be read as a climb rate; set GUID_OPTIONS bit 3 on the autopilot")
    return None
