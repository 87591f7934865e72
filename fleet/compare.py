"""`fleet compare CONFIG --controllers paper,linear,l-psi`: the same scenario and seed with
each controller behind the same robot interface, as real fleets; one table and one figure.
`fleet compare CONFIG --worlds kinematic,mujoco`: the same with one world per run instead.

Per controller: convergence (final E, largest E after 20 s, settling time), constraint
violations (ticks whose command as sent leaves the ellipse, and the world's saturations),
and wheel-speed peaks (largest |wheel speed| / V, with V and L from eq. (1): V = sqrt(2) a,
L = 2 a / b, or the robot's own wheels).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fleet.runfolder import layout
from fleet.runfolder.metrics import ellipse_value, max_over_pairs
from fleet.runfolder.reader import read_dicts, read_scenario, read_summary, read_table
from fleet.scenario.config import ControllerSpec, ScenarioConfig
from fleet.scenario.world_spec import WORLD_KINDS
from robots.registry import PYTHON, PluginError, known_names, resolve_controller


def wheel_limits(config: ScenarioConfig) -> dict[int, tuple[float, float]]:
    """(V, L) of each robot: its wheels, or the differential drive its ellipse implies."""
    out = {}
    for robot in config.robots:
        if robot.wheels is not None:
            out[robot.id] = (robot.wheels.V, robot.wheels.L)
        else:
            out[robot.id] = (math.sqrt(2.0) * robot.a, 2.0 * robot.a / robot.b)
    return out


def analyse_run(run_dir: Path, config: ScenarioConfig) -> dict[str, Any]:
    """The comparison's numbers for one finished run folder."""
    summary = read_summary(run_dir, strict=True)
    if summary is None:
        raise FileNotFoundError(f"{run_dir / layout.SUMMARY_FILE}: required file is missing")
    limits = wheel_limits(config)
    spec = {r.id: r for r in config.robots}
    peaks: dict[int, float] = {}
    violations: dict[int, int] = {}
    for row in read_dicts(run_dir / layout.COMMANDS_FILE, ("robot", "v", "w")):
        robot, v, w = int(row["robot"]), float(row["v"]), float(row["w"])
        big_v, track = limits[robot]
        wheel = max(abs(v - w * track / 2), abs(v + w * track / 2)) / big_v
        peaks[robot] = max(peaks.get(robot, 0.0), wheel)
        if ellipse_value(v, w, spec[robot].a, spec[robot].b) > 1.0 + 1e-12:
            violations[robot] = violations.get(robot, 0) + 1
    achieved = 0.0  # the ellipse value of (v, w) as the world applied it
    for row in read_dicts(run_dir / layout.STATES_FILE, ("robot", "v", "w")):
        follower = spec[int(row["robot"])]
        if follower.d is not None:
            achieved = max(achieved, ellipse_value(float(row["v"]), float(row["w"]),
                                                   follower.a, follower.b))
    pairs = summary[layout.PAIRS]
    return {
        "outcome": summary[layout.OUTCOME],
        "final_E": max_over_pairs(pairs, layout.FINAL_E),
        "max_E_after_20s": max_over_pairs(pairs, layout.MAX_E_LATE),
        "settling_time": max_over_pairs(pairs, layout.SETTLING_TIME),
        "max_ellipse": max_over_pairs(pairs, layout.MAX_ELLIPSE),
        "max_ellipse_applied": achieved,
        "ticks_outside_ellipse": sum(violations.values()),
        "saturations": sum(summary[layout.WORLD][layout.SATURATIONS].values()),
        "max_wheel_speed_over_V": max(peaks[r.id] for r in config.robots[1:]),
        "controller_errors": sum(summary.get("controller_errors", {}).values()),
        "pairs": pairs,
    }


