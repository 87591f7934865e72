"""Config loading: every broken value fails with a message naming the file and the key."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fleet.preflight import load_scenario
from fleet.scenario.config import ConfigError, load_config, parse_config, parse_number
from fleet.scenario.expr import ExpressionError, evaluate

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
    assert config.feasibility == ()  # Theorem 1 is the loading step's, not the parser's
    assert all(f.feasible for _, _, f in load_scenario(PAPER).feasibility)
    assert config.world.kind == "kinematic" and config.robots[1].controller.kind == "paper"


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
    (lambda r: r["robots"][1].update(a="sqrt(two)"), "robots[1].a", "unknown name 'two'"),
    (lambda r: r["robots"][1].update(controller={"kind": "papr"}), "robots[1].controller.kind",
     "unknown controller 'papr'"),
    (lambda r: r.update(controller={"kind": "linear", "k1": -1}), "controller.params.k1",
     "must be > 0"),
    (lambda r: r.update(world={"kind": "unity"}), "world.kind", "must be one of"),
    (lambda r: r.update(world={"substeps": 3}), "world.substeps", "need world.kind: mujoco"),
    (lambda r: r.update(wrold={"kind": "kinematic"}), "wrold", "did you mean 'world'?"),
    (lambda r: r["robots"][1].update(controller={"kind": "python"}),
     "robots[1].controller.entry", "required key missing"),
    (lambda r: r["robots"][0].update(trajectory={"kind": "zigzag2"}),
     "robots[0].trajectory.kind", "column_fleet.trajectories"),
    (lambda r: r["robots"][1].update(controller={"kind": "python", "entry": "no colon"}),
     "robots[1].controller.entry", "module:function"),
    (lambda r: r.update(zenoh={"world_endpoint": "tcp/127.0.0.1:99999"}),
     "zenoh.world_endpoint", "port must be 1-65535"),
    (lambda r: r.update(zenoh={"connect": ["tcp/127.0.0.1:7447", "tcp/localhost"]}),
     "zenoh.connect[1]", "<host>:<port>"),
    (lambda r: r.update(zenoh={"config_file": "absent.json5"}), "zenoh.config_file",
     "no such file"),
    (lambda r: r["robots"][1].update(zenoh_config="absent.json5"), "robots[1].zenoh_config",
     "no such file"),
])
def test_broken_values_name_the_file_and_the_key(tmp_path: Path, edit, key: str,
                                                 rule: str) -> None:
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)  # the loading step `fleet run` calls
    assert info.value.key == key, str(info.value)
    assert "\n" not in str(info.value)
    assert str(path) in str(info.value)
    for word in rule.split():
        assert word in str(info.value)


def test_an_infeasible_pair_names_the_pair_and_margin_and_runs_only_with_the_override(
        tmp_path: Path) -> None:
    path = write_variant(tmp_path, lambda r: r["robots"][2].update(a=1.0))
    with pytest.raises(ConfigError, match=r"pair 2->3 fails Theorem 1.*margin -0.414"):
        load_scenario(path)
    assert load_config(path).robots[2].a == 1.0  # parsing alone does not know the theorem
    config = load_scenario(path, allow_infeasible=True)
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


@pytest.mark.parametrize(("text", "reason"), [
    ("(-1)**0.5", "not a real number"),
    ("10**10**10", "overflows"),
    ("1/0", "division by zero"),
    ("sqrt(-1)", "math domain"),
    ("exp(1000)", "overflows"),
    ("foo", "unknown name 'foo'"),
    ("__import__('os')", "unknown function '__import__'"),
    ("-" * 100_000 + "1", "too long"),
    ("+1" * 50_000, "too long"),
    ("-" * 150 + "1", "nested too deeply"),
    ("1" + "+1" * 60, "more than"),
    ("-(" * 45 + "1" + ")" * 45, "nested too deeply"),
    ("1e999", "not finite"),
    ("2 *", "not an expression"),
    ("[1, 2]", "only numbers"),
])
def test_expressions_are_bounded_and_every_failure_says_why(text: str, reason: str) -> None:
    with pytest.raises(ExpressionError, match=reason.replace("(", r"\(").replace("*", r"\*")):
        evaluate(text)
    with pytest.raises(ValueError):
        parse_number(text)


def test_expressions_the_paper_uses() -> None:
    assert evaluate("pi/2") == pytest.approx(math.pi / 2)
    assert evaluate("sqrt(32)") == pytest.approx(math.sqrt(32))
    assert evaluate("-radians(90)") == pytest.approx(-math.pi / 2)


def test_controller_params_and_the_legacy_gains() -> None:
    config = load_config(PAPER, {"controller": {"kind": "linear", "k1": 2.0},
                                 "robots[2].controller": {"params": {"k2": 3, "extra": "x"}}})
    first, second = config.robots[1].controller, config.robots[2].controller
    assert (first.kind, first.k1, first.k2) == ("linear", 2.0, 1.0)
    assert (second.kind, second.k1, second.k2) == ("linear", 2.0, 3.0)
    assert second.params == {"k1": 2.0, "k2": 3, "extra": "x"}
    again = parse_config(config.to_mapping(), str(PAPER))  # the run folder's config.yaml
    assert again.robots[1:] == config.robots[1:] and again.faults == config.faults


def test_paths_resolve_from_the_scenario_folder(tmp_path: Path) -> None:
    (tmp_path / "z.json5").write_text("{}")
    path = write_variant(tmp_path, lambda r: r.update(zenoh={"config_file": "z.json5",
                                                             "listen": "tcp/127.0.0.1:0"}))
    config = load_config(path)
    assert config.zenoh.config_file == str((tmp_path / "z.json5").resolve())
    assert config.zenoh.listen == ("tcp/127.0.0.1:0",)


def test_an_empty_section_means_its_defaults(tmp_path: Path) -> None:
    path = tmp_path / "x.yaml"
    path.write_text(PAPER.read_text() + "safety:\nfaults:\ncan:\nworld:\n")
    config = load_config(path)
    assert config.safety.max_reading_age == 0.5 and not config.can.enabled


def test_the_published_json_schema_is_current() -> None:
    from fleet.scenario.schema import DEFAULT_PATH, schema_text

    assert DEFAULT_PATH == PAPER.parents[1] / "docs" / "scenario.schema.json"
    assert DEFAULT_PATH.read_text() == schema_text(), (
        "docs/scenario.schema.json is stale: run python -m fleet.scenario.schema")
    schema = json.loads(schema_text())
    robot = schema["$defs"]["Robot"]
    assert robot["additionalProperties"] is False and set(robot["required"]) == {"id", "pose"}


def test_the_scenario_layer_imports_nothing_from_robots_or_sim_world() -> None:
    code = ("import sys, fleet.scenario.config, fleet.scenario.sweepfile, "
            "fleet.scenario.resources, fleet.scenario.schema, fleet.faults; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('robots', 'sim_world')); "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            cwd=PAPER.parents[1], timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr


def test_resource_preflight_refuses_far_beyond_and_warns_when_tight() -> None:
    from fleet.scenario.resources import Machine, preflight

    def column(n: int) -> dict:
        raw = yaml.safe_load(PAPER.read_text())
        raw["robots"] = raw["robots"][:1] + [
            {**raw["robots"][1], "id": j, "pose": [-1.5 * j, 0.0, 0.0]} for j in range(2, n + 1)]
        return raw

    machine = Machine(cores=2, memory_available_mb=24_000.0)
    warnings: list[str] = []
    small = parse_config(column(3), "x.yaml")
    assert preflight(small, machine=machine, warn=warnings.append).processes == 4
    assert warnings == []
    big = parse_config(column(500), "x.yaml")
    with pytest.raises(ConfigError, match=r"robots: 500 robots need ~26\.9 GB.*--force-resources"):
        preflight(big, machine=machine, warn=warnings.append)
    preflight(big, machine=machine, force=True, warn=warnings.append)
    assert len(warnings) == 1 and "500 robots are tight" in warnings[0]
    tight = parse_config({**column(150), "clock": "realtime"}, "x.yaml")
    preflight(tight, machine=machine, warn=warnings.append)
    assert "ticks will be late" in warnings[-1]
