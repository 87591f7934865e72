"""Tests of fleet.report on small synthetic run folders (no simulator needed)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from fleet.report import FIGURE_NAMES, write_figures
from fleet.runfolder.traces import load_run, summarize_errors

A = math.sqrt(2.0)
B = math.sqrt(32.0)
DT = 0.1
T_END = 30.0

CONFIG = f"""name: synthetic
robots:
  - {{id: 1, a: {A}, b: {B}}}
  - {{id: 2, a: {A}, b: {B}, d: 1.0}}
  - {{id: 3, a: {A}, b: {B}, d: 1.0}}
"""


def _times(t_end: float = T_END) -> np.ndarray:
    return np.round(np.arange(0.0, t_end, DT), 10)


def _error_profile(t: np.ndarray, follower: int) -> np.ndarray:
    """E12 decays smoothly; E23 dips below 0.05 at t = 3 s, bumps back up at t = 5 s and settles
    for good at t = 6 s, so a naive "first time below" would answer 3 s instead of 6 s."""
    if follower == 2:
        return 1.5 * np.exp(-t / 2.0)
    e = np.where(t < 3.0, 1.0, 0.01)
    e = np.where((t >= 5.0) & (t < 6.0), 0.2, e)
    return np.where(t >= 6.0, 0.01 * np.exp(-(t - 6.0)), e)


def _write_run(
    run_dir: Path,
    t_end: float = T_END,
    states_header: str = "t,robot,x,y,theta,v,w",
    errors_header: str = "t,leader,follower,x_err,y_err,E,ellipse",
    config: str = CONFIG,
) -> Path:
    run_dir.mkdir(parents=True, exist_ok=True)
    t = _times(t_end)
    state_lines = [states_header]
    error_lines = [errors_header]
    for k, tk in enumerate(t):
        for rid in (1, 2, 3):
            # Robots on one circle, each a bit behind its leader, turning at 0.2 rad/s.
            phase = 0.2 * tk - 0.25 * (rid - 1)
            x, y = 4.0 * math.cos(phase), 4.0 * math.sin(phase)
            theta = phase + math.pi / 2
            v = 0.8 + 0.2 * math.sin(tk) * (rid > 1)
            w = 0.2 + (0.5 * math.exp(-tk) if rid > 1 else 0.0)
            state_lines.append(f"{tk:g},{rid},{x:.6f},{y:.6f},{theta:.6f},{v:.6f},{w:.6f}")
        for follower in (2, 3):
            e = float(_error_profile(t[k : k + 1], follower)[0])
            ellipse = 0.9 * math.exp(-tk / 5.0) + 0.1
            error_lines.append(
                f"{tk:g},{follower - 1},{follower},{e * 0.6:.6g},{e * 0.8:.6g},{e:.6g},"
                f"{ellipse:.6g}"
            )
    (run_dir / "states.csv").write_text("\n".join(state_lines) + "\n")
    (run_dir / "errors.csv").write_text("\n".join(error_lines) + "\n")
    (run_dir / "config.yaml").write_text(config)
    return run_dir


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    return _write_run(tmp_path / "run")


def _assert_pngs(paths: list[Path], out_dir: Path) -> None:
    assert [p.name for p in paths] == list(FIGURE_NAMES)
    for p in paths:
        assert p.parent == out_dir
        data = p.read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n"), p
        assert len(data) > 10_000, (p, len(data))
    assert not list(out_dir.glob("*.tmp"))


def test_write_figures_default_folder(run_dir: Path) -> None:
    before = set(plt.get_fignums())
    paths = write_figures(run_dir)
    _assert_pngs(paths, run_dir / "figures")
    # Every figure is closed after saving, so reports of many runs do not grow memory.
    assert set(plt.get_fignums()) == before


def test_write_figures_custom_folder(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "elsewhere" / "figs"
    paths = write_figures(run_dir, out)
    _assert_pngs(paths, out)
    assert not (run_dir / "figures").exists()


def test_load_run_structure(run_dir: Path) -> None:
    run = load_run(run_dir)
    assert run.name == "synthetic"
    assert sorted(run.robots) == [1, 2, 3]
    assert run.head_id == 1
    assert run.follower_ids == [2, 3]
    assert run.pairs[3].leader == 2
    assert run.limits[2].a == pytest.approx(A)
    assert run.limits[2].d == pytest.approx(1.0)
    assert run.limits[1].d is None
    n = len(_times())
    assert len(run.robots[1].t) == n
    assert len(run.pairs[2].E) == n
    assert np.all(np.diff(run.robots[3].t) > 0)
    assert run.summary is None


def test_rows_out_of_order_are_sorted(tmp_path: Path) -> None:
    run_dir = _write_run(tmp_path / "run", t_end=1.0)
    path = run_dir / "states.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], *reversed(lines[1:])]) + "\n")
    run = load_run(run_dir)
    assert np.all(np.diff(run.robots[2].t) > 0)


def test_truncated_last_line_is_skipped(run_dir: Path) -> None:
    n = len(_times())
    with (run_dir / "states.csv").open("a") as f:
        f.write("30,1,3.9,0.1")  # killed mid-row: no newline, fields missing
    with (run_dir / "errors.csv").open("a") as f:
        # Looks complete but has no newline: "1.2" may be the start of "1.2e-05".
        f.write("30,1,2,0.001,0.001,0.0014,1.2")
    run = load_run(run_dir)
    assert len(run.robots[1].t) == n
    assert len(run.pairs[2].t) == n
    assert summarize_errors(run)[2]["max_ellipse"] == pytest.approx(1.0, abs=1e-5)
    _assert_pngs(write_figures(run_dir), run_dir / "figures")


def test_malformed_final_row_with_newline_is_skipped(run_dir: Path) -> None:
    with (run_dir / "errors.csv").open("a") as f:
        f.write("30,1,2,0.1\n")
    assert len(load_run(run_dir).pairs[2].t) == len(_times())


def test_malformed_middle_row_raises(run_dir: Path) -> None:
    path = run_dir / "states.csv"
    lines = path.read_text().splitlines()
    lines[5] = "0.1,2,oops,0,0,0,0"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"states\.csv.*line 6"):
        load_run(run_dir)


def test_header_only_run_still_draws(tmp_path: Path) -> None:
    run_dir = _write_run(tmp_path / "run", t_end=0.0)
    # A run stopped before its first tick, header without newline included.
    (run_dir / "errors.csv").write_text("t,leader,follower,x_err,y_err,E,ellipse")
    run = load_run(run_dir)
    assert run.robots == {} and run.pairs == {}
    paths = write_figures(run_dir)
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in paths)
    assert summarize_errors(run) == {}


def test_missing_column_names_file_and_column(tmp_path: Path) -> None:
    run_dir = _write_run(
        tmp_path / "run", t_end=1.0, errors_header="t,leader,follower,x_err,y_err,E"
    )
    with pytest.raises(ValueError, match="errors.csv") as info:
        load_run(run_dir)
    assert "'ellipse'" in str(info.value)


def test_missing_state_column(tmp_path: Path) -> None:
    run_dir = _write_run(tmp_path / "run", t_end=1.0, states_header="t,robot,x,y,heading,v,w")
    with pytest.raises(ValueError, match="states.csv") as info:
        write_figures(run_dir)
    assert "'theta'" in str(info.value)


@pytest.mark.parametrize("name", ["states.csv", "errors.csv", "config.yaml"])
def test_missing_file(run_dir: Path, name: str) -> None:
    (run_dir / name).unlink()
    with pytest.raises(FileNotFoundError, match=name.replace(".", r"\.")):
        load_run(run_dir)


def test_config_without_b(tmp_path: Path) -> None:
    config = CONFIG.replace(f", b: {B}, d: 1.0}}\n  - {{id: 3", ", d: 1.0}\n  - {id: 3")
    run_dir = _write_run(tmp_path / "run", t_end=1.0, config=config)
    with pytest.raises(ValueError, match=r"config\.yaml.*'b'"):
        load_run(run_dir)


def test_partial_summary_is_ignored(run_dir: Path) -> None:
    (run_dir / "summary.json").write_text('{"final_E": {"2": 0.0')
    assert load_run(run_dir).summary is None
    (run_dir / "summary.json").write_text(json.dumps({"ticks": 300}))
    assert load_run(run_dir).summary == {"ticks": 300}


def test_summarize_errors_numbers(run_dir: Path) -> None:
    summary = summarize_errors(load_run(run_dir))
    assert sorted(summary) == [2, 3]
    t = _times()

    s2 = summary[2]
    assert s2["leader"] == 1
    assert s2["final_E"] == pytest.approx(1.5 * math.exp(-t[-1] / 2.0), rel=1e-4)
    late = t[t >= 20.0]
    assert s2["max_E_after_20s"] == pytest.approx(1.5 * math.exp(-late[0] / 2.0), rel=1e-4)
    assert s2["max_ellipse"] == pytest.approx(1.0, abs=1e-5)
    # 1.5 exp(-t/2) < 0.05 from t > 2 ln 30 = 6.802 s, i.e. the tick at 6.9 s.
    assert s2["settling_time"] == pytest.approx(6.9)

    s3 = summary[3]
    assert s3["leader"] == 2
    assert s3["settling_time"] == pytest.approx(6.0)
    assert s3["max_E_after_20s"] == pytest.approx(0.01 * math.exp(-14.0), rel=1e-4)
    json.dumps(summary)  # plain Python values, ready for the CLI


def test_summarize_errors_never_settles_and_short_run(tmp_path: Path) -> None:
    # Cut at 4.5 s: E23 is below 0.05 at the end (since 3 s), E12 never got there.
    summary = summarize_errors(load_run(_write_run(tmp_path / "run", t_end=4.5)))
    assert summary[2]["settling_time"] is None
    assert summary[3]["settling_time"] == pytest.approx(3.0)
    assert summary[2]["max_E_after_20s"] is None
    # Cut inside the bump: the earlier dip below the threshold does not count.
    summary = summarize_errors(load_run(_write_run(tmp_path / "bump", t_end=5.5)))
    assert summary[3]["settling_time"] is None


def test_fault_spans_from_events() -> None:
    from fleet.report import fault_spans

    events = [
        {"t": 10.0, "kind": "robot_killed", "target": "robot:2"},
        {"t": 12.0, "kind": "robot_restarted", "target": "robot:2"},
        {"t": 3.0, "kind": "partition", "target": "cmd/3", "params": {"t_end": 4.0}},
        {"t": 20.0, "kind": "robot_lost", "target": "robot:3"},
        {"t": 8.0, "kind": "world_killed", "target": "world"},
    ]
    assert sorted(fault_spans(events, 30.0)) == [
        (3.0, 4.0, "cmd/3 cut"), (8.0, 8.0, "world restarted"),
        (10.0, 12.0, "robot:2 down"), (20.0, 30.0, "robot:3 down")]


def test_animation_of_the_column(run_dir: Path) -> None:
    from PIL import Image

    from fleet.animate import write_animation

    path = write_animation(run_dir, frames=6, dpi=40)
    assert path == run_dir / "figures" / "column.gif"
    with Image.open(path) as gif:
        assert gif.n_frames == 6
