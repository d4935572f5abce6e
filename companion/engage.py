"""The companion's engage state machine, driven by frame time (pure; no I/O, no wall clock).

Phases (:class:`Phase`; values = ``flightcore.wire.COMPANION_STATES``, whose index goes into
IBVS.state)::

    waiting ──(heartbeat, target features, vehicle in hold)──► streaming
    streaming ──(engage_after of frame time)──► engaging   (request offboard; --arm first if needed)
                                          └──► dry_run    (--dry-run: never requests, never transmits)
    engaging ──(mode reads offboard)──► tracking ; refused ACK ──► streaming (retry)
    tracking ──(no features)──► lost_keep ──(lost_keep)──► lost_hover ──(lost_hold)──► lost_hold
    lost_* ──(markers back)──► tracking ; lost_hold + markers back ──► streaming (re-engage)
    engaged and the mode changes to anything but offboard ──► pilot   (never fight: no requests)
    engaged, link lost, link back with the vehicle in hold ──► streaming (re-engage, at most
        reengage_max times)
    offboard that the companion did not request ──► pilot, hold requested at once
        (unless allow_external_offboard: then the companion takes over)
    abort ──► aborted (hold requested once if we were commanding)

Every frame yields a :class:`Decision`: which setpoint to compute (:class:`SetpointKind`:
``TRACK`` = the outer loop's, ``KEEP`` = the previous one re-stamped, ``HOVER`` = level at the
current yaw with hover thrust), whether it goes on the wire (``transmit``; never in a dry run), at
most one :class:`Request` and messages for STATUSTEXT and the log. In lockstep the plant waits
for a setpoint for every frame, so a setpoint goes out in every phase of a live run. All timers
use the frame stamps, so lockstep runs are deterministic.

External offboard (docs/architecture.md, companion engagement): a vehicle found in offboard that
this companion did not put there (already in offboard at start, or switched by a GCS / RC while
the companion streams or after a pilot takeover) is not flown: the companion requests hold at once
and stops commanding (phase pilot). The stream itself goes on (PX4 grants offboard only to a live
stream, so the companion has to stream before its own request; lockstep needs one setpoint per
frame), but it is never the one flying the vehicle. ``allow_external_offboard`` restores the
take-over (a companion restarted mid-flight).

Link loss (docs/architecture.md): when the autopilot heartbeat times out while the companion is
engaged, it remembers that; when the link is back and the vehicle is in hold (PX4's offboard-loss
failsafe, COM_OF_LOSS_T), it streams again and requests offboard, at most ``reengage_max`` times
per run. A mode change seen while the link was up is a pilot/GCS taking over: never re-engaged.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from flightcore.wire import COMPANION_STATES


class Phase(enum.Enum):
    """Engage phase; the value is the name in wire.COMPANION_STATES."""

    WAITING = "waiting"
    STREAMING = "streaming"
    ENGAGING = "engaging"
    TRACKING = "tracking"
    LOST_KEEP = "lost_keep"
    LOST_HOVER = "lost_hover"
    LOST_HOLD = "lost_hold"
    DRY_RUN = "dry_run"
    PILOT = "pilot"
    ABORTED = "aborted"

    @property
    def index(self) -> int:
        """Index into wire.COMPANION_STATES (the IBVS.state value)."""
        return COMPANION_STATES.index(self.value)


#: Phases in which the companion's setpoints fly the vehicle (it asked for offboard).
COMMANDING = frozenset({Phase.ENGAGING, Phase.TRACKING, Phase.LOST_KEEP, Phase.LOST_HOVER})
_ENGAGED_PHASES = frozenset({Phase.TRACKING, Phase.LOST_KEEP, Phase.LOST_HOVER})


class SetpointKind(enum.Enum):
    """Which setpoint a frame gets: the outer loop's, the previous one, or a level hover."""

    TRACK = "track"
    KEEP = "keep"
    HOVER = "hover"


class Request(enum.Enum):
    """A request to the autopilot: a mode (offboard / hold) or arming."""

    OFFBOARD = "offboard"
    HOLD = "hold"
    ARM = "arm"


class VehicleMode(enum.Enum):
    """The vehicle's mode as the companion classifies it.

    OFFBOARD: OFFBOARD / GUIDED_NOGPS; HOLD: a mode holding position by itself; OTHER: anything
    else (a pilot flying); UNKNOWN: no heartbeat yet, or the link is lost.
    """

    OFFBOARD = "offboard"
    HOLD = "hold"
    OTHER = "other"
    UNKNOWN = "unknown"


