"""`fleet sweep`: real `fleet run` processes over a small grid, resume, Ctrl+C, validation."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from fleet_helpers import PAPER, ROOT, children_of, is_running, kill_all, read_rows, wait_until

from fleet.scenario.config import ConfigError
from fleet.sweep import FIXED_COLUMNS, load_sweep
from fleet.sweep_runner import main

LOSS = "faults.links[0].loss"
DELAY = "faults.links[0].delay"
COLUMNS = ["run", LOSS, DELAY, "seed", *FIXED_COLUMNS]


def write_sweep(folder: Path, grid: dict, **extra) -> Path:
    spec = {"base": os.path.relpath(PAPER, folder),  # relative to the sweep file, as documented
            "duration": 3.0,
            "set": {"faults": {"links": [{"match": "*"}]}},
            "grid": grid, "seeds": 1, "workers": 2, **extra}
    path = folder / "sweep.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int]:
    folder = tmp_path_factory.mktemp("sweep")
    path = write_sweep(folder, {LOSS: [0.0, 0.3], DELAY: [0.0, 0.1]})
    out = folder / "out"
    code = main(str(path), out_dir=str(out), show_progress=False)
    return path, out, code


def test_small_sweep_writes_a_row_per_run_and_a_heatmap(small_sweep) -> None:
    _, out, code = small_sweep
    assert code == 0
    with open(out / "results.csv", newline="") as f:
        assert next(csv.reader(f)) == COLUMNS
    rows = read_rows(out / "results.csv")
    assert sorted((r[LOSS], r[DELAY]) for r in rows) == [
        ("0.0", "0.0"), ("0.0", "0.1"), ("0.3", "0.0"), ("0.3", "0.1")]
    for row in rows:
        assert row["exit_code"] == "0" and row["error"] == "", row
        assert float(row["final_E"]) > 0 and row["converged"] in ("true", "false")
        assert (out / row["run"] / "summary.json").exists()
    lossy = [r for r in rows if r[LOSS] == "0.3"]
    assert all(int(r["messages_dropped"]) > 0 for r in lossy)
    assert (out / "figures" / "heatmap.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "figures" / "final_E_vs_loss.png").exists()
    assert "converged fraction" in (out / "results.md").read_text()


def test_resume_reruns_only_the_missing_row(small_sweep, tmp_path: Path, capsys) -> None:
    path, finished, _ = small_sweep
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    rows = read_rows(out / "results.csv")
    dropped = rows.pop(1)
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    before = {r["run"]: (out / r["run"]).stat().st_mtime_ns for r in rows}
    capsys.readouterr()

    assert main(str(path), out_dir=str(out), show_progress=False) == 2  # no --resume: refused
    assert "--resume" in capsys.readouterr().err
    assert main(str(path), out_dir=str(out), resume=True, show_progress=False) == 0
    assert "1 launched now" in capsys.readouterr().out
    after = read_rows(out / "results.csv")
    assert sorted(r["run"] for r in after) == sorted([*before, dropped["run"]])
    assert {r: (out / r).stat().st_mtime_ns for r in before} == before


def test_a_broken_grid_point_is_a_row_with_its_error(tmp_path: Path) -> None:
    path = write_sweep(tmp_path, {LOSS: [0.0], DELAY: [-0.1, 0.0]})
    assert main(str(path), out_dir=str(tmp_path / "out"), show_progress=False) == 1
    rows = {r[DELAY]: r for r in read_rows(tmp_path / "out" / "results.csv")}
    assert rows["-0.1"]["exit_code"] == "2" and rows["-0.1"]["converged"] == "false"
    assert DELAY in rows["-0.1"]["error"] and ">= 0" in rows["-0.1"]["error"]
    assert rows["0.0"]["exit_code"] == "0" and rows["0.0"]["error"] == ""


def test_ctrl_c_stops_every_run_and_keeps_the_finished_rows(tmp_path: Path) -> None:
    path = write_sweep(tmp_path, {LOSS: [0.0, 0.3]}, duration=60.0)
    out = tmp_path / "out"
    sweep = subprocess.Popen([sys.executable, "-m", "fleet", "sweep", str(path), "--out", str(out),
                              "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    descendants: set[int] = set()

    def fleets_started() -> bool:
        stack = children_of(sweep.pid)
        while stack:
            pid = stack.pop()
            descendants.add(pid)
            stack.extend(children_of(pid))
        return len(list(out.glob("*/logs/robot-3.log"))) == 2

    try:
        wait_until(fleets_started, 30.0, "both runs' robots to start")
        sweep.send_signal(signal.SIGINT)
        _, err = sweep.communicate(timeout=30.0)
        assert sweep.returncode == 130, err
        assert "--resume" in err
        wait_until(lambda: not any(is_running(p) for p in descendants), 10.0,
                   "every process of the sweep to end")
        assert read_rows(out / "results.csv") == []  # nothing had finished
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
        kill_all(sorted(descendants))


@pytest.mark.parametrize(("change", "key"), [
    ({"grid": None}, "grid"),
    ({"grid": {LOSS: 0.3}}, f"grid.{LOSS}"),
    ({"grid": {LOSS: [0.1, 0.1]}}, f"grid.{LOSS}"),
    ({"grid": {"seed": [1, 2]}}, "grid.seed"),
    ({"set": None, "grid": {LOSS: [0.1, 0.2]}}, f"grid.{LOSS}"),  # faults.links[0] absent
    ({"set": {"faults": {"links": [{"match": "*", "dela": 1}]}}}, "set.faults"),
    ({"seeds": 0}, "seeds"),
    ({"seeds": [1, -2]}, "seeds[1]"),
    ({"base": "missing.yaml"}, "base"),
    ({"duration": -1}, "duration"),
    ({"converged_below": 0}, "converged_below"),
    ({"workers": 0}, "workers"),
    ({"grids": {}}, "grids"),
])
def test_validation_errors_name_the_sweep_file_and_key(tmp_path: Path, change: dict,
                                                       key: str) -> None:
    path = write_sweep(tmp_path, {LOSS: [0.0]})
    spec = yaml.safe_load(path.read_text())
    spec.update(change)
    path.write_text(yaml.safe_dump({k: v for k, v in spec.items() if v is not None}))
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert info.value.source == str(path) and info.value.key == key, str(info.value)


def test_main_reports_a_config_error_with_exit_code_2(tmp_path: Path, capsys) -> None:
    path = write_sweep(tmp_path, {LOSS: "not a list"})
    assert main(str(path), out_dir=str(tmp_path / "out"), show_progress=False) == 2
    assert f"{path}: grid.{LOSS}:" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_example_sweeps_are_valid() -> None:
    for name, points in (("loss_delay.yaml", 16), ("noise.yaml", 9)):
        spec = load_sweep(ROOT / "configs" / "sweeps" / name)
        assert Path(spec.base).resolve() == PAPER
        n = 1
        for values in spec.grid.values():
            n *= len(values)
        assert n == points
