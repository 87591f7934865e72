"""The controller interface: what a follower's controller is, and the guard the robot calls it
through (docs/controllers.md).

A controller is a *factory* that takes the follower's spec and returns a *control law*::

    def make_controller(spec: FollowerSpec) -> ControlLaw: ...

    def law(l, psi, beta, v_i, w_i, t) -> tuple[float, float]:
        ...  # (v_j, w_j)

where (l, psi, beta) = (l_ij, psi_ij, beta_ij) is the follower's newest reading of its leader
(range m, bearing rad from the follower's heading, theta_i - theta_j rad), (v_i, w_i) the
leader's newest command (0 when stale: the leader is assumed stopped) and t the time of the
tick being answered (s). The law may keep state in its closure (an integrator, a filter); the
factory is called once per robot process, so a restarted robot starts from a fresh state, and
a law with a ``reset()`` method has it called whenever the robot resumes after a stop
(no fresh reading, the world silent).

Two optional keyword-only inputs, passed only to a law whose signature names them:
``reading_t`` (the time stamp of the reading, s; ``t - reading_t`` is its age) and
``leader_t`` (the time stamp of the leader's command, or None when there is none or it is
stale). A delay-compensating law needs them (`robots.predictive`).

Safety is not the law's: the world cuts every command to the robot's physical limit and
counts it, and `GuardedLaw` turns a law that raises, returns NaN or the wrong shape into a
stop for that tick, logged with the controller's name and counted.
"""

from __future__ import annotations

import inspect
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

STOP = (0.0, 0.0)
STAMP_KEYWORDS = ("reading_t", "leader_t")
POSITIONAL = ("l", "psi", "beta", "v_i", "w_i", "t")


class ControlLaw(Protocol):
    def __call__(self, l: float, psi: float, beta: float, v_i: float, w_i: float, t: float
                 ) -> tuple[float, float]: ...


@dataclass(frozen=True)
class FollowerSpec:
    """What a controller factory gets: the follower's id, its elliptic input constraint (3)
    v^2/a^2 + w^2/b^2 <= 1, its desired separation d (m) and the scenario's `params`."""

    robot: int
    a: float
    b: float
    d: float
    params: Mapping[str, Any] = field(default_factory=dict)


ControllerFactory = Callable[[FollowerSpec], ControlLaw]


class ControllerError(ValueError):
    """A controller that breaks the interface: names the controller, the rule and the value."""

    def __init__(self, name: str, rule: str, value: Any = None) -> None:
        text = f"controller {name!r}: {rule}"
        super().__init__(text if value is None else f"{text}, got {value!r}")
        self.name = name
        self.rule = rule
        self.value = value


def stamp_keywords(law: Callable[..., Any]) -> tuple[str, ...]:
    """The optional stamps (`STAMP_KEYWORDS`) that `law` takes by keyword."""
    try:
        params = inspect.signature(law).parameters
    except (TypeError, ValueError):  # a builtin without a signature: positional only
        return ()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return STAMP_KEYWORDS
    return tuple(k for k in STAMP_KEYWORDS if k in params
                 and params[k].kind is not inspect.Parameter.POSITIONAL_ONLY)


def check_signature(name: str, law: Any) -> None:
    """Raise ControllerError unless `law` can be called with the six positional inputs."""
    if not callable(law):
        raise ControllerError(name, "the factory must return a callable law", type(law).__name__)
    try:
        signature = inspect.signature(law)
    except (TypeError, ValueError):
        return  # nothing to check: the first call tells
    try:
        signature.bind(*([0.0] * len(POSITIONAL)), **dict.fromkeys(stamp_keywords(law), 0.0))
    except TypeError as exc:
        raise ControllerError(
            name, f"the law must take ({', '.join(POSITIONAL)}) positionally ({exc})",
            str(signature)) from exc


def validate_output(name: str, out: Any) -> tuple[float, float]:
    """The law's result as two finite floats, or ControllerError saying what is wrong."""
    try:
        n = len(out)
    except TypeError:
        raise ControllerError(name, "must return (v, w), a pair of numbers", out) from None
    if n != 2:
        raise ControllerError(name, f"must return (v, w), a pair of numbers; got {n} values",
                              out)
    try:
        v, w = float(out[0]), float(out[1])
    except (TypeError, ValueError):
        raise ControllerError(name, "must return (v, w), a pair of numbers", out) from None
    if not (math.isfinite(v) and math.isfinite(w)):
        raise ControllerError(name, "returned a non-finite command", (v, w))
    return v, w


# Errors after the first are logged again at these counts only: a law that fails every tick
# must not flood the log (the total is in the run's summary).
_LOG_AGAIN_AT = frozenset(10 ** k for k in range(1, 9))


class GuardedLaw:
    """A law as the robot node calls it: each failure (an exception, NaN, the wrong shape)
    becomes a stop for that tick, is counted, and is logged once (then at 10, 100, ...)."""

    def __init__(self, name: str, law: ControlLaw, logger: logging.Logger | None = None
                 ) -> None:
        check_signature(name, law)
        self.name = name
        self.law = law
        self.log = logger or logging.getLogger("fleet.controller")
        self.stamps = stamp_keywords(law)
        self.errors = 0
        self.last_error = ""

    def __call__(self, l: float, psi: float, beta: float, v_i: float, w_i: float, t: float,
                 reading_t: float, leader_t: float | None) -> tuple[float, float]:
        extra: dict[str, float | None] = {}
        if self.stamps:
            given = {"reading_t": reading_t, "leader_t": leader_t}
            extra = {k: given[k] for k in self.stamps}
        try:
            return validate_output(self.name, self.law(l, psi, beta, v_i, w_i, t, **extra))
        except Exception as exc:  # a plugin may raise anything: the robot must go on
            self._failed(t, exc)
            return STOP

    def _failed(self, t: float, exc: Exception) -> None:
        self.errors += 1
        what = str(exc) if isinstance(exc, ControllerError) else (
            f"controller {self.name!r} raised {type(exc).__name__}: {exc}")
        self.last_error = f"t={t:.3f} s: {what}; commanding a stop"
        if self.errors == 1:
            self.log.error("%s (further errors are counted)", self.last_error)
        elif self.errors in _LOG_AGAIN_AT:
            self.log.error("controller %r: %d errors so far; last: %s", self.name, self.errors,
                           self.last_error)

    def reset(self) -> None:
        """Clear the law's state, if it has any (the robot resumes after a stop)."""
        reset = getattr(self.law, "reset", None)
        if callable(reset):
            try:
                reset()
            except Exception as exc:  # same rule as a failing step
                self._failed(math.nan, exc)
