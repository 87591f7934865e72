"""Column formation control, as in Chen, Jia, Du, Yu (the paper), with ERRATA.md applied.

Pure functions only: no Zenoh, no clock, no logging. Names and equation numbers follow the
paper. Robot i leads robot j; beta = beta_ij = theta_i - theta_j; d = d_j; (a, b) = (a_j, b_j)
are the follower's elliptic input constraint (3).

The factories `create_*_controller` return plain functions
``controller(x_ij, y_ij, v_i, beta_ij) -> (v_j, w_j)``, in the manner of robotarium.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

# The constraint (3) and its wheel form (1) are defined once, below every layer that uses them.
from fleet.scenario.constraints import ellipse_value as ellipse_value
from fleet.scenario.constraints import wheel_constraint as wheel_constraint
from robots.api import ControlLaw, ControllerFactory, FollowerSpec

Controller = Callable[[float, float, float, float], tuple[float, float]]

# Relative tolerance for Remark 3's equality case: constraints written as sqrt(2) in one
# place and 1.41421356... in another must still compare equal.
EQUALITY_RTOL = 1e-9


def _sqrt0(value: float) -> float:
    """Square root clamped at 0, so that a noisy argument slightly below 0 never gives NaN."""
    return math.sqrt(value) if value > 0.0 else 0.0


def _sign(value: float) -> float:
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


def saturation_lambda(x: float) -> float:
    """lambda(x) = min(|x|, 1), the continuous gain of (24)-(25)."""
    return min(abs(x), 1.0)


def formation_errors(l_ij: float, psi_ij: float, d_j: float) -> tuple[float, float]:
    """Eqs. (9)-(10): (x_ij, y_ij) = (l cos psi - d_j, l sin psi)."""
    return l_ij * math.cos(psi_ij) - d_j, l_ij * math.sin(psi_ij)


def feedforward(v_i: float, beta_ij: float, d_j: float) -> tuple[float, float]:
    """The vector OA of Theorem 1: (v_i cos beta, v_i sin beta / d_j)."""
    return v_i * math.cos(beta_ij), v_i * math.sin(beta_ij) / d_j


def ellipse_intersections(
    v_i: float, beta_ij: float, a_j: float, b_j: float, d_j: float
) -> tuple[float, float]:
    """Half-widths of the ellipse along the lines through A (proof of Theorem 2).

    Returns (a_j sqrt(1 - (v_i sin beta / (d_j b_j))^2), b_j sqrt(1 - (v_i cos beta / a_j)^2)),
    the |v| of point C and the |w| of point B.
    """
    c_v = a_j * _sqrt0(1.0 - (v_i * math.sin(beta_ij) / (d_j * b_j)) ** 2)
    b_w = b_j * _sqrt0(1.0 - (v_i * math.cos(beta_ij) / a_j) ** 2)
    return c_v, b_w


def create_paper_controller(a_j: float, b_j: float, d_j: float) -> Controller:
    """Eqs. (24)-(25), the continuous controller of Corollary 1."""

    def controller(x_ij: float, y_ij: float, v_i: float, beta_ij: float) -> tuple[float, float]:
        ff_v, ff_w = feedforward(v_i, beta_ij, d_j)
        c_v, b_w = ellipse_intersections(v_i, beta_ij, a_j, b_j, d_j)
        v_j = saturation_lambda(x_ij) / 2.0 * (_sign(x_ij) * c_v - ff_v) + ff_v  # (24)
        w_j = saturation_lambda(y_ij) / 2.0 * (_sign(y_ij) * b_w - ff_w) + ff_w  # (25)
        return v_j, w_j

    return controller


def create_sign_controller(a_j: float, b_j: float, d_j: float) -> Controller:
    """Eqs. (16)-(17) of Theorem 2: the midpoint D of BC, discontinuous at x or y = 0."""

    def controller(x_ij: float, y_ij: float, v_i: float, beta_ij: float) -> tuple[float, float]:
        ff_v, ff_w = feedforward(v_i, beta_ij, d_j)
        c_v, b_w = ellipse_intersections(v_i, beta_ij, a_j, b_j, d_j)
        v_j = 0.5 * (ff_v + _sign(x_ij) * c_v)  # (16)
        w_j = 0.5 * (ff_w + _sign(y_ij) * b_w)  # (17)
        return v_j, w_j

    return controller


def create_linear_controller(k1: float, k2: float, d_j: float) -> Controller:
    """Eqs. (11)-(12) with constant gains k_j1 = k1, k_j2 = k2 (not bounded by the ellipse)."""
    if not (k1 > 0.0 and k2 > 0.0):
        raise ValueError(f"linear controller: gains must be > 0, got k1={k1!r}, k2={k2!r}")

    def controller(x_ij: float, y_ij: float, v_i: float, beta_ij: float) -> tuple[float, float]:
        v_j = k1 * x_ij + v_i * math.cos(beta_ij)  # (11)
        w_j = (k2 * y_ij + v_i * math.sin(beta_ij)) / d_j  # (12)
        return v_j, w_j

    return controller


CONTROLLERS = ("paper", "sign", "linear", "l-psi")


def create_controller(
    kind: str, a_j: float, b_j: float, d_j: float, k1: float = 1.0, k2: float = 1.0,
    offset: float | None = None,
) -> Controller:
    """The built-in controller named `kind` in the (x_ij, y_ij, v_i, beta_ij) form: 'paper'
    (24)-(25), 'sign' (16)-(17), 'linear' (11)-(12), 'l-psi' (Das et al.'s
    separation-bearing baseline, `create_lpsi_controller`).

    `offset` is used by 'l-psi' only (None: its default, LPSI_DEFAULT_OFFSET_RATIO * d_j).
    The robots select controllers through `robots.registry`, which also finds plugins.
    """
    makers: dict[str, Callable[[], Controller]] = {
        "paper": lambda: create_paper_controller(a_j, b_j, d_j),
        "sign": lambda: create_sign_controller(a_j, b_j, d_j),
        "linear": lambda: create_linear_controller(k1, k2, d_j),
        "l-psi": lambda: create_lpsi_controller(d_j, k1, k2, offset),
    }
    if kind not in makers:
        raise ValueError(f"unknown controller {kind!r}; expected one of {', '.join(CONTROLLERS)}")
    return makers[kind]()


@dataclass(frozen=True)
class Feasibility:
    """Theorem 1 for one leader-follower pair: a_i < min{a_j, d_j b_j}, or Remark 3's case."""

    feasible: bool
    margin: float  # min{a_j, d_j b_j} - a_i; >= 0 when feasible
    bound: float  # min{a_j, d_j b_j}
    by_remark_3: bool  # feasible only through the equality case of Remark 3
    reason: str


