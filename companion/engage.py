"""The companion's engage state machine, driven by frame time (pure; no I/O, no wall clock).

Phases (names = ``flightcore.wire.COMPANION_STATES``, whose index goes into IBVS.state)::

    waiting ──(heartbeat, 4 markers, vehicle in hold/offboard)──► streaming
    streaming ──(engage_after of frame time)──► engaging   (request offboard; --arm first if needed)
                                          └──► dry_run    (--dry-run: never requests a mode)
    engaging ──(mode reads offboard)──► tracking ; refused ACK ──► streaming (retry)
    tracking ──(< 4 markers)──► lost_keep ──(lost_keep)──► lost_hover ──(lost_hold)──► lost_hold
    lost_* ──(markers back)──► tracking ; lost_hold + markers back ──► streaming (re-engage)
    engaged and the mode changes to anything but offboard ──► pilot   (never fight: no requests)
    pilot ──(someone puts the vehicle back in offboard)──► tracking
    abort ──► aborted (hold requested once if we were commanding)

Every frame yields a :class:`Decision`: which setpoint to send (``track`` = the outer loop's,
``keep`` = the previous one re-stamped, ``hover`` = level at the current yaw with hover thrust),
at most one mode/arm request, and messages for STATUSTEXT and the log. In lockstep the plant waits
for a setpoint for every frame, so a setpoint goes out in every phase. All timers use the frame
stamps, so lockstep runs are deterministic.

A companion started while the vehicle is already in offboard (a restart mid-flight) streams for
engage_after and then tracks without a request; one started while the vehicle is in hold
requests offboard as usual. In any other mode (a pilot flying) it waits and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from flightcore.wire import COMPANION_STATES

# COMMAND_ACK results that mean "not refused".
_ACK_OK = (0, 5)  # MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS

INFO, WARNING, ERROR = 6, 4, 3
TIME_EPS = 1e-6  # [s]: timers compare frame times to within a microsecond  # MAV_SEVERITY_* used for STATUSTEXT


@dataclass(frozen=True)
class EngageParams:
    """Timers [s of frame time] and switches of the engage sequence.

    engage_after : stream this long before requesting offboard (companion.engage_after).
    lost_keep : keep the last setpoint this long without four markers (companion.lost_keep).
    lost_hold : after this long without markers, request hold (companion.lost_hold).
    retry_after : minimum time between repeated arm/mode requests.
    confirm_timeout : re-request offboard if neither an ACK nor the mode arrived in this time.
    dry_run : never request a mode or arming.
    arm : arm the vehicle when it is disarmed at engage time (--arm).
    """

    engage_after: float = 0.5
    lost_keep: float = 0.3
    lost_hold: float = 3.0
    retry_after: float = 1.0
    confirm_timeout: float = 2.0
    dry_run: bool = False
    arm: bool = False

    def __post_init__(self) -> None:
        for name in ("engage_after", "lost_keep", "lost_hold", "retry_after", "confirm_timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"EngageParams.{name} = {v!r} must be finite and >= 0")
        if self.lost_hold < self.lost_keep:
            raise ValueError(f"EngageParams.lost_hold = {self.lost_hold} is shorter than lost_keep = {self.lost_keep}")


@dataclass(frozen=True)
class VehicleView:
    """What the MAVLink client knows about the vehicle at this frame.

    connected : an autopilot heartbeat arrived recently.
    mode : "offboard" (OFFBOARD / GUIDED_NOGPS), "hold", "other" or "unknown" (no heartbeat yet
        or link lost).
    mode_name : the autopilot's own mode name, for messages.
    armed : SAFETY_ARMED bit of the last heartbeat.
    offboard_ack : MAV_RESULT of an ACK to our offboard request received since the last frame.
    """

    connected: bool = False
    mode: str = "unknown"
    mode_name: str = ""
    armed: bool = False
    offboard_ack: int | None = None


@dataclass(frozen=True)
class EngageInputs:
    """Per-frame inputs: frame time t [s], whether all four markers were seen, the vehicle, an abort reason."""

    t: float
    target_visible: bool
    vehicle: VehicleView
    abort: str | None = None


@dataclass(frozen=True)
class EngageState:
    """Machine state: phase, timers [s of frame time] and flags."""

    phase: str = "waiting"
    since: float = math.nan          # entry time of the phase
    stream_start: float = math.nan
    lost_since: float = math.nan
    last_request_t: float = -math.inf
    engaged: bool = False            # offboard confirmed since start (or since re-engaging)
    said: frozenset[str] = frozenset()  # one-shot notices already given in this phase

    @property
    def index(self) -> int:
        """Index into wire.COMPANION_STATES (the IBVS.state value)."""
        return COMPANION_STATES.index(self.phase)


@dataclass(frozen=True)
class Decision:
    """What to do at this frame.

    setpoint : "track", "keep" or "hover".
    request : None, "offboard", "hold" or "arm".
    reset_controller : start the outer loop from a fresh state at this frame.
    messages : ((severity, text), ...) for STATUSTEXT and the log.
    waiting_for : why the machine is not (yet) tracking, for the log ("" when tracking).
    """

    setpoint: str
    request: str | None = None
    reset_controller: bool = False
    messages: tuple[tuple[int, str], ...] = ()
    waiting_for: str = ""


def initial_state() -> EngageState:
    return EngageState()


def _go(state: EngageState, phase: str, t: float, **kw: object) -> EngageState:
    return replace(state, phase=phase, since=t, said=frozenset(), **kw)


def engage_step(state: EngageState, inp: EngageInputs, p: EngageParams) -> tuple[EngageState, Decision]:
    """Advance the machine by one frame. Returns the new state and this frame's decision."""
    t, v, seen = inp.t, inp.vehicle, inp.target_visible
    ph = state.phase
    commanding = ph in ("engaging", "tracking", "lost_keep", "lost_hover")

    if inp.abort and ph != "aborted":
        msg = ((ERROR, f"companion abort: {inp.abort}; handing the vehicle back in hold"
                if commanding else f"companion abort: {inp.abort}"),)
        return _go(state, "aborted", t), Decision("hover", "hold" if commanding else None, messages=msg,
                                                  waiting_for="aborted")
    if ph == "aborted":
        return state, Decision("hover", waiting_for="aborted")

    # Someone else changed the mode after we engaged: stop commanding, never fight.
    if state.engaged and ph in ("tracking", "lost_keep", "lost_hover") and v.mode in ("hold", "other"):
        msg = ((WARNING, f"mode changed to {v.mode_name or v.mode} by pilot/GCS: companion stops commanding"),)
        return _go(state, "pilot", t, engaged=False), Decision("hover", messages=msg, waiting_for="pilot")

    if ph == "pilot":
        if v.mode == "offboard" and seen:
            msg = ((INFO, "vehicle put back in offboard: companion resumes tracking"),)
            return _go(state, "tracking", t, engaged=True), Decision("track", reset_controller=True, messages=msg)
        return state, Decision("hover", waiting_for="pilot has the vehicle")

    if ph == "dry_run":
        return _dry_run(state, t, seen, p)

    if ph == "waiting":
        why = _not_ready(v, seen, p)
        if why:
            return state, Decision("hover", waiting_for=why)
        state = _go(state, "streaming", t, stream_start=t)
        ph = "streaming"

    if ph == "streaming":
        why = _not_ready(v, seen, p)
        if why:
            return _go(state, "waiting", t), Decision("hover", waiting_for=why)
        if not _elapsed(t, state.stream_start, p.engage_after):
            return state, Decision("hover", waiting_for="streaming setpoints before requesting offboard")
        if p.dry_run:
            msg = ((INFO, "dry run: tracking computed, offboard never requested"),)
            return _go(state, "dry_run", t), Decision("track", reset_controller=True, messages=msg)
        if v.mode == "offboard":
            msg = ((INFO, "vehicle already in offboard: companion takes over"),)
            return _go(state, "tracking", t, engaged=True), Decision("track", reset_controller=True, messages=msg)
        if not v.armed:
            if not p.arm:
                msgs = () if "disarmed" in state.said else (
                    (WARNING, "vehicle is disarmed: not engaging (use --arm to arm it)"),)
                return (replace(state, said=state.said | {"disarmed"}),
                        Decision("hover", messages=msgs, waiting_for="vehicle disarmed (no --arm)"))
            if _elapsed(t, state.last_request_t, p.retry_after):
                return (replace(state, last_request_t=t),
                        Decision("hover", "arm", messages=((INFO, "arming the vehicle"),), waiting_for="arming"))
            return state, Decision("hover", waiting_for="arming")
        msg = ((INFO, "requesting offboard"),)
        return (_go(state, "engaging", t, last_request_t=t),
                Decision("track", "offboard", reset_controller=True, messages=msg, waiting_for="offboard confirmation"))

    if ph == "engaging":
        if v.mode == "offboard":
            nxt = _go(state, "tracking", t, engaged=True)
            msg = ((INFO, "offboard engaged: tracking"),)
            if not seen:
                return _go(nxt, "lost_keep", t, lost_since=t), Decision("keep", messages=msg)
            return nxt, Decision("track", messages=msg)
        if v.offboard_ack is not None and v.offboard_ack not in _ACK_OK:
            msg = ((WARNING, f"offboard request refused (MAV_RESULT {v.offboard_ack}); streaming again"),)
            return _go(state, "streaming", t, stream_start=t), Decision("hover", messages=msg,
                                                                          waiting_for="streaming before retrying offboard")
        why = _not_ready(v, seen, p)
        if why:  # markers gone, link lost or someone chose another mode: stop asking
            return _go(state, "waiting", t), Decision("hover", waiting_for=why)
        if _elapsed(t, state.last_request_t, p.confirm_timeout):
            msg = ((WARNING, "offboard not confirmed: requesting again"),)
            return replace(state, last_request_t=t), Decision("track", "offboard", messages=msg,
                                                              waiting_for="offboard confirmation")
        return state, Decision("track", waiting_for="offboard confirmation")

    if ph == "tracking":
        if not seen:
            return _go(state, "lost_keep", t, lost_since=t), Decision("keep", waiting_for="target lost")
        return state, Decision("track")

    if ph in ("lost_keep", "lost_hover"):
        if seen:
            return _go(state, "tracking", t), Decision("track", reset_controller=(ph == "lost_hover"),
                                                       messages=((INFO, "target back: tracking"),) if ph == "lost_hover" else ())
        lost = t - state.lost_since
        if _elapsed(t, state.lost_since, p.lost_hold):
            msg = ((WARNING, f"target lost for {lost:.1f} s: requesting hold"),)
            return (_go(state, "lost_hold", t, last_request_t=t, engaged=False),
                    Decision("hover", "hold", messages=msg, waiting_for="target lost (hold)"))
        if ph == "lost_keep" and _elapsed(t, state.lost_since, p.lost_keep):
            msg = ((WARNING, "target lost: level hover"),)
            return _go(state, "lost_hover", t), Decision("hover", messages=msg, waiting_for="target lost")
        return state, Decision("keep" if ph == "lost_keep" else "hover", waiting_for="target lost")

    if ph == "lost_hold":
        if v.mode == "other":
            msg = ((WARNING, f"mode changed to {v.mode_name or v.mode} by pilot/GCS: companion stops commanding"),)
            return _go(state, "pilot", t), Decision("hover", messages=msg, waiting_for="pilot")
        if seen and v.mode == "hold":
            msg = ((INFO, "target back: re-engaging"),)
            return _go(state, "streaming", t, stream_start=t), Decision("hover", messages=msg,
                                                                          waiting_for="streaming setpoints")
        if seen and v.mode == "offboard":
            msg = ((INFO, "target back before hold took effect: tracking"),)
            return _go(state, "tracking", t, engaged=True), Decision("track", reset_controller=True, messages=msg)
        if v.mode == "offboard" and _elapsed(t, state.last_request_t, p.confirm_timeout):
            return replace(state, last_request_t=t), Decision("hover", "hold", waiting_for="hold confirmation")
        return state, Decision("hover", waiting_for="target lost (hold)")

    raise ValueError(f"unknown engage phase {ph!r}")


def _elapsed(t: float, t0: float, duration: float) -> bool:
    """t - t0 >= duration, tolerant to the float error of stamps converted from integer microseconds."""
    return t - t0 >= duration - TIME_EPS


def _not_ready(v: VehicleView, seen: bool, p: EngageParams) -> str:
    if not v.connected:
        return "autopilot heartbeat"
    if not seen:
        return "all four markers in view"
    if not p.dry_run and v.mode not in ("hold", "offboard"):
        return f"vehicle in hold or offboard (now {v.mode_name or v.mode})"
    return ""


def _dry_run(state: EngageState, t: float, seen: bool, p: EngageParams) -> tuple[EngageState, Decision]:
    if seen:
        lost_long = math.isfinite(state.lost_since) and _elapsed(t, state.lost_since, p.lost_keep)
        return replace(state, lost_since=math.nan), Decision("track", reset_controller=lost_long)
    lost_since = state.lost_since if math.isfinite(state.lost_since) else t
    sp = "hover" if _elapsed(t, lost_since, p.lost_keep) else "keep"
    return replace(state, lost_since=lost_since), Decision(sp, waiting_for="target lost (dry run)")
