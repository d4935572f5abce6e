"""Token-bucket rate limits per kind, for STATUSTEXT and log lines under a flood (pure).

A bucket holds at most ``burst`` tokens and gains ``rate_hz`` tokens per second of the time
given to it; an event passes when a whole token is there (and takes it). :func:`take` is the
pure step; :class:`KindLimiter` keeps one bucket per kind and counts what it held back, so a
flood of 2000 PARAM_SETs with different unknown names costs ``burst`` + ``rate_hz`` · duration
STATUSTEXTs instead of 2000 (docs/wire.md §8). Time is the caller's (wall seconds in the plant).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Bucket:
    """tokens : available now; t : the time [s] they were counted at."""

    tokens: float
    t: float


def take(b: Bucket | None, now: float, rate_hz: float, burst: float) -> tuple[bool, Bucket]:
    """(passes, new bucket) for one event at time ``now`` [s]. None = a new, full bucket.
    A clock that goes back adds nothing."""
    if b is None:
        tokens = burst
    else:
        tokens = min(burst, b.tokens + max(0.0, now - b.t) * rate_hz)
    if tokens >= 1.0:
        return True, Bucket(tokens - 1.0, now)
    return False, Bucket(tokens, now)


@dataclass
class KindLimiter:
    """One token bucket per kind (a string such as "param" or "mode").

    rate_hz / burst : the default bucket; overrides : kind -> (rate_hz, burst).
    suppressed : events held back per kind (cumulative).
    """

    rate_hz: float = 1.0
    burst: float = 5.0
    overrides: dict[str, tuple[float, float]] = field(default_factory=dict)
    suppressed: dict[str, int] = field(default_factory=dict)
    _buckets: dict[str, Bucket] = field(default_factory=dict)

    def allow(self, kind: str, now: float) -> bool:
        rate, burst = self.overrides.get(kind, (self.rate_hz, self.burst))
        ok, self._buckets[kind] = take(self._buckets.get(kind), now, rate, burst)
        if not ok:
            self.suppressed[kind] = self.suppressed.get(kind, 0) + 1
        return ok

    @property
    def total_suppressed(self) -> int:
        return sum(self.suppressed.values())
