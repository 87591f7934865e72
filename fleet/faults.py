"""Fault-injection models: pure, seeded, I/O-free.

Nothing here reads a clock or touches Zenoh. Every call takes ``now`` in seconds: simulated
time in lockstep runs, the run's wall clock in realtime runs. All times in a spec (delays,
windows, ``kill_at``) are on that same clock.

Times are put on an integer nanosecond grid (``round(t * 1e9)``) before any comparison; a
delivery time ``now + delay + ...`` is summed in seconds and rounded once. That is what makes
lockstep exact: a message offered at ``10 * 0.01`` with a 0.05 s delay is due at ``15 * 0.01``
although ``0.1 + 0.05 != 0.15`` in floating point, and never at tick 14; the same holds for
any tick length (1/60 s included). `FaultyLink.due` allows 1 ns of slack, so float error can
never push a message to the next tick (it may be due at most ~1.5 ns early). Delivery times
that agree to the nanosecond are ties, kept in offer order.

Windows (partitions, outages, frozen spans) are half-open, ``t_start <= now < t_end``;
``t_end`` may be ``inf``.

Randomness: every ``offer`` / ``apply`` makes the same sequence of generator calls whatever
the spec and whatever the outcome, so changing one probability, or switching a fault on,
never shifts the draws behind another decision. Use `rng_for` to get one independent,
reproducible stream per (run seed, link or robot).

The specs (what a link or a sensor does, the process schedule) and their validation are the
scenario's: `fleet.scenario.faultspec`. They are re-exported here for the runtime's callers.
"""

from __future__ import annotations

import heapq
import math
import numbers
import zlib
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy is imported where a stream is made (issue 14: a robot without
    import numpy as np  # faulty links needs none, ~15 MB of its memory)

from fleet.scenario.faultspec import (
    FaultPlan,
    GilbertElliott,
    LinkFaultSpec,
    ProcessFault,
    SensorFaultSpec,
)

__all__ = [
    "QUANTITIES", "FaultPlan", "FaultyLink", "GilbertElliott", "LinkFaultSpec", "ProcessFault",
    "SensorFaultSpec", "SensorFaults", "build_link", "build_sensor", "fault_event", "rng_for",
]

Window = tuple[float, float]
Reading = tuple[float, float, float]

# Order of the sensor quantities, matching the reading tuple (l, psi, beta).
QUANTITIES = ("l", "psi", "beta")


# --- time and randomness -----------------------------------------------------------------


_SLACK_NS = 1


def _to_ns(t: float) -> int:
    return round(t * 1e9)


def _windows_ns(windows: Sequence[Window]) -> tuple[tuple[int, float], ...]:
    # An infinite end stays a float: Python compares int < inf exactly.
    return tuple((_to_ns(a), math.inf if math.isinf(b) else _to_ns(b)) for a, b in windows)


def _in_windows(now_ns: int, windows_ns: Sequence[tuple[int, float]]) -> bool:
    return any(a <= now_ns < b for a, b in windows_ns)


def rng_for(seed: int, name: str) -> np.random.Generator:
    """An independent, reproducible random stream for one (run seed, name).

    Stable across processes and Python runs: the name enters through CRC-32 of its UTF-8
    bytes, never through Python's salted ``hash()``. Give each consumer its own name (the link
    name for a link, ``sensor-faults/<id>`` for a robot's sensor, as `FaultPlan` does).
    """
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    crc = zlib.crc32(name.encode("utf-8"))
    import numpy as np

    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), crc])))


# --- link faults -------------------------------------------------------------------------


