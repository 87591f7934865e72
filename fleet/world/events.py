"""events.jsonl: what happened in a run, one JSON line per event, written at once."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any, TextIO

from fleet.faults import FaultPlan, fault_event


class EventLog(contextlib.AbstractContextManager["EventLog"]):
    """Appends events as they happen: each line is flushed, so it survives a crash."""

    def __init__(self, path: Path, append: bool) -> None:
        self.path = path
        self.append = append
        self._file: TextIO | None = None
        self._pending: list[str] = []  # lines not yet handed to `take` (the truth message)

    def __enter__(self) -> EventLog:
        self._file = open(self.path, "a" if self.append else "w", encoding="utf-8")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def event(self, t: float, kind: str, target: str, **params: Any) -> None:
        if self._file is None:
            return  # not open yet (before the run) or closed: nothing to record into
        record = fault_event(round(t, 9), kind, target, **params)
        record["wall"] = round(time.time(), 6)
        line = json.dumps(record)
        self._file.write(line + "\n")
        self._file.flush()
        self._pending.append(line)

    def take(self) -> list[str]:
        """The lines written since the last call, for observers on the wire."""
        lines, self._pending = self._pending, []
        return lines

    def planned_faults(self, plan: FaultPlan) -> None:
        """The run's fault plan as events, so that a figure can shade what was planned."""
        for pattern, spec in plan.links:
            params = {k: v for k, v in spec.as_dict().items()
                      if v not in (0, 0.0, (), None)}
            self.event(0.0, "link_faults", pattern, **params)
            for t_start, t_end in spec.partitions:
                self.event(t_start, "partition", pattern, t_end=t_end)
        for robot, sensor in plan.sensors:
            params = {k: v for k, v in sensor.as_dict().items()
                      if v not in (0, 0.0, (), None, (0.0, 0.0, 0.0))}
            self.event(0.0, "sensor_faults", f"robot:{robot}", **params)
        for fault in plan.processes:
            self.event(fault.kill_at, "process_fault", fault.target,
                       kill_at=fault.kill_at, restart_at=fault.restart_at)
        for driver in plan.drivers:
            self.event(driver.at, "driver_fault", f"robot:{driver.robot}", error=driver.error,
                       axis=driver.axis)
