"""A CAN run's bus log: every frame in a standard log, with its direction, and its DBC.

Why: a user opens ``can.log``/``can.blf`` with candump tools, cantools or a vendor viewer;
each of those needs a DBC that knows every frame id of the run (no mask) and wants to see
who sent a frame. So the world writes ``can.dbc`` beside the log (``fleet.wire.dbc``: the
template's messages for every node id the run uses), and every frame carries its direction
as seen from the robot's CAN interface: ``T`` (python-can ``is_rx=False``) sent by the robot,
``R`` (``is_rx=True``) sent by a driver; candump logs end each line in ``T``/``R``, BLF sets
its direction flag. The channel names the robot (``robot<k>``). Timestamps are simulated
time, clamped so that they never go backwards, also across a resumed candump log.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from pathlib import Path

import can

from fleet.wire.dbc import write_run_dbc

DBC_NAME = "can.dbc"


class CanLog(contextlib.AbstractContextManager):
    """The run's frames through python-can's writers, flushed per tick so that a crash
    leaves a readable file."""

    def __init__(self, path: Path, append: bool) -> None:
        self.path = path
        self.last_t = _last_candump_time(path) if append and path.suffix == ".log" else 0.0
        self.writer = can.Logger(str(path), append=append)

    def _write(self, frame: can.Message, robot: int, from_driver: bool) -> None:
        frame.timestamp = self.last_t = max(float(frame.timestamp), self.last_t)
        frame.channel = f"robot{robot}"
        frame.is_rx = from_driver
        self.writer.on_message_received(frame)

    def robot_frame(self, robot: int, frame: can.Message, t: float) -> None:
        """A frame the robot sent, on the bus at ``t`` (when its drivers take it)."""
        frame.timestamp = t
        self._write(frame, robot, from_driver=False)

    def driver_frame(self, robot: int, frame: can.Message) -> None:
        """A frame one of the robot's drivers sent (its own timestamp)."""
        self._write(frame, robot, from_driver=True)

    def flush(self) -> None:
        file = getattr(self.writer, "file", None)
        if file is not None and not file.closed:
            file.flush()

    def __exit__(self, *exc: object) -> None:
        self.writer.stop()


def _last_candump_time(path: Path) -> float:
    """The last timestamp of an existing candump log (0 if none): a resumed world goes on
    from there."""
    if not path.exists():
        return 0.0
    last = 0.0
    with open(path, "rb") as f:
        f.seek(max(0, path.stat().st_size - 4096))
        for line in f.read().splitlines():
            if line.startswith(b"(") and b")" in line:
                with contextlib.suppress(ValueError):
                    last = float(line[1:line.index(b")")])
    return last


def open_can_log(out_dir: Path, kind: str, append: bool, node_ids: Iterable[int]) -> CanLog:
    """The run's CAN log (``candump``: can.log, ``blf``: can.blf) and its ``can.dbc``."""
    write_run_dbc(out_dir / DBC_NAME, node_ids)
    # BLF cannot be appended to; a resumed world writes a second BLF file.
    if kind == "blf":
        name = "can-resumed.blf" if append else "can.blf"
        return CanLog(out_dir / name, False)
    return CanLog(out_dir / "can.log", append)
