"""Figures of a finished (or interrupted) run, after Section V of the paper (Figs. 5-8).

The run folder is loaded by `fleet.runfolder.traces.load_run` (through the run folder's one
reader), so a run can be re-drawn long after it ended and a run stopped with Ctrl+C still
gives figures up to its last complete row.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

# Reports are drawn headless (CI, ssh, after a run); never try to open a display.
matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.layout_engine import TightLayoutEngine  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from fleet.figure_text import arrow_marker, pair_label, robot_label, use_log_labels  # noqa: E402
from fleet.runfolder import layout  # noqa: E402
from fleet.runfolder.layout import FIGURE_NAMES, SETTLE_THRESHOLD  # noqa: E402
from fleet.runfolder.metrics import finite_max  # noqa: E402
from fleet.runfolder.traces import RunData, load_run  # noqa: E402

# More points than this per line are invisible at the figure's resolution and only cost time.
MAX_LINE_POINTS = 4000
HEADING_ARROWS = 6
DPI = 110


# --------------------------------------------------------------------------------------------
# Events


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


def _join_names(names: Sequence[str]) -> str:
    if len(names) <= 2:
        return " and ".join(names)
    return ", ".join(names[:-1]) + ", and " + names[-1]


def _title(run: RunData, text: str) -> str:
    return f"{text}\n{run.name}"


def _no_data(ax: Axes) -> None:
    ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.5")


def _subplots(*args: Any, **kwargs: Any) -> Any:
    """`plt.subplots` at the resolution the figure is saved at, so that `_save` lays it
    out there."""
    return plt.subplots(*args, dpi=DPI, **kwargs)


def _save(fig: plt.Figure, path: Path) -> Path:
    # Write then rename, so a viewer refreshing the folder never shows half a PNG (nor a
    # PNG that two processes wrote at once: each has its own temporary file).
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        # Laid out once, here, and drawn once: a figure with a layout engine (layout="tight",
        # or after fig.tight_layout()) is drawn twice by savefig, for the same pixels.
        TightLayoutEngine().execute(fig)
        fig.savefig(tmp, dpi=DPI, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def _fig5_trajectories(run: RunData, path: Path) -> Path:
    fig, ax = _subplots(figsize=(6.4, 6.0))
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
            label = robot_label(r.id) + (" (head)" if head else "")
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
            Line2D([], [], ls="", marker=arrow_marker(), color="0.3", ms=12),
        ]
        labels += ["start", "end", "heading"]
        ax.legend(handles, labels, loc="best", fontsize=9)
    else:
        _no_data(ax)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    names = [robot_label(i) for i in sorted(run.robots)] or ["the robots"]
    ax.set_title(_title(run, f"Fig. 5: Trajectories of {_join_names(names)}"))
    return _save(fig, path)


def _fig6_formation_errors(run: RunData, path: Path) -> Path:
    fig, (lin, log) = _subplots(2, 1, figsize=(7.0, 6.4), sharex=True)
    plotted_log = False
    for fid in run.follower_ids:
        p = run.pairs[fid]
        if not len(p.t):
            continue
        idx = _stride(len(p.t))
        label = pair_label(p.leader, p.follower)
        lin.plot(p.t[idx], p.E[idx], color=_color(fid), lw=1.5, label=label)
        # Exact zeros cannot be drawn on a log axis; leave gaps rather than fake values.
        e_log = np.where(p.E[idx] > 0, p.E[idx], np.nan)
        if np.any(np.isfinite(e_log)):
            log.plot(p.t[idx], e_log, color=_color(fid), lw=1.5, label=label)
            plotted_log = True
    if plotted_log:
        log.set_yscale("log")
        use_log_labels(log.yaxis)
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
    fig, (ax_v, ax_w) = _subplots(2, 1, figsize=(7.0, 6.4), sharex=True)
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
            label = robot_label(rid) + " (head)"
        else:
            style = {"color": _color(rid), "lw": 1.5}
            label = robot_label(rid)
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
    followers = [robot_label(i) for i in run.follower_ids] or ["the robots"]
    ax_v.set_title(_title(run, f"Fig. 7: Velocities of {_join_names(followers)}"))
    return _save(fig, path)


def _fig8_constraint_ellipses(run: RunData, path: Path) -> Path:
    followers = run.follower_ids
    n = max(len(followers), 1)
    fig, axes = _subplots(1, n, figsize=(4.6 * n, 4.8), squeeze=False)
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
            label=f"v²/{lim.a**2:.3g} + w²/{lim.b**2:.3g} = 1",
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
                label="command (v, w)",
            )
            ax.plot(r.v[0], r.w[0], "o", mfc="white", mec=color, mew=1.5, ms=7, label="start")
            ax.plot(r.v[-1], r.w[-1], "s", color=color, ms=7, label="end")
            v_max = max(v_max, float(np.nanmax(np.abs(r.v))))
            w_max = max(w_max, float(np.nanmax(np.abs(r.w))))
        else:
            _no_data(ax)
        worst = finite_max(run.pairs[fid].ellipse)
        if worst is not None:
            ax.text(
                0.03,
                0.03,
                f"max v²/a² + w²/b² = {worst:.3f} (as sent)",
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
        ax.set_title(f"{robot_label(fid)} (follows {robot_label(leader)})", fontsize=10)
        ax.legend(loc="upper right", fontsize=8)
    names = [robot_label(i) for i in followers] or ["the followers"]
    fig.suptitle(
        _title(
            run, "Fig. 8: Elliptic input constraints and control inputs of " + _join_names(names)
        )
    )
    return _save(fig, path)


def write_figures(run_dir: Path, out_dir: Path | None = None,
                  names: Sequence[str] = FIGURE_NAMES) -> list[Path]:
    """Draw Figs. 5-8 of a run (or those of `names`, in FIGURE_NAMES order); write them to
    out_dir (default run_dir/figures); return their paths."""
    return draw_figures(load_run(Path(run_dir)), out_dir, names)


def draw_figures(run: RunData, out_dir: Path | None = None,
                 names: Sequence[str] = FIGURE_NAMES) -> list[Path]:
    """`write_figures` of a run already loaded."""
    unknown = sorted(set(names) - set(FIGURE_NAMES))
    if unknown:
        raise ValueError(f"no such figure: {', '.join(unknown)}")
    out = Path(out_dir) if out_dir is not None else layout.figures_dir(run.run_dir)
    out.mkdir(parents=True, exist_ok=True)
    drawers = (
        _fig5_trajectories,
        _fig6_formation_errors,
        _fig7_velocities,
        _fig8_constraint_ellipses,
    )
    return [draw(run, out / name) for draw, name in zip(drawers, FIGURE_NAMES, strict=True)
            if name in names]


def report_from_mcap(mcap_path: Path | str, out_dir: Path | str | None = None
                     ) -> tuple[Path, list[Path]]:
    """`fleet report RUN.mcap`: rebuild the run folder beside the recording (default
    ``RUN.run/``) and draw its figures there. Returns (folder, figures)."""
    from fleet.mcap.rebuild import csvs_from_mcap  # (not in a run's figures: 70 ms)

    mcap_path = Path(mcap_path)
    folder = Path(out_dir) if out_dir is not None else mcap_path.with_suffix(".run")
    csvs_from_mcap(mcap_path, folder)
    return folder, write_figures(folder)


