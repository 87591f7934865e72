"""The fault specs of a scenario's ``faults`` section, as msgspec Structs, and the plan they
make. Pure data: `fleet.faults` runs them (links, sensors, process schedule), seeded.

All times are on the run's clock (simulated in lockstep), in seconds. Windows are
``[t_start, t_end)`` with ``t_end`` possibly ``.inf``.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import re
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, TypeVar

from msgspec import Meta, Struct

from fleet.scenario.driver_faults import DriverFault

Probability = Annotated[float, Meta(ge=0, le=1)]
Seconds = Annotated[float, Meta(ge=0, extra={"rule": "must be a finite number >= 0 (seconds)"})]
Until = Annotated[float, Meta(extra={"allow_inf": True})]
Window = Annotated[tuple[Seconds, Until], Meta(extra={"rule": "must be a [t_start, t_end] pair"})]
Windows = Annotated[tuple[Window, ...],
                    Meta(extra={"rule": "must be a list of [t_start, t_end] pairs"})]
Reading = tuple[float, float, float]
NonNegative = Annotated[float, Meta(ge=0, extra={"rule": "must be a finite number >= 0"})]

_ROBOT_TARGET = re.compile(r"robot:(\d+)")
S = TypeVar("S", bound=Struct)


def _check_windows(name: str, windows: tuple[tuple[float, float], ...]) -> None:
    for i, (start, end) in enumerate(windows):
        if not end > start:
            raise ValueError(f"{name}[{i}]: t_end must be > t_start, got [{start:g}, {end:g}]")


class _Strict(Struct, forbid_unknown_fields=True):
    @classmethod
    def from_mapping(cls: type[S], mapping: Any, where: str, path: str = "") -> S:
        """Validate a config mapping; errors read "<where>: <path>.<key>: <rule>, got ..."."""
        from fleet.scenario import typed  # (the loader's: a robot gets its plan decoded)

        return typed.convert({} if mapping is None else mapping, cls, where, path=path)

    def as_dict(self) -> dict[str, Any]:
        """Field -> value, nested specs as dicts (as dataclasses.asdict gives)."""
        return {name: value.as_dict() if isinstance(value, _Strict) else value
                for name in self.__struct_fields__ for value in (getattr(self, name),)}


class GilbertElliott(_Strict):
    """Two-state burst-loss chain, stepped once per offered message, starting in "good".

    Each message is lost with the current state's loss probability; then the state moves.
    With loss_good = 0 and loss_bad = 1 bursts are geometric with mean 1 / p_bad_to_good.
    """

    p_good_to_bad: Probability
    p_bad_to_good: Probability
    loss_good: Probability = 0.0
    loss_bad: Probability = 1.0

    @property
    def p_bad(self) -> float:
        """Stationary probability of the bad state."""
        total = self.p_good_to_bad + self.p_bad_to_good
        return self.p_good_to_bad / total if total > 0 else 0.0

    @property
    def stationary_loss(self) -> float:
        return self.p_bad * self.loss_bad + (1.0 - self.p_bad) * self.loss_good


class LinkFaultSpec(_Strict):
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

    delay: Seconds = 0.0
    jitter: Seconds = 0.0
    loss: Probability = 0.0
    burst: GilbertElliott | None = None
    duplicate: Probability = 0.0
    reorder: Probability = 0.0
    reorder_delay: Seconds = 0.0
    partitions: Windows = ()

    def __post_init__(self) -> None:
        # A hold-back of 0 s would count "reordered" messages that overtake nothing.
        if self.reorder > 0.0 and self.reorder_delay <= 0.0:
            raise ValueError(f"reorder_delay: must be > 0 when reorder > 0, "
                             f"got {self.reorder_delay!r}")
        _check_windows("partitions", self.partitions)

    @property
    def is_transparent(self) -> bool:
        return self == LinkFaultSpec()


class Quantities(_Strict):
    """A per-quantity value of the (l, psi, beta) reading; a missing one is 0."""

    l: float = 0.0
    psi: float = 0.0
    beta: float = 0.0


class Spreads(_Strict):
    l: NonNegative = 0.0
    psi: NonNegative = 0.0
    beta: NonNegative = 0.0


_TRIPLE = {"rule": "must be a mapping with keys l, psi, beta (or a list of three)"}


class SensorFaultSpec(_Strict):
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

    bias: Annotated[Quantities | tuple[float, float, float], Meta(extra=_TRIPLE)] = \
        (0.0, 0.0, 0.0)
    noise_std: Annotated[Spreads | tuple[NonNegative, NonNegative, NonNegative],
                         Meta(extra=_TRIPLE)] = (0.0, 0.0, 0.0)
    dropout: Probability = 0.0
    outages: Windows = ()
    frozen: Windows = ()

    def __post_init__(self) -> None:
        # One stored form, (l, psi, beta), whichever the config used.
        for name in ("bias", "noise_std"):
            value = getattr(self, name)
            if isinstance(value, (Quantities, Spreads)):
                value = (value.l, value.psi, value.beta)
            setattr(self, name, tuple(float(v) for v in value))
        _check_windows("outages", self.outages)
        _check_windows("frozen", self.frozen)

    @property
    def bias_reading(self) -> Reading:
        return _reading(self.bias)

    @property
    def noise_std_reading(self) -> Reading:
        return _reading(self.noise_std)


def _reading(value: Quantities | Spreads | tuple[float, float, float]) -> Reading:
    if isinstance(value, (Quantities, Spreads)):
        return (value.l, value.psi, value.beta)
    return value


class ProcessFault(_Strict):
    """Kill a process at `kill_at` (s) and, unless `restart_at` is None, start it again then.

    target: "world" or "robot:<id>" with id >= 1 (normalised, so "robot:02" -> "robot:2").
    Pure data; the launcher executes it.
    """

    target: str
    kill_at: Seconds
    restart_at: Seconds | None = None

    def __post_init__(self) -> None:
        match = _ROBOT_TARGET.fullmatch(self.target)
        if self.target != "world" and (match is None or int(match.group(1)) < 1):
            raise ValueError(f'target: must be "world" or "robot:<id>" with id >= 1, '
                             f"got {self.target!r}")
        if match is not None:
            self.target = f"robot:{int(match.group(1))}"
        if self.restart_at is not None and not self.restart_at > self.kill_at:
            raise ValueError(f"restart_at: must be > kill_at ({float(self.kill_at)}), "
                             f"got {self.restart_at!r}")

    @property
    def robot_id(self) -> int | None:
        return None if self.target == "world" else int(self.target.split(":", 1)[1])

    @property
    def down_until(self) -> float:
        return math.inf if self.restart_at is None else self.restart_at


class LinkRule(LinkFaultSpec, kw_only=True):
    """A link spec for the links whose name matches `match` (fnmatch, case-sensitive)."""

    match: Annotated[str, Meta(min_length=1, extra={"rule": "must be a non-empty string"})]

    def spec(self) -> LinkFaultSpec:
        return LinkFaultSpec(**{k: getattr(self, k) for k in LinkFaultSpec.__struct_fields__})


_ROBOT = {"rule": 'must be a robot id >= 1 or "*"'}


class SensorRule(SensorFaultSpec, kw_only=True):
    robot: Annotated[int, Meta(ge=1, extra=_ROBOT)] | Literal["*"]

    def spec(self) -> SensorFaultSpec:
        return SensorFaultSpec(**{k: getattr(self, k)
                                  for k in SensorFaultSpec.__struct_fields__})


class DriverRule(_Strict):
    """A motor-driver fault (fleet.scenario.driver_faults): from `at` on, the robot's axis reports
    the ODrive error `error` (a name of the DBC's Axis_Error table) and drops to IDLE."""

    robot: Annotated[int, Meta(ge=1, extra={"rule": "must be a robot id >= 1"})]
    at: Annotated[float, Meta(ge=0, extra={"rule": "must be a time >= 0 (s)"})]
    error: Annotated[str, Meta(extra={
        "rule": "must be an ODrive error name such as DRV_FAULT"})]
    axis: Literal["left", "right", "both"] = "both"

    def __post_init__(self) -> None:
        from fleet.wire.dbc import error_bit  # cantools only when a scenario has driver faults

        try:
            error_bit(self.error)
        except ValueError as exc:
            raise ValueError(f"error: {exc}") from None

    def fault(self) -> DriverFault:
        return DriverFault(self.robot, float(self.at), self.error, self.axis)


class FaultsFile(_Strict):
    """The ``faults`` section. For links and sensors the first matching entry wins."""

    links: list[LinkRule] = []
    sensors: list[SensorRule] = []
    processes: list[ProcessFault] = []
    drivers: list[DriverRule] = []

    def __post_init__(self) -> None:
        for i, fault in enumerate(self.processes):
            for j, earlier in enumerate(self.processes[:i]):
                # Two downtimes of one process must not overlap: "kill a dead process" has
                # no meaning the launcher could execute.
                if (earlier.target == fault.target and fault.kill_at < earlier.down_until
                        and earlier.kill_at < fault.down_until):
                    raise ValueError(
                        f"processes[{i}].kill_at: overlaps processes[{j}] ({earlier.target} "
                        f"down from {earlier.kill_at} to {earlier.down_until}), "
                        f"got {fault.kill_at!r}")


@dataclass
class FaultPlan:
    """Every fault of a run, as read from the config's ``faults`` section.

    links: (fnmatch pattern, spec); sensors: (robot id or "*", spec); processes in config
    order. For links and sensors the first matching entry wins, so put specific entries
    before catch-alls. Patterns are case-sensitive and ``*`` also matches "/" and "->".
    `fleet.faults.build_link` / `build_sensor` make the seeded runtime objects.
    """

    links: list[tuple[str, LinkFaultSpec]] = field(default_factory=list)
    sensors: list[tuple[int | str, SensorFaultSpec]] = field(default_factory=list)
    processes: list[ProcessFault] = field(default_factory=list)
    drivers: list[DriverFault] = field(default_factory=list)  # fleet.scenario.driver_faults

    @classmethod
    def from_file(cls, faults: FaultsFile) -> FaultPlan:
        return cls([(r.match, r.spec()) for r in faults.links],
                   [(r.robot, r.spec()) for r in faults.sensors], list(faults.processes),
                   [r.fault() for r in faults.drivers])

    @classmethod
    def from_mapping(cls, mapping: Any, where: str, path: str = "faults") -> FaultPlan:
        """Parse ``{"links": [{"match": ..., <spec keys>}], "sensors": [{"robot": ...,
        <spec keys>}], "processes": [{"target": ..., "kill_at": ..., "restart_at": ...}]}``.

        A missing or empty section is an empty plan.
        """
        return cls.from_file(FaultsFile.from_mapping(mapping, where, path))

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

    def to_mapping(self) -> dict[str, Any]:
        """The plan as a ``faults`` section, every default filled in."""
        import msgspec

        def plain(spec: Struct, **extra: Any) -> dict[str, Any]:
            out: dict[str, Any] = {**extra, **msgspec.to_builtins(spec)}
            return out

        return {"links": [plain(s, match=p) for p, s in self.links],
                "sensors": [plain(s, robot=r) for r, s in self.sensors],
                "processes": [msgspec.to_builtins(p) for p in self.processes],
                "drivers": [dataclasses.asdict(d) for d in self.drivers]}

