"""Figures of a finished (or interrupted) run, after Section V of the paper (Figs. 5-8).

A run folder holds ``states.csv``, ``errors.csv``, ``config.yaml`` and maybe ``summary.json``.
Everything here reads those files only, so a run can be re-drawn long after it ended and a run
stopped with Ctrl+C still gives figures up to its last complete row.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

# Reports are drawn headless (CI, ssh, after a run); never try to open a display.
matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

STATES_FILE = "states.csv"
ERRORS_FILE = "errors.csv"
CONFIG_FILE = "config.yaml"
SUMMARY_FILE = "summary.json"

STATES_COLUMNS = ("t", "robot", "x", "y", "theta", "v", "w")
ERRORS_COLUMNS = ("t", "leader", "follower", "x_err", "y_err", "E", "ellipse")

FIGURE_NAMES = (
    "fig5_trajectories.png",
    "fig6_formation_errors.png",
    "fig7_velocities.png",
    "fig8_constraint_ellipses.png",
)

# Thresholds of summarize_errors: the paper's Fig. 6 shows the errors essentially gone by
# t = 20 s, and 5 cm is a tenth of a robot length.
SETTLE_THRESHOLD = 0.05
LATE_AFTER_S = 20.0

# More points than this per line are invisible at the figure's resolution and only cost time.
MAX_LINE_POINTS = 4000
HEADING_ARROWS = 6
DPI = 110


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


@dataclass(frozen=True)
class RobotLimits:
    """The elliptic input constraint v^2/a^2 + w^2/b^2 <= 1 and, for followers, d."""

    id: int
    a: float
    b: float
    d: float | None = None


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


# --------------------------------------------------------------------------------------------
# Loading


def _read_csv(path: Path, columns: Sequence[str]) -> dict[str, np.ndarray]:
    """Read the named numeric columns of a CSV file written row by row by a run.

    The last line is dropped unless it ends with a newline: a writer killed mid-row can leave a
    number cut short that still parses ("1.2" of "1.2e-05"), which would silently lie. A
    malformed final row is skipped for the same reason; a malformed row elsewhere is an error.
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: required file is missing")
    text = path.read_bytes().decode("utf-8", errors="replace")
    pieces = text.split("\n")
    if len(pieces) == 1:
        # Only a header, possibly without its newline: a run stopped before its first tick.
        lines = pieces
    else:
        lines = pieces[:-1]
    numbered = [(n, line.rstrip("\r")) for n, line in enumerate(lines, start=1)]
    numbered = [(n, line) for n, line in numbered if line.strip()]
    if not numbered:
        raise ValueError(f"{path}: empty file, expected a header line {','.join(columns)}")

    header = [name.strip() for name in numbered[0][1].split(",")]
    missing = [c for c in columns if c not in header]
    if missing:
        raise ValueError(
            f"{path}: missing column(s) {', '.join(repr(c) for c in missing)} "
            f"(header is {','.join(header)!r}, expected {','.join(columns)!r})"
        )
    index = [header.index(c) for c in columns]

    rows: list[list[float]] = []
    body = numbered[1:]
    for position, (line_no, line) in enumerate(body):
        fields = line.split(",")
        try:
            if len(fields) != len(header):
                raise ValueError(f"{len(fields)} fields, header has {len(header)}")
            rows.append([float(fields[i]) for i in index])
        except ValueError as exc:
            if position == len(body) - 1:
                break
            raise ValueError(f"{path}: line {line_no} is malformed ({exc}): {line!r}") from None

    data = np.asarray(rows, dtype=float).reshape(len(rows), len(columns))
    return {c: data[:, k] for k, c in enumerate(columns)}


def _as_ids(path: Path, column: str, values: np.ndarray) -> np.ndarray:
    ids = np.rint(values)
    if not np.all(np.isfinite(values)) or np.any(np.abs(ids - values) > 1e-9):
        raise ValueError(f"{path}: column {column!r} must hold integer robot ids")
    return ids.astype(int)


