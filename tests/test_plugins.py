"""Bring your own controller (docs/controllers.md): the interface, the registry, plugins run
as real fleets beside the paper's controller, failing plugins, the `new-controller` scaffold.

The fixture package tests/fixtures/column_fleet_demo is pip-installed once per session into a
temporary --target folder that only this test's processes see (PYTHONPATH), so the shared
environment is not changed; tests/fixtures/faulty_controllers.py is loaded by module:function
from the Python path without installing.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import logging
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from fleet_helpers import PAPER, ROOT, fleet_cmd

from fleet.scenario.config import ConfigError, ControllerSpec, load_config, parse_config
from robots.api import FollowerSpec, GuardedLaw
from robots.control import paper_factory
from robots.predictive import create_predictive_controller
from robots.registry import (
    PluginError,
    check_plugins,
    known_names,
    load_entry,
    make_law,
    make_trajectory,
)

FIXTURES = ROOT / "tests" / "fixtures"
SPEC = FollowerSpec(2, math.sqrt(2), math.sqrt(32), 1.0, {})


def _pip_install(package: Path, target: Path) -> None:
    """pip install of a path into `target` (no dependencies: the host provides them)."""
    args = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
            str(package)]
    if importlib.util.find_spec("wheel") is not None:  # build offline when we can
        args.insert(4, "--no-build-isolation")
    result = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.fixture(scope="session")
def plugin_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """The environment of processes that see the installed fixture package and the
    fixtures folder; the test process sees them too, for as long as the session runs."""
    target = tmp_path_factory.mktemp("site")
    _pip_install(FIXTURES / "column_fleet_demo", target)
    paths = [str(target), str(FIXTURES)]
    sys.path[:0] = paths
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *paths, env.get("PYTHONPATH", "")])
    yield env
    for path in paths:
        sys.path.remove(path)


def fleet(env: dict[str, str], *args: str, timeout: float = 240.0
          ) -> subprocess.CompletedProcess:
    return subprocess.run(fleet_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env=env)


def scenario(tmp_path: Path, name: str, **top: object) -> Path:
    raw = yaml.safe_load(PAPER.read_text())
    raw.update(top)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


# --- in-process: the interface and the registry ------------------------------------------


def test_builtins_are_registered_and_an_unknown_name_lists_what_exists() -> None:
    names = known_names()
    assert {"paper", "sign", "linear", "l-psi", "paper-predictive"} <= set(names)
    with pytest.raises(PluginError) as err:
        make_law(ControllerSpec("pid"), SPEC)
    assert err.value.key == "controller.kind"
    assert "unknown controller 'pid'" in err.value.rule
    assert "must be one of paper, sign, linear, l-psi, paper-predictive" in err.value.rule
    assert "column_fleet.controllers" in err.value.rule


def test_module_function_errors_name_the_entry() -> None:
    for entry, words in (("no_such_module_xyz:f", "cannot import 'no_such_module_xyz'"),
                         ("robots.control:no_such", "has no 'no_such'"),
                         ("robots.control", "expected 'module:function'"),
                         ("robots.control:EQUALITY_RTOL", "is not callable")):
        with pytest.raises(PluginError, match=words):
            load_entry(entry, "controller.entry")
    with pytest.raises(PluginError, match="needs entry"):
        make_law(ControllerSpec("python"), SPEC)


def test_the_scenario_model_takes_any_name_and_the_loading_step_checks_it(tmp_path: Path
                                                                         ) -> None:
    path = scenario(tmp_path, "unknown", controller="my-missing-controller")
    config = load_config(path)  # the model does not know the registry
    assert config.robot(2).controller.kind == "my-missing-controller"
    with pytest.raises(PluginError, match="unknown controller 'my-missing-controller'"):
        check_plugins(config)
    result = subprocess.run(fleet_cmd("run", str(path), "--quiet"), capture_output=True,
                            text=True, timeout=60, cwd=ROOT)
    assert result.returncode == 2
    assert "robots[1].controller.kind: unknown controller 'my-missing-controller'" \
        in result.stderr and "Traceback" not in result.stderr


def test_controller_spec_shape_legacy_gains_and_shorthand() -> None:
    raw = yaml.safe_load(PAPER.read_text())
    raw["controller"] = {"kind": "linear", "k1": 2.0, "params": {"k2": 3.0}}
    raw["robots"][2]["controller"] = "faulty_controllers:make_paper"
    config = parse_config(raw)
    linear, short = config.robot(2).controller, config.robot(3).controller
    assert (linear.kind, linear.params, linear.k1, linear.k2) == \
        ("linear", {"k1": 2.0, "k2": 3.0}, 2.0, 3.0)
    assert (short.kind, short.entry) == ("python", "faulty_controllers:make_paper")
    again = parse_config(config.to_mapping())
    assert again.robot(2).controller == linear and again.robot(3).controller == short
    raw["controller"] = {"kind": "linear", "k1": -1}
    with pytest.raises(ConfigError, match=r"controller.params.k1: must be > 0"):
        parse_config(raw)


def test_guard_turns_a_raise_nan_or_wrong_shape_into_a_counted_stop(
        caplog: pytest.LogCaptureFixture) -> None:
    def flaky(l: float, psi: float, beta: float, v_i: float, w_i: float, t: float
              ) -> tuple[float, float]:
        if t < 25:
            raise ZeroDivisionError("boom")
        return (math.nan, 0.0) if t < 30 else (1.0, 2.0, 3.0)  # type: ignore[return-value]

    guard = GuardedLaw("flaky", flaky, logging.getLogger("test.guard"))
    with caplog.at_level(logging.ERROR, logger="test.guard"):
        outs = [guard(1.0, 0.0, 0.0, 0.5, 0.0, float(k), float(k), None) for k in range(35)]
    assert outs == [(0.0, 0.0)] * 35 and guard.errors == 35
    # Logged once, then at 10: not once a tick.
    assert len(caplog.records) == 2
    assert "controller 'flaky' raised ZeroDivisionError: boom" in caplog.records[0].getMessage()
    assert "wrong" not in guard.last_error and "got 3 values" in guard.last_error
    with pytest.raises(ValueError, match="must take"):
        GuardedLaw("two-args", lambda l, psi: (0.0, 0.0))


def test_predictive_is_the_paper_law_at_zero_age_and_undoes_a_known_age() -> None:
    paper, predictive = paper_factory(SPEC), create_predictive_controller(SPEC)
    for reading in ((1.2, 0.3, 0.1), (0.7, -0.4, -0.2), (1.0, 0.0, 0.0)):
        assert predictive(*reading, 0.5, 0.1, 3.0, reading_t=3.0, leader_t=3.0) == \
            paper(*reading, 0.5, 0.1, 3.0)
    # The follower stands still, the leader straight ahead drives at 0.5 m/s: a reading 0.2 s
    # old at l = 1 is l = 1.1 now, and the law answers as the paper's law would to that.
    fresh = create_predictive_controller(FollowerSpec(2, 1.0, 4.0, 1.0, {"extrapolate": False}))
    fresh(1.0, 0.0, 0.0, 0.5, 0.0, 9.8, reading_t=9.8, leader_t=9.8)  # learns the leader
    fresh.reset()  # type: ignore[attr-defined]  # and forgets its own command
    fresh(1.0, 0.0, 0.0, 0.5, 0.0, 10.0, reading_t=10.0, leader_t=9.8)
    got = fresh(1.0, 0.0, 0.0, 0.5, 0.0, 10.2, reading_t=10.0, leader_t=9.8)
    own_v = paper_factory(FollowerSpec(2, 1.0, 4.0, 1.0, {}))(1.0, 0.0, 0.0, 0.5, 0.0, 0.0)[0]
    expected_l = 1.0 + 0.5 * 0.2 - own_v * 0.2  # its own command of t = 10.0 moved it too
    assert got == pytest.approx(paper_factory(FollowerSpec(2, 1.0, 4.0, 1.0, {}))(
        expected_l, 0.0, 0.0, 0.5, 0.0, 0.0), abs=1e-12)


def test_entry_points_of_the_installed_fixture(plugin_env: dict[str, str]) -> None:
    names = known_names()
    assert "demo-paper" in names and "column-fleet-demo" in names["demo-paper"]
    law = make_law(ControllerSpec("demo-paper"), SPEC)
    assert law(1.3, 0.2, 0.1, 0.5, 0.0, 0.0, 0.0, 0.0) == pytest.approx(
        paper_factory(SPEC)(1.3, 0.2, 0.1, 0.5, 0.0, 0.0))
    assert make_trajectory({"kind": "demo-circle", "v": 0.3})(5.0) == (0.3, 0.2)
    assert "column-fleet-demo" in known_names("world")["demo-sim"]
    with pytest.raises(PluginError, match="demo-circle"):
        make_trajectory({"kind": "nope"})  # the listing names the installed one
    with pytest.raises(PluginError, match="the factory must return a callable"):
        make_law(ControllerSpec("python", "faulty_controllers:not_a_factory_result"), SPEC)


# --- real fleets -------------------------------------------------------------------------


def test_compare_runs_an_entry_point_and_a_module_function_beside_paper(
        plugin_env: dict[str, str], tmp_path: Path) -> None:
    out = tmp_path / "compare"
    result = fleet(plugin_env, "compare", str(PAPER), "--controllers",
                   "paper,demo-paper,faulty_controllers:make_paper", "--out", str(out),
                   "--set", "duration=8.0", timeout=400)
    assert result.returncode == 0, result.stderr[-2000:]
    with open(out / "compare.csv", newline="") as f:
        rows = {r["controller"]: r for r in csv.DictReader(f)}
    assert list(rows) == ["paper", "demo-paper", "faulty_controllers:make_paper"]
    assert all(r["outcome"] == "completed" and r["controller_errors"] == "0"
               for r in rows.values())
    # The same law, whether built in, installed or imported: the same run, tick for tick.
    assert float(rows["demo-paper"]["final_E"]) == pytest.approx(float(rows["paper"]["final_E"]),
                                                          rel=1e-9)
    assert rows["faulty_controllers:make_paper"]["final_E"] == rows["paper"]["final_E"]
    assert float(rows["paper"]["final_E"]) < 0.05
    assert "demo-paper" in result.stdout


def test_a_plugin_trajectory_and_world_run_a_fleet(plugin_env: dict[str, str], tmp_path: Path
                                                   ) -> None:
    raw = yaml.safe_load(PAPER.read_text())
    raw["robots"][0]["trajectory"] = {"kind": "demo-circle", "v": 0.3, "w": 0.1}
    raw.update(world="demo-sim", controller="demo-paper", duration=3.0)
    path = tmp_path / "plugins.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = fleet(plugin_env, "run", str(path), "--out", str(tmp_path / "run"), "--quiet",
                   "--no-figures")
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["world"]["wheels"]["1"] == {"demo_world": True}
    head = [r for r in csv.DictReader(open(tmp_path / "run" / "commands.csv"))
            if r["robot"] == "1"]
    assert {(float(r["v"]), float(r["w"])) for r in head} == {(0.3, 0.1)}


def test_failing_plugins_stop_their_robot_and_the_run_completes(plugin_env: dict[str, str],
                                                                tmp_path: Path) -> None:
    raw = yaml.safe_load(PAPER.read_text())
    raw["duration"] = 4.0
    raw["robots"][1]["controller"] = "faulty_controllers:make_raise_at_100"
    raw["robots"][2]["controller"] = "faulty_controllers:make_nan_from_200"
    path = tmp_path / "faulty.yaml"
    path.write_text(yaml.safe_dump(raw))
    run = tmp_path / "run"
    result = fleet(plugin_env, "run", str(path), "--out", str(run), "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["ticks_completed"] == 400
    assert summary["controller_errors"] == {"1": 0, "2": 1, "3": 201}
    assert "controller errors" in result.stdout
    commands = {(r["robot"], round(float(r["t"]) / 0.01)): (float(r["v"]), float(r["w"]))
                for r in csv.DictReader(open(run / "commands.csv"))}
    assert commands[("2", 99)] == (0.0, 0.0) and commands[("2", 100)] != (0.0, 0.0)
    assert all(commands[("3", k)] == (0.0, 0.0) for k in range(199, 400))
    assert commands[("3", 198)] != (0.0, 0.0)
    log = (run / "logs" / "robot-3.log").read_text()
    errors = [line for line in log.splitlines() if "fleet.controller ERROR" in line]
    assert len(errors) == 3  # 201 failures: logged once, then at 10 and 100
    assert "'faulty_controllers:make_nan_from_200': returned a non-finite command" in errors[0]
    assert "demo failure on tick 100" in (run / "logs" / "robot-2.log").read_text()
    # `fleet check` says so before a run.
    check = fleet(plugin_env, "check", str(path))
    assert check.returncode == 1
    assert "controller 'faulty_controllers:make_raise_at_100' failed on 1 predicted" \
        in check.stdout
    shape = fleet(plugin_env, "check", str(path), "--set",
                  "robots[2].controller=faulty_controllers:make_wrong_shape")
    assert shape.returncode == 1 and "got 3 values" in shape.stdout


def test_the_scaffold_passes_its_own_test_and_runs_in_a_fleet(plugin_env: dict[str, str],
                                                              tmp_path: Path) -> None:
    folder = tmp_path / "my-ctl"
    made = fleet(plugin_env, "new-controller", "my-ctl", "--out", str(folder))
    assert made.returncode == 0, made.stderr
    own_test = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                              cwd=folder, capture_output=True, text=True, timeout=120,
                              env=plugin_env)
    assert own_test.returncode == 0 and "3 passed" in own_test.stdout, own_test.stdout
    site = tmp_path / "site"
    _pip_install(folder, site)
    env = dict(plugin_env, PYTHONPATH=f"{site}{os.pathsep}{plugin_env['PYTHONPATH']}")
    path = scenario(tmp_path, "mine", controller="my-ctl", duration=10.0)
    run = tmp_path / "run"
    result = fleet(env, "run", str(path), "--out", str(run), "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    assert all(p["final_E"] < 0.05 for p in summary["pairs"].values())
    assert fleet(env, "new-controller", "my-ctl", "--out", str(folder)).returncode == 2
