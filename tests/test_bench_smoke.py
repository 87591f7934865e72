"""Smoke test of the benchmark at its smallest size: it runs end to end and writes its JSON.

No timing thresholds here: the timing goals live in the benchmark (docs/performance.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _positive(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0


def test_bench_quick_writes_positive_figures(tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    result = subprocess.run([sys.executable, "-m", "bench", "--quick", "--json", str(out)],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:] + result.stdout[-3000:]
    assert "lockstep tick" in result.stdout
    data = json.loads(out.read_text())
    assert {"meta", "lockstep", "paper", "world_step", "world_backend_tick", "costs",
            "cpu_per_tick",
            "realtime"} <= set(data)
    assert data["meta"]["quick"] is True

    (row,) = data["lockstep"]
    assert row["n"] == 3
    for floor in ("floor", "floor_queued", "floor_one_put", "floor_pipelined"):
        for key in ("p50_ms", "p99_ms", "mean_ms"):
            assert _positive(row[floor][key]), (floor, key, row[floor])
    assert _positive(row["fleet"]["mean_ms"])
    assert _positive(row["ratio_fleet_over_floor_mean"])

    paper = data["paper"]
    for key in ("total_s", "startup_s", "simulation_s", "ticks", "figures_redraw_s"):
        assert _positive(paper[key]), (key, paper)

    (step,) = data["world_step"]
    for key in ("unicycle_step_s", "unicycle_floor_s", "unicycle_ratio",
                "relative_measurements_s", "relative_floor_s", "relative_ratio"):
        assert _positive(step[key]), (key, step)

    assert _positive(data["costs"]["robot_hop"]["floor_us"])
    assert _positive(data["costs"]["thread_handoff"]["p50_us"])

    (rt,) = data["realtime"]
    assert _positive(rt["ticks"]) and _positive(rt["rss_per_robot_mib"])
    assert rt["late_pct"] >= 0 and _positive(rt["cpu_total_s"])

    # Issue 14: the table of the goals, each figure beside its goal and a verdict.
    table = result.stdout.split("goals (issue 14), this run:")[1]
    for figure, goal in [
            ("lockstep tick, fleet / floor of the two-put pattern", "<= 1.0x"),
            ("lockstep tick, fleet / floor of its own pattern", "<= 1.2x"),
            ("lockstep, 16-robot column, simulated / wall time", ">= 3x"),
            ("paper scenario end to end, figures on", "<= 4 s"),
            ("realtime, 50 robots at 50 Hz through the router", "< 0.1 % late"),
            ("realtime, 100 robots at 20 Hz through the router", "< 1 % late, all alive"),
            ("memory per robot process", "<= 40 MB"),
            ("whole world tick, M = 10 000, / numpy floor", "<= 2x")]:
        line = next((row for row in table.splitlines() if figure in row), None)
        assert line is not None and goal in line, (figure, table)
        assert any(verdict in line for verdict in ("not met", "met", "not measured")), line
    assert "N=3 " in next(row for row in table.splitlines() if "two-put" in row)
