"""A robot's CAN side: (v, w) as Set_Input_Vel frames, the drivers' heartbeats watched, and
the ODrive lifecycle (`robots.can_axis`): arm before joining, disarm on the way out.

Loaded only with CAN on: a robot without CAN never imports python-can and cantools.
"""

from __future__ import annotations

import logging
from typing import Any

from fleet.wire.contract import CanMsg, MessageError, decode_can, encode_can
from fleet.wire.keys import can_rx_link, can_tx_link
from robots.can_axis import AxisLifecycle

log = logging.getLogger("fleet.robot")

IDLE_WAIT_S = 1.0  # s of wall time to wait for the axes to report IDLE on the way out


class RobotCanSide:
    """Owned by one `robots.node.RobotNode`, whose state (counters, inbox, publisher) it uses;
    typed loosely so that this module does not import the node back (no cycle)."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.axes = AxisLifecycle(node.id, node.spec.can_nodes)
        self.axis_errors: dict[int, int] = {}  # node id -> last axis_error of its heartbeat

    def wheel_frames(self, v: float, w: float, t: float) -> tuple[bytes, ...]:
        """(v, w) as the two Set_Input_Vel frames a differential drive's axes take."""
        wheels = self.node.spec.wheels
        if wheels is None:
            raise ValueError(f"robot {self.node.id}: CAN needs its wheels {{V, L, r}}")
        from fleet.wire.can_codec import encode_set_input_vel, pack_frame
        from fleet.wire.wheels import rad_s_to_rev_s, wheel_speeds

        omega_l, omega_r = wheel_speeds(v, w, wheels.r, wheels.L)
        left, right = self.node.spec.can_nodes
        return (pack_frame(encode_set_input_vel(left, rad_s_to_rev_s(omega_l), timestamp=t)),
                pack_frame(encode_set_input_vel(right, rad_s_to_rev_s(omega_r), timestamp=t)))

    def handle_rx(self, key: str, payload: bytes) -> None:
        """Heartbeats and encoder estimates from the robot's motor drivers."""
        # Imported here: a robot without CAN never loads python-can and cantools (~12 MB).
        from fleet.wire.can_codec import CMD_HEARTBEAT, FrameError, decode_frame, unpack_frame

        link = can_rx_link(self.node.id)
        try:
            msg = decode_can(key, payload)
        except MessageError as exc:
            self.node.counters.add(link, "invalid")
            self.node.guard.refused("invalid driver frames", exc)
            return
        for raw in msg.frames:
            try:
                frame = decode_frame(unpack_frame(raw))
            except FrameError as exc:
                self.node.counters.add(link, "invalid")
                self.node.last_error = f"{key}: driver frame refused ({exc.reason})"
                continue
            self.node.counters.add(link, "received")
            if frame.cmd_id == CMD_HEARTBEAT:
                error = int(frame.signals["Axis_Error"])
                if self.axis_errors.get(frame.node_id, 0) != error:
                    log.warning("robot %d: axis %d heartbeat: axis_error 0x%x, state %s at "
                                "t=%.3f s", self.node.id, frame.node_id, error,
                                frame.signals["Axis_State"], msg.t)
                self.axis_errors[frame.node_id] = error
                if self.axes is not None:
                    self._on_heartbeat(frame.node_id, error,
                                            int(frame.signals["Axis_State"]), msg.t)

    def _on_heartbeat(self, node: int, error: int, state: int, t: float) -> None:
        from robots.can_axis import FAULTED

        assert self.axes is not None
        event = self.axes.on_heartbeat(node, error, state, t)
        if event is None:
            return
        if self.axes.phase == FAULTED:
            log.error("%s", event)
            self.node.last_error = event
            self.node._report_error()
        else:
            log.info("%s", event)

    def _send_lifecycle(self, frames: list) -> None:
        from fleet.wire.can_codec import pack_frame

        self.node.cmd_pub.put(encode_can(CanMsg(max(self.node.last_tick, 0), self.node.last_t,
                                           tuple(pack_frame(f) for f in frames),
                                           lifecycle=True)))
        self.node.counters.add(can_tx_link(self.node.id), "lifecycle", len(frames))

    def arm(self) -> None:
        """Clear_Errors, Set_Controller_Mode, closed loop; wait (bounded) for the heartbeats."""
        from robots.can_axis import AxesNotReady, await_axes

        axes, timeout = self.axes, self.node.config.can.arm_timeout
        assert axes is not None
        self._send_lifecycle(axes.startup_frames(self.node.last_t))
        ok, kept = await_axes(self.node.inbox.get, self.handle_rx, lambda: axes.armed, timeout)
        for item in kept:
            self.node.inbox.queue.put(item)
        if not ok:
            self.node.last_error = (f"robot {self.node.id}: axes not in CLOSED_LOOP_CONTROL after "
                               f"{timeout:g} s: {axes.not_ready()}; not joining the fleet")
            self.node._report_error()
            raise AxesNotReady(self.node.last_error)
        log.info("robot %d: axes %s in CLOSED_LOOP_CONTROL", self.node.id,
                 ", ".join(map(str, axes.nodes)))

    def disarm(self) -> None:
        from robots.can_axis import await_axes

        axes = self.axes
        assert axes is not None
        with self.node.lock:
            self.node.serving = False  # the heartbeats wait in the inbox again
        self._send_lifecycle(axes.shutdown_frames(self.node.last_t))
        ok, kept = await_axes(self.node.inbox.get, self.handle_rx, lambda: axes.idle,
                              IDLE_WAIT_S)
        for item in kept:  # e.g. the world going: _wait_for_world_to_go wants it
            self.node.inbox.queue.put(item)
        if ok:
            log.info("robot %d: axes %s IDLE", self.node.id, ", ".join(map(str, axes.nodes)))
        else:
            log.warning("robot %d: axes not IDLE after %g s: %s", self.node.id, IDLE_WAIT_S,
                        axes.not_ready())

