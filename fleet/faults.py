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
"""

from __future__ import annotations

import difflib
import fnmatch
import heapq
import math
import re
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from fleet.driver_faults import DriverFault

Window = tuple[float, float]
Reading = tuple[float, float, float]

# Order of the sensor quantities, matching the reading tuple (l, psi, beta).
QUANTITIES = ("l", "psi", "beta")

_ROBOT_TARGET = re.compile(r"robot:(\d+)")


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
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    crc = zlib.crc32(name.encode("utf-8"))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), crc])))


# --- validation helpers ------------------------------------------------------------------


def _join(path: str, key: str) -> str:
    if not path:
        return key
    return f"{path}{key}" if key.startswith("[") else f"{path}.{key}"


def _show(value: Any) -> str:
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value)


def _fail(where: str, path: str, rule: str, value: Any) -> ValueError:
    return ValueError(f"{where}: {path}: {rule}, got {_show(value)}")


def _mapping(value: Any, where: str, path: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise _fail(where, path or "<top>", "must be a mapping", value)
    return value


def _known(value: Mapping[str, Any], allowed: Sequence[str], where: str, path: str) -> None:
    for key in value:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"{where}: {_join(path, str(key))}: unknown key{hint}; "
                             f"allowed keys: {', '.join(sorted(allowed))}")


def _required(value: Mapping[str, Any], key: str, where: str, path: str) -> Any:
    if key not in value:
        raise ValueError(f"{where}: {_join(path, key)}: required key missing")
    return value[key]


def _number(value: Any, where: str, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _fail(where, path, "must be a number", value)
    return float(value)


def _probability(value: Any, where: str, path: str) -> float:
    x = _number(value, where, path)
    if not 0.0 <= x <= 1.0:
        raise _fail(where, path, "must be in [0, 1]", value)
    return x


def _duration(value: Any, where: str, path: str) -> float:
    x = _number(value, where, path)
    if not (math.isfinite(x) and x >= 0.0):
        raise _fail(where, path, "must be a finite number >= 0 (seconds)", value)
    return x


def _finite(value: Any, where: str, path: str) -> float:
    x = _number(value, where, path)
    if not math.isfinite(x):
        raise _fail(where, path, "must be finite", value)
    return x


def _is_list(value: Any) -> bool:
    return isinstance(value, Sequence) and not isinstance(value, (str, bytes))


def _windows(value: Any, where: str, path: str) -> tuple[Window, ...]:
    if value is None:
        return ()
    if not _is_list(value):
        raise _fail(where, path, "must be a list of [t_start, t_end] pairs", value)
    out = []
    for i, window in enumerate(value):
        wpath = _join(path, f"[{i}]")
        if not _is_list(window) or len(window) != 2:
            raise _fail(where, wpath, "must be a [t_start, t_end] pair", window)
        start = _duration(window[0], where, _join(wpath, "[0]"))
        end = _number(window[1], where, _join(wpath, "[1]"))
        if not end > start:
            raise _fail(where, wpath, "t_end must be > t_start", list(window))
        out.append((start, end))
    return tuple(out)


def _triple(value: Any, where: str, path: str, *, non_negative: bool) -> Reading:
    """A per-quantity value: a mapping with any of l/psi/beta (missing = 0) or a 3-sequence."""
    check = _duration if non_negative else _finite
    if value is None:
        return (0.0, 0.0, 0.0)
    if isinstance(value, Mapping):
        _known(value, QUANTITIES, where, path)
        return tuple(check(value.get(q, 0.0), where, _join(path, q))  # type: ignore[return-value]
                     for q in QUANTITIES)
    if _is_list(value) and len(value) == 3:
        return tuple(check(v, where, _join(path, q))  # type: ignore[return-value]
                     for q, v in zip(QUANTITIES, value, strict=True))
    raise _fail(where, path, "must be a mapping with keys l, psi, beta", value)


def _field_values(obj: Any) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def _store(obj: Any, values: Mapping[str, Any]) -> None:
    # Frozen dataclasses: __post_init__ writes the normalised values back through object.
    for name, value in values.items():
        object.__setattr__(obj, name, value)


# --- link faults -------------------------------------------------------------------------


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst-loss chain, stepped once per offered message, starting in "good".

    Each message is lost with the current state's loss probability; then the state moves.
    With loss_good = 0 and loss_bad = 1 bursts are geometric with mean 1 / p_bad_to_good.
    """

    p_good_to_bad: float
    p_bad_to_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    KEYS = ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad")

    def __post_init__(self) -> None:
        _store(self, self._normalised(_field_values(self), type(self).__name__, ""))

    @classmethod
    def _normalised(cls, values: Mapping[str, Any], where: str, path: str) -> dict[str, float]:
        return {key: _probability(values[key], where, _join(path, key)) for key in cls.KEYS}

    @classmethod
    def from_mapping(cls, mapping: Any, where: str, path: str = "burst") -> GilbertElliott:
        raw = _mapping(mapping, where, path)
        _known(raw, cls.KEYS, where, path)
        values = {
            "p_good_to_bad": _required(raw, "p_good_to_bad", where, path),
            "p_bad_to_good": _required(raw, "p_bad_to_good", where, path),
            "loss_good": raw.get("loss_good", 0.0),
            "loss_bad": raw.get("loss_bad", 1.0),
        }
        return cls(**cls._normalised(values, where, path))

    @property
    def p_bad(self) -> float:
        """Stationary probability of the bad state."""
        total = self.p_good_to_bad + self.p_bad_to_good
        return self.p_good_to_bad / total if total > 0 else 0.0

    @property
    def stationary_loss(self) -> float:
        return self.p_bad * self.loss_bad + (1.0 - self.p_bad) * self.loss_good


