"""Config loading: every broken value fails with a message naming the file and the key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from fleet.scenario.config import ConfigError, load_config, parse_number

PAPER = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"


def write_variant(tmp_path: Path, edit) -> Path:
    raw = yaml.safe_load(PAPER.read_text())
    edit(raw)
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_paper_config_is_section_v() -> None:
    config = load_config(PAPER)
    assert [r.id for r in config.robots] == [1, 2, 3]
    assert [r.pose for r in config.robots] == [
        (0.0, 0.0, pytest.approx(math.pi / 2)), (-1.5, -1.5, 0.0),
        (-3.0, -0.5, pytest.approx(-math.pi / 2))]
    for robot in config.robots:
        assert robot.a ** 2 == pytest.approx(2.0) and robot.b ** 2 == pytest.approx(32.0)
    assert [r.d for r in config.robots] == [None, 1.0, 1.0]
    assert all(r.noise.l == r.noise.psi == r.noise.beta == 0.0 for r in config.robots)
    assert all(f.feasible for _, _, f in config.feasibility)


@pytest.mark.parametrize(("edit", "key", "rule"), [
    (lambda r: r["robots"][1].update(d=-1.0), "robots[1].d", "must be > 0"),
    (lambda r: r["robots"].pop(1), "robots[1].id", "robot 2 missing"),
    (lambda r: r["robots"][2].update(a=0.5), "robots[2]", "fails Theorem 1"),
    (lambda r: r["robots"][1].pop("d"), "robots[1].d", "missing"),
    (lambda r: r.update(dt=0), "dt", "must be > 0"),
    (lambda r: r.update(clock="fast"), "clock", "must be one of lockstep, realtime"),
    (lambda r: r["robots"][1].update(noise={"l": -0.1}), "robots[1].noise.l", "must be >= 0"),
    (lambda r: r["robots"][1].update(colour="red"), "robots[1].colour", "unknown key"),
    (lambda r: r["robots"][0].update(pose=[0, 0]), "robots[0].pose", "[x, y, theta]"),
    (lambda r: r["robots"][0].update(trajectory={"kind": "zigzag"}),
     "robots[0].trajectory.kind", "must be one of"),
    (lambda r: r["robots"][1].update(a="sqrt(two)"), "robots[1].a", "cannot read"),
])
def test_broken_values_name_the_file_and_the_key(tmp_path: Path, edit, key: str,
                                                 rule: str) -> None:
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == key
    assert str(path) in str(info.value)
    for word in rule.split():
        assert word in str(info.value)


def test_an_infeasible_pair_names_the_pair_and_margin_and_runs_only_with_the_override(
        tmp_path: Path) -> None:
    path = write_variant(tmp_path, lambda r: r["robots"][2].update(a=1.0))
    with pytest.raises(ConfigError, match=r"pair 2->3 fails Theorem 1.*margin -0.414"):
        load_config(path)
    config = load_config(path, allow_infeasible=True)
    assert not config.feasibility[1][2].feasible


def test_overrides_by_dotted_key_and_expressions() -> None:
    config = load_config(PAPER, {"seed": 9, "robots[1].noise.l": 0.01, "robots[2].d": "3/2"})
    assert config.seed == 9 and config.robots[1].noise.l == 0.01 and config.robots[2].d == 1.5
    with pytest.raises(ConfigError, match="no such key"):
        load_config(PAPER, {"robots[7].d": 1.0})
    assert parse_number("2*pi") == pytest.approx(2 * math.pi)
    with pytest.raises(ValueError):
        parse_number("__import__('os')")


def test_wheels_give_the_constraint_by_eq_1(tmp_path: Path) -> None:
    def edit(raw: dict) -> None:
        for robot in raw["robots"]:
            robot.pop("a"), robot.pop("b")
            robot["wheels"] = {"V": 2.0, "L": 0.5}
    config = load_config(write_variant(tmp_path, edit))
    assert config.robots[0].a == pytest.approx(math.sqrt(2))
    assert config.robots[0].b == pytest.approx(math.sqrt(32))


def test_unreadable_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("robots: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