def run_compare(config_path: str, controllers: Sequence[str], out_dir: Path, *,
                overrides: dict[str, Any] | None = None, show_progress: bool = True,
                worlds: Sequence[str] | None = None
                ) -> tuple[list[dict[str, Any]], list[Path]]:
    """Run the scenario once per controller (or, given `worlds`, once per world kind with the
    scenario's controller; same seed), write the table and the figure."""
    unknown, reasons = [], []
    for name in controllers:  # built-ins, entry points and module:function, as a scenario's
        spec = ControllerSpec(PYTHON, name) if ":" in name else ControllerSpec(name)
        try:
            resolve_controller(spec, "--controllers")
        except PluginError as exc:
            unknown.append(name)
            reasons.append(exc.rule)
    if unknown:
        raise ValueError(f"--controllers: unknown {unknown}; expected some of "
                         f"{', '.join(known_names())} or module:function ({reasons[0]})")
    unknown = [w for w in worlds or () if w not in WORLD_KINDS]
    if unknown:
        raise ValueError(f"--worlds: unknown {unknown}; expected some of {WORLD_KINDS}")
    # The kinematic world takes no physics keys: it replaces the scenario's `world` whole.
    runs = ([(w, "world={kind: kinematic}" if w == "kinematic" else f"world.kind={w}")
             for w in worlds] if worlds
            else [(c, f"controller={c}") for c in controllers])
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, setting in runs:
        run_dir = out_dir / name.replace(":", "--").replace("/", "_")
        args = [sys.executable, "-m", "fleet", "run", config_path, "--out", str(run_dir),
                "--quiet", "--no-figures", "--force", "--set", setting]
        for key, value in (overrides or {}).items():
            args += ["--set", f"{key}={json.dumps(value)}"]
        if show_progress:
            print(f"running {name} ...", file=sys.stderr, flush=True)
        result = subprocess.run(args, capture_output=True, text=True)
        if not (run_dir / layout.SUMMARY_FILE).exists():
            rows.append({"controller": name, "error": result.stderr.strip()[-500:]})
            continue
        config = read_scenario(run_dir)
        rows.append({"controller": name, "run": str(run_dir), **analyse_run(run_dir, config)})
    table = out_dir / "compare.csv"
    columns = ["controller", "outcome", "final_E", "max_E_after_20s", "settling_time",
               "max_ellipse", "max_ellipse_applied", "ticks_outside_ellipse", "saturations",
               "max_wheel_speed_over_V", "controller_errors", "error"]
    with open(table, "w", newline="") as f:
        writer = csv.DictWriter(f, columns, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    (out_dir / "compare.json").write_text(json.dumps(rows, indent=2))
    return rows, [table, _figure(rows, out_dir / "compare.png")]


def _figure(rows: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if "run" in r]
    fig, axes = plt.subplots(2, max(1, len(ok)), figsize=(4.2 * max(1, len(ok)), 7.0),
                             squeeze=False, layout="constrained")
    for n, row in enumerate(ok):
        run_dir = Path(row["run"])
        errors = read_table(run_dir / layout.ERRORS_FILE, ("t", "follower", "E"))
        commands = read_table(run_dir / layout.COMMANDS_FILE, ("robot", "v", "w"))
        config = read_scenario(run_dir)
        top, bottom = axes[0][n], axes[1][n]
        for follower in sorted({int(f) for f in errors["follower"]}):
            mine = errors["follower"] == follower
            top.semilogy(errors["t"][mine], np.maximum(errors["E"][mine], 1e-12),
                         label=f"E{follower - 1}{follower}")
            robot = config.robot(follower)
            sent = commands["robot"] == follower
            bottom.plot(commands["v"][sent], commands["w"][sent], lw=0.8,
                        label=f"R{follower} as sent")
            angle = np.linspace(0, 2 * np.pi, 200)
            bottom.plot(robot.a * np.cos(angle), robot.b * np.sin(angle), "k--", lw=0.8)
        top.set_title(f"{row['controller']}: final E {row['final_E']:.2g} m\n"
                      f"{row['ticks_outside_ellipse']} ticks outside the ellipse, "
                      f"wheel peak {row['max_wheel_speed_over_V']:.2f} V", fontsize=9)
        top.set_xlabel("t (s)")
        top.set_ylabel("E (m)")
        top.grid(True, alpha=0.3)
        top.legend(fontsize=8)
        bottom.set_xlabel("v (m/s)")
        bottom.set_ylabel("w (rad/s)")
        bottom.grid(True, alpha=0.3)
        bottom.legend(fontsize=8)
    fig.suptitle("fleet compare: same scenario and seed, one run per column")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_table(rows: list[dict[str, Any]]) -> str:
    lines = [f"{'run':>10} {'final E':>10} {'max E>20s':>10} {'settle s':>9} "
             f"{'max ellipse':>11} {'applied':>8} {'outside':>8} {'saturated':>9} "
             f"{'wheel/V':>8} {'ctl err':>7}"]
    for r in rows:
        if "error" in r and "run" not in r:
            lines.append(f"{r['controller']:>10} failed: {r['error'][:80]}")
            continue
        settle = "-" if r["settling_time"] is None else f"{r['settling_time']:.2f}"
        lines.append(f"{r['controller']:>10} {r['final_E']:10.3g} {r['max_E_after_20s']:10.3g} "
                     f"{settle:>9} {r['max_ellipse']:11.4f} {r['max_ellipse_applied']:8.4f} "
                     f"{r['ticks_outside_ellipse']:8d} "
                     f"{r['saturations']:9d} {r['max_wheel_speed_over_V']:8.3f} "
                     f"{r['controller_errors']:7d}")
    return "\n".join(lines)
