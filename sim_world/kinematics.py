"""The simulated world's pure core: unicycle kinematics (2), the range/bearing sensor and the
physical input limit (3). Vectorised over all robots with numpy; no I/O, no clock.

Poses are arrays of shape (N, 3): columns x, y, theta (world frame, m and rad).
"""

from __future__ import annotations

import numpy as np

from fleet.scenario.constraints import ellipse_value


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def unicycle_step(poses: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """Eq. (2) integrated exactly over dt for a constant (v, w) per robot.

    The chord form x += v dt sinc(w dt / 2) cos(theta + w dt / 2) is exact for an arc and
    stays finite as w -> 0 (np.sinc is sin(pi x)/(pi x)).
    """
    theta = poses[:, 2]
    half_turn = 0.5 * w * dt
    chord = v * dt * np.sinc(half_turn / np.pi)
    mid = theta + half_turn
    out = np.empty_like(poses)
    out[:, 0] = poses[:, 0] + chord * np.cos(mid)
    out[:, 1] = poses[:, 1] + chord * np.sin(mid)
    out[:, 2] = wrap_angle(theta + w * dt)
    return out


def relative_measurements(
    poses: np.ndarray, leaders: np.ndarray | slice, followers: np.ndarray | slice
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True (l_ij, psi_ij, beta_ij) of each leader seen from its follower.

    l: distance between centres; psi: bearing of the leader's centre from the follower's
    heading; beta = theta_i - theta_j. Both angles wrapped to [-pi, pi).
    """
    return relative_between(poses[leaders], poses[followers])


def relative_between(lead: np.ndarray, foll: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`relative_measurements` of leader poses `lead` and follower poses `foll`, (M, 3) each,
    row by row."""
    dx = lead[:, 0] - foll[:, 0]
    dy = lead[:, 1] - foll[:, 1]
    l_ij = np.hypot(dx, dy)
    psi = wrap_angle(np.arctan2(dy, dx) - foll[:, 2])
    beta = wrap_angle(lead[:, 2] - foll[:, 2])
    return l_ij, np.asarray(psi), np.asarray(beta)


def formation_errors_truth(
    poses: np.ndarray, leaders: np.ndarray | slice, followers: np.ndarray | slice,
    d: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth (x_ij, y_ij): the leader's position in the follower's frame O_j xy."""
    l_ij, psi, _ = relative_measurements(poses, leaders, followers)
    return errors_from_measurements(l_ij, psi, d)


def errors_from_measurements(l_ij: np.ndarray, psi: np.ndarray, d: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
    """(x_ij, y_ij) from the true (l_ij, psi_ij): x = l cos(psi) - d, y = l sin(psi)."""
    return l_ij * np.cos(psi) - d, l_ij * np.sin(psi)


def noisy_measurements(
    rng: np.random.Generator,
    true: tuple[np.ndarray, np.ndarray, np.ndarray],
    std: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Add independent Gaussian noise; `std` has shape (M, 3): std of l, psi, beta per follower.

    A draw is made for every quantity every tick, even at std 0, so that changing one
    robot's noise leaves every other robot's draws unchanged for the same seed.
    """
    return with_noise(true, noise_draws(rng, std))


def noise_draws(rng: np.random.Generator, std: np.ndarray) -> np.ndarray:
    """One tick's noise for every follower, (M, 3): drawn for all of them at once, so that a
    tick's draws do not depend on which followers read it first (`fleet.world.skew`)."""
    draws: np.ndarray = rng.standard_normal(std.shape) * std
    return draws


def with_noise(true: tuple[np.ndarray, np.ndarray, np.ndarray], draws: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The readings: the true (l, psi, beta) plus the draws (rows in the same order)."""
    l_ij = np.maximum(true[0] + draws[:, 0], 0.0)
    return (l_ij, np.asarray(wrap_angle(true[1] + draws[:, 1])),
            np.asarray(wrap_angle(true[2] + draws[:, 2])))


def saturate_to_ellipse(
    v: np.ndarray, w: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scale each command outside its ellipse (3) radially back onto the boundary.

    Returns (v, w, saturated) where `saturated` marks the robots whose command was cut.
    """
    value = ellipse_value(v, w, a, b)
    saturated = value > 1.0
    if not saturated.any():  # most ticks: the same numbers as a scale of 1, in fewer passes
        return v.copy(), w.copy(), saturated
    scale = np.where(saturated, 1.0 / np.sqrt(np.maximum(value, 1.0)), 1.0)
    return v * scale, w * scale, saturated