class FaultyLink:
    """Applies a `LinkFaultSpec` to the messages of one link, in offer order.

    Put it on one side of a link only (sender or receiver): `offer` each message when it is
    sent (or received), publish (or consume) what `due` returns. Payloads are never copied; a
    duplicate is the same object twice.

    Per `offer` the generator is called exactly as ``rng.random(6)`` then
    ``rng.standard_normal(2)``, whatever the spec and the outcome:
    u0 burst transition, u1 burst loss, u2 Bernoulli loss, u3 duplicate, u4 / u5 reorder of
    the original / the copy, z0 / z1 jitter of the original / the copy.
    Loss causes are checked in the order partition, burst, random; the burst chain steps for
    every offered message, partitioned or not.
    """

    def __init__(self, spec: LinkFaultSpec, rng: np.random.Generator, name: str) -> None:
        self.spec = spec
        self.name = name
        self._rng = rng
        self._partitions_ns = _windows_ns(spec.partitions)
        self._bad = False
        self._queue: list[tuple[int, int, object]] = []
        self._seq = 0
        self.offered = 0
        self.delivered = 0
        self.lost_random = 0
        self.lost_burst = 0
        self.lost_partition = 0
        self.duplicated = 0
        self.reordered = 0

    def offer(self, payload: object, now: float) -> None:
        now_ns = _to_ns(now)
        u = self._rng.random(6)
        z = self._rng.standard_normal(2)
        spec = self.spec
        self.offered += 1

        lost_burst = False
        if spec.burst is not None:
            ge = spec.burst
            lost_burst = bool(u[1] < (ge.loss_bad if self._bad else ge.loss_good))
            if self._bad:
                self._bad = not u[0] < ge.p_bad_to_good
            else:
                self._bad = bool(u[0] < ge.p_good_to_bad)

        if _in_windows(now_ns, self._partitions_ns):
            self.lost_partition += 1
            return
        if lost_burst:
            self.lost_burst += 1
            return
        if u[2] < spec.loss:
            self.lost_random += 1
            return
        self._schedule(payload, now, float(z[0]), float(u[4]))
        if u[3] < spec.duplicate:
            self.duplicated += 1
            self._schedule(payload, now, float(z[1]), float(u[5]))

    def _schedule(self, payload: object, now: float, z: float, u_reorder: float) -> None:
        # Sum in seconds and round once: rounding each term onto the grid separately would
        # make 1/60 + 1/60 land 1 ns after 2/60 and miss its tick.
        at = now + self.spec.delay + abs(z) * self.spec.jitter
        if u_reorder < self.spec.reorder:
            self.reordered += 1
            at += self.spec.reorder_delay
        # The sequence number breaks ties in offer order and keeps payloads out of comparisons.
        heapq.heappush(self._queue, (_to_ns(at), self._seq, payload))
        self._seq += 1

    def due(self, now: float) -> list[object]:
        """Pop every payload due at or before `now`, by delivery time, ties in offer order."""
        # 1 ns of slack: a sum that sits on a half nanosecond may round up while the tick's
        # own time rounds down, and a tick must never miss a message by float error.
        now_ns = _to_ns(now) + _SLACK_NS
        out = []
        while self._queue and self._queue[0][0] <= now_ns:
            out.append(heapq.heappop(self._queue)[2])
        self.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """Delivery time of the next payload (for sleeping in realtime runs), or None.

        Rounded to the nanosecond grid `due` uses: ``due(next_due())`` always returns it.
        """
        return self._queue[0][0] / 1e9 if self._queue else None

    @property
    def pending(self) -> int:
        """Copies scheduled but not yet returned by `due`."""
        return len(self._queue)

    def stats(self) -> dict[str, int]:
        """Counters. After draining: delivered = offered - lost_* + duplicated.

        `reordered` counts held-back copies (a message and its duplicate may both count).
        """
        return {
            "offered": self.offered,
            "delivered": self.delivered,
            "lost_random": self.lost_random,
            "lost_burst": self.lost_burst,
            "lost_partition": self.lost_partition,
            "duplicated": self.duplicated,
            "reordered": self.reordered,
        }


# --- sensor faults -----------------------------------------------------------------------