class Severity(enum.IntEnum):
    """MAV_SEVERITY values used for STATUSTEXT (checked against pymavlink in the tests)."""

    ERROR = 3
    WARNING = 4
    INFO = 6


class MavResult(enum.IntEnum):
    """MAV_RESULT values of a COMMAND_ACK that the machine tells apart (checked against pymavlink)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    IN_PROGRESS = 5


# COMMAND_ACK results that mean "not refused".
_ACK_OK = (MavResult.ACCEPTED, MavResult.IN_PROGRESS)

INFO, WARNING, ERROR = Severity.INFO, Severity.WARNING, Severity.ERROR
TIME_EPS = 1e-6  # [s]: timers compare frame times to within a microsecond


@dataclass(frozen=True)
class EngageParams:
    """Timers [s of frame time] and switches of the engage sequence.

    engage_after : stream this long before requesting offboard (companion.engage_after).
    lost_keep : keep the last setpoint this long without four markers (companion.lost_keep).
    lost_hold : after this long without markers, request hold (companion.lost_hold).
    retry_after : minimum time between repeated arm/mode requests.
    confirm_timeout : re-request offboard if neither an ACK nor the mode arrived in this time.
    dry_run : never request a mode or arming, never transmit a setpoint.
    arm : arm the vehicle when it is disarmed at engage time (--arm).
    allow_external_offboard : take over a vehicle put in offboard by someone else
        (--allow-external-offboard); otherwise request hold and stop commanding.
    reengage_max : re-engagements after a link outage allowed per run (companion.reengage_max).
    """

    engage_after: float = 0.5
    lost_keep: float = 0.3
    lost_hold: float = 3.0
    retry_after: float = 1.0
    confirm_timeout: float = 2.0
    dry_run: bool = False
    arm: bool = False
    allow_external_offboard: bool = False
    reengage_max: int = 3
    link_timeout: float = 0.5

    def __post_init__(self) -> None:
        for name in ("engage_after", "lost_keep", "lost_hold", "retry_after", "confirm_timeout", "link_timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"EngageParams.{name} = {v!r} must be finite and >= 0")
        if self.lost_hold < self.lost_keep:
            raise ValueError(f"EngageParams.lost_hold = {self.lost_hold} is shorter than lost_keep = {self.lost_keep}")
        if isinstance(self.reengage_max, bool) or not isinstance(self.reengage_max, int) or self.reengage_max < 0:
            raise ValueError(f"EngageParams.reengage_max = {self.reengage_max!r} must be an integer >= 0")


@dataclass(frozen=True)
class VehicleView:
    """What the MAVLink client knows about the vehicle at this frame.

    connected : an autopilot heartbeat arrived recently.
    mode : the classified mode (UNKNOWN with no heartbeat yet or the link lost).
    mode_name : the autopilot's own mode name, for messages.
    armed : SAFETY_ARMED bit of the last heartbeat.
    offboard_ack : MAV_RESULT of an ACK to our offboard request received since the last frame.
    """

    connected: bool = False
    mode: VehicleMode = VehicleMode.UNKNOWN
    mode_name: str = ""
    armed: bool = False
    offboard_ack: int | None = None


@dataclass(frozen=True)
class EngageInputs:
    """Per-frame inputs: frame time t [s], whether the target's features are available (from any
    marker seen, or predicted while companion.target_search searches), the vehicle, an abort reason."""

    t: float
    target_visible: bool
    vehicle: VehicleView
    abort: str | None = None


@dataclass(frozen=True)
class EngageState:
    """Machine state: phase, timers [s of frame time] and flags.

    engaged : offboard confirmed since start (or since re-engaging) and not handed back.
    link_lost_engaged : the link was lost while engaged and has not come back yet.
    reengages : re-engagements after a link outage so far.
    """

    phase: Phase = Phase.WAITING
    since: float = math.nan          # entry time of the phase
    stream_start: float = math.nan
    lost_since: float = math.nan
    last_request_t: float = -math.inf
    engaged: bool = False
    link_lost_engaged: bool = False
    reengages: int = 0
    said: frozenset[str] = frozenset()  # one-shot notices already given in this phase

    @property
    def index(self) -> int:
        """Index into wire.COMPANION_STATES (the IBVS.state value)."""
        return self.phase.index


@dataclass(frozen=True)
class Decision:
    """What to do at this frame.

    setpoint : which setpoint to compute.
    request : None or one request to the autopilot.
    reset_controller : start the outer loop from a fresh state at this frame.
    messages : ((severity, text), ...) for STATUSTEXT and the log.
    waiting_for : why the machine is not (yet) tracking, for the log ("" when tracking).
    transmit : put the setpoint on the wire (False in a dry run: logged only).
    """

    setpoint: SetpointKind
    request: Request | None = None
    reset_controller: bool = False
    messages: tuple[tuple[Severity, str], ...] = ()
    waiting_for: str = ""
    transmit: bool = True


def initial_state() -> EngageState:
    return EngageState()


def _go(state: EngageState, phase: Phase, t: float, **kw: object) -> EngageState:
    return replace(state, phase=phase, since=t, said=frozenset(), **kw)


def engage_step(state: EngageState, inp: EngageInputs, p: EngageParams) -> tuple[EngageState, Decision]:
    """Advance the machine by one frame. Returns the new state and this frame's decision.

    In a dry run the decision never carries a request and never transmits, whatever the phase.
    """
    state, dec = _step(state, inp, p)
    if p.dry_run:
        dec = replace(dec, request=None, transmit=False)
    return state, dec


def _step(state: EngageState, inp: EngageInputs, p: EngageParams) -> tuple[EngageState, Decision]:
    t, v, seen = inp.t, inp.vehicle, inp.target_visible
    ph = state.phase
    commanding = ph in COMMANDING
    H = SetpointKind.HOVER

    if inp.abort and ph is not Phase.ABORTED:
        msg = ((ERROR, f"companion abort: {inp.abort}; handing the vehicle back in hold"
                if commanding else f"companion abort: {inp.abort}"),)
        return _go(state, Phase.ABORTED, t), Decision(H, Request.HOLD if commanding else None, messages=msg,
                                                      waiting_for="aborted")
    if ph is Phase.ABORTED:
        return state, Decision(H, waiting_for="aborted")

    if ph is Phase.DRY_RUN:
        return _dry_run(state, t, seen, p)

    # Link loss while engaged: remember it; the mode read when the link is back decides.
    if state.engaged and ph in _ENGAGED_PHASES:
        if not v.connected:
            if not state.link_lost_engaged:
                state = replace(state, link_lost_engaged=True)
        elif state.link_lost_engaged:
            state = replace(state, link_lost_engaged=False)
            if v.mode is VehicleMode.HOLD:
                return _reengage(state, t, v, p)

    # Someone else changed the mode after we engaged: stop commanding, never fight.
    if state.engaged and ph in _ENGAGED_PHASES and v.mode in (VehicleMode.HOLD, VehicleMode.OTHER):
        msg = ((WARNING, f"mode changed to {v.mode_name or v.mode.value} by pilot/GCS: companion stops commanding"),)
        return _go(state, Phase.PILOT, t, engaged=False), Decision(H, messages=msg, waiting_for="pilot")

    if ph is Phase.PILOT:
        if v.mode is VehicleMode.OFFBOARD:
            if p.allow_external_offboard and seen:
                msg = ((INFO, "vehicle put back in offboard: companion resumes tracking"),)
                return (_go(state, Phase.TRACKING, t, engaged=True),
                        Decision(SetpointKind.TRACK, reset_controller=True, messages=msg))
            if not p.allow_external_offboard:
                return _refuse_external(state, t, v, p)
        return replace(state, said=state.said - {"external"}), Decision(H, waiting_for="pilot has the vehicle")

    if (ph in (Phase.WAITING, Phase.STREAMING) and v.mode is VehicleMode.OFFBOARD and not p.allow_external_offboard
            and not p.dry_run):
        return _refuse_external(_go(state, Phase.PILOT, t), t, v, p)

    if ph is Phase.WAITING:
        why = _not_ready(v, seen, p)
        if why:
            return state, Decision(H, waiting_for=why)
        state = _go(state, Phase.STREAMING, t, stream_start=t)
        ph = Phase.STREAMING

    if ph is Phase.STREAMING:
        why = _not_ready(v, seen, p)
        if why:
            return _go(state, Phase.WAITING, t), Decision(H, waiting_for=why)
        if not _elapsed(t, state.stream_start, p.engage_after):
            return state, Decision(H, waiting_for="streaming setpoints before requesting offboard")
        if p.dry_run:
            msg = ((INFO, "dry run: tracking computed, offboard never requested"),)
            return _go(state, Phase.DRY_RUN, t), Decision(SetpointKind.TRACK, reset_controller=True, messages=msg)
        if v.mode is VehicleMode.OFFBOARD:  # only with allow_external_offboard (refused above otherwise)
            msg = ((INFO, "vehicle already in offboard: companion takes over"),)
            return (_go(state, Phase.TRACKING, t, engaged=True),
                    Decision(SetpointKind.TRACK, reset_controller=True, messages=msg))
        if not v.armed:
            if not p.arm:
                msgs = () if "disarmed" in state.said else (
                    (WARNING, "vehicle is disarmed: not engaging (use --arm to arm it)"),)
                return (replace(state, said=state.said | {"disarmed"}),
                        Decision(H, messages=msgs, waiting_for="vehicle disarmed (no --arm)"))
            if _elapsed(t, state.last_request_t, p.retry_after):
                return (replace(state, last_request_t=t),
                        Decision(H, Request.ARM, messages=((INFO, "arming the vehicle"),), waiting_for="arming"))
            return state, Decision(H, waiting_for="arming")
        msg = ((INFO, "requesting offboard"),)
        return (_go(state, Phase.ENGAGING, t, last_request_t=t),
                Decision(SetpointKind.TRACK, Request.OFFBOARD, reset_controller=True, messages=msg,
                         waiting_for="offboard confirmation"))

    if ph is Phase.ENGAGING:
        if v.mode is VehicleMode.OFFBOARD:
            nxt = _go(state, Phase.TRACKING, t, engaged=True)
            msg = ((INFO, "offboard engaged: tracking"),)
            if not seen:
                return _go(nxt, Phase.LOST_KEEP, t, lost_since=t), Decision(SetpointKind.KEEP, messages=msg)
            return nxt, Decision(SetpointKind.TRACK, messages=msg)
        if v.offboard_ack is not None and v.offboard_ack not in _ACK_OK:
            msg = ((WARNING, f"offboard request refused (MAV_RESULT {v.offboard_ack}); streaming again"),)
            return _go(state, Phase.STREAMING, t, stream_start=t), Decision(
                H, messages=msg, waiting_for="streaming before retrying offboard")
        why = _not_ready(v, seen, p)
        if why:  # markers gone, link lost or someone chose another mode: stop asking
            return _go(state, Phase.WAITING, t), Decision(H, waiting_for=why)
        if _elapsed(t, state.last_request_t, p.confirm_timeout):
            msg = ((WARNING, "offboard not confirmed: requesting again"),)
            return replace(state, last_request_t=t), Decision(SetpointKind.TRACK, Request.OFFBOARD, messages=msg,
                                                              waiting_for="offboard confirmation")
        return state, Decision(SetpointKind.TRACK, waiting_for="offboard confirmation")

    if ph is Phase.TRACKING:
        if not seen:
            return _go(state, Phase.LOST_KEEP, t, lost_since=t), Decision(SetpointKind.KEEP, waiting_for="target lost")
        return state, Decision(SetpointKind.TRACK)

    if ph in (Phase.LOST_KEEP, Phase.LOST_HOVER):
        if seen:
            return _go(state, Phase.TRACKING, t), Decision(
                SetpointKind.TRACK, reset_controller=(ph is Phase.LOST_HOVER),
                messages=((INFO, "target back: tracking"),) if ph is Phase.LOST_HOVER else ())
        lost = t - state.lost_since
        if _elapsed(t, state.lost_since, p.lost_hold):
            msg = ((WARNING, f"target lost for {lost:.1f} s: requesting hold"),)
            return (_go(state, Phase.LOST_HOLD, t, last_request_t=t, engaged=False),
                    Decision(H, Request.HOLD, messages=msg, waiting_for="target lost (hold)"))
        if ph is Phase.LOST_KEEP and _elapsed(t, state.lost_since, p.lost_keep):
            msg = ((WARNING, "target lost: level hover"),)
            return _go(state, Phase.LOST_HOVER, t), Decision(H, messages=msg, waiting_for="target lost")
        return state, Decision(SetpointKind.KEEP if ph is Phase.LOST_KEEP else H, waiting_for="target lost")

    if ph is Phase.LOST_HOLD:
        if v.mode is VehicleMode.OTHER:
            msg = ((WARNING, f"mode changed to {v.mode_name or v.mode.value} by pilot/GCS: companion stops commanding"),)
            return _go(state, Phase.PILOT, t), Decision(H, messages=msg, waiting_for="pilot")
        if seen and v.mode is VehicleMode.HOLD:
            msg = ((INFO, "target back: re-engaging"),)
            return _go(state, Phase.STREAMING, t, stream_start=t), Decision(H, messages=msg,
                                                                            waiting_for="streaming setpoints")
        if seen and v.mode is VehicleMode.OFFBOARD:  # our own offboard, the hold not yet in effect
            msg = ((INFO, "target back before hold took effect: tracking"),)
            return (_go(state, Phase.TRACKING, t, engaged=True),
                    Decision(SetpointKind.TRACK, reset_controller=True, messages=msg))
        if v.mode is VehicleMode.OFFBOARD and _elapsed(t, state.last_request_t, p.confirm_timeout):
            return replace(state, last_request_t=t), Decision(H, Request.HOLD, waiting_for="hold confirmation")
        return state, Decision(H, waiting_for="target lost (hold)")

    raise ValueError(f"unknown engage phase {ph!r}")


def _reengage(state: EngageState, t: float, v: VehicleView, p: EngageParams) -> tuple[EngageState, Decision]:
    """The link is back after an outage while engaged and the vehicle is in hold (offboard-loss failsafe)."""
    H = SetpointKind.HOVER
    name = v.mode_name or v.mode.value
    if state.reengages >= p.reengage_max:
        msg = ((WARNING, f"link back, vehicle in {name}: re-engage limit {p.reengage_max} reached, "
                         "companion stops commanding"),)
        return _go(state, Phase.PILOT, t, engaged=False), Decision(H, messages=msg, waiting_for="pilot")
    n = state.reengages + 1
    msg = ((WARNING, f"link back, vehicle in {name}: re-engaging ({n}/{p.reengage_max})"),)
    return (_go(state, Phase.STREAMING, t, stream_start=t, engaged=False, reengages=n),
            Decision(H, messages=msg, waiting_for="streaming setpoints before requesting offboard"))


def _refuse_external(state: EngageState, t: float, v: VehicleView, p: EngageParams) -> tuple[EngageState, Decision]:
    """Vehicle in offboard without our request (state is in PILOT): request hold, say so once per entry."""
    H = SetpointKind.HOVER
    why = "offboard not requested by the companion"
    if "external" not in state.said:
        msg = ((WARNING, f"vehicle in {v.mode_name or v.mode.value} without the companion's request: "
                         "requesting hold"),)
        return (replace(state, said=state.said | {"external"}, last_request_t=t, engaged=False),
                Decision(H, Request.HOLD, messages=msg, waiting_for=why))
    if _elapsed(t, state.last_request_t, p.confirm_timeout):
        return replace(state, last_request_t=t), Decision(H, Request.HOLD, waiting_for=why)
    return state, Decision(H, waiting_for=why)


def _elapsed(t: float, t0: float, duration: float) -> bool:
    """t - t0 >= duration, tolerant to the float error of stamps converted from integer microseconds."""
    return t - t0 >= duration - TIME_EPS


def _not_ready(v: VehicleView, seen: bool, p: EngageParams) -> str:
    if not v.connected:
        return "autopilot heartbeat"
    if not seen:
        return "all four markers in view"
    if not p.dry_run and v.mode not in (VehicleMode.HOLD, VehicleMode.OFFBOARD):
        return f"vehicle in hold or offboard (now {v.mode_name or v.mode.value})"
    return ""


def _dry_run(state: EngageState, t: float, seen: bool, p: EngageParams) -> tuple[EngageState, Decision]:
    if seen:
        lost_long = math.isfinite(state.lost_since) and _elapsed(t, state.lost_since, p.lost_keep)
        return replace(state, lost_since=math.nan), Decision(SetpointKind.TRACK, reset_controller=lost_long)
    lost_since = state.lost_since if math.isfinite(state.lost_since) else t
    sp = SetpointKind.HOVER if _elapsed(t, lost_since, p.lost_keep) else SetpointKind.KEEP
    return replace(state, lost_since=lost_since), Decision(sp, waiting_for="target lost (dry run)")


def link_view(view: VehicleView, t: float, last_attitude_t: float | None, p: EngageParams) -> VehicleView:
    """The vehicle view with the link judged on frame time as well as on heartbeats.

    The client's heartbeat timeout is seconds of wall time (a few heartbeats, as MAVSDK and
    QGroundControl count them); an outage shorter than that but longer than the autopilot's
    offboard-loss timeout (PX4 COM_OF_LOSS_T, 1 s) would end in the autopilot's failsafe hold
    with the link never seen lost, and the hold read as a pilot takeover. ATTITUDE streams at the
    frame rate or faster on the companion link, so no new ATTITUDE for ``p.link_timeout`` of frame
    time [s] (``last_attitude_t``: its newest sample on the frame clock; None before the first)
    counts as a lost link too, with the mode unknown as for a lost heartbeat (a hold read from a
    stale link is no pilot's decision). t : frame time [s].
    """
    if view.connected and last_attitude_t is not None and t - last_attitude_t > p.link_timeout:
        return replace(view, connected=False, mode=VehicleMode.UNKNOWN, mode_name="")
    return view

