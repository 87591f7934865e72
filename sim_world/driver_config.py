"""An emulated ODrive axis's parameters (`DriverConfig`), the reasons a driver refuses a frame,
and which axis a frame is addressed to: what `sim_world.motor_driver` (one axis) and
`sim_world.drive` (two axes on one bus) share. Pure: no clock, no bus, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import can

from fleet.wire.can_codec import MAX_NODE_ID, MAX_STANDARD_ID

# Reasons that exist only at the driver level (decode-level reasons come from FrameError).
REASON_OTHER_NODE = "other_node"  # not an error: the frame is for another axis
REASON_VELOCITY_OUT_OF_RANGE = "velocity_out_of_range"
REASON_ESTOPPED = "estopped"
REASON_WATCHDOG_LATCHED = "watchdog_latched"
REASON_NOT_A_COMMAND = "not_a_command"
REASON_AXIS_IDLE = "axis_idle"  # Set_Input_Vel to an axis not in CLOSED_LOOP_CONTROL
REASON_ARM_REFUSED = "arm_refused"  # closed loop requested while an error is active
REASON_UNSUPPORTED_STATE = "unsupported_state"
REASON_UNSUPPORTED_MODE = "unsupported_mode"
REASON_BAD_LIMITS = "bad_limits"

# Slack for float comparisons of accumulated simulation times (s).
TIME_EPS = 1e-9


def check_real(name: str, value: object, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and x <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonneg and x < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return x


def addressed_node(msg: can.Message) -> int | None:
    """Node id a frame is addressed to, or None if it cannot be attributed to any axis.

    Error frames, 29-bit ids and ids wider than 11 bits belong to nobody; everything else
    (including remote and wrong-length frames) belongs to ``id >> 5``, which is what lets a
    driver ignore other axes' traffic before judging the frame's content.
    """
    arb = msg.arbitration_id
    if msg.is_error_frame or msg.is_extended_id or not 0 <= arb <= MAX_STANDARD_ID:
        return None
    return arb >> 5


@dataclass
class DriverConfig:
    """Parameters of one emulated axis.

    - ``vel_limit_rev_s``: wheel-speed limit V in rev/s; commands above it are saturated.
    - ``reject_factor``: commands with |vel| > reject_factor * vel_limit are refused outright
      (``velocity_out_of_range``) -- such a value is a controller bug or a corrupted frame
      rather than an aggressive command, so it is not silently clipped. Default 2.
    - ``watchdog_timeout``: longest gap (s) between valid Set_Input_Vel before the axis stops.
    - ``lag_tau``: first-order lag time constant (s) of the velocity loop, 0 = ideal.
    - ``quantum_rev_s``: resolution of the applied velocity (rev/s), 0 = continuous.
    - ``heartbeat_period``: heartbeat (and encoder) broadcast period (s).
    - ``watchdog_latch``: True = real-ODrive behaviour, the axis stays IDLE after a watchdog
      trip (until Clear_Errors and a closed-loop request); False (default) = the next valid
      command clears the bit and resumes, modelling a transient comms outage.
    - ``vel_ramp_rate``: rev/s^2 of the VEL_RAMP input mode.
    - ``faults``: ``(at, error_bit)`` hardware faults: from time ``at`` on the bit is active
      and the condition persists (Clear_Errors cannot clear it, closed loop is refused).
    """

    node_id: int
    vel_limit_rev_s: float
    watchdog_timeout: float = 0.2
    lag_tau: float = 0.0
    quantum_rev_s: float = 0.0
    heartbeat_period: float = 0.1
    reject_factor: float = 2.0
    watchdog_latch: bool = False
    vel_ramp_rate: float = 20.0
    faults: tuple[tuple[float, int], ...] = ()

    def __post_init__(self) -> None:
        node = self.node_id
        if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node <= MAX_NODE_ID:
            raise ValueError(f"node_id must be an int in 0..{MAX_NODE_ID}, got {node!r}")
        check_real("vel_limit_rev_s", self.vel_limit_rev_s, positive=True)
        check_real("watchdog_timeout", self.watchdog_timeout, positive=True)
        check_real("lag_tau", self.lag_tau, nonneg=True)
        check_real("quantum_rev_s", self.quantum_rev_s, nonneg=True)
        check_real("heartbeat_period", self.heartbeat_period, positive=True)
        check_real("vel_ramp_rate", self.vel_ramp_rate, positive=True)
        for at, bit in self.faults:
            check_real("faults.at", at)
            if isinstance(bit, bool) or not isinstance(bit, int) or not 0 < bit <= 0xFFFFFFFF:
                raise ValueError(f"faults: error bit must be an int in 1..0xFFFFFFFF, got {bit!r}")
        if check_real("reject_factor", self.reject_factor) < 1.0:
            raise ValueError(f"reject_factor must be >= 1, got {self.reject_factor!r}")
        if self.quantum_rev_s > self.vel_limit_rev_s:
            raise ValueError(
                f"quantum_rev_s {self.quantum_rev_s!r} exceeds vel_limit_rev_s "
                f"{self.vel_limit_rev_s!r}: every speed would quantise to 0"
            )

