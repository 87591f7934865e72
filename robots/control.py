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


def ellipse_value(v: float, w: float, a: float, b: float) -> float:
    """Left-hand side of the input constraint (3): v^2/a^2 + w^2/b^2 (<= 1 is admissible)."""
    return (v / a) ** 2 + (w / b) ** 2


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


CONTROLLERS = ("paper", "sign", "linear")


def create_controller(
    kind: str, a_j: float, b_j: float, d_j: float, k1: float = 1.0, k2: float = 1.0
) -> Controller:
    """The controller named `kind`: 'paper' (24)-(25), 'sign' (16)-(17), 'linear' (11)-(12)."""
    if kind == "paper":
        return create_paper_controller(a_j, b_j, d_j)
    if kind == "sign":
        return create_sign_controller(a_j, b_j, d_j)
    if kind == "linear":
        return create_linear_controller(k1, k2, d_j)
    raise ValueError(f"unknown controller {kind!r}; expected one of {', '.join(CONTROLLERS)}")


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


def wheel_constraint(wheel_speed_limit: float, track: float) -> tuple[float, float]:
    """Eq. (1): the inscribed ellipse of a differential drive, a = V/sqrt(2), b = sqrt(2) V / L."""
    if not (wheel_speed_limit > 0.0 and track > 0.0):
        raise ValueError(
            f"wheel constraint: V and L must be > 0, got V={wheel_speed_limit!r}, L={track!r}"
        )
    return wheel_speed_limit / math.sqrt(2.0), math.sqrt(2.0) * wheel_speed_limit / track