def theorem1_feasibility(a_i: float, a_j: float, b_j: float, d_j: float) -> Feasibility:
    """Theorem 1 (with Remark 3): can follower j keep a column behind a leader of speed a_i?"""
    for name, value in (("a_i", a_i), ("a_j", a_j), ("b_j", b_j), ("d_j", d_j)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"Theorem 1: {name} must be a finite number > 0, got {value!r}")
    bound = min(a_j, d_j * b_j)
    margin = bound - a_i
    equal = math.isclose(a_i, bound, rel_tol=EQUALITY_RTOL)
    if margin > 0.0 and not equal:
        return Feasibility(True, margin, bound, False,
                           f"a_i={a_i:g} < min{{a_j, d_j b_j}}={bound:g}")
    if equal and not math.isclose(a_j, d_j * b_j, rel_tol=EQUALITY_RTOL):
        return Feasibility(
            True, 0.0, bound, True,
            f"a_i = min{{a_j, d_j b_j}} = {bound:g} and a_j != d_j b_j (Remark 3)",
        )
    if equal:
        return Feasibility(
            False, 0.0, bound, False,
            f"a_i = a_j = d_j b_j = {bound:g}: Remark 3 excludes a_j = d_j b_j",
        )
    return Feasibility(False, margin, bound, False, f"a_i={a_i:g} > min{{a_j, d_j b_j}}={bound:g}")


# --- baseline: the separation-bearing (l-psi) controller of ref. [10] ----------------------

# The off-axis point must sit strictly between the follower's centre and its virtual point
# O_j; a fifth of the separation keeps it well clear of both ends.
LPSI_DEFAULT_OFFSET_RATIO = 0.2


