"""Fault injection end to end: real fleets with faults on their links and processes."""

from __future__ import annotations

import json
import math
import re
from datetime import datetime
from pathlib import Path

import pytest
import yaml
from fleet_helpers import PAPER, ROOT, read_rows, run_fleet

FAULTS = ROOT / "configs" / "faults"


def run_with_faults(tmp_path: Path, name: str, faults: dict, *extra: str,
                    base: Path = PAPER) -> Path:
    raw = yaml.safe_load(base.read_text())
    raw["faults"] = faults
    cfg = tmp_path / f"{name}.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / name
    result = run_fleet("run", str(cfg), "--out", str(out), "--quiet", "--no-figures", *extra)
    assert result.returncode == 0, result.stderr
    return out


def by_robot_and_t(path: Path, robot: str) -> dict[float, tuple[float, float]]:
    return {round(float(r["t"]), 6): (float(r["v"]), float(r["w"]))
            for r in read_rows(path) if r["robot"] == robot}


def test_section_v_with_30_percent_loss_on_every_link_still_converges(tmp_path: Path) -> None:
    out = tmp_path / "loss30"
    result = run_fleet("run", str(FAULTS / "loss30.yaml"), "--out", str(out), "--quiet",
                       "--no-figures")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    for pair in summary["pairs"].values():
        assert pair["final_E"] < 0.01
    for name, link in summary["links"].items():
        if link["sent"] == 0:
            continue
        # 30 % Bernoulli loss: within 6 sigma of the binomial for this count.
        n, lost = link["sent"], link["fault_lost_random"]
        assert abs(lost - 0.3 * n) < 6 * math.sqrt(n * 0.3 * 0.7), name
        assert link["dropped"] == lost and link["received"] == n - lost


def test_a_50_ms_delay_is_five_ticks_of_simulated_time(tmp_path: Path) -> None:
    out = run_with_faults(tmp_path, "delay", {"links": [{"match": "cmd/2", "delay": 0.05}]},
                          "--duration", "3")
    sent = by_robot_and_t(out / "commands.csv", "2")
    applied = by_robot_and_t(out / "states.csv", "2")
    for t, command in applied.items():
        earlier = round(t - 0.05, 6)
        assert command == (sent[earlier] if earlier in sent else (0.0, 0.0)), t


def test_a_partition_passes_nothing_and_the_world_applies_the_last_command(
        tmp_path: Path) -> None:
    out = run_with_faults(tmp_path, "partition",
                          {"links": [{"match": "cmd/3", "partitions": [[1.0, 1.5]]}]},
                          "--duration", "3")
    sent = by_robot_and_t(out / "commands.csv", "3")
    applied = by_robot_and_t(out / "states.csv", "3")
    for t, command in applied.items():
        if 1.0 <= t < 1.5:
            assert command == sent[0.99], t  # the last command before the cut
        else:
            assert command == sent[t], t
    summary = json.loads((out / "summary.json").read_text())
    assert summary["links"]["cmd/3"]["fault_lost_partition"] == 50


EVERY_FAULT = {
    "links": [
        {"match": "sensor/*", "delay": 0.02, "jitter": 0.01, "loss": 0.1},
        {"match": "lead/*", "duplicate": 0.2, "reorder": 0.2, "reorder_delay": 0.03},
        {"match": "cmd/*", "burst": {"p_good_to_bad": 0.05, "p_bad_to_good": 0.3}},
    ],
    "sensors": [{"robot": "*", "noise_std": {"l": 0.01, "psi": 0.01}, "bias": {"beta": 0.01},
                 "dropout": 0.05, "frozen": [[2.0, 2.5]], "outages": [[3.0, 3.2]]}],
}


def test_the_same_fault_scenario_twice_with_one_seed_is_identical(tmp_path: Path) -> None:
    first = run_with_faults(tmp_path, "first", EVERY_FAULT, "--duration", "6", "--seed", "3")
    second = run_with_faults(tmp_path, "second", EVERY_FAULT, "--duration", "6", "--seed", "3")
    other = run_with_faults(tmp_path, "other", EVERY_FAULT, "--duration", "6", "--seed", "4")
    for name in ("states.csv", "errors.csv", "commands.csv"):
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    assert (first / "errors.csv").read_bytes() != (other / "errors.csv").read_bytes()
    links = [json.loads((d / "summary.json").read_text())["links"] for d in (first, second)]
    assert links[0] == links[1]
    counts = links[0]
    assert counts["cmd/2"]["fault_lost_burst"] > 0 and counts["lead/1->2"]["fault_duplicated"] > 0
    assert counts["lead/2->3"]["fault_reordered"] > 0 and counts["sensor/3"]["fault_lost_random"]
    events = [json.loads(line) for line in (first / "events.jsonl").read_text().splitlines()]
    assert {e["kind"] for e in events} >= {"link_faults", "sensor_faults"}


