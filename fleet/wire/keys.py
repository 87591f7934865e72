"""The keys of one run and the names of its links: where each message goes, and how its
link is counted and matched by fault patterns (docs/contract.md)."""

from __future__ import annotations

from dataclasses import dataclass

from fleet.wire.fields import MessageError, quote

ROOT = "fleet"


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run."""

    run_id: str

    def __post_init__(self) -> None:
        if not self.run_id or any(c in self.run_id for c in "/*$?#"):
            raise ValueError(f"run id must be a non-empty key chunk, got {quote(self.run_id)}")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run_id}"

    def sensor(self, robot: int) -> str:
        """World -> robot: the reading of the robot's leader (head: the clock only)."""
        return f"{self.prefix}/world/sensor/{robot}"

    def control(self) -> str:
        """World -> all: run control (end of run)."""
        return f"{self.prefix}/world/control"

    def command(self, robot: int) -> str:
        """Robot -> world and robot -> its follower (issue 14: one publication per tick):
        the (v, w) command the robot sends to its wheels, its follower's v_i."""
        return f"{self.prefix}/robot/{robot}/cmd"

    def all_commands(self) -> str:
        return f"{self.prefix}/robot/*/cmd"

    def leader_velocity(self, leader: int, can: bool) -> str:
        """What a follower of `leader` subscribes to: the leader's one publication per tick
        (its `cmd`, or its `can/tx` whose `sent` is the (v, w) it applies)."""
        return self.can_tx(leader) if can else self.command(leader)

    def can_tx(self, robot: int) -> str:
        """Robot -> its motor drivers (and its follower): CAN frames (Set_Input_Vel per
        wheel axis)."""
        return f"{self.prefix}/robot/{robot}/can/tx"

    def all_can_tx(self) -> str:
        return f"{self.prefix}/robot/*/can/tx"

    def can_rx(self, robot: int) -> str:
        """Motor drivers -> robot: CAN frames (Heartbeat, Get_Encoder_Estimates)."""
        return f"{self.prefix}/robot/{robot}/can/rx"

    def stats(self, robot: int) -> str:
        """Robot -> world: the robot's link counters, at the end of a run."""
        return f"{self.prefix}/robot/{robot}/stats"

    def all_stats(self) -> str:
        return f"{self.prefix}/robot/*/stats"

    def truth(self) -> str:
        """World -> observers (recorder, viewer): the ground truth of each tick, once per tick."""
        return f"{self.prefix}/world/truth"

    def status(self) -> str:
        """World queryable: the run's state (tick, robots' last tick, errors, link counters)."""
        return f"{self.prefix}/world/status"

    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def alive_robot(self, robot: int) -> str:
        return f"{self.prefix}/alive/robot/{robot}"

    def alive_robots(self) -> str:
        return f"{self.prefix}/alive/robot/*"

    def alive_world(self) -> str:
        return f"{self.prefix}/alive/world"

    def alive_bridge(self, robot: int) -> str:
        """A CAN bridge's token: declared once it carries the robot's frames to its bus."""
        return f"{self.prefix}/alive/bridge/{robot}"

    def robot_of(self, key: str) -> int:
        """The robot id in a key under ``<prefix>/robot/<id>/...`` or ``alive/robot/<id>``."""
        parts = key.split("/")
        try:
            return int(parts[parts.index("robot") + 1])
        except (ValueError, IndexError) as exc:
            raise MessageError(key, "key", "expected .../robot/<integer id>/...") from exc


# --- link names, as counted and as fault patterns match them -----------------------------


def sensor_link(robot: int) -> str:
    return f"sensor/{robot}"


def command_link(robot: int) -> str:
    return f"cmd/{robot}"


def lead_link(leader: int, follower: int) -> str:
    return f"lead/{leader}->{follower}"


def can_tx_link(robot: int) -> str:
    return f"can/{robot}"


def can_rx_link(robot: int) -> str:
    return f"can/{robot}/rx"


def control_link(robot: int) -> str:
    """The world's control messages as robot `robot` receives them."""
    return f"control/{robot}"


def robot_links(robot: int) -> frozenset[str]:
    """The links robot `robot` has a side of, the only ones its stats may count."""
    return frozenset({sensor_link(robot), command_link(robot), can_tx_link(robot),
                      can_rx_link(robot), lead_link(robot - 1, robot),
                      lead_link(robot, robot + 1), control_link(robot)})
