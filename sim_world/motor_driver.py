"""Pure model of ODrive axes driven over CAN Simple: no clock, no bus, no I/O.

Lifecycle as ODrive firmware 0.6 has it: an axis boots IDLE and ignores Set_Input_Vel until
the host requests CLOSED_LOOP_CONTROL with Set_Axis_State (0x007); Set_Controller_Mode
(0x00B) takes velocity control with passthrough or vel-ramp input, Set_Limits (0x00F) the
velocity limit, Clear_Errors (0x018) the error bits, Estop (0x002) disarms and latches. A
watchdog trip, an Estop or a hardware fault (``DriverConfig.faults``) drops the axis to IDLE
with the error bit in its heartbeat.

Why: the emulator must make the robots' wheel drives behave like the real ones at the frame
level -- refusing malformed frames, saturating at the velocity limit, stopping on a silent
bus (watchdog), latching an Estop and reporting all of it in heartbeats -- so that the
formation controller is exercised against the same failure modes it meets on hardware.

Time is always passed in (seconds). ``handle`` consumes frames between steps; ``advance``
moves the axis over one step ``[now, now + dt]`` and returns the wheel velocity applied during
that step (rev/s), constant over the step: the step average of the first-order lag, then
quantised. Position (rev) is integrated with exactly that value, so the encoder agrees with
whatever motion the caller integrates from the returned speed.

Error bits and axis states are those of :mod:`fleet.wire.can_codec` (ODrive firmware 0.6 values).
The axis's parameters and the reasons it refuses a frame: :mod:`sim_world.driver_config`.
"""

from __future__ import annotations

import math
from collections import Counter

import can

from fleet.wire.can_codec import (
    AXIS_STATE_CLOSED_LOOP_CONTROL,
    AXIS_STATE_IDLE,
    CMD_CLEAR_ERRORS,
    CMD_ESTOP,
    CMD_SET_AXIS_STATE,
    CMD_SET_CONTROLLER_MODE,
    CMD_SET_INPUT_VEL,
    CMD_SET_LIMITS,
    CONTROL_MODE_VELOCITY,
    ESTOP_REQUESTED,
    INPUT_MODE_PASSTHROUGH,
    INPUT_MODE_VEL_RAMP,
    WATCHDOG_TIMER_EXPIRED,
    FrameError,
    decode_frame,
    encode_encoder_estimates,
    encode_heartbeat,
)
from sim_world.driver_config import (
    REASON_ARM_REFUSED,
    REASON_AXIS_IDLE,
    REASON_BAD_LIMITS,
    REASON_ESTOPPED,
    REASON_NOT_A_COMMAND,
    REASON_OTHER_NODE,
    REASON_UNSUPPORTED_MODE,
    REASON_UNSUPPORTED_STATE,
    REASON_VELOCITY_OUT_OF_RANGE,
    REASON_WATCHDOG_LATCHED,
    TIME_EPS,
    DriverConfig,
    addressed_node,
    check_real,
)


