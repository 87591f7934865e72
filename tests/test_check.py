"""The pre-flight check (fleet/check.py): Theorem 1, the head's inputs, the prediction."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from fleet.check import check_scenario, format_report, run_check
from fleet.preflight import load_scenario
from fleet.scenario.config import ConfigError, load_config

PAPER = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"


def write_variant(tmp_path: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    raw = yaml.safe_load(PAPER.read_text())
    edit(raw)
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_paper_scenario_passes_and_predicts_the_distributed_run() -> None:
    code, text = run_check(str(PAPER))
    assert code == 0, text
    assert "PASS" in text and "Remark 3" in text
    report = check_scenario(load_config(PAPER, allow_infeasible=True))
    assert report.ok and not report.violations
    assert [(p.leader, p.follower) for p in report.pairs] == [(1, 2), (2, 3)]
    for pair in report.pairs:  # a_i = a_j = sqrt(2) < d_j b_j = sqrt(32)
        assert pair.feasibility.by_remark_3 and pair.feasibility.margin == 0.0
    assert text.count("ok (Remark 3 equality)") == 2
    # A distributed run of configs/paper.yaml gave settling 5.7 s and 4.8 s, final E ~1e-8
    # and ~7e-7, max ellipse 0.538 and 0.394: the prediction is the same math.
    first, second = report.predictions
    assert first.settling_time == pytest.approx(5.7, abs=0.05)
    assert second.settling_time == pytest.approx(4.8, abs=0.05)
    assert first.final_e < 1e-7 and 1e-7 < second.final_e < 2e-6
    assert first.max_ellipse == pytest.approx(0.538, abs=1e-3)
    assert second.max_ellipse == pytest.approx(0.394, abs=1e-3)
    assert first.saturations == second.saturations == report.head_saturations == 0
    head = report.head
    # v_1 = 0.5 sin t + 0.5 <= 1, |w_1| = v_1/2: at most 1/2 + 1/128 of the ellipse.
    assert head.max_speed == pytest.approx(1.0, abs=1e-4)
    assert head.max_ellipse == pytest.approx(0.5 + 0.25 / 32, abs=1e-4)
    assert head.speed_bound == pytest.approx(math.sqrt(2.0))
    assert "5.70" in text and "4.81" in text


def test_a_slow_robot_3_fails_theorem_1_naming_pair_2_3_and_its_margin(tmp_path: Path) -> None:
    path = write_variant(tmp_path, lambda r: r["robots"][2].update(a=1.0))
    with pytest.raises(ConfigError, match="fails Theorem 1"):
        load_scenario(path)  # the run refuses it; the check must report it instead
    code, text = run_check(str(path))
    assert code == 1
    assert "FAIL" in text and "pair 2->3" in text
    assert "-0.414" in text  # 1 - sqrt(2)
    report = check_scenario(load_config(path, allow_infeasible=True))
    failing = [v for v in report.violations if v.kind == "theorem1"]
    assert [v.subject for v in failing] == ["pair 2->3"]
    assert report.pairs[1].feasibility.margin == pytest.approx(1.0 - math.sqrt(2.0))
    assert "pair 1->2" not in failing[0].message


def test_overrides_reach_the_config() -> None:
    code, text = run_check(str(PAPER), {"robots[2].a": 1.0})
    assert code == 1 and "pair 2->3" in text and "-0.414" in text


def test_a_head_outside_its_ellipse_is_refused(tmp_path: Path) -> None:
    path = write_variant(tmp_path, lambda r: r["robots"][0].update(
        trajectory={"kind": "constant", "v": 1.5, "w": 0.0}))
    code, text = run_check(str(path))
    assert code == 1, text
    report = check_scenario(load_config(path, allow_infeasible=True))
    kinds = {v.kind: v for v in report.violations}
    assert kinds["head_ellipse"].subject == "robot 1"
    assert "1.125" in kinds["head_ellipse"].message  # (1.5 / sqrt(2))^2
    assert "1.5" in kinds["head_speed"].message and "1.41421" in kinds["head_speed"].message
    assert "robot 1" in text and "1.125" in text


def test_an_ellipse_excursion_counts_only_for_controllers_meant_to_respect_it() -> None:
    # l-psi ignores (3) and gets saturated by the world: reported, not a violation.
    config = load_config(PAPER, {"controller": "l-psi"}, allow_infeasible=True)
    report = check_scenario(config)
    assert report.ok, format_report(report)
    assert all(p.max_ellipse > 1.0 and p.saturations > 0 for p in report.predictions)
    assert "l-psi" in format_report(report)


def test_other_broken_values_still_raise() -> None:
    with pytest.raises(ConfigError, match="must be > 0"):
        run_check(str(PAPER), {"robots[1].d": -1.0})


def test_the_check_is_fast() -> None:
    run_check(str(PAPER))  # imports and first-call costs are not the check's
    start = time.perf_counter()
    code, _ = run_check(str(PAPER))
    elapsed = time.perf_counter() - start
    assert code == 0
    assert elapsed < 1.0, f"fleet check took {elapsed:.3f} s for paper.yaml"