@dataclass(frozen=True)
class LinkFaultSpec:
    """What a link does to the messages offered to it. All-zero (the default) is transparent.

    delay: fixed extra latency, s.
    jitter: sigma (s) of a zero-mean Gaussian whose absolute value is added to the delay, i.e.
        half-normal: mean 0.80 * jitter, std 0.60 * jitter, never negative, so no message is
        ever due before it was sent. Jitter alone can reorder messages (as on a real network);
        the `reordered` counter only counts `reorder` hold-backs.
    loss: Bernoulli loss probability, independent of `burst` (both apply).
    burst: optional Gilbert-Elliott burst loss.
    duplicate: probability that a delivered message is delivered a second time; the copy gets
        its own jitter and its own reorder draw.
    reorder: probability that a copy is held back by an extra `reorder_delay` (s) so that
        later messages overtake it.
    partitions: windows [t_start, t_end) of send time in which every offered message is lost.
        A message sent before a window is in flight and still arrives inside it.
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    burst: GilbertElliott | None = None
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay: float = 0.0
    partitions: tuple[Window, ...] = ()

    KEYS = ("delay", "jitter", "loss", "burst", "duplicate", "reorder", "reorder_delay",
            "partitions")

    def __post_init__(self) -> None:
        _store(self, self._normalised(_field_values(self), type(self).__name__, ""))

    @classmethod
    def _normalised(cls, values: Mapping[str, Any], where: str, path: str) -> dict[str, Any]:
        def at(key: str) -> str:
            return _join(path, key)

        burst = values.get("burst")
        if burst is not None and not isinstance(burst, GilbertElliott):
            burst = GilbertElliott.from_mapping(burst, where, at("burst"))
        out = {
            "delay": _duration(values.get("delay", 0.0), where, at("delay")),
            "jitter": _duration(values.get("jitter", 0.0), where, at("jitter")),
            "loss": _probability(values.get("loss", 0.0), where, at("loss")),
            "burst": burst,
            "duplicate": _probability(values.get("duplicate", 0.0), where, at("duplicate")),
            "reorder": _probability(values.get("reorder", 0.0), where, at("reorder")),
            "reorder_delay": _duration(values.get("reorder_delay", 0.0), where,
                                       at("reorder_delay")),
            "partitions": _windows(values.get("partitions"), where, at("partitions")),
        }
        # A hold-back of 0 s would count "reordered" messages that overtake nothing.
        if out["reorder"] > 0.0 and out["reorder_delay"] <= 0.0:
            raise _fail(where, at("reorder_delay"), "must be > 0 when reorder > 0",
                        values.get("reorder_delay", 0.0))
        return out

    @classmethod
    def from_mapping(cls, mapping: Any, where: str, path: str = "") -> LinkFaultSpec:
        """Validate a config mapping; errors read "<where>: <path>.<key>: <rule>, got <value>"."""
        raw = _mapping(mapping, where, path)
        _known(raw, cls.KEYS, where, path)
        return cls(**cls._normalised(raw, where, path))

    @property
    def is_transparent(self) -> bool:
        return self == LinkFaultSpec()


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


@dataclass(frozen=True)
class SensorFaultSpec:
    """Faults of one robot's (l, psi, beta) sensor.

    bias, noise_std: per quantity, stored as (l, psi, beta) tuples; in config a mapping such
        as {"psi": 0.01} (missing quantities are 0). Noise is extra zero-mean Gaussian noise
        on top of whatever the world already adds. Angles are not re-wrapped and l is not
        clamped at 0: the fault model stays linear.
    dropout: probability that a tick produces no reading.
    outages: windows [t_start, t_end) with no reading.
    frozen: windows in which the sensor repeats, exactly, the last reading it published
        before the window (None if it never published one).
    """

    bias: Reading = (0.0, 0.0, 0.0)
    noise_std: Reading = (0.0, 0.0, 0.0)
    dropout: float = 0.0
    outages: tuple[Window, ...] = ()
    frozen: tuple[Window, ...] = ()

    KEYS = ("bias", "noise_std", "dropout", "outages", "frozen")

    def __post_init__(self) -> None:
        _store(self, self._normalised(_field_values(self), type(self).__name__, ""))

    @classmethod
    def _normalised(cls, values: Mapping[str, Any], where: str, path: str) -> dict[str, Any]:
        return {
            "bias": _triple(values.get("bias"), where, _join(path, "bias"), non_negative=False),
            "noise_std": _triple(values.get("noise_std"), where, _join(path, "noise_std"),
                                 non_negative=True),
            "dropout": _probability(values.get("dropout", 0.0), where, _join(path, "dropout")),
            "outages": _windows(values.get("outages"), where, _join(path, "outages")),
            "frozen": _windows(values.get("frozen"), where, _join(path, "frozen")),
        }

    @classmethod
    def from_mapping(cls, mapping: Any, where: str, path: str = "") -> SensorFaultSpec:
        raw = _mapping(mapping, where, path)
        _known(raw, cls.KEYS, where, path)
        return cls(**cls._normalised(raw, where, path))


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
        bias, std = self.spec.bias, self.spec.noise_std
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


# --- process faults ----------------------------------------------------------------------


@dataclass(frozen=True)
class ProcessFault:
    """Kill a process at `kill_at` (s) and, unless `restart_at` is None, start it again then.

    target: "world" or "robot:<id>" with id >= 1 (normalised, so "robot:02" -> "robot:2").
    Pure data; the launcher executes it.
    """

    target: str
    kill_at: float
    restart_at: float | None = None

    KEYS = ("target", "kill_at", "restart_at")

    def __post_init__(self) -> None:
        _store(self, self._normalised(_field_values(self), type(self).__name__, ""))

    @classmethod
    def _normalised(cls, values: Mapping[str, Any], where: str, path: str) -> dict[str, Any]:
        target = values["target"]
        match = _ROBOT_TARGET.fullmatch(target) if isinstance(target, str) else None
        if target != "world" and (match is None or int(match.group(1)) < 1):
            raise _fail(where, _join(path, "target"),
                        'must be "world" or "robot:<id>" with id >= 1', target)
        if match is not None:
            target = f"robot:{int(match.group(1))}"
        kill_at = _duration(values["kill_at"], where, _join(path, "kill_at"))
        restart_at = values.get("restart_at")
        if restart_at is not None:
            restart_at = _duration(restart_at, where, _join(path, "restart_at"))
            if not restart_at > kill_at:
                raise _fail(where, _join(path, "restart_at"),
                            f"must be > kill_at ({kill_at})", restart_at)
        return {"target": target, "kill_at": kill_at, "restart_at": restart_at}

    @classmethod
    def from_mapping(cls, mapping: Any, where: str, path: str = "") -> ProcessFault:
        raw = _mapping(mapping, where, path)
        _known(raw, cls.KEYS, where, path)
        values = {"target": _required(raw, "target", where, path),
                  "kill_at": _required(raw, "kill_at", where, path),
                  "restart_at": raw.get("restart_at")}
        return cls(**cls._normalised(values, where, path))

    @property
    def robot_id(self) -> int | None:
        return None if self.target == "world" else int(self.target.split(":", 1)[1])

    @property
    def down_until(self) -> float:
        return math.inf if self.restart_at is None else self.restart_at


# --- the plan ----------------------------------------------------------------------------


@dataclass
class FaultPlan:
    """Every fault of a run, as read from the config's ``faults`` section.

    links: (fnmatch pattern, spec); sensors: (robot id or "*", spec); processes in config
    order. For links and sensors the first matching entry wins, so put specific entries
    before catch-alls. Patterns are case-sensitive and ``*`` also matches "/" and "->".
    """

    links: list[tuple[str, LinkFaultSpec]] = field(default_factory=list)
    sensors: list[tuple[int | str, SensorFaultSpec]] = field(default_factory=list)
    processes: list[ProcessFault] = field(default_factory=list)
    drivers: list[DriverFault] = field(default_factory=list)  # fleet.driver_faults

    KEYS = ("links", "sensors", "processes", "drivers")

    @classmethod
    def from_mapping(cls, mapping: Any, where: str, path: str = "faults") -> FaultPlan:
        """Parse ``{"links": [{"match": ..., <spec keys>}], "sensors": [{"robot": ...,
        <spec keys>}], "processes": [{"target": ..., "kill_at": ..., "restart_at": ...}]}``.

        A missing or empty section is an empty plan.
        """
        raw = _mapping(mapping, where, path)
        _known(raw, cls.KEYS, where, path)
        plan = cls()
        for entry, epath in _entries(raw, "links", where, path):
            pattern = _required(entry, "match", where, epath)
            if not isinstance(pattern, str) or not pattern:
                raise _fail(where, _join(epath, "match"), "must be a non-empty string",
                            pattern)
            spec = {k: v for k, v in entry.items() if k != "match"}
            _known(spec, ("match", *LinkFaultSpec.KEYS), where, epath)
            plan.links.append((pattern, LinkFaultSpec.from_mapping(spec, where, epath)))
        for entry, epath in _entries(raw, "sensors", where, path):
            robot = _required(entry, "robot", where, epath)
            if robot != "*" and (type(robot) is not int or robot < 1):
                raise _fail(where, _join(epath, "robot"), 'must be a robot id >= 1 or "*"',
                            robot)
            spec = {k: v for k, v in entry.items() if k != "robot"}
            _known(spec, ("robot", *SensorFaultSpec.KEYS), where, epath)
            plan.sensors.append((robot, SensorFaultSpec.from_mapping(spec, where, epath)))
        for entry, epath in _entries(raw, "processes", where, path):
            fault = ProcessFault.from_mapping(entry, where, epath)
            for j, earlier in enumerate(plan.processes):
                # Two downtimes of one process must not overlap: "kill a dead process" has no
                # meaning the launcher could execute.
                if (earlier.target == fault.target and fault.kill_at < earlier.down_until
                        and earlier.kill_at < fault.down_until):
                    raise _fail(where, _join(epath, "kill_at"),
                                f"overlaps {_join(path, f'processes[{j}]')} ({earlier.target} "
                                f"down from {earlier.kill_at} to {earlier.down_until})",
                                fault.kill_at)
            plan.processes.append(fault)
        for entry, epath in _entries(raw, "drivers", where, path):
            plan.drivers.append(DriverFault.from_mapping(entry, where, epath))
        return plan

    def spec_for(self, link_name: str) -> LinkFaultSpec | None:
        """The spec of the first pattern matching `link_name`, or None (no faults)."""
        for pattern, spec in self.links:
            if fnmatch.fnmatchcase(link_name, pattern):
                return spec
        return None

    def sensor_spec_for(self, robot: int) -> SensorFaultSpec | None:
        """The spec of the first sensors entry for `robot` or "*", or None."""
        for selector, spec in self.sensors:
            if selector == "*" or selector == robot:
                return spec
        return None

    def build_link(self, link_name: str, seed: int) -> FaultyLink | None:
        """A `FaultyLink` on stream rng_for(seed, link_name), or None if no pattern matches."""
        spec = self.spec_for(link_name)
        return None if spec is None else FaultyLink(spec, rng_for(seed, link_name), link_name)

    def build_sensor(self, robot: int, seed: int) -> SensorFaults | None:
        """`SensorFaults` on stream rng_for(seed, "sensor-faults/<robot>"), or None."""
        spec = self.sensor_spec_for(robot)
        return None if spec is None else SensorFaults(spec, rng_for(seed, f"sensor-faults/{robot}"))


def _entries(raw: Mapping[str, Any], key: str, where: str,
             path: str) -> list[tuple[Mapping[str, Any], str]]:
    value = raw.get(key)
    kpath = _join(path, key)
    if value is None:
        return []
    if not _is_list(value):
        raise _fail(where, kpath, "must be a list", value)
    out = []
    for i, entry in enumerate(value):
        epath = _join(kpath, f"[{i}]")
        if not isinstance(entry, Mapping):
            raise _fail(where, epath, "must be a mapping", entry)
        out.append((entry, epath))
    return out


# --- events ------------------------------------------------------------------------------


def fault_event(t: float, kind: str, target: str, **params: Any) -> dict[str, Any]:
    """One record for a run's events file: {"t", "kind", "target", "params"}.

    numpy scalars in params become Python numbers so the record serialises as JSON or msgpack.
    """
    plain = {k: v.item() if isinstance(v, np.generic) else v for k, v in params.items()}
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

    def restarts_due(self, t: float) -> list[int]:
        """Robots whose restart falls at or before t and was not asked for yet (each once)."""
        due = []
        for fault in self.robot_faults:
            robot = fault.robot_id
            key = (robot or 0, fault.down_until)
            if robot is None or fault.restart_at is None or key in self._restarts_requested \
                    or t < fault.restart_at - EPS_T:
                continue
            self._restarts_requested.add(key)
            due.append(robot)
        return due

    @staticmethod
    def process_names(processes: Sequence[ProcessFault]) -> set[str]:
        """The launcher's names of the processes a schedule kills ("world", "robot-2")."""
        return {"world" if f.target == "world" else f"robot-{f.robot_id}" for f in processes}
