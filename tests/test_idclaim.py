"""`fleet robot --id auto`: ids claimed from the world (fleet/node/idclaim.py). The allocator's
rules as a unit, then real processes: 20 claimants started at once against a real `fleet
world` of 20 robots get 1..20, each once; a key asking again gets its id back; one claimant
too many is refused with a clear line and exit code 5; events.jsonl says who got what."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml
from fleet_helpers import ROOT, fleet_cmd, read_jsonl, stop_processes

from fleet.node.idclaim import ClaimRefused, IdAllocator
from fleet.node.session import free_loopback_port

HELPER = ROOT / "tests" / "claim_helper.py"


def column_scenario(n: int, duration: float = 5.0) -> dict:
    """An n-robot column in the shape of the paper's (same a, b, d: Theorem 1 holds)."""
    robots = [{"id": 1, "pose": [0.0, 0.0, "pi/2"], "a": "sqrt(2)", "b": "sqrt(32)",
               "trajectory": {"kind": "paper"}}]
    for k in range(2, n + 1):
        robots.append({"id": k, "pose": [-1.5 * (k - 1), -1.5 + (k % 2), 0.0],
                       "a": "sqrt(2)", "b": "sqrt(32)", "d": 1.0})
    return {"name": f"column-{n}", "seed": 0, "dt": 0.01, "duration": duration,
            "robots": robots}


def test_the_allocator_hands_out_the_lowest_free_id_once_per_key() -> None:
    ids = IdAllocator([3, 1, 2])
    assert ids.claim("a") == (1, True)
    assert ids.claim("b") == (2, True)
    assert ids.claim("a") == (1, False)  # the same robot asking again
    assert ids.claim("c") == (3, True)
    with pytest.raises(ClaimRefused, match=r"every robot id of the run \(1..3\) is taken"):
        ids.claim("d")
    assert ids.claim("b") == (2, False)  # a full run still answers its own robots
    with pytest.raises(ClaimRefused, match="claim key"):
        ids.claim("")


def test_the_allocator_under_threads_gives_each_id_once() -> None:
    ids = IdAllocator(range(1, 51))
    got: dict[str, int] = {}
    barrier = threading.Barrier(50)

    def claim(key: str) -> None:
        barrier.wait(timeout=10)
        got[key] = ids.claim(key)[0]

    threads = [threading.Thread(target=claim, args=(f"k{i}",)) for i in range(50)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert sorted(got.values()) == list(range(1, 51))


def test_twenty_claimants_at_once_get_twenty_distinct_ids(tmp_path: Path) -> None:
    config = tmp_path / "column20.yaml"
    config.write_text(yaml.safe_dump(column_scenario(20)))
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "run"
    log = open(tmp_path / "world.log", "wb")
    world = subprocess.Popen(
        fleet_cmd("world", str(config), "--run-id", "claims", "--out", str(out),
                  "--listen", endpoint, "--startup-timeout", "120"),
        cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=log)
    log.close()
    procs = [world]
    try:
        # All at once, before the world may even listen: each waits for it.
        claimants = [subprocess.Popen([sys.executable, str(HELPER), endpoint, "claims",
                                       f"host-{i:02d}"], cwd=ROOT, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True) for i in range(20)]
        procs += claimants
        answers = {}
        for proc in claimants:
            stdout, stderr = proc.communicate(timeout=120)
            assert proc.returncode == 0, stderr
            answer = json.loads(stdout)
            answers[answer["key"]] = answer["id"]
        assert sorted(answers.values()) == list(range(1, 21)), answers

        again = subprocess.run([sys.executable, str(HELPER), endpoint, "claims", "host-07"],
                               cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert again.returncode == 0, again.stderr
        assert json.loads(again.stdout)["id"] == answers["host-07"]

        # One robot too many: the real `fleet robot --id auto`, refused in one line.
        extra = subprocess.run(
            fleet_cmd("robot", str(config), "--id", "auto", "--claim-key", "host-20",
                      "--run-id", "claims", "--connect", endpoint, "--startup-timeout", "60"),
            cwd=ROOT, capture_output=True, text=True, timeout=90)
        assert extra.returncode == 5, extra.stderr
        refusal = [line for line in extra.stderr.splitlines() if line.startswith("error:")]
        assert refusal == ["error: id claim refused: run claims: every robot id of the run "
                           "(1..20) is taken: 20 robots already claimed theirs"], extra.stderr
        assert "Traceback" not in extra.stderr
    finally:
        stop_processes(procs, grace=10.0)
    events = read_jsonl(out / "events.jsonl")
    claimed = {e["params"]["claim_key"]: e["target"] for e in events
               if e["kind"] == "id_claimed"}
    assert claimed == {key: f"robot:{robot}" for key, robot in answers.items()}
    refused = [e["params"] for e in events if e["kind"] == "id_refused"]
    assert [p["claim_key"] for p in refused] == ["host-20"]
    assert "is taken" in refused[0]["refusal"]


def test_a_robot_with_id_auto_and_no_world_says_so(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    result = subprocess.run(
        fleet_cmd("robot", str(ROOT / "configs" / "paper.yaml"), "--id", "auto",
                  "--run-id", "nobody", "--connect", endpoint, "--startup-timeout", "2"),
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 4, result.stderr
    assert "error: run nobody: no world answered the id claim within 2 s" in result.stderr
    assert "Traceback" not in result.stderr
