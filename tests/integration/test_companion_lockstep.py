"""The companion's side of lockstep: a frame is computed from its own data however late it comes.

On the autopilot clock (SITL lockstep) the plant publishes the target truth of frame k on its
zenoh key just after frame k, and on a loaded machine the subscriber thread may deliver it
tens of milliseconds after the frame. The companion must then wait for that sample (bounded
by autopilot.lockstep_timeout), not compute the frame from the previous one: that made two
runs with the same seed differ in the last digits of the relative motion (kappa) and, from
there, in LOCAL_POSITION_NED. A wait that does run out is logged ("lockstep: no target truth
for the frame at t = ...") so the determinism test can tell where lockstep was lost.
"""

from __future__ import annotations

import logging
import threading
import time

import pytest

from companion.app import CompanionOptions, RunSummary, ZenohTargetFeed
from companion.pipeline import Companion
from flightcore import wire
from flightcore.config import load_scenario

pytestmark = pytest.mark.integration

LATE_S = 0.12        # how late the frame's sample arrives [s of wall time]: > the old 20 ms bound


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample:
    def __init__(self, stamp_us: int, values: tuple[float, ...]) -> None:
        self.payload = _Payload(wire.pack_target(stamp_us, values))


class _Session:
    """A zenoh session stand-in: the test calls the subscriber callback itself, on a thread,
    as zenoh does."""

    def __init__(self) -> None:
        self.callback = None

    def declare_subscriber(self, key, callback):
        self.callback = callback
        return self

    def undeclare(self) -> None:
        pass


class _Camera:
    clock = "autopilot"


def _target(k: int) -> tuple[float, ...]:
    """Target truth of frame k: distinct in every field (x y z, v, a, yaw, yaw rate)."""
    return tuple(float(i) + 0.001 * k for i in range(11))


def _companion(sc, feed) -> Companion:
    opts = CompanionOptions(scenario=sc, frame_clock="autopilot")
    return Companion(opts, client=None, camera=_Camera(), target=feed, summary=RunSummary())


def test_a_late_target_sample_is_waited_for_not_replaced_by_the_previous_one(caplog):
    caplog.set_level(logging.WARNING, logger="companion.pipeline")
    sc = load_scenario("paper")
    assert sc.autopilot.lockstep_timeout > 10 * LATE_S
    session = _Session()
    feed = ZenohTargetFeed(session)
    comp = _companion(sc, feed)
    session.callback(_Sample(20_000, _target(1)))          # frame 1's sample came in time
    assert comp._target_at(20_000) == pytest.approx(_target(1), abs=0)
    # frame 2's sample trails its frame by LATE_S (the zenoh thread ran late)
    late = threading.Timer(LATE_S, session.callback, args=(_Sample(40_000, _target(2)),))
    t0 = time.monotonic()
    late.start()
    try:
        got = comp._target_at(40_000)
    finally:
        late.join()
    waited = time.monotonic() - t0
    assert got == pytest.approx(_target(2), abs=0), "frame 2 computed from frame 1's target truth"
    assert LATE_S * 0.9 <= waited < sc.autopilot.lockstep_timeout
    assert comp.lockstep_misses == 0
    assert not [r for r in caplog.records if r.getMessage().startswith("lockstep:")]
    feed.close()


def test_a_target_sample_that_never_comes_is_a_logged_loss_of_lockstep(caplog):
    caplog.set_level(logging.WARNING, logger="companion.pipeline")
    sc = load_scenario("paper", ["autopilot.lockstep_timeout=0.05"])
    session = _Session()
    feed = ZenohTargetFeed(session)
    comp = _companion(sc, feed)
    session.callback(_Sample(20_000, _target(1)))
    got = comp._target_at(40_000)                           # frame 2's sample never arrives
    assert got == pytest.approx(_target(1), abs=0)          # the newest one before it
    assert comp.lockstep_misses == 1
    [msg] = [r.getMessage() for r in caplog.records if r.getMessage().startswith("lockstep:")]
    assert msg.startswith("lockstep: no target truth for the frame at t = 0.040 s after 0.050 s")
    feed.close()
