"""``skyservo companion``: camera -> ArUco -> virtual-camera features -> IBVS-ANSFT -> MAVLink offboard.

The loop's clock is the frame stamps. Per frame: detect the four markers, undistort their
centres (with a calibration), take roll/pitch/yaw at the frame stamp (interpolated from
ATTITUDE by time_boot_ms; on a drone autopilot time is mapped with TIMESYNC), compute the
features, the relative motion (``truth``: LOCAL_POSITION_NED velocity + the plant's target
key; ``estimate``: :mod:`companion.estimator`, never subscribing to the truth key), run the
outer loop with dt = the frame interval, apply the safety limits, send SET_ATTITUDE_TARGET
stamped with the frame's time (time_boot_ms = stamp_us // 1000, type_mask 7) and the
per-frame signals as DEBUG_FLOAT_ARRAY ``IBVS``. The engage machine (:mod:`companion.engage`)
decides per frame between the outer loop's setpoint, the previous one, or a level hover at the
current yaw (thrust m g through the thrust mapping).

A setpoint goes out for **every** frame, in every phase: in lockstep the plant waits for it.
After a pilot takeover the companion therefore keeps answering frames with hover setpoints;
outside offboard the autopilot ignores them, and the companion requests no mode (it never
fights the pilot). On exit (--duration reached, Ctrl-C, SIGTERM) while commanding, it asks the
autopilot for hold, unless --dry-run.

Outputs in --out: companion.tlog (everything sent and received), companion.log and
scenario.toml (written if absent; companion-scenario.toml if a different one is there).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import statistics
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from flightcore import wire
from flightcore.config import Scenario, dump_scenario, load_scenario
from flightcore.errors import CameraError, ConfigError, FrameError, LinkTimeout
from flightcore.frames import euler_rates, rotation_matrix

from companion import engage as eng
from companion.attitude_buffer import AttitudeHistory, AttitudeSample, History
from companion.calibration import Calibration, load_calibration
from companion.camera_sources import DEFAULT_ZENOH_CONNECT, CameraSource, Frame, open_camera, open_zenoh
from companion.offboard import LinkConfig, OffboardClient, check_guided_options, load_signing_key
from flightcore.process import add_cv_threads_argument, set_cv_threads
from flightcore.stage_timer import OFF, StageTimer

log = logging.getLogger(__name__)

POLL_SLICE_S = 0.02          # camera wait slice between MAVLink polls [s of wall time]
ATTITUDE_WAIT_S = 0.02       # autopilot clock: wait this long for the frame's ATTITUDE [s of wall time]
# (sent before the frame: it is in the socket by the time the frame is read, so this only
# bounds a plant that stopped streaming it). The target truth follows the frame on zenoh and
# may trail it by more than that on a loaded machine: on the autopilot clock it is waited for
# up to autopilot.lockstep_timeout (the plant's own bound). Every wait that runs out is logged
# ("lockstep: no ... for the frame at t = ..."): that frame was computed from older data.
CLOCK_MATCH_S = 2.0          # "auto" frame clock: stamps within this of the autopilot's time are its clock


@dataclass(frozen=True)
class CompanionOptions:
    """Everything one companion run needs (the CLI fills it from flags).

    frame_clock : "auto", "autopilot" (SITL: stamps are autopilot time), "local"
        (CLOCK_MONOTONIC at capture; ATTITUDE mapped with TIMESYNC) or "replay" (a file: the
        latest attitude is used).
    duration_s : stop after this much frame time (None = run until the camera ends or Ctrl-C).
    heartbeat_timeout_s : give up waiting for the first autopilot heartbeat (0 = wait forever).
    camera_timeout_s : a camera that delivers no frame for this long is an error.
    hold_on_exit : ask for hold when the run ends while commanding (not in dry run).
    stage_stats : write per-stage wall-time sums (JSON) here at the end (benchmarks/bench_e2e.py).
    """

    scenario: Scenario = field(default_factory=Scenario)
    mavlink: str = f"udpin:0.0.0.0:{wire.COMPANION_PORT}"
    camera: str = f"zenoh:{wire.camera_key()}"
    zenoh_connect: str = DEFAULT_ZENOH_CONNECT
    calibration: Calibration | None = None
    autopilot: str = "auto"
    arm: bool = False
    dry_run: bool = False
    signing_key: bytes | None = None
    out: Path | None = None
    duration_s: float | None = None
    frame_clock: str = "auto"
    heartbeat_timeout_s: float = 60.0
    camera_timeout_s: float = 5.0
    hold_on_exit: bool = True
    stage_stats: Path | None = None


@dataclass
class RunSummary:
    """What a run did: frames, setpoints, phases entered (t [s], phase), processing times [ms]."""

    frames: int = 0
    setpoints: int = 0
    rejected_frames: int = 0
    feature_errors: int = 0
    phases: list[tuple[float, str]] = field(default_factory=list)
    proc_ms: list[float] = field(default_factory=list)
    final_phase: str = "waiting"
    frame_clock: str = ""
    reason: str = ""

    def proc_stats(self) -> dict[str, float]:
        if not self.proc_ms:
            return {}
        xs = sorted(self.proc_ms)
        return {"median": statistics.median(xs), "p99": xs[min(len(xs) - 1, int(0.99 * len(xs)))], "max": xs[-1]}


class TargetFeed(Protocol):
    def at(self, stamp_us: int) -> tuple[float, ...] | None: ...

    def close(self) -> None: ...


class ZenohTargetFeed:
    """Target truth from the plant's zenoh key (the paper's Assumption 3; SITL only)."""

    def __init__(self, session: Any, key: str = wire.target_key(), keep: int = 64) -> None:
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._by_stamp: dict[int, tuple[float, ...]] = {}
        self._keep = keep
        self.rejected = 0
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        try:
            stamp, values = wire.unpack_target(sample.payload.to_bytes())
        except ValueError as exc:
            self.rejected += 1
            log.warning("target truth rejected (%d): %s", self.rejected, exc)
            return
        with self._lock:
            self._by_stamp[stamp] = values
            if len(self._by_stamp) > self._keep:
                for k in sorted(self._by_stamp)[: len(self._by_stamp) - self._keep]:
                    del self._by_stamp[k]
            self._arrived.notify_all()

    def wait_for(self, stamp_us: int, timeout_s: float) -> bool:
        """Block until a sample stamped at or after stamp_us is there (at most timeout_s of wall time)."""
        with self._lock:
            return self._arrived.wait_for(lambda: any(k >= stamp_us for k in self._by_stamp), timeout_s)

    def at(self, stamp_us: int) -> tuple[float, ...] | None:
        """The sample stamped exactly stamp_us, else the newest one not after it, else None."""
        with self._lock:
            if stamp_us in self._by_stamp:
                return self._by_stamp[stamp_us]
            older = [k for k in self._by_stamp if k <= stamp_us]
            return self._by_stamp[max(older)] if older else None

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # session already closed
            pass


def nominal_intrinsics(sc: Scenario) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) [px] of the scenario's pinhole camera (f, sensor size, resolution)."""
    w, h = sc.camera.resolution
    f = sc.camera.focal_length
    return f * w / sc.camera.sensor_size[0], f * h / sc.camera.sensor_size[1], w / 2.0, h / 2.0


