"""`paper-predictive`: the paper's (24)-(25) behind a predictor that undoes the age of the
reading, the tutorial's worked example of a controller plugin (docs/controllers.md).

The paper assumes that robot j sees (l_ij, psi_ij, beta_ij) *now*. Over a link with delay (or
after lost readings) the newest reading is `age = t - reading_t` old, and (24)-(25) steers
against a column that has moved on. This law rebuilds the relative pose at t: starting from
the reading's pose, it drives both unicycles over [reading_t, t] with the commands it knows,

- its own, as it returned them at each tick (applied `lookahead` s later: a known actuation
  delay, 0 by default), and
- the leader's, by their time stamps (``leader_t``), each held until the next one and the
  newest one held up to t (the leader's commands after it are not known yet),

each step the exact arc of `robots.predictive.arc` (finite as w -> 0), then applies (24)-(25)
to the predicted (l, psi, beta) with the leader's newest v_i. With a zero age it *is* (24)-(25).

Params: ``lookahead`` (s, default 0): also predict that far past t, for an actuation delay
the user knows; ``max_horizon`` (s, default 1.0): never predict further than this (older
readings are stopped for by the robot anyway, `safety.max_reading_age`).
"""

from __future__ import annotations

import math
from collections import deque

from robots.api import ControlLaw, FollowerSpec
from robots.control import create_paper_controller, formation_errors

MEASURED = "measured"  # lookahead: the sensor link's delay, as measured
HISTORY = 1000  # commands kept per robot: 10 s at 100 Hz, far past any horizon


def arc(x: float, y: float, theta: float, v: float, w: float, h: float
        ) -> tuple[float, float, float]:
    """A unicycle's pose after h s at (v, w): the exact arc, as sim_world.kinematics."""
    half = 0.5 * w * h
    sinc = math.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0
    chord = v * h * sinc
    return x + chord * math.cos(theta + half), y + chord * math.sin(theta + half), theta + 2 * half


class _Held:
    """Walks a command history forward in time: the command in force at s is the newest one
    stamped at or before s (before the first known one, the first one)."""

    def __init__(self, history: deque[tuple[float, float, float]]) -> None:
        self.items = list(history)
        self.next = 0
        self.current = (self.items[0][1], self.items[0][2]) if self.items else (0.0, 0.0)

    def at(self, s: float) -> tuple[float, float]:
        while self.next < len(self.items) and self.items[self.next][0] <= s + 1e-9:
            self.current = (self.items[self.next][1], self.items[self.next][2])
            self.next += 1
        return self.current


def predict(l: float, psi: float, beta: float, start: float, end: float,
            own: deque[tuple[float, float, float]], leader: deque[tuple[float, float, float]]
            ) -> tuple[float, float, float]:
    """(l, psi, beta) measured at `start`, moved to `end` with both robots' commands.

    `own` and `leader` are (time the command takes effect, v, w), oldest first."""
    if end <= start:
        return l, psi, beta
    cuts = sorted({start, end, *(s for s, _, _ in own if start < s < end),
                   *(s for s, _, _ in leader if start < s < end)})
    own_at, leader_at = _Held(own), _Held(leader)
    fx, fy, fth = 0.0, 0.0, 0.0  # the follower, in its own frame at `start`
    lx, ly, lth = l * math.cos(psi), l * math.sin(psi), beta
    for s0, s1 in zip(cuts, cuts[1:]):
        h = s1 - s0
        fx, fy, fth = arc(fx, fy, fth, *own_at.at(s0), h)
        lx, ly, lth = arc(lx, ly, lth, *leader_at.at(s0), h)
    dx, dy = lx - fx, ly - fy
    c, s = math.cos(fth), math.sin(fth)
    rx, ry = c * dx + s * dy, -s * dx + c * dy  # into the follower's frame at `end`
    return math.hypot(rx, ry), math.atan2(ry, rx), lth - fth


def _prune(history: deque[tuple[float, float, float]], before: float) -> None:
    """Drop the commands superseded before `before` (keep the one in force then)."""
    while len(history) >= 2 and history[1][0] <= before:
        history.popleft()


def create_predictive_controller(spec: FollowerSpec) -> ControlLaw:
    """The factory of `paper-predictive` (registered as a built-in)."""
    lookahead_param = spec.params.get("lookahead", 0.0)
    measured = lookahead_param == MEASURED
    lookahead = 0.0 if measured else _seconds(lookahead_param, "lookahead", zero_ok=True)
    max_horizon = _seconds(spec.params.get("max_horizon", 1.0), "max_horizon", zero_ok=False)
    extrapolate = spec.params.get("extrapolate", True)
    if not isinstance(extrapolate, bool):
        raise ValueError(f"params.extrapolate: must be true or false, got {extrapolate!r}")
    paper = create_paper_controller(spec.a, spec.b, spec.d)
    own: deque[tuple[float, float, float]] = deque(maxlen=HISTORY)
    leader: deque[tuple[float, float, float]] = deque(maxlen=HISTORY)
    state = {"lookahead": lookahead, "reading_t": -math.inf, "rate": 0.0}

    def law(l: float, psi: float, beta: float, v_i: float, w_i: float, t: float, *,
            reading_t: float, leader_t: float | None) -> tuple[float, float]:
        if measured and reading_t > state["reading_t"]:
            # A reading's age when it first arrives is the sensor link's delay (the age
            # a held reading gains after losses is not): taken as the command link's too.
            state["lookahead"] = min(max(t - reading_t, 0.0), max_horizon)
        state["reading_t"] = reading_t
        ahead = state["lookahead"]
        if leader_t is not None and (not leader or leader_t + ahead > leader[-1][0] + 1e-9):
            if leader:
                s0, v0, _ = leader[-1]
                state["rate"] = (v_i - v0) / (leader_t + ahead - s0)
            leader.append((leader_t + ahead, v_i, w_i))
        now = t + ahead  # when this command takes effect
        start = max(reading_t, now - max_horizon)
        _prune(own, start)
        _prune(leader, start)
        # A stale leader is assumed stopped, by the prediction as by v_i.
        known = leader if leader_t is not None else deque()
        l_p, psi_p, beta_p = predict(l, psi, beta, start, now, own, known)
        x_ij, y_ij = formation_errors(l_p, psi_p, spec.d)
        v_ff = v_i
        if extrapolate and leader_t is not None:
            v_ff = v_i + state["rate"] * (now - (leader_t + ahead))
        v, w = paper(x_ij, y_ij, v_ff, beta_p)
        if not own or now > own[-1][0] + 1e-9:
            own.append((now, v, w))
        return v, w

    def reset() -> None:
        own.clear()
        leader.clear()
        state.update(reading_t=-math.inf, rate=0.0)

    law.reset = reset  # type: ignore[attr-defined]
    return law  # type: ignore[return-value]  # the time stamps are keyword-only extras


def _seconds(value: object, name: str, *, zero_ok: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value < 0.0 or (value == 0.0 and not zero_ok):
        rule = ">= 0" if zero_ok else "> 0"
        extra = f" or {MEASURED!r}" if name == "lookahead" else ""
        raise ValueError(f"params.{name}: must be a number of s {rule}{extra}, got {value!r}")
    return float(value)