def _load_config(path: Path) -> tuple[dict[str, Any], dict[int, RobotLimits]]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: required file is missing")
    try:
        config = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(config, dict):
        raise ValueError(f"{path}: expected a mapping at top level")
    robots = config.get("robots")
    if not isinstance(robots, list) or not robots:
        raise ValueError(f"{path}: 'robots' must be a non-empty list of mappings")

    limits: dict[int, RobotLimits] = {}
    for k, entry in enumerate(robots):
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: robots[{k}] must be a mapping")
        for key in ("id", "a", "b"):
            if key not in entry:
                raise ValueError(f"{path}: robots[{k}] has no {key!r}")
        try:
            rid = int(entry["id"])
            a = float(entry["a"])
            b = float(entry["b"])
            d = float(entry["d"]) if entry.get("d") is not None else None
        except (TypeError, ValueError):
            raise ValueError(f"{path}: robots[{k}] has a non-numeric id, a, b or d") from None
        if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"{path}: robots[{k}] needs positive finite a and b")
        if rid in limits:
            raise ValueError(f"{path}: robot id {rid} appears twice in 'robots'")
        limits[rid] = RobotLimits(id=rid, a=a, b=b, d=d)
    return config, limits


def _load_summary(path: Path) -> dict[str, Any] | None:
    # Written at the end of a run, so an interrupted run may lack it or have half of it.
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


def load_run(run_dir: Path) -> RunData:
    """Load a run folder; raise FileNotFoundError / ValueError naming the file at fault."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: run folder does not exist")
    config, limits = _load_config(run_dir / CONFIG_FILE)

    states_path = run_dir / STATES_FILE
    states = _read_csv(states_path, STATES_COLUMNS)
    robot_col = _as_ids(states_path, "robot", states["robot"])
    robots: dict[int, RobotTrace] = {}
    for rid in np.unique(robot_col):
        sel = np.flatnonzero(robot_col == rid)
        sel = sel[np.argsort(states["t"][sel], kind="stable")]
        robots[int(rid)] = RobotTrace(
            id=int(rid), **{c: states[c][sel] for c in ("t", "x", "y", "theta", "v", "w")}
        )

    errors_path = run_dir / ERRORS_FILE
    errors = _read_csv(errors_path, ERRORS_COLUMNS)
    leader_col = _as_ids(errors_path, "leader", errors["leader"])
    follower_col = _as_ids(errors_path, "follower", errors["follower"])
    pairs: dict[int, PairTrace] = {}
    for fid in np.unique(follower_col):
        sel = np.flatnonzero(follower_col == fid)
        leaders = np.unique(leader_col[sel])
        if len(leaders) != 1:
            raise ValueError(
                f"{errors_path}: follower {fid} has several leaders {leaders.tolist()}; "
                "a column has exactly one"
            )
        if int(fid) not in limits:
            raise ValueError(f"{run_dir / CONFIG_FILE}: no robot with id {fid} (a follower)")
        sel = sel[np.argsort(errors["t"][sel], kind="stable")]
        pairs[int(fid)] = PairTrace(
            leader=int(leaders[0]),
            follower=int(fid),
            **{c: errors[c][sel] for c in ("t", "x_err", "y_err", "E", "ellipse")},
        )

    name = config.get("name")
    return RunData(
        run_dir=run_dir,
        name=str(name) if name is not None else run_dir.name,
        config=config,
        robots=robots,
        pairs=pairs,
        limits=limits,
        summary=_load_summary(run_dir / SUMMARY_FILE),
        events=load_events(run_dir / "events.jsonl"),
    )


def load_events(path: Path) -> list[dict[str, Any]]:
    """The run's events (faults and what they did); a cut last line is skipped."""
    if not path.exists():
        return []
    events = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if isinstance(event, dict) and isinstance(event.get("t"), (int, float)):
            events.append(event)
    return events


def fault_spans(events: list[dict[str, Any]], t_end: float) -> list[tuple[float, float, str]]:
    """(t_start, t_end, label) of every outage the events describe: a robot down between
    its kill and its restart (or the end), a link partition, a world restart instant."""
    spans = []
    down: dict[str, float] = {}
    for e in sorted(events, key=lambda e: e["t"]):
        kind, target = e.get("kind"), str(e.get("target"))
        if kind in ("robot_killed", "robot_lost"):
            down[target] = e["t"]
        elif kind == "robot_restarted" and target in down:
            spans.append((down.pop(target), e["t"], f"{target} down"))
        elif kind == "partition":
            params = e.get("params") or {}
            end = params.get("t_end", t_end)
            spans.append((e["t"], min(float(end), t_end), f"{target} cut"))
        elif kind == "world_killed":
            spans.append((e["t"], e["t"], "world restarted"))
    spans.extend((t, t_end, f"{target} down") for target, t in down.items())
    return spans