def create_lpsi_controller(
    d_j: float, k1: float = 1.0, k2: float = 1.0, offset: float | None = None
) -> Controller:
    """Separation-bearing control (SBC) of Das, Fierro, Kumar et al., ref. [10] of the paper
    ("A vision-based formation control framework", IEEE T-RA 18(5), 2002, Sec. III-A), as a
    baseline. It is not bounded by the ellipse (3): the world saturates it.

    Das et al. regulate the separation l and bearing psi of the follower's off-axis point
    P_j, at distance `offset` (their d) ahead of its axle, measured in the *leader's* frame
    (psi from the leader's heading, gamma = theta_i + psi - theta_j). Their kinematics are

        dl/dt   = v_j cos(gamma) - v_i cos(psi) + offset w_j sin(gamma)
        dpsi/dt = (v_i sin(psi) - v_j sin(gamma) + offset w_j cos(gamma) - l w_i) / l

    and their input-output linearising law, which makes dl/dt = k1 (l^d - l) and
    dpsi/dt = k2 (psi^d - psi), is

        rho = (k1 (l^d - l) + v_i cos(psi)) / cos(gamma)
        w_j = cos(gamma) / offset * (k2 l (psi^d - psi) - v_i sin(psi) + l w_i + rho sin(gamma))
        v_j = rho - offset w_j tan(gamma).

    It is implemented in the equivalent form obtained by solving the 2x2 system directly,
    which has no division by cos(gamma) (the determinant is `offset`, never 0):

        A = k1 (l^d - l) + v_i cos(psi),   B = k2 l (psi^d - psi) - v_i sin(psi) + l w_i
        v_j = A cos(gamma) - B sin(gamma),  offset w_j = A sin(gamma) + B cos(gamma).

    The leader's angular velocity w_i does not reach the follower through this interface
    (only v_i and beta do), so this law takes w_i = 0: feedforward of v_i only. While the
    leader turns, dpsi/dt = k2 (psi^d - psi) - w_i, so psi lags by about w_i / k2.

    Column targets: P_j sits at l^d = d_j - offset straight behind the leader (psi^d = pi in
    Das et al.'s convention), which is the paper's psi_ij = 0, l_ij = d_j (x_ij = y_ij = 0)
    when beta = 0. The inputs (x_ij, y_ij) of (9)-(10) give the leader at
    (X, Y) = (x_ij + d_j, y_ij) in the follower's frame, hence the vector from P_j to the
    leader (X - offset, Y) with length l and direction phi in the follower's frame, and
    gamma = phi + pi, psi = gamma - beta. The bearing error psi^d - psi is wrapped to
    [-pi, pi) so that the follower turns the short way.

    `offset` defaults to LPSI_DEFAULT_OFFSET_RATIO * d_j; it must satisfy 0 < offset < d_j.
    """
    if not (math.isfinite(d_j) and d_j > 0.0):
        raise ValueError(f"l-psi controller: d_j must be a finite number > 0, got {d_j!r}")
    if not (k1 > 0.0 and k2 > 0.0):
        raise ValueError(f"l-psi controller: gains must be > 0, got k1={k1!r}, k2={k2!r}")
    delta = LPSI_DEFAULT_OFFSET_RATIO * d_j if offset is None else offset
    if not (math.isfinite(delta) and 0.0 < delta < d_j):
        raise ValueError(
            f"l-psi controller: offset must satisfy 0 < offset < d_j={d_j!r}, got {offset!r}"
        )
    l_desired = d_j - delta

    def controller(x_ij: float, y_ij: float, v_i: float, beta_ij: float) -> tuple[float, float]:
        to_leader_x, to_leader_y = x_ij + d_j - delta, y_ij
        l_ij = math.hypot(to_leader_x, to_leader_y)
        phi = math.atan2(to_leader_y, to_leader_x)
        gamma = phi + math.pi
        psi = gamma - beta_ij
        psi_error = (math.pi - psi + math.pi) % (2.0 * math.pi) - math.pi  # psi^d = pi
        big_a = k1 * (l_desired - l_ij) + v_i * math.cos(psi)
        big_b = k2 * l_ij * psi_error - v_i * math.sin(psi)  # + l w_i, with w_i = 0
        cos_g, sin_g = math.cos(gamma), math.sin(gamma)
        v_j = big_a * cos_g - big_b * sin_g
        w_j = (big_a * sin_g + big_b * cos_g) / delta
        return v_j, w_j

    return controller


# --- the built-ins behind the controller interface (robots.api) --------------------------


def _param(spec: FollowerSpec, name: str, default: float) -> float:
    value = spec.params.get(name, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"params.{name}: expected a number, got {value!r}")
    return float(value)


def as_law(controller: Controller, d_j: float) -> ControlLaw:
    """A (x_ij, y_ij, v_i, beta_ij) controller as a law of the interface: (9)-(10) first."""

    def law(l: float, psi: float, beta: float, v_i: float, w_i: float, t: float
            ) -> tuple[float, float]:
        x_ij, y_ij = formation_errors(l, psi, d_j)
        return controller(x_ij, y_ij, v_i, beta)

    return law


def paper_factory(spec: FollowerSpec) -> ControlLaw:
    """(24)-(25)."""
    return as_law(create_paper_controller(spec.a, spec.b, spec.d), spec.d)


def sign_factory(spec: FollowerSpec) -> ControlLaw:
    """(16)-(17)."""
    return as_law(create_sign_controller(spec.a, spec.b, spec.d), spec.d)


def linear_factory(spec: FollowerSpec) -> ControlLaw:
    """(11)-(12); params k1, k2 (default 1)."""
    return as_law(create_linear_controller(_param(spec, "k1", 1.0), _param(spec, "k2", 1.0),
                                           spec.d), spec.d)


def lpsi_factory(spec: FollowerSpec) -> ControlLaw:
    """Das et al.'s l-psi baseline; params k1, k2 (default 1), offset (default 0.2 d)."""
    offset = spec.params.get("offset")
    return as_law(create_lpsi_controller(
        spec.d, _param(spec, "k1", 1.0), _param(spec, "k2", 1.0),
        None if offset is None else _param(spec, "offset", 0.0)), spec.d)


BUILTIN_FACTORIES: dict[str, ControllerFactory] = {
    "paper": paper_factory, "sign": sign_factory, "linear": linear_factory,
    "l-psi": lpsi_factory,
}