class Companion:
    """The per-frame pipeline and its state; the I/O objects are injected (see :func:`run`)."""

    def __init__(self, opts: CompanionOptions, client: OffboardClient, camera: CameraSource,
                 target: TargetFeed | None, summary: RunSummary) -> None:
        from companion.detection import ArucoDetector, undistort_points
        from companion.estimator import EstimatorState
        from companion.features import epsilon_desired
        from companion.ibvs import initial_outer_state

        self.opts = opts
        self.sc = opts.scenario
        self.client = client
        self.camera = camera
        self.target = target
        self.summary = summary
        self._undistort = undistort_points
        self._initial_outer = initial_outer_state
        self._new_estimator = EstimatorState
        tg = self.sc.target
        self.detector = ArucoDetector(tg.dictionary, tuple(tg.marker_ids), refine=True)
        self.eps_d = epsilon_desired(tg.board_length, tg.board_width, self.sc.camera.focal_length, self.sc.outer.z_d)
        cal = opts.calibration
        if cal is not None and cal.R_BC is not None:
            self.R_BC: np.ndarray | None = cal.R_BC
        elif any(a != 0.0 for a in self.sc.camera.mount_rpy):
            self.R_BC = rotation_matrix(*self.sc.camera.mount_rpy)
        else:
            self.R_BC = None
        self.params = eng.EngageParams(engage_after=self.sc.companion.engage_after,
                                       lost_keep=self.sc.companion.lost_keep, lost_hold=self.sc.companion.lost_hold,
                                       dry_run=opts.dry_run, arm=opts.arm)
        self.attitude = AttitudeHistory()
        self.velocity = History(3)
        self.frame_clock = opts.frame_clock if opts.frame_clock != "auto" else (
            camera.clock if camera.clock != "auto" else "auto")
        self.abort: str | None = None
        self._warned: set[str] = set()
        self.pump_until_ms: int | None = None
        self.lockstep_misses = 0     # autopilot clock: frames computed without their own data
        self.stages = StageTimer() if opts.stage_stats is not None else OFF
        self._reset_run_state()

    def _reset_run_state(self) -> None:
        self.engage = eng.initial_state()
        self.outer_state = self._initial_outer(self.sc.outer)
        self.estimator = self._new_estimator()
        # The feature acceleration the last outer-loop output imposes (zeta'' = -e''), fed to the
        # estimator as its model input; without it the estimate lags and the loop diverges.
        self.zeta_ddot_model = None
        self.prev_psi: float | None = None
        self.prev_stamp_us: int | None = None
        self.last_detection = None
        self.last_sp: tuple[float, float, float, float] | None = None
        self.last_kappa: tuple[float, float, float, float] = (math.nan,) * 4
        self.waiting_for = ""

    def warn_once(self, key: str, msg: str, *args: object) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(msg, *args)

    # -- MAVLink input ------------------------------------------------------------------------

    def pump(self) -> None:
        """Drain MAVLink; ATTITUDE and LOCAL_POSITION_NED go into the histories on the frame clock.

        On the autopilot clock (SITL lockstep) only up to the telemetry of the frame being
        processed (``pump_until_ms``): what the plant sent after that frame waits for the next one.
        """
        for msg in self.client.poll(until_ms=self.pump_until_ms):
            mtype = msg.get_type()
            if mtype == "ATTITUDE":
                t = self._to_frame_clock(msg.time_boot_ms)
                if t is not None:
                    self.attitude.add(AttitudeSample(t, msg.roll, msg.pitch, msg.yaw, msg.rollspeed,
                                                     msg.pitchspeed, msg.yawspeed))
            elif mtype == "LOCAL_POSITION_NED":
                t = self._to_frame_clock(msg.time_boot_ms)
                if t is not None:
                    self.velocity.add(t, (msg.vx, msg.vy, msg.vz))

    def _to_frame_clock(self, time_boot_ms: int) -> float | None:
        t_ap = time_boot_ms / 1000.0
        if self.frame_clock in ("autopilot", "auto", "replay"):
            return t_ap  # "auto" is resolved at the first frame against these times
        ts = self.client.timesync
        return ts.autopilot_to_local_s(t_ap) if ts.valid else time.monotonic()

    # -- frames -------------------------------------------------------------------------------

    def next_frame(self, stop: threading.Event) -> Frame | None:
        """The next frame, pumping MAVLink while waiting; None at the end of the stream or on stop."""
        waited = 0.0
        st = self.stages
        while not stop.is_set():
            st.lap("setpoint_to_next_frame")
            self.pump()
            st.lap("mavlink_rx")
            try:
                frame = self.camera.read(POLL_SLICE_S)
                st.lap("wait_frame")
                return frame
            except CameraError as exc:
                waited += POLL_SLICE_S
                if waited >= self.opts.camera_timeout_s:
                    raise CameraError(f"{exc} (no frame for {self.opts.camera_timeout_s:g} s)") from None
        return None

    def _resolve_clock(self, frame: Frame) -> None:
        if self.frame_clock != "auto":
            return
        t = frame.stamp_us * 1e-6
        latest = self.attitude.latest()
        if latest is not None:
            self.frame_clock = "autopilot" if abs(t - latest.t) < CLOCK_MATCH_S else "local"
        else:
            self.frame_clock = "local" if abs(t - time.monotonic()) < CLOCK_MATCH_S else "autopilot"
        if self.frame_clock == "local":
            self.attitude = AttitudeHistory()  # the samples so far were on the autopilot clock
            self.velocity = History(3)
        log.info("frame clock: %s (first stamp %.3f s)", self.frame_clock, t)

    def _attitude_at(self, t: float) -> AttitudeSample | None:
        if self.frame_clock == "replay":
            return self.attitude.latest()
        if self.frame_clock == "autopilot":
            if not self._wait_for(lambda: (s := self.attitude.latest()) is not None and s.t >= t - 5e-4):
                self._missed("ATTITUDE", t, ATTITUDE_WAIT_S)
        sample = self.attitude.at(t, max_gap_s=0.1)
        if sample is None:
            sample = self.attitude.latest()
            if sample is not None:
                self.warn_once("att_gap", "no ATTITUDE near frame time %.3f s (latest %.3f s): using the latest",
                               t, sample.t)
        return sample

    def _wait_for(self, ready: Any) -> bool:
        """Pump MAVLink until ready() (at most ATTITUDE_WAIT_S of wall time); True if ready.

        The plant sends the telemetry of t_k (ATTITUDE, LOCAL_POSITION_NED) before frame k, but
        the datagrams may trail the zenoh frame a little; in lockstep the frame must be computed
        from exactly that telemetry, or two runs could differ.
        """
        deadline = time.monotonic() + ATTITUDE_WAIT_S
        self.pump()   # what is already in the socket counts, however late this thread runs
        while not ready():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            self.client.wait_readable(remaining)  # wakes as soon as a datagram is there
            self.pump()
        return True

    def _velocity_at(self, t: float) -> tuple[float, ...] | None:
        """LOCAL_POSITION_NED velocity at frame time t (waits for the frame's sample on the
        autopilot clock when the plant streams it at least at the frame rate)."""
        if self.frame_clock == "autopilot" and self.sc.autopilot.position_hz >= self.sc.rates.outer_hz:
            if not self._wait_for(lambda: (s := self.velocity.latest()) is not None and s[0] >= t - 5e-4):
                self._missed("LOCAL_POSITION_NED", t, ATTITUDE_WAIT_S)
        return self.velocity.at(t, max_gap_s=0.1)

    def _target_at(self, stamp_us: int) -> tuple[float, ...] | None:
        """Target truth at the frame stamp; on the autopilot clock waits (at most
        autopilot.lockstep_timeout of wall time) for the sample published with the frame
        (another zenoh key, so it may arrive well after it on a loaded machine)."""
        wait = getattr(self.target, "wait_for", None)
        if self.frame_clock == "autopilot" and wait is not None:
            bound_s = self.sc.autopilot.lockstep_timeout
            if not wait(stamp_us, bound_s):
                self._missed("target truth", stamp_us * 1e-6, bound_s)
        return self.target.at(stamp_us)

    def _missed(self, what: str, t: float, waited_s: float) -> None:
        """A lockstep wait ran out: frame t is computed from older data (logged, counted)."""
        self.lockstep_misses += 1
        n = self.lockstep_misses
        if n <= 10 or n % 100 == 0:
            log.warning("lockstep: no %s for the frame at t = %.3f s after %.3f s of wall time; "
                        "using the latest (%d so far)", what, t, waited_s, n)

    def _intrinsics(self, frame: Frame) -> tuple[float, float, float, float]:
        cal = self.opts.calibration
        if cal is not None:
            return cal.fx, cal.fy, cal.cx, cal.cy
        if frame.intrinsics is not None and frame.intrinsics[0] > 0 and frame.intrinsics[1] > 0:
            return frame.intrinsics
        self.warn_once("intr", "no intrinsics in the frames and no --calibration: using the scenario's pinhole camera")
        return nominal_intrinsics(self.sc)

    def process(self, frame: Frame) -> None:
        """One frame: features, engage decision, setpoint, IBVS signals."""
        from companion.estimator import estimator_step
        from companion.features import compute_features
        from companion.ibvs import outer_loop, relative_motion_truth
        from companion.setpoint import apply_safety_limits

        sc = self.sc
        self._resolve_clock(frame)
        if self.prev_stamp_us is not None and frame.stamp_us <= self.prev_stamp_us:
            if frame.stamp_us == self.prev_stamp_us and self.last_sp is not None:
                self._send_setpoint(frame, self.last_sp)  # a re-published frame: answer it again
                return
            log.warning("frame stamp went back from %d to %d us (publisher restarted): starting over",
                        self.prev_stamp_us, frame.stamp_us)
            self.client.reset_bound()
            self.summary.rejected_frames += 1
            self._reset_run_state()
            self.attitude = AttitudeHistory()
            self.velocity = History(3)
        t = frame.stamp_us * 1e-6
        if self.frame_clock == "autopilot":
            self.pump_until_ms = frame.stamp_us // 1000
        dt = (frame.stamp_us - self.prev_stamp_us) * 1e-6 if self.prev_stamp_us is not None else 1.0 / sc.rates.outer_hz
        self.prev_stamp_us = frame.stamp_us

        st = self.stages
        st.lap("frame_misc")
        att = self._attitude_at(t)
        st.lap("wait_attitude")
        if att is None:
            self.warn_once("no_att", "no ATTITUDE from the autopilot yet: hovering level, no features")
        roll, pitch, yaw = (att.roll, att.pitch, att.yaw) if att is not None else (0.0, 0.0, 0.0)
        psi_dot = euler_rates(roll, pitch, att.rollspeed, att.pitchspeed, att.yawspeed)[2] if att else 0.0

        # Search around the last frame's markers; the detector falls back to the whole frame
        # whenever that region misses one.
        det = self.detector.detect_tracked(frame.image, self.last_detection)
        self.last_detection = det
        st.lap("detection")
        feats = None
        points = None
        if det.count == 4 and att is not None:
            points = det.centres_px
            cal = self.opts.calibration
            if cal is not None and cal.has_distortion:
                points = self._undistort(points, cal.camera_matrix, cal.dist_coeffs)
            fx, fy, cx, cy = self._intrinsics(frame)
            try:
                feats = compute_features(points, roll, pitch, fx=fx, fy=fy, cx=cx, cy=cy,
                                         focal_length=sc.camera.focal_length, epsilon_d=self.eps_d,
                                         R_BC=self.R_BC, previous_psi=self.prev_psi)
            except (ValueError, FrameError) as exc:
                self.summary.feature_errors += 1
                log.warning("frame %d: features rejected (%d so far): %s", frame.seq, self.summary.feature_errors, exc)
        visible = feats is not None

        motion = None
        if visible:
            self.prev_psi = feats.zeta[3]
            if sc.outer.target_motion == "estimate":
                self.estimator, motion = estimator_step(self.estimator, feats.zeta, psi_dot, t,
                                                        sc.companion.estimator_bandwidth, z_d=sc.outer.z_d, psi=yaw,
                                                        zeta_ddot_model=self.zeta_ddot_model)
            elif self.target is None:
                self.warn_once("truth", "target_motion = truth but no target truth feed: not tracking")
            else:
                tgt = self._target_at(frame.stamp_us)
                vel = self._velocity_at(t)
                if tgt is None or vel is None:
                    self.warn_once("truth", "truth target motion: no %s yet; hovering",
                                   "target truth" if tgt is None else "LOCAL_POSITION_NED")
                else:
                    motion = relative_motion_truth(vel, yaw, psi_dot, tgt[3:6], tgt[6:9], tgt[10], 0.0)

        st.lap("features_motion")
        before = self.engage.phase
        self.engage, dec = eng.engage_step(self.engage, eng.EngageInputs(t, visible and motion is not None,
                                                                         self.client.view(), self.abort), self.params)
        if not self.summary.phases:
            self.summary.phases.append((t, before))
        if self.engage.phase != before:
            self.summary.phases.append((t, self.engage.phase))
            log.info("t=%.3f s: %s -> %s", t, before, self.engage.phase)
        if dec.waiting_for != self.waiting_for:
            if dec.waiting_for:
                log.info("t=%.3f s: waiting for %s", t, dec.waiting_for)
            self.waiting_for = dec.waiting_for

        if dec.reset_controller:
            self.outer_state = self._initial_outer(sc.outer)
        out = None
        law_ok = False
        self.zeta_ddot_model = None  # used above for this frame; set again only by a law output
        if dec.setpoint == "track" and motion is not None:
            try:
                out, self.outer_state = outer_loop(feats.zeta, motion, self.outer_state, sc.outer, sc.vehicle,
                                                   roll, pitch, dt)
                self.zeta_ddot_model = tuple(-x for x in out.e_ddot_cmd)
                r_d, p_d, thrust, _limited = apply_safety_limits(out.roll_d, out.pitch_d, out.thrust,
                                                                 sc.companion, sc.vehicle)
                law_ok = True
            except (ValueError, FrameError) as exc:
                # A law that cannot produce a finite command is an abort: hover now, hold next frame.
                out = None
                self.abort = f"outer loop failed at t={t:.3f} s: {exc}"
                log.error("%s", self.abort)
        st.lap("engage_law")
        if law_ok:
            sp = (r_d, p_d, out.yaw_d, thrust)
            self.last_kappa = (*motion.kappa, motion.kappa_psi)
        elif dec.setpoint == "keep" and self.last_sp is not None:
            sp = self.last_sp
        else:
            sp = (0.0, 0.0, yaw, sc.vehicle.mass * sc.vehicle.gravity)
        # Requests go out just before this frame's setpoint: a lockstep plant waiting for the
        # setpoint has then also received the command (same link, in order).
        for sev, text in dec.messages:
            (log.warning if sev <= eng.WARNING else log.info)("t=%.3f s: %s", t, text)
            self.client.send_statustext(sev, text)
        if dec.request in ("offboard", "hold"):
            self.client.request_mode(dec.request)
        elif dec.request == "arm":
            self.client.arm()
        self._send_setpoint(frame, sp)
        proc_ms = (time.monotonic() - frame.received_s) * 1e3
        st.lap("mavlink_setpoint")
        self.summary.proc_ms.append(proc_ms)
        self._send_signals(frame, t, feats, out, sp, det.count, proc_ms)
        st.lap("mavlink_signals")
        st.frame()

    def _send_setpoint(self, frame: Frame, sp: tuple[float, float, float, float]) -> None:
        from companion.setpoint import attitude_quaternion, thrust_normalised

        c = self.sc.companion
        q = attitude_quaternion(sp[0], sp[1], sp[2])
        thrust_norm = thrust_normalised(sp[3], self.sc.vehicle, c.thrust_mapping, c.hover_thrust)
        self.client.send_attitude_target(frame.stamp_us // 1000, q, thrust_norm)
        self.last_sp = sp
        self.summary.setpoints += 1

    def _send_signals(self, frame: Frame, t: float, feats: Any, out: Any, sp: tuple[float, float, float, float],
                      markers: int, proc_ms: float) -> None:
        v: dict[str, float] = {"t": t, "markers_seen": markers, "proc_ms": proc_ms, "thrust": sp[3],
                               "roll_d": sp[0], "pitch_d": sp[1], "yaw_d": sp[2], "state": self.engage.index}
        if feats is not None:
            for i, (u, n) in enumerate(feats.points_virtual[:4], start=1):
                v[f"u{i}"], v[f"n{i}"] = u, n
            for name, val in zip(("x", "y", "z", "psi"), feats.zeta):
                v[f"zeta_{name}"] = val
        if out is not None:
            for prefix, vals in (("e", out.e), ("e_dot", out.e_dot), ("sigma", out.sigma), ("k", out.k)):
                for name, val in zip(("x", "y", "z", "psi"), vals):
                    v[f"{prefix}_{name}"] = val
            for name, val in zip(("x", "y", "z", "psi"), self.last_kappa):
                v[f"kappa_{name}"] = val
        self.client.send_debug_array(wire.IBVS, frame.stamp_us, v)


def _write_scenario(out: Path, sc: Scenario) -> None:
    text = dump_scenario(sc)
    path = out / "scenario.toml"
    if not path.exists():
        path.write_text(text)
    elif path.read_text() != text:
        (out / "companion-scenario.toml").write_text(text)
        log.info("%s differs from this companion's scenario: wrote companion-scenario.toml", path)


def run(opts: CompanionOptions, *, camera: CameraSource | None = None, target: TargetFeed | None = None,
        stop: threading.Event | None = None, clock: Any = time.monotonic) -> RunSummary:
    """Run the companion until --duration of frame time, the end of the camera stream, or ``stop``.

    ``camera`` / ``target`` replace the --camera source and the zenoh target feed (tests feed
    frames in-process). Ctrl-C ends the run cleanly. Raises LinkTimeout (no heartbeat),
    CameraError (camera missing or silent) or ConfigError.
    """
    stop = stop or threading.Event()
    summary = RunSummary()
    handler: logging.Handler | None = None
    if opts.out is not None:
        opts.out.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(opts.out / "companion.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        logging.getLogger().addHandler(handler)
        if logging.getLogger().level > logging.INFO or logging.getLogger().level == logging.NOTSET:
            logging.getLogger().setLevel(logging.INFO)
        _write_scenario(opts.out, opts.scenario)
    link = LinkConfig(url=opts.mavlink, autopilot=opts.autopilot, signing_key=opts.signing_key,
                      tlog_path=None if opts.out is None else opts.out / "companion.tlog")
    client = OffboardClient(link, clock=clock)
    session = None
    own_camera = camera is None
    comp: Companion | None = None
    try:
        # The camera first: a missing one is an error within seconds, autopilot or not. The target
        # truth key is subscribed before the camera key, so a publisher that sees the camera
        # subscriber (and sends frame 0 with its target sample) already sees the target one.
        truth = target is None and opts.scenario.outer.target_motion == "truth"
        if camera is None:
            needs_zenoh = opts.camera.startswith("zenoh:") or truth
            if needs_zenoh:
                session = open_zenoh(connect=opts.zenoh_connect)
            if truth:
                target = ZenohTargetFeed(session)
            live = not (opts.camera.startswith("zenoh:") or opts.camera.startswith("file:"))
            camera = open_camera(opts.camera, zenoh_connect=opts.zenoh_connect, session=session,
                                 pace=opts.camera.startswith("file:"), latest_only=live)
            log.info("camera %s open", camera.name)
        if target is None and truth:
            if session is None:
                session = open_zenoh(connect=opts.zenoh_connect)
            target = ZenohTargetFeed(session)
        client.open()
        client.wait_heartbeat(opts.heartbeat_timeout_s if opts.heartbeat_timeout_s > 0 else math.inf)
        log.info("autopilot: %s, armed %s, mode %s", client.personality, client.armed, client.mode()[1])
        abort = None
        if client.personality == "ardupilot" and not opts.dry_run:
            value = client.read_param("GUID_OPTIONS")
            abort = check_guided_options(value)
            if abort:
                log.error("%s", abort)
                client.send_statustext(eng.ERROR, "companion: GUID_OPTIONS bit 3 off, not engaging"
                                       if value is not None else "companion: GUID_OPTIONS unreadable")
            else:
                log.info("GUID_OPTIONS = %d: thrust is thrust (bit 3 set)", int(value))
        comp = Companion(opts, client, camera, target, summary)
        comp.abort = abort
        t_first: float | None = None
        while not stop.is_set():
            frame = comp.next_frame(stop)
            if frame is None:
                summary.reason = "camera stream ended" if not stop.is_set() else "stopped"
                break
            if t_first is None:
                t_first = frame.stamp_us * 1e-6
                comp.stages.start()  # waiting for the plant's first frame is not loop time
            if opts.duration_s is not None and frame.stamp_us * 1e-6 - t_first >= opts.duration_s:
                summary.reason = "duration reached"
                break
            summary.frames += 1
            comp.process(frame)
        else:
            summary.reason = summary.reason or "stopped"
    except KeyboardInterrupt:
        summary.reason = "interrupted"
        log.info("interrupted: stopping")
    except (CameraError, LinkTimeout) as exc:
        # Logged here, while companion.log is still attached, then raised for the exit code.
        summary.reason = f"{'camera' if isinstance(exc, CameraError) else 'autopilot link'} failed: {exc}"
        log.error("%s", exc)
        raise
    finally:
        if comp is not None:
            summary.final_phase = comp.engage.phase
            summary.frame_clock = comp.frame_clock
            commanding = comp.engage.phase in ("engaging", "tracking", "lost_keep", "lost_hover")
            if commanding and opts.hold_on_exit and not opts.dry_run and client.personality:
                log.info("companion stopping while commanding: requesting hold")
                client.send_statustext(eng.WARNING, "companion stopping: requesting hold")
                client.request_mode("hold")
                deadline = time.monotonic() + 1.0
                while client.pending_commands and time.monotonic() < deadline:
                    client.poll()
                    time.sleep(0.005)
            stats = summary.proc_stats()
            if opts.stage_stats is not None and comp.stages.enabled:
                det = comp.detector
                comp.stages.write(opts.stage_stats, roi_hits=det.roi_hits, roi_fallbacks=det.roi_fallbacks,
                                  roi_fast=det.roi_fast, uniform_frames=det.uniform_frames,
                                  mavlink_skipped=client.skipped,
                                  **{f"frame_to_setpoint_ms_{k}": v for k, v in stats.items()})
            if stats:
                log.info("processing time per frame: median %.2f ms, p99 %.2f ms, max %.2f ms over %d frames",
                         stats["median"], stats["p99"], stats["max"], len(summary.proc_ms))
        if own_camera and camera is not None:
            camera.close()
        if target is not None and isinstance(target, ZenohTargetFeed):
            target.close()
        if session is not None:
            session.close()
        client.close()
        # Last line of companion.log, so it is written before the file handler goes.
        log.info("companion finished: %s (%d frames, %d setpoints, final phase %s)", summary.reason,
                 summary.frames, summary.setpoints, summary.final_phase)
        if handler is not None:
            logging.getLogger().removeHandler(handler)
            handler.close()
    return summary


# ------------------------------------------------------------------------------------------
# CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper", help="scenario name or TOML file (default: paper)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set companion.engage_after=1.0 (repeatable)")
    p.add_argument("--mavlink", default=f"udpin:0.0.0.0:{wire.COMPANION_PORT}",
                   help="pymavlink connection string or serial:DEVICE:BAUD (default: %(default)s)")
    p.add_argument("--camera", default=f"zenoh:{wire.camera_key()}",
                   help="zenoh:KEY, v4l2:/dev/videoN or an index, file:PATH, or an rtsp:// / udp:// URL "
                        "(default: %(default)s)")
    p.add_argument("--zenoh-connect", default=DEFAULT_ZENOH_CONNECT, metavar="ENDPOINT",
                   help="zenoh endpoint of the frame publisher (default: %(default)s)")
    p.add_argument("--calibration", type=Path, metavar="FILE",
                   help="OpenCV camera calibration (YAML/XML FileStorage or JSON), optional R_BC / mount_rpy")
    p.add_argument("--target-motion", choices=("truth", "estimate"),
                   help="relative motion: truth (SITL target key) or estimate (from the image); "
                        "default: the scenario's outer.target_motion")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default="auto",
                   help="autopilot personality (default: learn it from the heartbeat)")
    p.add_argument("--arm", action="store_true", help="arm the vehicle when it is disarmed at engage time")
    p.add_argument("--dry-run", action="store_true", help="compute and log everything, never request offboard")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key file (32-byte key as 64 hex characters)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write companion.tlog, companion.log, scenario.toml here")
    p.add_argument("--duration", type=float, metavar="S", help="stop after this much frame time [s]")
    p.add_argument("--frame-clock", choices=("auto", "autopilot", "local", "replay"), default="auto",
                   help="what frame stamps mean (default: decided from the source and the autopilot's time)")
    p.add_argument("--heartbeat-timeout", type=float, default=60.0, metavar="S",
                   help="give up if no autopilot heartbeat arrives within S seconds (0 = wait forever)")
    p.add_argument("--camera-timeout", type=float, default=5.0, metavar="S",
                   help="a camera silent for S seconds is an error (default: %(default)s)")
    p.add_argument("--stage-stats", type=Path, default=None, metavar="FILE",
                   help="write per-stage wall-time sums of the frame loop here (JSON; benchmarks/bench_e2e.py)")
    add_cv_threads_argument(p)


def options_from_args(args: argparse.Namespace) -> CompanionOptions:
    overrides = list(args.overrides)
    if args.target_motion:
        overrides.append(f"outer.target_motion={args.target_motion}")
    sc = load_scenario(args.scenario, overrides)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration {args.duration!r} must be a positive number of seconds")
    cal = load_calibration(args.calibration) if args.calibration else None
    if cal is not None and cal.image_size is not None and tuple(cal.image_size) != tuple(sc.camera.resolution):
        log.warning("calibration %s is for %dx%d, the scenario camera is %dx%d", cal.source, *cal.image_size,
                    *sc.camera.resolution)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    return CompanionOptions(scenario=sc, mavlink=args.mavlink, camera=args.camera, zenoh_connect=args.zenoh_connect,
                            calibration=cal, autopilot=args.autopilot,
                            arm=args.arm, dry_run=args.dry_run, signing_key=key, out=args.out,
                            duration_s=args.duration, frame_clock=args.frame_clock,
                            heartbeat_timeout_s=args.heartbeat_timeout, camera_timeout_s=args.camera_timeout,
                            stage_stats=getattr(args, "stage_stats", None))


def main(args: argparse.Namespace) -> int:
    set_cv_threads(getattr(args, "cv_threads", 1))
    opts = options_from_args(args)

    def _term(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _term)
    try:
        summary = run(opts)
    except LinkTimeout:
        return 3  # logged by run()
    except CameraError:
        return 4
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0 if summary.reason in ("duration reached", "camera stream ended", "interrupted", "stopped") else 1
