"""Keep and re-find a lost target: prediction, then search, then give up (pure state machine).

Stages (:class:`Stage`; values = ``flightcore.wire.SEARCH_STAGES``, the IBVS.search signal)::

    idle ──(engaged and a marker seen)──► tracking
    tracking ──(no marker)──► predict      servo on the predicted target (search_predict s)
    predict ──(search_predict elapsed)──► search (attempt 1)
    search ──(search_timeout elapsed)──► search (attempt k + 1) ... ──(search_max attempts)──► gave_up
    predict / search / gave_up ──(a marker seen)──► tracking (the height reference descends back)
    any ──(not engaged)──► idle

What each stage commands (docs/reproduction.md §7.2):

* tracking: the board pose of every frame (:mod:`companion.board_pose`, in NED from
  LOCAL_POSITION_NED and ATTITUDE) feeds a target-motion estimate: velocity and turn rate over the
  last VELOCITY_WINDOW_S of poses (only what a real drone has: no plant truth).
* predict: the target is propagated from its last pose with that velocity, turning at that
  rate (constant turn rate and speed); the companion projects the predicted board into the
  camera and the IBVS law runs on those features unchanged (PX4's landing-target estimator
  likewise keeps the target on its motion model for PLD_BTOUT before declaring it lost).
* search: the height reference climbs at search_climb_rate to search_alt (+ search_alt_step per
  further attempt) while the law keeps the predicted target centred: a wider footprint over the
  place the target must be. PX4 climbs to PLD_SRCH_ALT (10 m) and searches for PLD_SRCH_TOUT
  (10 s), at most PLD_MAX_SRCH (3) times; ArduPilot's AC_PrecLand retries at the last known
  location 1.5 m higher. The default 4 m is the latter (z_d 2.5 m + 1.5 m) and the highest at
  which the paper camera still sees a 0.15 m marker at >= 20 px (companion.detection: 100 % of
  the markers found down to 19.8 px); PX4's 10 m would make it 8 px, below what ArUco decodes.
* as soon as one marker is seen the stage is tracking again and the height reference returns to
  z_d at search_climb_rate (no jump in the servo error, so no controller reset).
* gave_up: no predicted features any more; the engage machine (:mod:`companion.engage`) then
  runs its lost chain (keep, level hover, hold after lost_hold).

The height reference h_ref [m above the target] enters the law as zeta_z * z_d / h_ref
(:func:`scaled_zeta`): the law's fixed point zeta_z = 1 then sits at depth h_ref.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from flightcore.frames import wrap_angle
from flightcore.wire import SEARCH_STAGES

from companion.board_pose import BoardPoseNed
from companion.engage import Severity

#: Target-motion estimate: velocity and turn rate from the poses of the last this many seconds [s].
VELOCITY_WINDOW_S = 1.0
#: ... at least this long a span of poses, else the target is taken as still [s].
VELOCITY_MIN_SPAN_S = 0.3
#: A target faster than this is an estimation glitch: the estimate is clipped to it [m/s].
MAX_TARGET_SPEED = 3.0
#: ... and a turn rate beyond this [rad/s].
MAX_TURN_RATE = 1.0
TIME_EPS = 1e-6


class Stage(enum.Enum):
    """Search stage; the value is the name in wire.SEARCH_STAGES."""

    IDLE = "idle"
    TRACKING = "tracking"
    PREDICT = "predict"
    SEARCH = "search"
    GAVE_UP = "gave_up"

    @property
    def index(self) -> int:
        return SEARCH_STAGES.index(self.value)


@dataclass(frozen=True)
class SearchParams:
    """The ``companion.search_*`` keys (times [s of frame time], heights [m above the target]).

    z_d: the servo height [m] (outer.z_d). search_max = 0 disables the search (predict, then give
    up); search_predict = 0 and search_max = 0 disable both (the loss goes straight to the engage
    machine's lost chain, the behaviour without this module).
    """

    z_d: float
    predict: float = 1.5
    alt: float = 4.0
    alt_step: float = 0.0
    timeout: float = 10.0
    max_attempts: int = 3
    climb_rate: float = 1.0

    def __post_init__(self) -> None:
        for name in ("z_d", "alt", "climb_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"search {name} = {v!r} must be a finite number > 0")
        for name in ("predict", "alt_step", "timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"search {name} = {v!r} must be a finite number >= 0")
        if int(self.max_attempts) != self.max_attempts or self.max_attempts < 0:
            raise ValueError(f"search max_attempts = {self.max_attempts!r} must be an integer >= 0")

    def attempt_height(self, attempt: int) -> float:
        """Height reference of search attempt ``attempt`` (1-based) [m]."""
        return self.alt + (attempt - 1) * self.alt_step


@dataclass(frozen=True)
class Inputs:
    """One frame: time t [s], engaged (the engage machine is tracking), this frame's board pose in
    NED (None: no marker seen, or no LOCAL_POSITION_NED yet)."""

    t: float
    engaged: bool
    board: BoardPoseNed | None


@dataclass(frozen=True)
class SearchState:
    """Machine state.

    history : ((t, n, e, d, yaw), ...) board poses of the last VELOCITY_WINDOW_S.
    last : the last seen pose and its time; vel_ne [m/s], turn_rate [rad/s]: the motion estimate
    frozen at the loss. h_ref, h_t: height reference [m] at time h_t [s].
    """

    stage: Stage = Stage.IDLE
    since: float = math.nan
    lost_since: float = math.nan
    attempt: int = 0
    history: tuple[tuple[float, float, float, float, float], ...] = ()
    last: BoardPoseNed | None = None
    last_t: float = math.nan
    vel_ne: tuple[float, float] = (0.0, 0.0)
    turn_rate: float = 0.0
    h_ref: float = math.nan
    h_t: float = math.nan


@dataclass(frozen=True)
class Output:
    """This frame: the predicted board (None unless predicting / searching), the height
    reference h_ref [m] and the messages ((severity, text), ...) for STATUSTEXT and the log."""

    predicted: BoardPoseNed | None
    h_ref: float
    messages: tuple[tuple[int, str], ...] = ()


INFO, WARNING = Severity.INFO, Severity.WARNING


def initial_state() -> SearchState:
    return SearchState()


def motion_estimate(history) -> tuple[tuple[float, float], float]:
    """(velocity (n, e) [m/s], turn rate [rad/s]) of the poses ((t, n, e, d, yaw), ...): the
    end-to-end slope over the window, clipped to MAX_TARGET_SPEED / MAX_TURN_RATE; zero when the
    poses span less than VELOCITY_MIN_SPAN_S."""
    if len(history) < 2:
        return (0.0, 0.0), 0.0
    t0, n0, e0, _, y0 = history[0]
    t1, n1, e1, _, y1 = history[-1]
    span = t1 - t0
    if span < VELOCITY_MIN_SPAN_S:
        return (0.0, 0.0), 0.0
    # Unwrap the heading along the window so a pass through +-pi is not a turn.
    turn, prev = 0.0, y0
    for _, _, _, _, y in history[1:]:
        turn += wrap_angle(y - prev)
        prev = y
    vn, ve = (n1 - n0) / span, (e1 - e0) / span
    speed = math.hypot(vn, ve)
    if speed > MAX_TARGET_SPEED:
        vn, ve = vn * MAX_TARGET_SPEED / speed, ve * MAX_TARGET_SPEED / speed
    rate = max(-MAX_TURN_RATE, min(MAX_TURN_RATE, turn / span))
    return (vn, ve), rate


def predict(last: BoardPoseNed, vel_ne: tuple[float, float], turn_rate: float, tau: float) -> BoardPoseNed:
    """The board ``tau`` s after ``last``: constant speed, velocity turning at ``turn_rate``
    (closed form of p' = R(turn_rate t) v0; a straight line when the rate is ~0)."""
    vn, ve = vel_ne
    w = turn_rate
    if abs(w) * tau < 1e-9:
        dn, de = vn * tau, ve * tau
    else:
        s, c1 = math.sin(w * tau) / w, (1.0 - math.cos(w * tau)) / w
        dn, de = s * vn - c1 * ve, c1 * vn + s * ve
    return BoardPoseNed(last.n + dn, last.e + de, last.d, wrap_angle(last.yaw + w * tau))


def _ramp(h: float, target: float, dt: float, rate: float) -> float:
    step = rate * max(dt, 0.0)
    return target if abs(target - h) <= step else h + math.copysign(step, target - h)


def search_step(state: SearchState, inp: Inputs, p: SearchParams) -> tuple[SearchState, Output]:
    """Advance the machine by one frame; returns the new state and this frame's output."""
    t = inp.t
    h_prev = p.z_d if math.isnan(state.h_ref) else state.h_ref
    dt = 0.0 if math.isnan(state.h_t) else t - state.h_t

    if not inp.engaged:
        if state.stage is Stage.IDLE:
            return state, Output(None, p.z_d)
        return SearchState(stage=Stage.IDLE, since=t), Output(None, p.z_d)

    if inp.board is not None:
        b = inp.board
        old = state.history
        i = 0
        while i < len(old) and old[i][0] < t - VELOCITY_WINDOW_S - TIME_EPS:
            i += 1
        hist = old[i:] + ((t, b.n, b.e, b.d, b.yaw),)
        msgs: tuple[tuple[int, str], ...] = ()
        if state.stage in (Stage.PREDICT, Stage.SEARCH, Stage.GAVE_UP):
            lost = t - state.lost_since
            where = (f"search attempt {state.attempt}" if state.stage is Stage.SEARCH else state.stage.value)
            msgs = ((INFO, f"target found again after {lost:.1f} s ({where}): tracking"),)
        h = _ramp(h_prev, p.z_d, dt, p.climb_rate)
        stage = Stage.TRACKING
        nxt = SearchState(stage=stage, since=t if state.stage is not stage else state.since, history=hist,
                          last=b, last_t=t, h_ref=h, h_t=t)
        return nxt, Output(None, h, msgs)

    # No marker this frame.
    if state.last is None:  # engaged but never saw a pose (no LOCAL_POSITION_NED): nothing to predict
        return replace(state, h_ref=h_prev, h_t=t), Output(None, h_prev)
    stage, attempt, msgs = state.stage, state.attempt, ()
    if stage in (Stage.TRACKING, Stage.IDLE):
        vel, rate = motion_estimate(state.history)
        state = replace(state, vel_ne=vel, turn_rate=rate, lost_since=t, history=())
        if p.predict > 0.0:
            stage = Stage.PREDICT
            msgs = ((WARNING, f"target lost: predicting it for {p.predict:g} s "
                              f"(v = {math.hypot(*vel):.2f} m/s, turn {rate:.2f} rad/s)"),)
        elif p.max_attempts > 0:
            stage, attempt = Stage.SEARCH, 1
            msgs = ((WARNING, f"target lost: searching at {p.attempt_height(1):g} m (attempt 1/{p.max_attempts})"),)
        else:
            stage = Stage.GAVE_UP
            msgs = ((WARNING, "target lost: no search configured"),)
        state = replace(state, stage=stage, since=t, attempt=attempt)
    elif stage is Stage.PREDICT and t - state.since >= p.predict - TIME_EPS:
        if p.max_attempts > 0:
            stage, attempt = Stage.SEARCH, 1
            msgs = ((WARNING, f"target not found by prediction: climbing to {p.attempt_height(1):g} m to search "
                              f"(attempt 1/{p.max_attempts}, {p.timeout:g} s)"),)
        else:
            stage = Stage.GAVE_UP
            msgs = ((WARNING, f"target lost for {t - state.lost_since:.1f} s: giving up"),)
        state = replace(state, stage=stage, since=t, attempt=attempt)
    elif stage is Stage.SEARCH and t - state.since >= p.timeout - TIME_EPS:
        if attempt < p.max_attempts:
            attempt += 1
            msgs = ((WARNING, f"target not found: search attempt {attempt}/{p.max_attempts} at "
                              f"{p.attempt_height(attempt):g} m"),)
            state = replace(state, since=t, attempt=attempt)
        else:
            stage = Stage.GAVE_UP
            msgs = ((WARNING, f"target not found after {attempt} search attempts "
                              f"({t - state.lost_since:.1f} s): giving up"),)
            state = replace(state, stage=stage, since=t)

    if stage is Stage.GAVE_UP:
        h = _ramp(h_prev, p.z_d, dt, p.climb_rate)
        return replace(state, h_ref=h, h_t=t), Output(None, h, msgs)
    goal = p.z_d if stage is Stage.PREDICT else p.attempt_height(attempt)
    h = _ramp(h_prev, goal, dt, p.climb_rate)
    pred = predict(state.last, state.vel_ne, state.turn_rate, t - state.last_t)
    return replace(state, h_ref=h, h_t=t), Output(pred, h, msgs)


def scaled_zeta(zeta: tuple[float, float, float, float], z_d: float, h_ref: float) -> tuple[float, float, float, float]:
    """zeta with zeta_z * z_d / h_ref: the law's zeta_z = 1 then means depth h_ref [m]."""
    return (zeta[0], zeta[1], zeta[2] * z_d / h_ref, zeta[3])
