"""A robot's differential drive: its two ODrive axes (`sim_world.motor_driver`) on one bus,
and the kinematics between the body's (v, w) and the wheels."""

from __future__ import annotations

from collections import Counter

import can

from fleet.wire.can_codec import REASON_UNKNOWN_ID, FrameError, decode_frame, encode_set_input_vel
from fleet.wire.wheels import body_velocity, rad_s_to_rev_s, rev_s_to_rad_s, wheel_speeds
from sim_world.driver_config import REASON_OTHER_NODE, addressed_node, check_real
from sim_world.motor_driver import MotorDriver


class DifferentialDrive:
    """A robot's two wheel axes on one bus, plus the differential-drive kinematics.

    Forward is positive on both wheels. ``handle`` routes a frame to the axis it addresses;
    frames no axis can own (error frames, 29-bit ids) are counted in ``unrouted``. The
    ``rejected``/``accepted``/``saturations`` properties aggregate over both axes.
    """

    def __init__(
        self, left: MotorDriver, right: MotorDriver, wheel_radius: float, track: float
    ) -> None:
        if left.node_id == right.node_id:
            raise ValueError(f"left and right axes share node_id {left.node_id!r}")
        self.left = left
        self.right = right
        self.wheel_radius = check_real("wheel_radius", wheel_radius, positive=True)
        self.track = check_real("track", track, positive=True)
        self.unrouted: Counter[str] = Counter()
        self.other_node = 0

    def handle(self, msg: can.Message, now: float) -> str | None:
        """Deliver one frame to the addressed axis; None if accepted, else the reason."""
        node = addressed_node(msg)
        if node == self.left.node_id:
            return self.left.handle(msg, now)
        if node == self.right.node_id:
            return self.right.handle(msg, now)
        if node is not None:
            self.other_node += 1
            return REASON_OTHER_NODE
        # addressed_node() is None only for frames decode_frame() refuses; the fallback
        # reason is defensive.
        reason = REASON_UNKNOWN_ID
        try:
            decode_frame(msg)
        except FrameError as exc:
            reason = exc.reason
        self.unrouted[reason] += 1
        return reason

    def advance(self, now: float, dt: float) -> tuple[float, float]:
        """Step both axes; body (v m/s, w rad/s) from the wheel speeds actually applied."""
        left = rev_s_to_rad_s(self.left.advance(now, dt))
        right = rev_s_to_rad_s(self.right.advance(now, dt))
        return body_velocity(left, right, self.wheel_radius, self.track)

    def command_frames(self, v: float, w: float, now: float = 0.0) -> list[can.Message]:
        """Set_Input_Vel frames (left, right) a controller sends to ask for body (v, w)."""
        omega_l, omega_r = wheel_speeds(v, w, self.wheel_radius, self.track)
        return [
            encode_set_input_vel(self.left.node_id, rad_s_to_rev_s(omega_l), timestamp=now),
            encode_set_input_vel(self.right.node_id, rad_s_to_rev_s(omega_r), timestamp=now),
        ]

    def status_frames(self, now: float) -> list[can.Message]:
        """Heartbeat + encoder estimates of both axes now, due or not.

        For the world's stopped clock (start-up, a restart, the end): no simulated time
        passes there, so the next cyclic heartbeat would never come; this is the one it
        would send. It restarts each axis' heartbeat cycle at ``now``.
        """
        out: list[can.Message] = []
        for axis in (self.left, self.right):
            out.append(axis.heartbeat(now))
            out.append(axis.encoder_estimates(now))
        return out

    def due_frames(self, now: float) -> list[can.Message]:
        """Heartbeat + encoder estimates of each axis whose heartbeat is due at ``now``."""
        out: list[can.Message] = []
        for axis in (self.left, self.right):
            if axis.heartbeat_due(now):
                out.append(axis.heartbeat(now))
                out.append(axis.encoder_estimates(now))
        return out

    @property
    def rejected(self) -> Counter[str]:
        """Refusals by reason over both axes and unroutable frames (a fresh Counter)."""
        return self.unrouted + self.left.rejected + self.right.rejected

    @property
    def accepted(self) -> int:
        """Frames acted upon by either axis."""
        return self.left.accepted + self.right.accepted

    @property
    def lifecycle(self) -> int:
        """Lifecycle commands taken by either axis."""
        return self.left.lifecycle + self.right.lifecycle

    @property
    def saturations(self) -> int:
        """Commands clipped to the velocity limit by either axis."""
        return self.left.saturations + self.right.saturations

    @property
    def max_wheel_ratio(self) -> float:
        """Largest |commanded wheel speed| / limit seen so far on either wheel."""
        return max(self.left.max_command_ratio, self.right.max_command_ratio)
