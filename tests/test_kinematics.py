"""Unit tests of the simulated world's pure core (sim_world/kinematics.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_world.kinematics import (
    formation_errors_truth,
    noisy_measurements,
    relative_measurements,
    saturate_to_ellipse,
    unicycle_step,
    wrap_angle,
)


def arc(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """The textbook closed form of (2) for constant (v, w), or a straight line."""
    x, y, th = pose
    if abs(w) < 1e-9:
        return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th])
    return np.array([x + v / w * (math.sin(th + w * dt) - math.sin(th)),
                     y - v / w * (math.cos(th + w * dt) - math.cos(th)), th + w * dt])


@settings(max_examples=100, deadline=None)
@given(v=st.floats(-2, 2), w=st.one_of(st.just(0.0), st.floats(-6, 6).filter(
    lambda w: abs(w) > 1e-3)), theta=st.floats(-math.pi, math.pi),
       dt=st.sampled_from([0.001, 0.01, 0.1]))
def test_unicycle_step_is_the_exact_arc(v: float, w: float, theta: float, dt: float) -> None:
    pose = np.array([[0.3, -0.2, theta]])
    exact = unicycle_step(pose, np.array([v]), np.array([w]), dt)[0]
    fine = arc(pose[0], v, w, dt)
    assert exact[:2] == pytest.approx(fine[:2], abs=1e-9)
    assert wrap_angle(exact[2] - fine[2]) == pytest.approx(0.0, abs=1e-9)


def test_unicycle_step_for_all_robots_at_once_including_straight_lines() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, math.pi / 2]])
    out = unicycle_step(poses, np.array([1.0, math.pi / 2]), np.array([0.0, math.pi]), 1.0)
    assert out[0] == pytest.approx([1.0, 0.0, 0.0])
    # Half a circle of radius 0.5 starting north at (1, 1): ends at (0, 1) facing south.
    assert out[1][:2] == pytest.approx([0.0, 1.0])
    assert out[1][2] == pytest.approx(-math.pi / 2)


def test_relative_measurements_range_bearing_and_heading() -> None:
    poses = np.array([[1.0, 1.0, 0.5], [0.0, 0.0, math.pi / 4]])
    l_ij, psi, beta = relative_measurements(poses, np.array([0]), np.array([1]))
    assert l_ij[0] == pytest.approx(math.sqrt(2))
    assert psi[0] == pytest.approx(0.0)  # straight ahead of the follower
    assert beta[0] == pytest.approx(0.5 - math.pi / 4)
    x, y = formation_errors_truth(poses, np.array([0]), np.array([1]), np.array([1.0]))
    assert x[0] == pytest.approx(math.sqrt(2) - 1.0) and y[0] == pytest.approx(0.0, abs=1e-12)


def test_noise_is_seeded_and_per_quantity() -> None:
    true = (np.array([1.0, 2.0]), np.array([0.1, 0.2]), np.array([0.0, 0.0]))
    std = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.05]])
    a = noisy_measurements(np.random.default_rng(7), true, std)
    b = noisy_measurements(np.random.default_rng(7), true, std)
    for qa, qb in zip(a, b):
        assert np.array_equal(qa, qb)
    assert a[0][0] != 1.0 and a[0][1] == 2.0  # only the quantities with a std move
    assert a[1].tolist() == pytest.approx([0.1, 0.2])
    assert a[2][0] == 0.0 and a[2][1] != 0.0


def test_saturation_scales_back_onto_the_ellipse_and_marks_it() -> None:
    a, b = np.array([1.0, 1.0]), np.array([2.0, 2.0])
    v, w, cut = saturate_to_ellipse(np.array([2.0, 0.5]), np.array([0.0, 0.5]), a, b)
    assert cut.tolist() == [True, False]
    assert v.tolist() == pytest.approx([1.0, 0.5]) and w.tolist() == pytest.approx([0.0, 0.5])
