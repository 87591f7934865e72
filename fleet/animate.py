"""An animation of a run: the column moving, each robot's heading, and beside it each
follower's constraint ellipse with its current command (GIF, via matplotlib's Pillow writer)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402

from fleet.runfolder import layout  # noqa: E402
from fleet.runfolder.reader import read_table  # noqa: E402
from fleet.runfolder.traces import load_run  # noqa: E402

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _commands(run_dir: Path) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The commands as sent (commands.csv), else the applied ones are used instead."""
    path = run_dir / layout.COMMANDS_FILE
    if not path.exists():
        return {}
    table = read_table(path, layout.COMMANDS_COLUMNS)
    out = {}
    for robot in np.unique(table["robot"]):
        sel = table["robot"] == robot
        out[int(robot)] = (table["t"][sel], table["v"][sel], table["w"][sel])
    return out


def write_animation(run_dir: Path, out: Path | None = None, frames: int = 90,
                    fps: int = 12, dpi: int = 70) -> Path:
    """Write ``figures/column.gif`` of the run in `run_dir`; returns its path."""
    run = load_run(run_dir)
    out = out or layout.figures_dir(run_dir) / "column.gif"
    out.parent.mkdir(parents=True, exist_ok=True)
    ids = run.robot_ids
    t_all = run.robots[ids[0]].t
    if len(t_all) == 0:
        raise ValueError(f"{run_dir}: no recorded ticks to animate")
    picks = np.unique(np.linspace(0, len(t_all) - 1, min(frames, len(t_all))).astype(int))
    sent = _commands(Path(run_dir))
    followers = run.follower_ids
    fig, axes = plt.subplots(1, 1 + len(followers), figsize=(4.0 * (1 + len(followers)), 4.2),
                             layout="constrained")
    world = axes[0]
    xs = np.concatenate([run.robots[r].x for r in ids])
    ys = np.concatenate([run.robots[r].y for r in ids])
    pad = 1.0
    world.set_xlim(xs.min() - pad, xs.max() + pad)
    world.set_ylim(ys.min() - pad, ys.max() + pad)
    world.set_aspect("equal")
    world.grid(True, alpha=0.3)
    world.set_xlabel("x (m)")
    world.set_ylabel("y (m)")
    trails = {r: world.plot([], [], color=COLORS[(r - 1) % 6], lw=1)[0] for r in ids}
    bodies = {r: world.quiver([0], [0], [1], [0], color=COLORS[(r - 1) % 6], scale=12,
                              width=0.012) for r in ids}
    title = world.set_title("")
    markers = {}
    for ax, fid in zip(axes[1:], followers):
        lim = run.limits[fid]
        angle = np.linspace(0, 2 * np.pi, 200)
        ax.plot(lim.a * np.cos(angle), lim.b * np.sin(angle), "k--", lw=1)
        ax.set_xlim(-1.2 * lim.a, 1.2 * lim.a)
        ax.set_ylim(-1.2 * lim.b, 1.2 * lim.b)
        ax.set_xlabel("v (m/s)")
        ax.set_ylabel("w (rad/s)")
        ax.set_title(f"R{fid}: command in its ellipse")
        ax.grid(True, alpha=0.3)
        markers[fid] = ax.plot([], [], "o", color=COLORS[(fid - 1) % 6])[0]

    def draw(n: int) -> list:
        k = picks[n]
        t = t_all[k]
        for r in ids:
            trace = run.robots[r]
            trails[r].set_data(trace.x[: k + 1], trace.y[: k + 1])
            bodies[r].set_offsets([[trace.x[k], trace.y[k]]])
            bodies[r].set_UVC([np.cos(trace.theta[k])], [np.sin(trace.theta[k])])
        for fid in followers:
            if fid in sent:
                ts, v, w = sent[fid]
                j = min(int(np.searchsorted(ts, t + 1e-9)) - 1, len(ts) - 1)
                markers[fid].set_data([v[max(j, 0)]], [w[max(j, 0)]])
            else:
                trace = run.robots[fid]
                markers[fid].set_data([trace.v[k]], [trace.w[k]])
        title.set_text(f"{run.name}: t = {t:5.2f} s")
        return [*trails.values(), *bodies.values(), *markers.values(), title]

    animation = FuncAnimation(fig, draw, frames=len(picks), blit=False)
    tmp = out.with_suffix(".tmp.gif")
    animation.save(tmp, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    tmp.replace(out)
    return out