def test_robot_2_killed_at_10_s_and_restarted_at_12_s_reconverges(tmp_path: Path) -> None:
    out = tmp_path / "restart"
    result = run_fleet("run", str(FAULTS / "robot2_restart.yaml"), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    kinds = {(e["kind"], e["target"]): e["t"] for e in events}
    assert kinds[("robot_killed", "robot:2")] == pytest.approx(10.0)
    assert kinds[("robot_restarted", "robot:2")] == pytest.approx(12.0)
    states = by_robot_and_t(out / "states.csv", "2")
    assert all(states[round(k * 0.01, 6)] == (0.0, 0.0) for k in range(1000, 1200))
    summary = json.loads((out / "summary.json").read_text())
    assert all(p["final_E"] < 1e-3 for p in summary["pairs"].values())
    # Issue 14: the column ran pipelined before the kill and after the restart, in barrier
    # ticks over the 2 s (200 ticks) the robot was down: the rows above are of both.
    assert summary["ticks_completed"] - summary["ticks_pipelined"] == 200
    errors = [r for r in read_rows(out / "errors.csv") if r["follower"] == "2"]
    e_gap = max(float(r["E"]) for r in errors if 10.0 <= float(r["t"]) < 12.0)
    e_before = float(next(r["E"] for r in errors if float(r["t"]) >= 9.99))
    assert e_gap > 10 * e_before  # the gap shows in the error
    assert (out / "figures" / "fig6_formation_errors.png").exists()


def test_a_killed_world_makes_every_robot_command_a_stop_within_its_reading_age(
        tmp_path: Path) -> None:
    out = tmp_path / "world"
    result = run_fleet("run", str(FAULTS / "world_restart.yaml"), "--out", str(out), "--quiet",
                       "--no-figures")
    assert result.returncode == 0, result.stderr
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    killed = next(e for e in events if e["kind"] == "world_killed")
    assert any(e["kind"] == "world_resumed" for e in events)
    limit = yaml.safe_load((FAULTS / "world_restart.yaml").read_text())["safety"][
        "max_reading_age"]
    for robot in (1, 2, 3):
        text = (out / "logs" / f"robot-{robot}.log").read_text()
        # Lockstep: the robot learns from the world's token, never from wall time (issue 15).
        # A log line: time, the process, the logger, the level, the message.
        match = re.search(r"^(\S+ \S+) robot-\d fleet.robot WARNING robot \d: "
                          r"(no reading .*|the world is gone): commanding a stop", text, re.M)
        assert match, f"robot {robot} never commanded a stop"
        stamp = datetime.strptime(match.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
        # At the latest one reading age after the world's last tick, the robot stops.
        assert 0.0 < stamp - killed["wall"] < limit + 1.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["resumed_at_tick"] == 800
    assert len(read_rows(out / "states.csv")) == 3 * 3000


def test_loss30_twice_with_one_seed_gives_identical_csvs(tmp_path: Path) -> None:
    """Issue 14's check, as it names it: configs/faults/loss30.yaml, twice with one seed."""
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        result = run_fleet("run", str(FAULTS / "loss30.yaml"), "--out", str(out), "--quiet",
                           "--no-figures", "--seed", "7", "--duration", "10")
        assert result.returncode == 0, result.stderr
        outs.append(out)
    for name in ("states.csv", "errors.csv", "commands.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    links = json.loads((outs[0] / "summary.json").read_text())["links"]
    assert all(links[link]["fault_lost_random"] > 0 for link in ("cmd/2", "lead/1->2"))


def test_loss_on_one_lead_link_acts_only_on_what_its_follower_hears(tmp_path: Path) -> None:
    """Robot 1 puts its command once; the world and robot 2 each hear it through the faults
    of their own link (issue 14). Loss on lead/1->2 alone: robot 2 misses some of robot 1's
    velocities, the world none of robot 1's commands, and nothing else loses a message."""
    out = run_with_faults(tmp_path, "lead12", {"links": [{"match": "lead/1->2", "loss": 0.5}]},
                          "--duration", "5", "--seed", "2")
    links = json.loads((out / "summary.json").read_text())["links"]
    lost = links["lead/1->2"]
    assert lost["sent"] == 500 and 150 < lost["fault_lost_random"] < 350, lost
    assert lost["received"] == lost["sent"] - lost["fault_lost_random"]
    for name, counts in links.items():
        if name != "lead/1->2":
            assert counts["sent"] == counts["received"] and not counts.get("dropped"), (name,
                                                                                      counts)
    assert links["cmd/1"]["received"] == 500  # the world applied every command of robot 1
    # And robot 2 acted on what it missed: its commands differ from a run without the loss.
    clean = run_with_faults(tmp_path, "clean", {}, "--duration", "5", "--seed", "2")
    assert by_robot_and_t(out / "commands.csv", "1") == by_robot_and_t(clean / "commands.csv",
                                                                        "1")
    assert by_robot_and_t(out / "commands.csv", "2") != by_robot_and_t(clean / "commands.csv",
                                                                        "2")
