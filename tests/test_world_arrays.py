"""The world per tick in arrays (issue 14): the array path the shell calls is the same world
as the per-robot dicts, number for number, and a world that only has the dicts (hardware,
plugins) still works through the defaults."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pytest

from fleet.scenario.config import ScenarioConfig
from fleet.wire.contract import Command, CommandMsg, Reading
from fleet.world.backend import WorldBackend, WorldKind
from fleet.world.tick import HeldCommands
from sim_world.backend import SimWorld

DT = 0.01


def test_simworld_sense_arrays_and_sense_are_one_reading(paper_config: ScenarioConfig
                                                          ) -> None:
    arrays, dicts = SimWorld(paper_config), SimWorld(paper_config)
    for k in range(5):
        sensed, readings = arrays.sense_arrays(k, k * DT), dicts.sense(k, k * DT)
        assert readings[1] is None and sensed.present is None
        assert [readings[r] for r in (2, 3)] == [
            Reading(k, k * DT, *row) for row in zip(sensed.l.tolist(), sensed.psi.tolist(),
                                                    sensed.beta.tolist())]
        arrays.actuate_arrays(np.array([0.5, 0.4, 0.3]), np.array([0.1, 0.0, -0.1]), DT)
        dicts.actuate({1: (0.5, 0.1), 2: (0.4, 0.0), 3: (0.3, -0.1)}, DT)
    assert np.array_equal(arrays.truth(), dicts.truth())


def test_simworld_actuate_arrays_saturates_onto_the_ellipse_as_actuate_does(
        paper_config: ScenarioConfig) -> None:
    arrays, dicts = SimWorld(paper_config), SimWorld(paper_config)
    v, w = np.array([10.0, 0.5, 0.0]), np.array([0.0, 0.1, 20.0])  # robots 1 and 3 too fast
    v_out, w_out = arrays.actuate_arrays(v, w, DT)
    applied = dicts.actuate({1: (10.0, 0.0), 2: (0.5, 0.1), 3: (0.0, 20.0)}, DT)
    assert list(zip(v_out.tolist(), w_out.tolist())) == [applied[r] for r in (1, 2, 3)]
    assert v_out[0] == pytest.approx(math.sqrt(2)) and w_out[2] == pytest.approx(math.sqrt(32))
    assert arrays.saturations() == dicts.saturations() == {1: 1, 2: 0, 3: 1}
    assert np.array_equal(arrays.truth(), dicts.truth())
    assert v.tolist() == [10.0, 0.5, 0.0]  # the held commands are read, never written


def test_a_can_wheeled_simworld_refuses_velocity_arrays(paper_can_config: ScenarioConfig
                                                        ) -> None:
    world = SimWorld(paper_can_config)
    with pytest.raises(ValueError, match="CAN frames"):
        world.actuate_arrays(np.zeros(3), np.zeros(3), DT)
    v, w = world.actuate_arrays(None, None, DT)  # the drivers, unpowered: standing still
    assert v.tolist() == w.tolist() == [0.0, 0.0, 0.0]


class DictWorld(WorldBackend):
    """A world with only the per-robot methods, as a hardware or plugin world may be:
    robot 3's sensor sees nothing; with `can` it reports no applied command."""

    def __init__(self, can: bool = False) -> None:
        self.robot_ids = (1, 2, 3)
        self.kind = WorldKind("hardware", can_wheels=can, ground_truth=False)
        self.taken: list[Mapping[int, tuple[float, float]]] = []

    def sense(self, tick: int, t: float) -> dict[int, Reading | None]:
        return {1: None, 2: Reading(tick, t, 1.5, 0.25, -0.125), 3: None}

    def actuate(self, commands: Mapping[int, tuple[float, float]], dt: float
                ) -> dict[int, tuple[float, float]]:
        self.check_commands(commands)
        self.taken.append(dict(commands))
        return dict(commands)


def test_a_dict_world_runs_on_the_array_path_through_the_defaults() -> None:
    world = DictWorld()
    sensed = world.sense_arrays(7, 0.07)
    assert sensed.present is not None and sensed.present.tolist() == [True, False]
    assert sensed.l[0] == 1.5 and sensed.psi[0] == 0.25 and sensed.beta[0] == -0.125
    assert math.isnan(sensed.l[1])
    applied = world.actuate_arrays(np.array([0.1, 0.2, 0.3]), np.array([0.0, -0.5, 0.5]), DT)
    assert world.taken == [{1: (0.1, 0.0), 2: (0.2, -0.5), 3: (0.3, 0.5)}]
    assert applied is not None and applied[1].tolist() == [0.0, -0.5, 0.5]


def test_a_dict_world_that_says_no_applied_command_gives_none() -> None:
    world = DictWorld(can=True)
    assert world.actuate_arrays(None, None, DT) is None
    assert world.taken == [{}]


def test_held_commands_keep_the_newest_by_t_and_a_dead_robot_stands() -> None:
    held = HeldCommands((1, 2, 3))
    assert held.tick_of(2) == -1 and held.v.tolist() == [0.0, 0.0, 0.0]
    held.take(2, CommandMsg(4, 0.04, (Command(4, 0.04, 0.5, 0.1), Command(3, 0.03, 0.4, 0.0))))
    held.take(2, CommandMsg(5, 0.05, (Command(2, 0.02, 9.0, 9.0),)))  # older: not held
    held.take(3, CommandMsg(5, 0.05, ()))  # nothing delivered: the last one stays
    assert held.tick_of(2) == 4 and held.v.tolist() == [0.0, 0.5, 0.0]
    assert held.w.tolist() == [0.0, 0.1, 0.0]
    held.stand(2, 6, 0.06)
    assert held.tick_of(2) == 6 and held.v[1] == 0.0 and held.w[1] == 0.0
    # Its answer to the tick it died in, taken after: it still stands (it did not, once,
    # in test_fleet_run: the dead robot moved on with that answer to the end of the run).
    held.take(2, CommandMsg(6, 0.06, (Command(6, 0.06, 0.7, 0.2),)))
    assert held.v[1] == 0.0 and held.w[1] == 0.0
    held.take(2, CommandMsg(7, 0.07, (Command(7, 0.07, 0.7, 0.2),)))  # back: it moves
    assert held.v[1] == 0.7
    held.stand(2, 8, 0.08)
    held.restore(9, 0.09, {1: (0.1, 0.2), 2: (0.3, 0.4), 3: (0.5, 0.6)})
    assert held.v.tolist() == [0.1, 0.3, 0.5] and held.tick_of(3) == 9



def test_simworld_errors_are_of_the_poses_now_whether_or_not_it_sensed_them(
        paper_config: ScenarioConfig) -> None:
    sensing, fresh = SimWorld(paper_config), SimWorld(paper_config)
    for k in range(3):
        sensing.sense_arrays(k, k * DT)  # keeps its true measurements for the errors
        assert all(np.array_equal(a, b) for a, b in zip(sensing.formation_errors(),
                                                        fresh.formation_errors()))
        for world in (sensing, fresh):
            world.actuate_arrays(np.array([0.5, 0.4, 0.3]), np.array([0.1, 0.0, -0.1]), DT)
        assert all(np.array_equal(a, b) for a, b in zip(sensing.formation_errors(),
                                                        fresh.formation_errors()))
    sensing.restore(np.zeros((3, 3)))
    fresh.restore(np.zeros((3, 3)))
    assert all(np.array_equal(a, b) for a, b in zip(sensing.formation_errors(),
                                                    fresh.formation_errors()))