class SensorFaults:
    """Applies a `SensorFaultSpec` to one robot's readings, one call per tick.

    Per `apply` the generator is called exactly as ``rng.random()`` (dropout) then
    ``rng.standard_normal(3)`` (noise on l, psi, beta), whatever the outcome.
    Precedence: outage, then missing input (None in gives None out), then dropout, then
    frozen, else a fresh reading = reading + bias + noise_std * z.
    """

    def __init__(self, spec: SensorFaultSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self._rng = rng
        self._outages_ns = _windows_ns(spec.outages)
        self._frozen_ns = _windows_ns(spec.frozen)
        self._last: Reading | None = None
        self.calls = 0
        self.fresh = 0
        self.stale = 0
        self.dropped = 0
        self.outage = 0
        self.no_input = 0
        self.frozen_no_data = 0

    def apply(self, reading: Reading | None, now: float) -> Reading | None:
        now_ns = _to_ns(now)
        u = self._rng.random()
        z = self._rng.standard_normal(3)
        self.calls += 1
        if _in_windows(now_ns, self._outages_ns):
            self.outage += 1
            return None
        if reading is None:
            self.no_input += 1
            return None
        if len(reading) != 3:
            raise ValueError(f"reading must be (l, psi, beta), got {reading!r}")
        if u < self.spec.dropout:
            self.dropped += 1
            return None
        if _in_windows(now_ns, self._frozen_ns):
            if self._last is None:
                self.frozen_no_data += 1
            else:
                self.stale += 1
            return self._last
        bias, std = self.spec.bias_reading, self.spec.noise_std_reading
        out = (float(reading[0]) + bias[0] + std[0] * float(z[0]),
               float(reading[1]) + bias[1] + std[1] * float(z[1]),
               float(reading[2]) + bias[2] + std[2] * float(z[2]))
        self._last = out
        self.fresh += 1
        return out

    def stats(self) -> dict[str, int]:
        """calls = outage + no_input + dropped + stale + frozen_no_data + fresh."""
        return {
            "calls": self.calls,
            "fresh": self.fresh,
            "stale": self.stale,
            "dropped": self.dropped,
            "outage": self.outage,
            "no_input": self.no_input,
            "frozen_no_data": self.frozen_no_data,
        }


# --- the plan ----------------------------------------------------------------------------


def build_link(plan: FaultPlan, link_name: str, seed: int) -> FaultyLink | None:
    """A `FaultyLink` on stream rng_for(seed, link_name), or None if no pattern matches."""
    spec = plan.spec_for(link_name)
    return None if spec is None else FaultyLink(spec, rng_for(seed, link_name), link_name)


def build_sensor(plan: FaultPlan, robot: int, seed: int) -> SensorFaults | None:
    """`SensorFaults` on stream rng_for(seed, "sensor-faults/<robot>"), or None."""
    spec = plan.sensor_spec_for(robot)
    return None if spec is None else SensorFaults(spec, rng_for(seed, f"sensor-faults/{robot}"))


# --- events ------------------------------------------------------------------------------


def fault_event(t: float, kind: str, target: str, **params: Any) -> dict[str, Any]:
    """One record for a run's events file: {"t", "kind", "target", "params"}.

    numpy scalars in params become Python numbers so the record serialises as JSON or msgpack.
    """
    # numpy's scalars, known without importing numpy
    plain = {k: v.item() if type(v).__module__ == "numpy" and hasattr(v, "item") else v
             for k, v in params.items()}
    return {"t": float(t), "kind": kind, "target": target, "params": plain}


# --- the process-fault schedule ------------------------------------------------------------

# Scheduled instants compare on the tick grid, not bit for bit.
EPS_T = 1e-9


class ProcessSchedule:
    """When each scheduled process fault falls: the one reading of `faults.processes`.

    The world, the robots and the launcher each carry out their part (a robot kills itself
    at its tick so that the kill falls on the same simulated instant in every run; the world
    kills itself, asks the launcher for restarts, and resumes); all of them ask this object
    when, so that the schedule has one meaning.
    """

    def __init__(self, processes: Sequence[ProcessFault], dt: float) -> None:
        self.dt = dt
        self.robot_faults = [f for f in processes if f.robot_id is not None]
        self.world_faults = [f for f in processes if f.target == "world"]
        self._restarts_requested: set[tuple[int, float]] = set()

    def robot_down(self, robot: int, t: float) -> bool:
        """Whether `robot` is scheduled to be dead at t (killed and not yet restarted)."""
        return any(f.robot_id == robot and f.kill_at - EPS_T <= t < f.down_until - EPS_T
                   for f in self.robot_faults)

    def world_kill_at(self, t: float) -> ProcessFault | None:
        """The world fault whose kill falls on the tick starting at t, if any."""
        for fault in self.world_faults:
            if fault.kill_at - EPS_T <= t < fault.kill_at + self.dt - EPS_T:
                return fault
        return None

    def world_restarts(self) -> list[ProcessFault]:
        """The world faults that restart the world, in the order they fall."""
        return sorted((f for f in self.world_faults if f.restart_at is not None),
                      key=lambda f: f.kill_at)

    def _due(self, t: float) -> list[tuple[int, tuple[int, float]]]:
        due: dict[tuple[int, float], int] = {}
        for f in self.robot_faults:
            if f.robot_id is not None and f.restart_at is not None \
                    and t >= f.restart_at - EPS_T:
                due.setdefault((f.robot_id, f.down_until), f.robot_id)
        return [(robot, key) for key, robot in due.items()
                if key not in self._restarts_requested]

    def restarts_due(self, t: float) -> list[int]:
        """Robots whose restart falls at or before t and was not asked for yet (each once)."""
        due = self._due(t)
        self._restarts_requested.update(key for _, key in due)
        return [robot for robot, _ in due]

    def restart_due(self, t: float) -> bool:
        """Whether `restarts_due(t)` would name a robot (asking asks for nothing)."""
        return bool(self._due(t))

    @staticmethod
    def process_names(processes: Sequence[ProcessFault]) -> set[str]:
        """The launcher's names of the processes a schedule kills ("world", "robot-2")."""
        return {"world" if f.target == "world" else f"robot-{f.robot_id}" for f in processes}
