"""Inputs of the column's head, robot 1: pure functions of time t -> (v_1, w_1)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

Trajectory = Callable[[float], tuple[float, float]]

TRAJECTORY_KINDS = ("paper", "constant", "sinusoid", "segments")


def paper_trajectory(t: float) -> tuple[float, float]:
    """Section V with ERRATA 1: v_1 = 0.5 sin t + 0.5, w_1 = v_1/2 before 7.5 s, -v_1/2 after."""
    v = 0.5 * math.sin(t) + 0.5
    return v, (v / 2.0 if t < 7.5 else -v / 2.0)


def create_constant_trajectory(v: float, w: float) -> Trajectory:
    def trajectory(t: float) -> tuple[float, float]:
        return v, w

    return trajectory


def create_sinusoid_trajectory(
    v0: float = 0.0, a_v: float = 0.0, f_v: float = 0.0, phi_v: float = 0.0,
    w0: float = 0.0, a_w: float = 0.0, f_w: float = 0.0, phi_w: float = 0.0,
) -> Trajectory:
    """v = v0 + A_v sin(f_v t + phi_v), w = w0 + A_w sin(f_w t + phi_w); f in rad/s."""

    def trajectory(t: float) -> tuple[float, float]:
        return v0 + a_v * math.sin(f_v * t + phi_v), w0 + a_w * math.sin(f_w * t + phi_w)

    return trajectory


def create_segments_trajectory(segments: Sequence[tuple[float, float, float]]) -> Trajectory:
    """Piecewise constant: each (t_start, v, w) holds from t_start until the next one starts.

    Before the first start the head stands still; the last segment holds to the end.
    """
    starts = [s[0] for s in segments]
    if not segments or any(b <= a for a, b in zip(starts, starts[1:])):
        raise ValueError(f"segments: need at least one, with increasing start times, got {starts}")

    def trajectory(t: float) -> tuple[float, float]:
        current = (0.0, 0.0)
        for t_start, v, w in segments:
            if t < t_start:
                break
            current = (v, w)
        return current

    return trajectory


def create_trajectory(spec: Mapping[str, Any]) -> Trajectory:
    """Build the head's trajectory from its (already validated) config mapping."""
    kind = spec.get("kind", "paper")
    if kind == "paper":
        return paper_trajectory
    if kind == "constant":
        return create_constant_trajectory(float(spec.get("v", 0.0)), float(spec.get("w", 0.0)))
    if kind == "sinusoid":
        params = {k: float(spec[k]) for k in
                  ("v0", "a_v", "f_v", "phi_v", "w0", "a_w", "f_w", "phi_w") if k in spec}
        return create_sinusoid_trajectory(**params)
    if kind == "segments":
        return create_segments_trajectory(
            [(float(s["t"]), float(s.get("v", 0.0)), float(s.get("w", 0.0)))
             for s in spec["segments"]]
        )
    raise ValueError(f"unknown trajectory kind {kind!r}; expected one of {TRAJECTORY_KINDS}")