class MotorDriver:
    """One ODrive axis in velocity control, fed CAN frames and stepped in time.

    Boots IDLE (velocity control, passthrough input); a Set_Axis_State CLOSED_LOOP_CONTROL
    arms it with a zero set-point; the watchdog arms at the first valid Set_Input_Vel after
    (a drive nobody has commanded yet is simply at rest, not in error).

    Counters: ``accepted`` (frames acted upon: Set_Input_Vel, Estop), ``lifecycle`` (taken
    Set_Axis_State, Set_Controller_Mode, Set_Limits, Clear_Errors), ``rejected`` (Counter of
    reasons, never including ``other_node``), ``other_node`` (frames for other axes),
    ``saturations`` (accepted commands clipped to the limit), ``watchdog_trips``, and
    ``max_command_ratio`` (largest |Input_Vel| / vel_limit over every decodable Set_Input_Vel
    for this node, whether accepted, clipped or refused).
    """

    def __init__(self, config: DriverConfig) -> None:
        self.config = config
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.lifecycle = 0
        self.saturations = 0
        self.other_node = 0
        self.watchdog_trips = 0
        self.max_command_ratio = 0.0
        self.axis_error = 0
        self.axis_state = AXIS_STATE_IDLE
        self.control_mode = CONTROL_MODE_VELOCITY
        self.input_mode = INPUT_MODE_PASSTHROUGH
        self.vel_limit_rev_s = config.vel_limit_rev_s  # Set_Limits changes it
        self.current_limit = math.inf
        self.fault_bits = 0  # persistent hardware faults that have struck
        self.target_rev_s = 0.0  # set-point after saturation
        self._ramp_state = 0.0  # VEL_RAMP: the ramped set-point
        self.applied_rev_s = 0.0  # velocity applied during the last step
        self.pos_rev = 0.0
        self._lag_state = 0.0
        self._last_feed: float | None = None
        self._last_heartbeat: float | None = None

    @property
    def node_id(self) -> int:
        """CAN node id of this axis."""
        return self.config.node_id

    @property
    def estopped(self) -> bool:
        """True once an Estop has been received (latched until :meth:`clear_errors`)."""
        return bool(self.axis_error & ESTOP_REQUESTED)

    # -- frames in -----------------------------------------------------------------------

    def _reject(self, reason: str) -> str:
        self.rejected[reason] += 1
        return reason

    def handle(self, msg: can.Message, now: float) -> str | None:
        """Act on one received frame at time ``now``; None if accepted, else the reason.

        The reason is a FrameError reason from :func:`fleet.wire.can_codec.decode_frame` or one of
        ``other_node`` (not counted in ``rejected``), ``velocity_out_of_range``, ``estopped``,
        ``watchdog_latched``, ``axis_idle`` (a set-point to a disarmed axis), ``arm_refused``
        (closed loop requested while an error is active), ``unsupported_state``,
        ``unsupported_mode``, ``bad_limits``, ``not_a_command`` (a decodable frame an axis
        does not consume, e.g. a Heartbeat). A refused frame leaves the set-point and the
        watchdog untouched.
        ``msg.timestamp`` is ignored; ``now`` is the time base.
        """
        now = check_real("now", now)
        node = addressed_node(msg)
        if node is not None and node != self.config.node_id:
            self.other_node += 1
            return REASON_OTHER_NODE
        try:
            frame = decode_frame(msg)
        except FrameError as exc:
            return self._reject(exc.reason)
        self._strike_faults(now)
        lifecycle = self._LIFECYCLE.get(frame.cmd_id)
        if lifecycle is not None:
            reason = lifecycle(self, frame.signals)
            if reason is not None:
                return self._reject(reason)
            if frame.cmd_id == CMD_ESTOP:
                self.accepted += 1
            else:
                self.lifecycle += 1
            return None
        if frame.cmd_id != CMD_SET_INPUT_VEL:
            return self._reject(REASON_NOT_A_COMMAND)
        vel = float(frame.signals["Input_Vel"])
        limit = self.vel_limit_rev_s
        self.max_command_ratio = max(self.max_command_ratio, abs(vel) / limit)
        if self.estopped:
            return self._reject(REASON_ESTOPPED)
        if abs(vel) > self.config.reject_factor * limit:
            return self._reject(REASON_VELOCITY_OUT_OF_RANGE)
        if self.axis_error & WATCHDOG_TIMER_EXPIRED:
            if self.config.watchdog_latch:
                return self._reject(REASON_WATCHDOG_LATCHED)
            if self.axis_error == WATCHDOG_TIMER_EXPIRED:
                self.axis_error = 0
                self.axis_state = AXIS_STATE_CLOSED_LOOP_CONTROL
        if self.axis_state != AXIS_STATE_CLOSED_LOOP_CONTROL:
            return self._reject(REASON_AXIS_IDLE)
        if abs(vel) > limit:
            vel = math.copysign(limit, vel)
            self.saturations += 1
        self.target_rev_s = vel
        self._last_feed = now
        self.accepted += 1
        return None

    # Lifecycle commands: each returns None (done) or the reason it is refused.

    def _on_estop(self, _signals: dict[str, float | int]) -> str | None:
        self._disarm(ESTOP_REQUESTED)
        return None

    def _on_clear_errors(self, _signals: dict[str, float | int]) -> str | None:
        # A fault whose cause persists is active again at once, as on the hardware.
        self.axis_error = self.fault_bits
        return None

    def _on_set_axis_state(self, signals: dict[str, float | int]) -> str | None:
        requested = int(signals["Axis_Requested_State"])
        if requested == AXIS_STATE_IDLE:
            self._disarm(0)
            return None
        if requested != AXIS_STATE_CLOSED_LOOP_CONTROL:
            return REASON_UNSUPPORTED_STATE
        if self.axis_error:
            return REASON_ARM_REFUSED
        if self.axis_state != AXIS_STATE_CLOSED_LOOP_CONTROL:
            self._zero_setpoint()
            self.axis_state = AXIS_STATE_CLOSED_LOOP_CONTROL
        return None

    def _on_set_controller_mode(self, signals: dict[str, float | int]) -> str | None:
        if int(signals["Control_Mode"]) != CONTROL_MODE_VELOCITY or int(
                signals["Input_Mode"]) not in (INPUT_MODE_PASSTHROUGH, INPUT_MODE_VEL_RAMP):
            return REASON_UNSUPPORTED_MODE
        self.input_mode = int(signals["Input_Mode"])
        return None

    def _on_set_limits(self, signals: dict[str, float | int]) -> str | None:
        vel_limit, current = float(signals["Velocity_Limit"]), float(signals["Current_Limit"])
        if not (vel_limit > 0.0 and current > 0.0):
            return REASON_BAD_LIMITS
        self.vel_limit_rev_s, self.current_limit = vel_limit, current
        if abs(self.target_rev_s) > vel_limit:
            self.target_rev_s = math.copysign(vel_limit, self.target_rev_s)
        return None

    _LIFECYCLE = {CMD_ESTOP: _on_estop, CMD_CLEAR_ERRORS: _on_clear_errors,
                  CMD_SET_AXIS_STATE: _on_set_axis_state,
                  CMD_SET_CONTROLLER_MODE: _on_set_controller_mode,
                  CMD_SET_LIMITS: _on_set_limits}

    def _zero_setpoint(self) -> None:
        self.target_rev_s = 0.0
        self._ramp_state = 0.0
        self._lag_state = 0.0
        self.applied_rev_s = 0.0
        self._last_feed = None

    def _disarm(self, error_bit: int) -> None:
        self.axis_error |= error_bit
        self.axis_state = AXIS_STATE_IDLE
        self._zero_setpoint()

    def _strike_faults(self, now: float) -> None:
        """Hardware faults whose time has come disarm the axis (once each)."""
        for at, bit in self.config.faults:
            if now >= at - TIME_EPS and not self.fault_bits & bit:
                self.fault_bits |= bit
                self._disarm(bit)

    def clear_errors(self) -> None:
        """Out-of-band reset (like ODrive's Clear_Errors + closed-loop request): zero set-point.

        Persistent faults stay active: the axis then stays IDLE."""
        self.axis_error = self.fault_bits
        self._zero_setpoint()
        if not self.axis_error:
            self.axis_state = AXIS_STATE_CLOSED_LOOP_CONTROL

    # -- time ----------------------------------------------------------------------------

    def _quantise(self, vel: float) -> float:
        q = self.config.quantum_rev_s
        if q <= 0.0:
            return vel
        out = math.copysign(math.floor(abs(vel) / q + 0.5) * q, vel)
        limit = self.vel_limit_rev_s
        if abs(out) > limit + TIME_EPS * q:
            out = math.copysign(math.floor(limit / q) * q, vel)
        return out

    def advance(self, now: float, dt: float) -> float:
        """Move the axis over ``[now, now + dt]``; return the velocity (rev/s) applied over it.

        Watchdog: if the step would end more than ``watchdog_timeout`` after the last valid
        Set_Input_Vel, the axis trips *for this whole step* (WATCHDOG_TIMER_EXPIRED, IDLE,
        velocity 0), so the wheel never turns longer than ``watchdog_timeout`` after the last
        command. IDLE (watchdog or Estop) stops the wheel at once; coasting is not modelled.
        Otherwise the set-point goes through the exact first-order lag (step average) and then
        the quantiser; position integrates the returned value.
        Keep ``dt`` well below ``watchdog_timeout``: a step longer than it always trips.
        """
        now = check_real("now", now)
        dt = check_real("dt", dt, positive=True)
        cfg = self.config
        self._strike_faults(now)
        if (
            self._last_feed is not None
            and self.axis_state == AXIS_STATE_CLOSED_LOOP_CONTROL
            and now + dt - self._last_feed > cfg.watchdog_timeout + TIME_EPS
        ):
            self._disarm(WATCHDOG_TIMER_EXPIRED)
            self.watchdog_trips += 1
        if self.axis_state != AXIS_STATE_CLOSED_LOOP_CONTROL:
            self.applied_rev_s = 0.0
            return 0.0
        u = self.target_rev_s
        if self.input_mode == INPUT_MODE_VEL_RAMP:
            # The step average of the ramp (exact unless it reaches the target mid-step).
            start = self._ramp_state
            step = cfg.vel_ramp_rate * dt
            self._ramp_state = start + max(-step, min(step, u - start))
            u = 0.5 * (start + self._ramp_state)
        if cfg.lag_tau > 0.0:
            decay = math.exp(-dt / cfg.lag_tau)
            x0 = self._lag_state
            average = u + (x0 - u) * cfg.lag_tau * (1.0 - decay) / dt
            self._lag_state = u + (x0 - u) * decay
        else:
            average = u
            self._lag_state = u
        applied = self._quantise(average)
        self.applied_rev_s = applied
        self.pos_rev += applied * dt
        return applied

    # -- frames out ----------------------------------------------------------------------

    def heartbeat_due(self, now: float) -> bool:
        """True if no heartbeat was sent yet or ``heartbeat_period`` has elapsed since."""
        if self._last_heartbeat is None:
            return True
        return now - self._last_heartbeat >= self.config.heartbeat_period - TIME_EPS

    def heartbeat(self, now: float) -> can.Message:
        """Heartbeat with the current error bits and state; marks it as sent at ``now``."""
        self._strike_faults(now)
        msg = encode_heartbeat(self.node_id, self.axis_error, self.axis_state, timestamp=now)
        self._last_heartbeat = now
        return msg

    def encoder_estimates(self, now: float = 0.0) -> can.Message:
        """Get_Encoder_Estimates data frame: integrated position and last applied velocity."""
        return encode_encoder_estimates(
            self.node_id, self.pos_rev, self.applied_rev_s, timestamp=now
        )
