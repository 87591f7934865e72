"""Every subcommand, given a bad path, a bad value or a bad flag, ends in one clear line on
stderr and its documented exit code (README "Exit codes"), never a traceback; nothing runs."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from fleet_helpers import fleet_cmd

USAGE, CONFIG = 64, 2
MISSING = "/nonexistent/scenario.yaml"
EP = "tcp/127.0.0.1:7447"

# (subcommand arguments, expected exit code, a word the one line must contain)
CASES = [
    # bad path
    (["run", MISSING, "--out", "{tmp}/out"], CONFIG, "cannot read"),
    (["world", MISSING, "--run-id", "x"], CONFIG, "cannot read"),
    (["robot", MISSING, "--id", "1", "--run-id", "x"], CONFIG, "cannot read"),
    (["gateway", "paper", "--readings", "/nonexistent.csv", "--run-id", "x"], CONFIG,
     "--readings"),
    (["can-bridge", MISSING, "--id", "1", "--run-id", "x", "--interface", "virtual",
      "--channel", "c"], CONFIG, "cannot read"),
    (["router", "--zenoh-config", "/nonexistent.json5"], CONFIG, "--zenoh-config"),
    (["status", "/nonexistent"], CONFIG, "run.json"),
    (["sweep", MISSING], CONFIG, "cannot read"),
    (["compare", MISSING, "--controllers", "paper"], CONFIG, "cannot read"),
    (["check", MISSING], CONFIG, "cannot read"),
    (["replay", "/nonexistent.mcap"], CONFIG, "/nonexistent.mcap"),
    (["report", "/nonexistent"], CONFIG, "/nonexistent"),
    (["view", "--run-id", "x", "--zenoh-config", "/nonexistent.json5"], CONFIG,
     "--zenoh-config"),
    (["init", "/proc/nope"], CONFIG, "/proc/nope"),
    (["run", "no-such-example"], CONFIG, "no-such-example"),
    # bad value
    (["run", "paper", "--duration", "-1", "--out", "{tmp}/out"], CONFIG, "duration"),
    (["world", "paper", "--run-id", "a/b"], CONFIG, "--run-id"),
    (["robot", "paper", "--id", "99", "--run-id", "x"], CONFIG, "--id"),
    (["check", "paper", "--set", "dt=(-1)**0.5"], CONFIG, "dt"),
    (["check", "paper", "--set", "dt=[1"], CONFIG, "--set"),
    (["router", "--listen", "garbage"], CONFIG, "--listen"),
    (["status", "--run-id", "x", "--connect", "tcp/127.0.0.1:99999"], CONFIG, "--connect"),
    (["compare", "paper", "--controllers", "nosuch"], CONFIG, "nosuch"),
    (["new-controller", "bad name!", "--out", "{tmp}/ctl"], CONFIG, "bad name!"),
    (["record", "--run-id", "x", "--out", "{tmp}/r.mcap", "--connect", "udp/nowhere"],
     CONFIG, "--connect"),
    (["view", "--run-id", "x", "--listen", "tcp/127.0.0.1:0x1"], CONFIG, "--listen"),
    (["sweep", "paper", "--workers", "zero"], USAGE, "--workers"),
    (["examples", "--log-level", "loud"], USAGE, "--log-level"),
]
# Each subcommand with what it requires, so that the bad flag is what argparse objects to.
SUBCOMMANDS = [["run", "paper"], ["world", "paper"], ["gateway", "paper", "--readings", "r"],
               ["robot", "paper", "--id", "1"], ["can-bridge", "paper", "--id", "1"],
               ["router"], ["status", "d"], ["sweep", "s.yaml"], ["compare", "paper"],
               ["new-controller", "x"], ["check", "paper"],
               ["record", "--run-id", "x", "--out", "r.mcap"], ["replay", "r.mcap"],
               ["report", "d"], ["view", "--run-id", "x"], ["examples"], ["init", "d"]]
# bad flag: every subcommand
CASES += [([*args, "--no-such-flag"], USAGE, "--no-such-flag") for args in SUBCOMMANDS]


@pytest.mark.parametrize(("args", "code", "word"), CASES,
                         ids=[" ".join(c[0])[:60] for c in CASES])
def test_a_bad_input_ends_in_one_line_and_its_exit_code(tmp_path: Path, args: list[str],
                                                        code: int, word: str) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    result = subprocess.run(fleet_cmd(*argv), capture_output=True, text=True, timeout=60,
                            cwd=tmp_path)
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    # argparse prints its usage before the one line that says what is wrong
    message = lines[-1]
    assert word in message, result.stderr
    if code != USAGE:
        assert len(lines) == 1, result.stderr
    assert not (tmp_path / "out").exists()  # nothing started: no run folder


@pytest.mark.parametrize("command", [["world", "paper", "--run-id", "x"], ["router"]])
def test_a_listen_port_in_use_ends_in_one_line_naming_it(tmp_path: Path,
                                                         command: list[str]) -> None:
    """Zenoh refuses the session (another process holds the port): one line with the
    endpoint, exit code 6, no traceback."""
    import socket

    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        endpoint = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        result = subprocess.run(fleet_cmd(*command, "--listen", endpoint), capture_output=True,
                                text=True, timeout=60, cwd=tmp_path)
    assert result.returncode == 6, result.stderr
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and endpoint in lines[0] and "in use" in lines[0], result.stderr
    assert ".rs:" not in lines[0]  # Zenoh's source locations are no help to a user


def test_a_run_whose_world_cannot_listen_says_why(tmp_path: Path) -> None:
    """`fleet run`: the world's one line is in the run's error, not only in its log."""
    import socket

    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        endpoint = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        result = subprocess.run(fleet_cmd(
            "run", "paper", "--out", str(tmp_path / "out"), "--no-figures",
            "--set", f'zenoh.world_endpoint="{endpoint}"'),
            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 1, result.stderr
    first = result.stderr.splitlines()[0]
    assert "the world exited with 6" in first and endpoint in first and "in use" in first, \
        result.stderr
    assert "Traceback" not in result.stderr
    # The robots were stopped, not killed. A world that failed sent no end, so `fleet run`
    # stops them at once; and a robot whose Zenoh session is still in its handshake with
    # that listener (no Zenoh there) hears the SIGTERM. Before: SIGKILLed after the 3 s
    # grace, and listed as failures.
    processes = json.loads((tmp_path / "out" / "summary.json").read_text())["processes"]
    assert {name: code for name, code in processes.items() if name.startswith("robot")} \
        == {"robot-1": "130", "robot-2": "130", "robot-3": "130"}, processes
    assert "robot-" not in result.stderr


def test_a_run_whose_viewer_cannot_serve_says_why(tmp_path: Path) -> None:
    """`fleet run --live PORT` on a taken port: the viewer's own line is in the run's error
    (it said "exited with 1", and the summary "did not start within 20 s" at once)."""
    import socket

    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        result = subprocess.run(fleet_cmd(
            "run", "paper", "--out", str(tmp_path / "out"), "--no-figures", "--live",
            str(port)), capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 1, result.stderr
    assert f"cannot serve on 127.0.0.1:{port}: the port is taken" in result.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["outcome"] == "startup_failed"
    assert summary["error"].startswith("the viewer exited with 1 before it was ready: "), \
        summary["error"]
    assert "the port is taken" in summary["error"]
    assert "Traceback" not in result.stderr
