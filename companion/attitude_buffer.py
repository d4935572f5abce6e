"""Attitude (and velocity) history with interpolation at a frame's time stamp; TIMESYNC offset.

Pure code: no sockets, no clock reads. Times arrive as arguments, in seconds of the *frame
clock* (the clock the camera stamps frames with):

* SITL: the plant stamps frames with simulation time and ATTITUDE.time_boot_ms is the same
  clock, so samples go in at ``time_boot_ms / 1000``.
* A drone: frames are stamped at capture with the companion's CLOCK_MONOTONIC; autopilot
  times are mapped onto it with the TIMESYNC offset (:class:`TimesyncEstimate`), so the roll
  and pitch used for the virtual camera (Eq. (12)-(13)) are those at the instant of capture.

:class:`History` keeps a bounded, strictly time-ordered list of float tuples and interpolates
linearly between the two samples around a query time; angle components are interpolated
along the shorter arc. Queries outside the covered span return the nearest end sample if it
is within ``max_gap_s``, else None.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from flightcore.frames import wrap_angle


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """Attitude at time t [s, frame clock]: Euler ZYX (roll, pitch, yaw) [rad], body rates [rad/s]."""

    t: float
    roll: float
    pitch: float
    yaw: float
    rollspeed: float = 0.0
    pitchspeed: float = 0.0
    yawspeed: float = 0.0


class History:
    """Bounded time series of fixed-length float tuples with linear interpolation.

    Parameters
    ----------
    width : number of values per sample.
    angles : indices of values that are angles [rad] (wrap-aware interpolation).
    horizon_s : samples older than the newest minus this are dropped.
    max_samples : hard cap on the number of samples kept.
    """

    def __init__(self, width: int, angles: tuple[int, ...] = (), horizon_s: float = 5.0,
                 max_samples: int = 2048) -> None:
        if width < 1 or horizon_s <= 0 or max_samples < 2:
            raise ValueError(f"History(width={width}, horizon_s={horizon_s}, max_samples={max_samples})")
        self.width = width
        self.angles = frozenset(angles)
        self.horizon_s = horizon_s
        self.max_samples = max_samples
        self._t: list[float] = []
        self._v: list[tuple[float, ...]] = []
        self.rejected = 0

    def __len__(self) -> int:
        return len(self._t)

    @property
    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) sample time [s], or None when empty."""
        return (self._t[0], self._t[-1]) if self._t else None

    def add(self, t: float, values: tuple[float, ...]) -> bool:
        """Append a sample; reject (count, return False) non-finite, mis-sized or non-increasing ones.

        A sample with the same time as the newest replaces it (a re-sent message).
        """
        if len(values) != self.width or not math.isfinite(t) or not all(math.isfinite(v) for v in values):
            self.rejected += 1
            return False
        vals = tuple(float(v) for v in values)
        if self._t and t <= self._t[-1]:
            if t == self._t[-1]:
                self._v[-1] = vals
                return True
            self.rejected += 1
            return False
        self._t.append(float(t))
        self._v.append(vals)
        cutoff = t - self.horizon_s
        drop = bisect.bisect_left(self._t, cutoff)
        drop = max(drop, len(self._t) - self.max_samples)
        if drop > 0:
            del self._t[:drop]
            del self._v[:drop]
        return True

    def latest(self) -> tuple[float, tuple[float, ...]] | None:
        return (self._t[-1], self._v[-1]) if self._t else None

    def at(self, t: float, max_gap_s: float = 0.1) -> tuple[float, ...] | None:
        """Values at time t [s]: interpolated inside the span, the end sample within max_gap_s outside."""
        if not self._t or not math.isfinite(t):
            return None
        if t <= self._t[0]:
            return self._v[0] if self._t[0] - t <= max_gap_s else None
        if t >= self._t[-1]:
            return self._v[-1] if t - self._t[-1] <= max_gap_s else None
        i = bisect.bisect_right(self._t, t)
        t0, t1 = self._t[i - 1], self._t[i]
        v0, v1 = self._v[i - 1], self._v[i]
        if t1 - t0 > 2.0 * max_gap_s and min(t - t0, t1 - t) > max_gap_s:
            return None  # a hole in the stream: neither neighbour is close enough
        w = (t - t0) / (t1 - t0)
        out = []
        for k in range(self.width):
            a, b = v0[k], v1[k]
            if k in self.angles:
                val = a + w * wrap_angle(b - a)
                out.append(val if -math.pi <= val < math.pi else wrap_angle(val))
            else:
                out.append(a + w * (b - a))
        return tuple(out)


class AttitudeHistory:
    """ATTITUDE samples on the frame clock; :meth:`at` gives the attitude at a frame stamp."""

    def __init__(self, horizon_s: float = 5.0, max_samples: int = 2048) -> None:
        self._h = History(6, angles=(0, 1, 2), horizon_s=horizon_s, max_samples=max_samples)

    def __len__(self) -> int:
        return len(self._h)

    @property
    def rejected(self) -> int:
        return self._h.rejected

    def add(self, s: AttitudeSample) -> bool:
        return self._h.add(s.t, (s.roll, s.pitch, s.yaw, s.rollspeed, s.pitchspeed, s.yawspeed))

    def latest(self) -> AttitudeSample | None:
        last = self._h.latest()
        return None if last is None else AttitudeSample(last[0], *last[1])

    def at(self, t: float, max_gap_s: float = 0.1) -> AttitudeSample | None:
        v = self._h.at(t, max_gap_s)
        return None if v is None else AttitudeSample(t, *v)


# ------------------------------------------------------------------------------------------
# TIMESYNC


@dataclass(frozen=True, slots=True)
class TimesyncEstimate:
    """Offset of the autopilot clock against the local clock.

    offset_ns : autopilot time - local time [ns] (NaN until the first accepted exchange).
    rtt_ns : round-trip time of the last accepted exchange [ns].
    samples : accepted exchanges; rejected : exchanges dropped for a long round trip.
    """

    offset_ns: float = math.nan
    rtt_ns: float = math.nan
    samples: int = 0
    rejected: int = 0

    @property
    def valid(self) -> bool:
        return self.samples > 0

    def autopilot_to_local_s(self, t_autopilot_s: float) -> float:
        """An autopilot time [s] on the local clock [s] (NaN while not valid)."""
        return t_autopilot_s - self.offset_ns * 1e-9


def timesync_update(est: TimesyncEstimate, tc1_ns: int, ts1_ns: int, now_ns: int,
                    alpha: float = 0.1, max_rtt_ns: float = 10e6) -> TimesyncEstimate:
    """Fold one TIMESYNC exchange into the estimate (MAVLink timesync protocol).

    We sent ``ts1 = local time`` at ts1_ns; the autopilot answered ``tc1 = its time``; the answer
    arrived at now_ns (local). Assuming a symmetric path, offset = tc1 - (ts1 + now) / 2.
    Exchanges with a round trip above max_rtt_ns are rejected (counted); the first accepted one
    sets the offset, later ones move it by the factor alpha.
    """
    rtt = float(now_ns - ts1_ns)
    if rtt < 0 or rtt > max_rtt_ns or tc1_ns <= 0:
        return TimesyncEstimate(est.offset_ns, est.rtt_ns, est.samples, est.rejected + 1)
    offset = float(tc1_ns) - 0.5 * (float(ts1_ns) + float(now_ns))
    new = offset if est.samples == 0 else est.offset_ns + alpha * (offset - est.offset_ns)
    return TimesyncEstimate(new, rtt, est.samples + 1, est.rejected)
