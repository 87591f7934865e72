"""Differential-drive kinematics between the body's (v, w) and the wheel speeds, and the
units ODrive speaks (rev/s). Pure arithmetic: no CAN library needed."""

from __future__ import annotations

import math
from numbers import Real


def _check_positive(name: str, value: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, Real)
        or not (math.isfinite(value) and value > 0)
    ):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def wheel_speeds(v: float, w: float, wheel_radius: float, track: float) -> tuple[float, float]:
    """Body (v m/s, w rad/s) -> wheel speeds (omega_l, omega_r) in rad/s.

    omega_l = (v - w L/2) / r, omega_r = (v + w L/2) / r; forward is positive on both wheels
    (any physical mirroring of the left motor belongs in the drive's configuration).
    """
    r = _check_positive("wheel_radius", wheel_radius)
    half = 0.5 * _check_positive("track", track)
    return (v - w * half) / r, (v + w * half) / r


def body_velocity(
    omega_l: float, omega_r: float, wheel_radius: float, track: float
) -> tuple[float, float]:
    """Inverse of :func:`wheel_speeds`: v = (omega_r + omega_l) r/2, w = (omega_r - omega_l) r/L.

    Used to turn the wheel speeds a drive actually applied back into the body motion.
    """
    r = _check_positive("wheel_radius", wheel_radius)
    length = _check_positive("track", track)
    return 0.5 * (omega_r + omega_l) * r, (omega_r - omega_l) * r / length


def rad_s_to_rev_s(omega: float) -> float:
    """ODrive speaks turns (rev/s); the kinematics speak rad/s."""
    return omega / (2.0 * math.pi)


def rev_s_to_rad_s(rev_s: float) -> float:
    """Inverse of :func:`rad_s_to_rev_s`."""
    return rev_s * 2.0 * math.pi
