"""`fleet compare`: the paper's controller against the baselines, same scenario and seed."""

from __future__ import annotations

import csv
from pathlib import Path

from fleet_helpers import PAPER, run_fleet


def test_compare_paper_linear_lpsi_on_section_v(tmp_path: Path) -> None:
    out = tmp_path / "compare"
    result = run_fleet("compare", str(PAPER), "--controllers", "paper,linear,l-psi",
                       "--out", str(out), timeout=300)
    assert result.returncode == 0, result.stderr
    with open(out / "compare.csv", newline="") as f:
        rows = {r["controller"]: r for r in csv.DictReader(f)}
    assert list(rows) == ["paper", "linear", "l-psi"]
    paper = rows["paper"]
    assert int(paper["saturations"]) == 0 and int(paper["ticks_outside_ellipse"]) == 0
    assert float(paper["final_E"]) < 1e-3 and float(paper["max_wheel_speed_over_V"]) < 1.0
    # The baseline of Das et al. leaves the ellipse and the world cuts it.
    assert int(rows["l-psi"]["saturations"]) > 0
    assert int(rows["l-psi"]["ticks_outside_ellipse"]) == int(rows["l-psi"]["saturations"])
    assert (out / "compare.png").read_bytes()[:4] == b"\x89PNG"
    assert "paper" in result.stdout and "l-psi" in result.stdout


def test_compare_refuses_an_unknown_controller(tmp_path: Path) -> None:
    result = run_fleet("compare", str(PAPER), "--controllers", "paper,pid",
                       "--out", str(tmp_path / "c"))
    assert result.returncode == 2 and "unknown ['pid']" in result.stderr
