"""A robot's side of its ODrive axes' lifecycle: a small pure state machine, no bus, no clock.

Why: a real ODrive boots IDLE and takes no set-point until the host has put it in closed loop;
a host that does not watch the heartbeats drives on blind when an axis drops out. The robot
process (``robots.node``) feeds this machine every decoded heartbeat and asks it which frames
to send; all frames are built with the DBC (``fleet.wire.can_codec``, cantools) and every name
(state, error) comes from the DBC's value tables (``fleet.wire.dbc``).

Phases: ``arming`` (start-up frames sent, waiting for every axis to report
CLOSED_LOOP_CONTROL without error), ``running`` (commands go to the wheels), ``faulted`` (an
axis left closed loop or reports an error: the robot commands a stop until every axis is back
in closed loop without error), ``stopping`` (IDLE requested on the way out).
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from fleet.wire.can_codec import (
    AXIS_STATE_CLOSED_LOOP_CONTROL,
    AXIS_STATE_IDLE,
    CONTROL_MODE_VELOCITY,
    INPUT_MODE_PASSTHROUGH,
    encode_clear_errors,
    encode_set_axis_state,
    encode_set_controller_mode,
)
from fleet.wire.dbc import error_names, state_name

ARMING, RUNNING, FAULTED, STOPPING = "arming", "running", "faulted", "stopping"


@dataclass(frozen=True)
class AxisReport:
    """The latest heartbeat of one axis."""

    state: int
    error: int
    t: float

    @property
    def healthy(self) -> bool:
        return self.state == AXIS_STATE_CLOSED_LOOP_CONTROL and self.error == 0

    def describe(self) -> str:
        names = error_names(self.error)
        return state_name(self.state) + (f" with {'|'.join(names)}" if names else "")


class AxisLifecycle:
    """The lifecycle of one robot's axes (node ids ``nodes``), driven by its heartbeats."""

    def __init__(self, robot_id: int, nodes: tuple[int, ...],
                 input_mode: int = INPUT_MODE_PASSTHROUGH) -> None:
        self.robot_id = robot_id
        self.nodes = tuple(nodes)
        self.input_mode = input_mode
        self.phase = ARMING
        self.reports: dict[int, AxisReport] = {}
        self.fault = ""  # what made the robot stop, for its log and `fleet status`
        self.faults = 0  # how many times an axis dropped out while running

    # --- frames out ------------------------------------------------------------------------

    def startup_frames(self, t: float) -> list[can.Message]:
        """Clear_Errors, Set_Controller_Mode (velocity), Set_Axis_State closed loop, per axis."""
        self.phase = ARMING
        out: list[can.Message] = []
        for node in self.nodes:
            out += [encode_clear_errors(node, timestamp=t),
                    encode_set_controller_mode(node, CONTROL_MODE_VELOCITY, self.input_mode,
                                               timestamp=t),
                    encode_set_axis_state(node, AXIS_STATE_CLOSED_LOOP_CONTROL, timestamp=t)]
        return out

    def shutdown_frames(self, t: float) -> list[can.Message]:
        """Set_Axis_State IDLE for each axis: a clean exit leaves the drives disarmed."""
        self.phase = STOPPING
        return [encode_set_axis_state(node, AXIS_STATE_IDLE, timestamp=t) for node in self.nodes]

    # --- heartbeats in ---------------------------------------------------------------------

    def on_heartbeat(self, node: int, axis_error: int, axis_state: int, t: float) -> str | None:
        """Take one heartbeat; returns a line to log when the robot must stop or may go on."""
        if node not in self.nodes:
            return None
        report = AxisReport(int(axis_state), int(axis_error), t)
        self.reports[node] = report
        if self.phase == ARMING and self.armed:
            self.phase = RUNNING
        elif self.phase == RUNNING and not report.healthy:
            self.phase = FAULTED
            self.faults += 1
            self.fault = (f"axis {node} reports {report.describe()} at t={t:.3f} s: "
                          "commanding a stop")
            return f"robot {self.robot_id}: {self.fault}"
        elif self.phase == FAULTED and self.armed:
            self.phase = RUNNING
            return (f"robot {self.robot_id}: axes {', '.join(map(str, self.nodes))} back in "
                    f"CLOSED_LOOP_CONTROL at t={t:.3f} s: driving on")
        return None

    @property
    def armed(self) -> bool:
        """Every axis' latest heartbeat reports CLOSED_LOOP_CONTROL without error."""
        return all(node in self.reports and self.reports[node].healthy for node in self.nodes)

    @property
    def idle(self) -> bool:
        """Every axis' latest heartbeat reports IDLE."""
        return all(node in self.reports and self.reports[node].state == AXIS_STATE_IDLE
                   for node in self.nodes)

    @property
    def must_stop(self) -> bool:
        """The wheels get zero set-points: an axis dropped out (or we are not running)."""
        return self.phase != RUNNING

    def not_ready(self) -> str:
        """Why the axes are not (yet) armed: each unhealthy axis and what it reports."""
        parts = []
        for node in self.nodes:
            report = self.reports.get(node)
            if report is None:
                parts.append(f"axis {node} sent no heartbeat")
            elif not report.healthy:
                parts.append(f"axis {node} reports {report.describe()}")
        return "; ".join(parts) or "all axes in CLOSED_LOOP_CONTROL"


class AxesNotReady(TimeoutError):
    """The axes did not reach closed loop in time: the robot does not join the fleet."""


def heartbeats_of(payload_frames: tuple[bytes, ...]) -> list[tuple[int, int, int]]:
    """(node, axis_error, axis_state) of every valid Heartbeat among packed driver frames."""
    from fleet.wire.can_codec import CMD_HEARTBEAT, FrameError, decode_frame, unpack_frame

    out = []
    for raw in payload_frames:
        try:
            frame = decode_frame(unpack_frame(raw))
        except FrameError:
            continue
        if frame.cmd_id == CMD_HEARTBEAT:
            out.append((frame.node_id, int(frame.signals["Axis_Error"]),
                        int(frame.signals["Axis_State"])))
    return out


def await_axes(get: Callable[[float], tuple[str, str, bytes]],
               take: Callable[[str, bytes], None], done: Callable[[], bool],
               timeout: float) -> tuple[bool, list[tuple[str, str, bytes]]]:
    """Take inbox items until ``done()`` or ``timeout`` s (wall) pass: ``can_rx`` items go to
    ``take``, a ``stop`` raises KeyboardInterrupt, anything else is kept for later.

    Returns (done, the kept items in order). Wall time bounds only the failure: the exchange
    itself is answered by the world while its clock stands, so no simulated time depends on it.
    """
    deadline = time.monotonic() + timeout
    kept: list[tuple[str, str, bytes]] = []
    while not done():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False, kept
        try:
            kind, key, payload = get(remaining)
        except queue.Empty:
            continue
        if kind == "can_rx":
            take(key, payload)
        elif kind == "stop":
            raise KeyboardInterrupt
        else:
            kept.append((kind, key, payload))
    return True, kept
