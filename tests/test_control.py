"""Unit tests of the pure controller core (robots/control.py) and the head's trajectories."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from robots.control import (
    create_controller,
    create_linear_controller,
    create_paper_controller,
    create_sign_controller,
    ellipse_value,
    formation_errors,
    saturation_lambda,
    theorem1_feasibility,
    wheel_constraint,
)
from robots.trajectory import create_trajectory, paper_trajectory

A, B, D = math.sqrt(2.0), math.sqrt(32.0), 1.0  # Section V


def test_measurements_9_10_put_the_leader_at_the_virtual_point_when_in_column() -> None:
    # Leader straight ahead at the desired separation: zero error.
    assert formation_errors(1.0, 0.0, 1.0) == (0.0, 0.0)
    x, y = formation_errors(2.0, math.pi / 2, 1.0)
    assert x == pytest.approx(-1.0) and y == pytest.approx(2.0)


def test_lambda_is_min_abs_one() -> None:
    assert [saturation_lambda(x) for x in (-3.0, -0.5, 0.0, 0.25, 1.0, 7.0)] == \
        [1.0, 0.5, 0.0, 0.25, 1.0, 1.0]


def test_paper_controller_at_zero_error_is_the_feedforward() -> None:
    ctrl = create_paper_controller(A, B, D)
    v_i, beta = 0.8, 0.3
    v, w = ctrl(0.0, 0.0, v_i, beta)
    assert v == pytest.approx(v_i * math.cos(beta))
    assert w == pytest.approx(v_i * math.sin(beta) / D)


def test_paper_controller_far_away_is_the_midpoint_d_of_theorem_2() -> None:
    # |x|, |y| > 1: lambda = 1 and (24)-(25) equal (16)-(17).
    paper, sign = create_paper_controller(A, B, D), create_sign_controller(A, B, D)
    for x, y in ((3.0, 2.0), (-5.0, 1.5), (2.0, -4.0)):
        assert paper(x, y, 0.7, -0.4) == pytest.approx(sign(x, y, 0.7, -0.4))


def test_linear_controller_is_11_12() -> None:
    ctrl = create_linear_controller(2.0, 3.0, 0.5)
    v, w = ctrl(0.1, -0.2, 1.0, 0.0)
    assert v == pytest.approx(2.0 * 0.1 + 1.0)
    assert w == pytest.approx((3.0 * -0.2) / 0.5)
    with pytest.raises(ValueError, match="k1"):
        create_linear_controller(0.0, 1.0, 1.0)


def test_create_controller_rejects_unknown_names() -> None:
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        create_controller("pid", A, B, D)


def test_noisy_inputs_never_give_nan() -> None:
    # A leader velocity slightly beyond a_j (noise) makes the sqrt argument negative.
    ctrl = create_paper_controller(A, B, D)
    v, w = ctrl(0.3, -0.2, A * 1.001, 0.0)
    assert math.isfinite(v) and math.isfinite(w)


@st.composite
def feasible_pair(draw: st.DrawFn) -> tuple[float, float, float, float]:
    a_j = draw(st.floats(0.05, 5.0))
    b_j = draw(st.floats(0.05, 10.0))
    d_j = draw(st.floats(0.05, 5.0))
    a_i = draw(st.floats(0.01, 1.0)) * min(a_j, d_j * b_j)
    assume(theorem1_feasibility(a_i, a_j, b_j, d_j).feasible)
    return a_i, a_j, b_j, d_j


@settings(max_examples=800, deadline=None)
@given(pair=feasible_pair(), x=st.floats(-50, 50), y=st.floats(-50, 50),
       speed=st.floats(-1.0, 1.0), beta=st.floats(-math.pi, math.pi),
       kind=st.sampled_from(["paper", "sign"]))
def test_commands_stay_inside_the_ellipse_when_theorem_1_holds(
        pair: tuple[float, float, float, float], x: float, y: float, speed: float,
        beta: float, kind: str) -> None:
    """Corollary 1 / Theorem 2: for |v_i| <= a_i and a_i < min{a_j, d_j b_j}, the command
    of (24)-(25) (and of (16)-(17)) satisfies (3)."""
    a_i, a_j, b_j, d_j = pair
    v_i = speed * a_i
    v, w = create_controller(kind, a_j, b_j, d_j)(x, y, v_i, beta)
    assert ellipse_value(v, w, a_j, b_j) <= 1.0 + 1e-9


def test_theorem_1_strict_case_and_margin() -> None:
    result = theorem1_feasibility(1.0, 1.5, 4.0, 1.0)
    assert result.feasible and not result.by_remark_3
    assert result.margin == pytest.approx(0.5) and result.bound == pytest.approx(1.5)


def test_theorem_1_remark_3_equality_case() -> None:
    # Section V: a_i = a_j = sqrt(2) < d_j b_j = sqrt(32): feasible through Remark 3.
    result = theorem1_feasibility(A, A, B, D)
    assert result.feasible and result.by_remark_3 and result.margin == 0.0
    # a_i = a_j = d_j b_j: excluded by Remark 3.
    assert not theorem1_feasibility(1.0, 1.0, 2.0, 0.5).feasible


def test_theorem_1_fails_for_a_faster_leader_or_a_short_separation() -> None:
    assert not theorem1_feasibility(2.0, 1.5, 4.0, 1.0).feasible
    short = theorem1_feasibility(1.0, 1.5, 4.0, 0.2)  # d_j b_j = 0.8 < a_i
    assert not short.feasible and short.margin == pytest.approx(-0.2)
    with pytest.raises(ValueError, match="d_j must be"):
        theorem1_feasibility(1.0, 1.0, 1.0, -1.0)


def test_wheel_constraint_eq_1_gives_section_v_ellipse() -> None:
    a, b = wheel_constraint(2.0, 0.5)  # ERRATA 7
    assert a == pytest.approx(A) and b == pytest.approx(B)


def test_paper_trajectory_follows_errata_1() -> None:
    v, w = paper_trajectory(math.pi / 2)
    assert v == pytest.approx(1.0) and w == pytest.approx(0.5)
    v, w = paper_trajectory(8.0)
    assert w == pytest.approx(-v / 2)


def test_trajectory_kinds() -> None:
    assert create_trajectory({"kind": "constant", "v": 0.3, "w": 0.1})(5.0) == (0.3, 0.1)
    sinus = create_trajectory({"kind": "sinusoid", "v0": 0.5, "a_v": 0.2, "f_v": 1.0,
                               "w0": 0.0, "a_w": 0.1, "f_w": 2.0, "phi_w": math.pi / 2})
    v, w = sinus(math.pi / 2)
    assert v == pytest.approx(0.7) and w == pytest.approx(0.1 * math.sin(math.pi * 1.5))
    seg = create_trajectory({"kind": "segments", "segments": [
        {"t": 0.0, "v": 0.2, "w": 0.0}, {"t": 5.0, "v": 0.4, "w": 0.1}]})
    assert seg(4.99) == (0.2, 0.0) and seg(5.0) == (0.4, 0.1) and seg(100.0) == (0.4, 0.1)
    with pytest.raises(ValueError, match="increasing"):
        create_trajectory({"kind": "segments", "segments": [{"t": 1.0}, {"t": 1.0}]})
