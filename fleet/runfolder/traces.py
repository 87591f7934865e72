"""A run folder loaded as arrays: each robot's trace, each pair's errors, the limits, the
summary and the events. What `fleet report`, `fleet report --animate` and the tools draw
from; it reads through `fleet.runfolder.reader` only, so a run can be re-drawn long after
it ended and a run stopped with Ctrl+C still loads up to its last complete row."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fleet.runfolder import layout
from fleet.runfolder.metrics import pair_figures
from fleet.runfolder.reader import (
    RobotLimits,
    as_ids,
    read_config,
    read_events,
    read_summary,
    read_table,
)

__all__ = ["PairTrace", "RobotLimits", "RobotTrace", "RunData", "load_run",
           "summarize_errors"]


@dataclass(frozen=True)
class RobotTrace:
    """Ground truth and applied command of one robot, sorted by time."""

    id: int
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    w: np.ndarray


@dataclass(frozen=True)
class PairTrace:
    """Formation errors of one leader-follower pair, sorted by time."""

    leader: int
    follower: int
    t: np.ndarray
    x_err: np.ndarray
    y_err: np.ndarray
    E: np.ndarray
    ellipse: np.ndarray


@dataclass
class RunData:
    """Everything the figures need from one run folder."""

    run_dir: Path
    name: str
    config: dict[str, Any]
    robots: dict[int, RobotTrace]
    pairs: dict[int, PairTrace]  # keyed by follower id: in a column each follower has one leader
    limits: dict[int, RobotLimits]
    summary: dict[str, Any] | None = field(default=None)
    events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def robot_ids(self) -> list[int]:
        return sorted(set(self.robots) | set(self.limits))

    @property
    def follower_ids(self) -> list[int]:
        return sorted(self.pairs)

    @property
    def head_id(self) -> int | None:
        ids = self.robot_ids
        leaders_only = [i for i in ids if i not in self.pairs]
        if leaders_only:
            return min(leaders_only)
        return min(ids) if ids else None


def _robots(run_dir: Path) -> dict[int, RobotTrace]:
    path = run_dir / layout.STATES_FILE
    states = read_table(path, layout.STATES_COLUMNS)
    robot_col = as_ids(path, "robot", states["robot"])
    robots: dict[int, RobotTrace] = {}
    for rid in np.unique(robot_col):
        sel = np.flatnonzero(robot_col == rid)
        sel = sel[np.argsort(states["t"][sel], kind="stable")]
        robots[int(rid)] = RobotTrace(
            id=int(rid), **{c: states[c][sel] for c in ("t", "x", "y", "theta", "v", "w")})
    return robots


def _pairs(run_dir: Path, limits: dict[int, RobotLimits]) -> dict[int, PairTrace]:
    path = run_dir / layout.ERRORS_FILE
    errors = read_table(path, layout.ERRORS_COLUMNS)
    leader_col = as_ids(path, "leader", errors["leader"])
    follower_col = as_ids(path, "follower", errors["follower"])
    pairs: dict[int, PairTrace] = {}
    for fid in np.unique(follower_col):
        sel = np.flatnonzero(follower_col == fid)
        leaders = np.unique(leader_col[sel])
        if len(leaders) != 1:
            raise ValueError(f"{path}: follower {fid} has several leaders {leaders.tolist()}; "
                             "a column has exactly one")
        if int(fid) not in limits:
            raise ValueError(f"{run_dir / layout.CONFIG_FILE}: no robot with id {fid} "
                             "(a follower)")
        sel = sel[np.argsort(errors["t"][sel], kind="stable")]
        pairs[int(fid)] = PairTrace(
            leader=int(leaders[0]), follower=int(fid),
            **{c: errors[c][sel] for c in ("t", "x_err", "y_err", "E", "ellipse")})
    return pairs


def load_run(run_dir: Path) -> RunData:
    """Load a run folder; raise FileNotFoundError / ValueError naming the file at fault."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: run folder does not exist")
    config, limits = read_config(run_dir)
    robots = _robots(run_dir)
    pairs = _pairs(run_dir, limits)
    name = config.get("name")
    return RunData(run_dir=run_dir, name=str(name) if name is not None else run_dir.name,
                   config=config, robots=robots, pairs=pairs, limits=limits,
                   summary=read_summary(run_dir), events=read_events(run_dir))


def summarize_errors(run: RunData) -> dict[int, dict[str, Any]]:
    """Per follower id: leader, samples, t_end, final_E, max_E_after_20s, max_ellipse,
    settling_time (`fleet.runfolder.metrics.pair_figures`), as plain floats for json."""
    return {fid: {"leader": run.pairs[fid].leader,
                  **pair_figures(run.pairs[fid].t, run.pairs[fid].E, run.pairs[fid].ellipse)}
            for fid in run.follower_ids}
