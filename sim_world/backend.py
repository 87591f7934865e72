"""The simulated world: a `WorldBackend` over the pure kinematics and sensor model."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from fleet.config import ScenarioConfig
from fleet.contract import Reading
from fleet.faults import rng_for
from fleet.world_api import WorldBackend
from sim_world.kinematics import (
    noisy_measurements,
    relative_measurements,
    saturate_to_ellipse,
    unicycle_step,
)


class SimWorld(WorldBackend):
    """Integrates (2) for all robots; each follower sees its leader through a noisy sensor."""

    def __init__(self, config: ScenarioConfig) -> None:
        robots = config.robots
        self.robot_ids = tuple(r.id for r in robots)
        self.poses = np.array([r.pose for r in robots], dtype=float)
        self.a = np.array([r.a for r in robots])
        self.b = np.array([r.b for r in robots])
        self.followers = np.arange(1, len(robots))
        self.leaders = self.followers - 1
        self.noise_std = np.array([[r.noise.l, r.noise.psi, r.noise.beta] for r in robots[1:]])
        self.noisy = bool(self.noise_std.any())
        self.rng = rng_for(config.seed, "sensor-noise")
        self.saturation_counts = np.zeros(len(robots), dtype=int)

    def sense(self, tick: int, t: float) -> dict[int, Reading | None]:
        true = relative_measurements(self.poses, self.leaders, self.followers)
        l_ij, psi, beta = noisy_measurements(self.rng, true, self.noise_std) if self.noisy else true
        readings: dict[int, Reading | None] = {self.robot_ids[0]: None}
        for n, j in enumerate(self.followers):
            readings[self.robot_ids[j]] = Reading(tick, t, float(l_ij[n]), float(psi[n]),
                                                  float(beta[n]))
        return readings

    def restore(self, poses: np.ndarray) -> None:
        """Resume from recorded poses (a restarted world)."""
        self.poses = np.array(poses, dtype=float)

    def actuate(self, commands: Mapping[int, tuple[float, float]], dt: float
                ) -> dict[int, tuple[float, float]]:
        v = np.array([commands[r][0] for r in self.robot_ids])
        w = np.array([commands[r][1] for r in self.robot_ids])
        v, w, cut = saturate_to_ellipse(v, w, self.a, self.b)
        self.saturation_counts += cut
        self.poses = unicycle_step(self.poses, v, w, dt)
        return {r: (float(v[n]), float(w[n])) for n, r in enumerate(self.robot_ids)}

    def truth(self) -> np.ndarray:
        return self.poses.copy()

    def saturations(self) -> dict[int, int]:
        return {r: int(self.saturation_counts[n]) for n, r in enumerate(self.robot_ids)}