# --------------------------------------------------------------------------------------------
# Numbers


def _settling_time(t: np.ndarray, e: np.ndarray, threshold: float) -> float | None:
    """First time from which E stays below threshold up to the end of the data."""
    below = e < threshold  # NaN counts as not below
    if len(below) == 0 or not below[-1]:
        return None
    above = np.flatnonzero(~below)
    first = int(above[-1]) + 1 if len(above) else 0
    return float(t[first])


def _nanmax(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(finite.max()) if len(finite) else None


def summarize_errors(run: RunData) -> dict[int, dict[str, Any]]:
    """Per follower id: leader, final_E, max_E_after_20s, max_ellipse, settling_time.

    settling_time is the first t from which E stays below 0.05 m to the end of the data (None if
    it never does); max_E_after_20s is None when the run ended before t = 20 s. Values are plain
    floats so the result can go straight to json.
    """
    out: dict[int, dict[str, Any]] = {}
    for fid in run.follower_ids:
        pair = run.pairs[fid]
        late = pair.E[pair.t >= LATE_AFTER_S]
        out[fid] = {
            "leader": pair.leader,
            "samples": len(pair.t),
            "t_end": float(pair.t[-1]) if len(pair.t) else None,
            "final_E": float(pair.E[-1]) if len(pair.E) else None,
            "max_E_after_20s": _nanmax(late),
            "max_ellipse": _nanmax(pair.ellipse),
            "settling_time": _settling_time(pair.t, pair.E, SETTLE_THRESHOLD),
        }
    return out


# --------------------------------------------------------------------------------------------
# Figures


def _stride(n: int, max_points: int = MAX_LINE_POINTS) -> np.ndarray:
    """Indices of an even subsample of n points that always keeps the last one."""
    if n <= max_points:
        return np.arange(n)
    idx = np.arange(0, n, math.ceil(n / max_points))
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def _span(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.max() - finite.min()) if len(finite) else 0.0


def _color(rid: int) -> str:
    return f"C{(rid - 1) % 10}"


def _robot_label(rid: int) -> str:
    return f"$R_{{{rid}}}$"


def _pair_label(leader: int, follower: int) -> str:
    # "E_{1011}" would be ambiguous once ids reach two digits.
    sep = "," if max(leader, follower) >= 10 else ""
    return f"$E_{{{leader}{sep}{follower}}}$"


def _join_names(names: Sequence[str]) -> str:
    if len(names) <= 2:
        return " and ".join(names)
    return ", ".join(names[:-1]) + ", and " + names[-1]


def _title(run: RunData, text: str) -> str:
    return f"{text}\n{run.name}"


def _no_data(ax: Axes) -> None:
    ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.5")


def _save(fig: plt.Figure, path: Path) -> Path:
    # Write then rename, so a viewer refreshing the folder never shows half a PNG.
    tmp = path.with_name(path.name + ".tmp")
    try:
        fig.savefig(tmp, dpi=DPI, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def _fig5_trajectories(run: RunData, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 6.0), layout="tight")
    traces = [run.robots[i] for i in sorted(run.robots) if len(run.robots[i].t)]
    if traces:
        xs = np.concatenate([r.x for r in traces])
        ys = np.concatenate([r.y for r in traces])
        extent = max(_span(xs), _span(ys), 1.0)
        arrow = 0.06 * extent
        t0 = min(float(r.t[0]) for r in traces)
        t1 = max(float(r.t[-1]) for r in traces)
        instants = np.linspace(t0, t1, HEADING_ARROWS)
        for r in traces:
            color = _color(r.id)
            head = r.id == run.head_id
            idx = _stride(len(r.t))
            label = _robot_label(r.id) + (" (head)" if head else "")
            ax.plot(r.x[idx], r.y[idx], color=color, lw=1.6, label=label)
            ax.plot(r.x[0], r.y[0], "o", mfc="white", mec=color, mew=1.5, ms=7)
            ax.plot(r.x[-1], r.y[-1], "s", color=color, ms=7)
            k = np.unique(np.clip(np.searchsorted(r.t, instants), 0, len(r.t) - 1))
            ax.quiver(
                r.x[k],
                r.y[k],
                arrow * np.cos(r.theta[k]),
                arrow * np.sin(r.theta[k]),
                color=color,
                angles="xy",
                scale_units="xy",
                scale=1.0,
                width=0.005,
                headwidth=4,
                headlength=5,
                zorder=3,
            )
        handles, labels = ax.get_legend_handles_labels()
        handles += [
            Line2D([], [], ls="", marker="o", mfc="white", mec="0.3", mew=1.5, ms=7),
            Line2D([], [], ls="", marker="s", color="0.3", ms=7),
            Line2D([], [], ls="", marker=r"$\rightarrow$", color="0.3", ms=12),
        ]
        labels += ["start", "end", "heading"]
        ax.legend(handles, labels, loc="best", fontsize=9)
    else:
        _no_data(ax)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    names = [_robot_label(i) for i in sorted(run.robots)] or ["the robots"]
    ax.set_title(_title(run, f"Fig. 5: Trajectories of {_join_names(names)}"))
    return _save(fig, path)


def _fig6_formation_errors(run: RunData, path: Path) -> Path:
    fig, (lin, log) = plt.subplots(2, 1, figsize=(7.0, 6.4), sharex=True, layout="tight")
    plotted_log = False
    for fid in run.follower_ids:
        p = run.pairs[fid]
        if not len(p.t):
            continue
        idx = _stride(len(p.t))
        label = _pair_label(p.leader, p.follower)
        lin.plot(p.t[idx], p.E[idx], color=_color(fid), lw=1.5, label=label)
        # Exact zeros cannot be drawn on a log axis; leave gaps rather than fake values.
        e_log = np.where(p.E[idx] > 0, p.E[idx], np.nan)
        if np.any(np.isfinite(e_log)):
            log.plot(p.t[idx], e_log, color=_color(fid), lw=1.5, label=label)
            plotted_log = True
    if plotted_log:
        log.set_yscale("log")
        log.axhline(SETTLE_THRESHOLD, color="0.5", ls=":", lw=1.0, label=f"{SETTLE_THRESHOLD} m")
        log.legend(loc="best", fontsize=9)
    else:
        _no_data(log)
    if run.follower_ids and lin.lines:
        lin.legend(loc="best", fontsize=9)
        lin.set_ylim(bottom=0.0)
    else:
        _no_data(lin)
    t_end = max((float(p.t[-1]) for p in run.pairs.values() if len(p.t)), default=0.0)
    for n, (t0, t1, label) in enumerate(fault_spans(run.events, t_end)):
        for ax in (lin, log):
            if t1 > t0:
                ax.axvspan(t0, t1, color="tab:red", alpha=0.12, lw=0,
                           label=label if ax is lin and n < 6 else None)
            else:
                ax.axvline(t0, color="tab:red", ls="--", lw=1.0,
                           label=label if ax is lin and n < 6 else None)
    if lin.lines or lin.patches:
        lin.legend(loc="best", fontsize=9)
    lin.set_ylabel("E (m)")
    log.set_ylabel("E (m), log scale")
    log.set_xlabel("t (s)")
    lin.grid(True, alpha=0.3)
    log.grid(True, alpha=0.3)
    log.grid(True, which="minor", alpha=0.1)
    lin.set_title(_title(run, "Fig. 6: Formation errors"))
    return _save(fig, path)


def _fig7_velocities(run: RunData, path: Path) -> Path:
    fig, (ax_v, ax_w) = plt.subplots(2, 1, figsize=(7.0, 6.4), sharex=True, layout="tight")
    head = run.head_id
    order = [i for i in sorted(run.robots) if i != head] + ([head] if head in run.robots else [])
    for rid in order:
        r = run.robots[rid]
        if not len(r.t):
            continue
        idx = _stride(len(r.t))
        if rid == head:
            # The head's inputs are the reference; drawn faintly so the followers stand out.
            style = {"color": "0.55", "lw": 1.2, "ls": "--", "alpha": 0.7}
            label = _robot_label(rid) + " (head)"
        else:
            style = {"color": _color(rid), "lw": 1.5}
            label = _robot_label(rid)
        ax_v.plot(r.t[idx], r.v[idx], label=label, **style)
        ax_w.plot(r.t[idx], r.w[idx], label=label, **style)
    for ax in (ax_v, ax_w):
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(loc="best", fontsize=9)
        else:
            _no_data(ax)
    ax_v.set_ylabel("v (m/s)")
    ax_w.set_ylabel("w (rad/s)")
    ax_w.set_xlabel("t (s)")
    followers = [_robot_label(i) for i in run.follower_ids] or ["the robots"]
    ax_v.set_title(_title(run, f"Fig. 7: Velocities of {_join_names(followers)}"))
    return _save(fig, path)


def _fig8_constraint_ellipses(run: RunData, path: Path) -> Path:
    followers = run.follower_ids
    n = max(len(followers), 1)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.8), squeeze=False, layout="tight")
    phi = np.linspace(0.0, 2.0 * np.pi, 361)
    if not followers:
        _no_data(axes[0, 0])
    for ax, fid in zip(axes[0], followers, strict=False):
        lim = run.limits[fid]
        color = _color(fid)
        ax.fill(lim.a * np.cos(phi), lim.b * np.sin(phi), color=color, alpha=0.06, lw=0)
        ax.plot(
            lim.a * np.cos(phi),
            lim.b * np.sin(phi),
            color="k",
            lw=1.4,
            label=rf"$v^2/{lim.a**2:.3g} + w^2/{lim.b**2:.3g} = 1$",
        )
        v_max, w_max = lim.a, lim.b
        r = run.robots.get(fid)
        if r is not None and len(r.t):
            idx = _stride(len(r.t))
            ax.plot(
                r.v[idx],
                r.w[idx],
                color=color,
                lw=1.0,
                marker=".",
                ms=2.5,
                label="command $(v, w)$",
            )
            ax.plot(r.v[0], r.w[0], "o", mfc="white", mec=color, mew=1.5, ms=7, label="start")
            ax.plot(r.v[-1], r.w[-1], "s", color=color, ms=7, label="end")
            v_max = max(v_max, float(np.nanmax(np.abs(r.v))))
            w_max = max(w_max, float(np.nanmax(np.abs(r.w))))
        else:
            _no_data(ax)
        worst = _nanmax(run.pairs[fid].ellipse)
        if worst is not None:
            ax.text(
                0.03,
                0.03,
                rf"max $v^2/a^2 + w^2/b^2$ = {worst:.3f} (as sent)",
                transform=ax.transAxes,
                fontsize=8,
                color="crimson" if worst > 1 else "0.3",
            )
        ax.set_xlim(-1.15 * v_max, 1.15 * v_max)
        ax.set_ylim(-1.15 * w_max, 1.15 * w_max)
        ax.axhline(0.0, color="0.7", lw=0.6)
        ax.axvline(0.0, color="0.7", lw=0.6)
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("v (m/s)")
        ax.set_ylabel("w (rad/s)")
        leader = run.pairs[fid].leader
        ax.set_title(f"{_robot_label(fid)} (follows {_robot_label(leader)})", fontsize=10)
        ax.legend(loc="upper right", fontsize=8)
    names = [_robot_label(i) for i in followers] or ["the followers"]
    fig.suptitle(
        _title(
            run, "Fig. 8: Elliptic input constraints and control inputs of " + _join_names(names)
        )
    )
    return _save(fig, path)


def write_figures(run_dir: Path, out_dir: Path | None = None) -> list[Path]:
    """Draw Figs. 5-8 of a run; write them to out_dir (default run_dir/figures); return paths."""
    run = load_run(Path(run_dir))
    out = Path(out_dir) if out_dir is not None else run.run_dir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    drawers = (
        _fig5_trajectories,
        _fig6_formation_errors,
        _fig7_velocities,
        _fig8_constraint_ellipses,
    )
    return [draw(run, out / name) for draw, name in zip(drawers, FIGURE_NAMES, strict=True)]
