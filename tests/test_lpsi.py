"""The separation-bearing (l-psi) baseline of Das et al. (ref. [10]) in robots/control.py."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from robots.control import (
    CONTROLLERS,
    LPSI_DEFAULT_OFFSET_RATIO,
    create_controller,
    create_lpsi_controller,
    formation_errors,
)
from robots.trajectory import paper_trajectory
from sim_world.kinematics import relative_measurements, saturate_to_ellipse, unicycle_step

A, B, D = math.sqrt(2.0), math.sqrt(32.0), 1.0  # Section V
DT, DURATION = 0.01, 30.0
SECTION_V_POSES = [[0.0, 0.0, math.pi / 2], [-1.5, -1.5, 0.0], [-3.0, -0.5, -math.pi / 2]]


def test_at_zero_error_and_aligned_the_law_is_the_pure_feedforward() -> None:
    v, w = create_lpsi_controller(D)(0.0, 0.0, 0.7, 0.0)
    assert v == pytest.approx(0.7) and w == pytest.approx(0.0, abs=1e-12)


def test_at_zero_l_psi_error_the_law_is_the_feedforward_of_the_off_axis_point() -> None:
    # The off-axis point P_j at l^d = d_j - offset straight behind a leader of heading
    # beta (in the follower's frame): the leader is at P_j + l^d (cos beta, sin beta).
    offset, beta, v_i = 0.3, 0.4, 0.9
    x = offset + (D - offset) * math.cos(beta) - D
    y = (D - offset) * math.sin(beta)
    v, w = create_lpsi_controller(D, k1=2.0, k2=3.0, offset=offset)(x, y, v_i, beta)
    assert v == pytest.approx(v_i * math.cos(beta))
    assert w == pytest.approx(v_i * math.sin(beta) / offset)


def test_errors_push_the_follower_the_right_way() -> None:
    ctrl = create_lpsi_controller(D)
    v_far, _ = ctrl(0.5, 0.0, 0.0, 0.0)  # leader too far ahead: speed up
    v_near, _ = ctrl(-0.3, 0.0, 0.0, 0.0)  # too close: back off
    _, w_left = ctrl(0.0, 0.3, 0.0, 0.0)  # leader to the left: turn left
    assert v_far > 0.0 > v_near and w_left > 0.0


def test_registered_and_validated() -> None:
    assert "l-psi" in CONTROLLERS
    x, y, v_i, beta = 0.2, -0.1, 0.5, 0.3
    assert create_controller("l-psi", A, B, D, 1.5, 0.5)(x, y, v_i, beta) == \
        create_lpsi_controller(D, 1.5, 0.5, LPSI_DEFAULT_OFFSET_RATIO * D)(x, y, v_i, beta)
    assert create_controller("l-psi", A, B, D, offset=0.5)(x, y, v_i, beta) == \
        create_lpsi_controller(D, offset=0.5)(x, y, v_i, beta)
    with pytest.raises(ValueError, match="offset.*1.5"):
        create_lpsi_controller(D, offset=1.5)
    with pytest.raises(ValueError, match="k2=-1"):
        create_lpsi_controller(D, k2=-1.0)
    with pytest.raises(ValueError, match="d_j"):
        create_lpsi_controller(0.0)


def simulate(kind: str, trajectory: Callable[[float], tuple[float, float]] = paper_trajectory
             ) -> tuple[np.ndarray, np.ndarray]:
    """Section V in one process, in the lockstep order of the real system: the head first,
    each follower with its leader's command as sent; the world saturates onto (3).

    Returns E per tick and follower (shape (ticks, 2)) and saturated ticks per robot.
    """
    poses = np.array(SECTION_V_POSES)
    controllers = [create_controller(kind, A, B, D) for _ in range(2)]
    limits_a, limits_b = np.full(3, A), np.full(3, B)
    leaders, followers = np.array([0, 1]), np.array([1, 2])
    ticks = int(round(DURATION / DT))
    e = np.empty((ticks, 2))
    cut = np.zeros(3, dtype=int)
    for k in range(ticks):
        l_ij, psi, beta = relative_measurements(poses, leaders, followers)
        v, w = np.empty(3), np.empty(3)
        v[0], w[0] = trajectory(k * DT)
        for m, controller in enumerate(controllers):
            x_ij, y_ij = formation_errors(float(l_ij[m]), float(psi[m]), D)
            e[k, m] = math.hypot(x_ij, y_ij)
            v[m + 1], w[m + 1] = controller(x_ij, y_ij, float(v[m]), float(beta[m]))
        v, w, saturated = saturate_to_ellipse(v, w, limits_a, limits_b)
        cut += saturated
        poses = unicycle_step(poses, v, w, DT)
    return e, cut


def test_lpsi_column_of_section_v_converges_to_a_band_well_below_the_start() -> None:
    e, cut = simulate("l-psi")
    t = np.arange(len(e)) * DT
    print(f"l-psi, Section V: E(0) = {e[0]}, final E = {e[-1]}, "
          f"mean E after 10 s = {e[t >= 10].mean(axis=0)}, max E after 10 s = "
          f"{e[t >= 10].max(axis=0)}, saturated ticks per robot = {cut}")
    assert e[0] == pytest.approx([math.hypot(0.5, 1.5), 1.5])
    # Measured: mean E after 10 s is 0.34 and 0.18 m, the largest 0.84 and 0.69 m. SBC has
    # no w_i here, and its column is the leader's frame (P_j behind the leader), not the
    # paper's (the leader ahead of the follower), so on the head's 2 m radius arcs E does not
    # go to 0; it stays bounded, far below the 1.5-1.6 m it started from.
    assert np.all(e[t >= 10].mean(axis=0) < 0.5)
    assert np.all(e[t >= 10].max(axis=0) < 1.1)
    assert np.all(e[(t >= 2) & (t < 10)].min(axis=0) < 0.05)  # passes close to the column
    # Measured 76 and 89 saturated ticks (of 3000) for robots 2 and 3: the law ignores (3).
    assert cut[0] == 0
    assert np.all((cut[1:] > 10) & (cut[1:] < 400))


def test_lpsi_column_converges_to_zero_when_the_head_goes_straight() -> None:
    # Without turns the missing w_i and the frame of the target do not matter: E -> 0.
    e, cut = simulate("l-psi", lambda t: (0.5 * math.sin(t) + 0.5, 0.0))
    assert np.all(e[-1] < 1e-6) and np.all(e[-500:].max(axis=0) < 1e-5)
    assert np.all(cut[1:] > 0)  # measured 95 and 90: the start saturates


def test_paper_controller_in_the_same_world_converges_without_saturation() -> None:
    # The contrast that motivates the paper, in the same single-process world.
    e, cut = simulate("paper")
    assert np.all(e[-1] < 1e-5)
    assert np.all(cut == 0)
