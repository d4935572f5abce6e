"""A transport wrapper that impairs the companion MAVLink link (model: :mod:`sim.link_impairment`).

:class:`ImpairedLink` has the transport interface the plant's MAVLink endpoint uses
(``send(buf)``, ``recv() -> list[bytes]``, ``fileno()``, ``close()``) and wraps any object with
that interface. Simulation time comes from ``clock_sim`` (the plant loop's current tick).

Downlink (plant -> companion): a datagram sent at sim time s is impaired with key (round(s ms),
first message id, count). Zero-delay copies go out at once; delayed ones only when the plant
loop calls :meth:`release` — right after each lockstep wait at t_k (skyservo/plant.py), when the
companion has answered frame k-1 and cannot still be using telemetry of its time; the plant
then publishes frame k. The companion therefore has every copy due by t_k when frame k comes,
and none due later, in every run.

Uplink (companion -> plant): wall-clock arrival times are not deterministic, so a datagram's
send time is taken from what it carries: the companion answers frame k (stamp t_k) with a
SET_ATTITUDE_TARGET stamped t_k, which lockstep handles at t_{k+1}; every uplink datagram is
sent at (last setpoint stamp seen, this datagram's included) + one camera period and keyed by
that stamp. Before the first setpoint the uplink passes unimpaired (the plant may be holding
simulation time at 0 for the companion). Copies are released by :meth:`recv` once due.
``arrived_stamp_ms`` is the largest setpoint stamp that reached the wrapper, whatever its
fate: the plant's lockstep wait is satisfied by it, so a delayed setpoint does not stall
simulation time and a lost one does not cost a wall-clock timeout.
"""

from __future__ import annotations

from typing import Callable

from sim import link_impairment as li


class ImpairedLink:
    """Wrap ``inner`` (send/recv/fileno/close) with the impairments ``params``.

    period_s : camera period [s of sim time] (1 / rates.outer_hz). clock_sim : current
    simulation time [s].
    """

    def __init__(self, inner, params: li.ImpairmentParams, period_s: float,
                 clock_sim: Callable[[], float]) -> None:
        self.inner = inner
        self.params = params
        self.period_s = period_s
        self.clock_sim = clock_sim
        self.down = li.QueueState()
        self.up = li.QueueState()
        self.arrived_stamp_ms: int | None = None
        self.setpoint_arrivals = 0       # SET_ATTITUDE_TARGET datagrams that reached the wrapper
        self.passed_before_stream = 0    # uplink datagrams passed unimpaired before the first setpoint

    def __getattr__(self, name: str):   # url, name, send_errors, ... of the wrapped transport
        return getattr(self.inner, name)

    # plant -> companion ---------------------------------------------------------------

    def send(self, buf: bytes) -> None:
        now = self.clock_sim()
        if now <= 0.0:   # simulation time 0: the plant may be holding it for the companion
            self.inner.send(buf)
            return
        self.down, out = li.schedule(self.params, self.down, li.Stream.DOWNLINK, bytes(buf), now,
                                     int(round(now * 1000.0)))
        for b in out:
            self.inner.send(b)

    def release(self, now_s: float) -> int:
        """Send every delayed downlink copy due at now_s [s of sim time]; returns how many."""
        self.down, out = li.due(self.down, now_s)
        for b in out:
            self.inner.send(b)
        return len(out)

    # companion -> plant ---------------------------------------------------------------

    def recv(self) -> list[bytes]:
        out: list[bytes] = []
        for data in self.inner.recv():
            stamp = li.setpoint_stamp_ms(data)
            if stamp is not None:
                self.setpoint_arrivals += 1
                if self.arrived_stamp_ms is None or stamp > self.arrived_stamp_ms:
                    self.arrived_stamp_ms = stamp
                key_ms = stamp
            elif self.up.key_ms is not None:
                key_ms = self.up.key_ms
            else:
                self.passed_before_stream += 1
                out.append(data)
                continue
            self.up, now = li.schedule(self.params, self.up, li.Stream.UPLINK, data,
                                       key_ms * 1e-3 + self.period_s, key_ms)
            out.extend(now)
        self.up, released = li.due(self.up, self.clock_sim())
        out.extend(released)
        return out

    def fileno(self) -> int:
        return self.inner.fileno()

    def close(self) -> None:
        self.inner.close()

    def counts(self) -> dict[str, dict[str, int]]:
        """Cumulative counts per direction (see :class:`sim.link_impairment.LinkCounts`)."""
        from dataclasses import asdict

        return {"downlink": asdict(self.down.counts), "uplink": asdict(self.up.counts)}
