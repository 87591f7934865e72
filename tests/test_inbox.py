"""A process's Zenoh session and its stop (`fleet.node.inbox`): a SIGTERM is heard while
Zenoh waits inside Rust (the open of a client whose endpoint is no Zenoh, the close of a
session whose connect is in its handshake there), with real sessions and real processes."""

from __future__ import annotations

import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from fleet_helpers import fleet_cmd

from fleet.node.inbox import Inbox
from fleet.node.session import SessionOptions, make_config

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.yaml"


@pytest.fixture
def black_hole() -> Iterator[str]:
    """A TCP listener that accepts and never says a word: no Zenoh handshake ever ends."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen(16)
        yield f"tcp/127.0.0.1:{holder.getsockname()[1]}"


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_a_robot_whose_endpoint_is_no_zenoh_stops_on_sigterm(black_hole: str, mode: str
                                                             ) -> None:
    """peer: the session opens and its connect stays in the handshake, which the close
    waited out (10 s) before; client: the open itself waits. Either way the robot ends on
    SIGTERM with 130 (`fleet run` gives 3 s before SIGKILL), never by an abort."""
    robot = subprocess.Popen(
        fleet_cmd("robot", str(PAPER), "--run-id", "hole", "--id", "2", "--mode", mode,
                  "--connect", black_hole, "--startup-timeout", "60"),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        time.sleep(1.5)  # in the handshake by now (a connect is retried every <= 50 ms)
        assert robot.poll() is None, robot.stderr.read() if robot.stderr else ""
        robot.send_signal(signal.SIGTERM)
        _, err = robot.communicate(timeout=8)  # the close's 2 s grace, and the exit
    finally:
        if robot.poll() is None:
            robot.kill()
            robot.wait()
    assert robot.returncode == 130, err
    assert "FATAL" not in err and "Traceback" not in err, err


def test_a_session_opens_and_what_came_before_it_is_kept() -> None:
    inbox = Inbox()
    inbox.put("note", "before")
    with inbox.session(make_config(SessionOptions("peer", (), ())), timeout=30.0) as session:
        assert isinstance(session, zenoh.Session)
        assert inbox.drain() == [("note", "before", b"")]  # and no item of the opening
    assert session.is_closed()


def test_zenohs_own_refusal_is_raised_where_the_session_was_asked_for() -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        taken = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        with pytest.raises(zenoh.ZError, match="in use"):
            with Inbox().session(make_config(SessionOptions("peer", (), (taken,))), 30.0):
                pass


def _recording(path: Path) -> Path:
    """A recording of one message, for `fleet replay` to publish."""
    from fleet.mcap.format import SOURCE_DELETE, McapSink
    from fleet.mcap.record import ZenohRecorder

    with open(path, "wb") as stream:
        sink = McapSink(stream)
        ZenohRecorder("hole", sink).write_sample(SOURCE_DELETE, "fleet/hole/world/control",
                                                 b"", time.time_ns())
        sink.finish()
    return path


# Every program of the fleet that opens Zenoh, by how it ends on a stop that comes while
# its session waits on the black hole: 130 if the session never opened (a client) or the
# program was still starting (the id claim), 0 if it was serving (a peer's session opens,
# its connect stays in the handshake) and a stop is its normal end.
OBSERVERS = {
    "status client": (["status", "--run-id", "hole"], 130),
    "record peer": (["record", "--run-id", "hole", "--out", "{tmp}/r.mcap"], 0),
    "record client": (["record", "--run-id", "hole", "--out", "{tmp}/r.mcap",
                       "--mode", "client"], 130),
    "view peer": (["view", "--run-id", "hole", "--port", "0"], 0),
    "view client": (["view", "--run-id", "hole", "--port", "0", "--mode", "client"], 130),
    "replay client": (["replay", "{tmp}/one.mcap", "--run-id", "hole", "--mode", "client"],
                      130),
    "can-bridge peer": (["can-bridge", "configs/paper_can.yaml", "--id", "2", "--interface",
                         "virtual", "--channel", "hole", "--run-id", "hole"], 0),
    "can-bridge client": (["can-bridge", "configs/paper_can.yaml", "--id", "2",
                           "--interface", "virtual", "--channel", "hole", "--run-id", "hole",
                           "--mode", "client"], 130),
    "id claim peer": (["robot", str(PAPER), "--id", "auto", "--run-id", "hole"], 130),
    "id claim client": (["robot", str(PAPER), "--id", "auto", "--run-id", "hole",
                         "--mode", "client"], 130),
}


@pytest.mark.parametrize(("name", "sig"), [
    pytest.param(name, sig, id=f"{name}, {sig.name}") for name, sig in
    ((name, (signal.SIGINT, signal.SIGTERM)[n % 2]) for n, name in enumerate(sorted(OBSERVERS)))])
def test_every_zenoh_program_stops_while_its_session_waits(
        black_hole: str, tmp_path: Path, name: str, sig: signal.Signals) -> None:
    """Before, these waited out Zenoh's 10 s handshake (8.6 s after the signal), and a
    client recorder or viewer did not stop at all: SIGKILLed after 15 s. (Each program
    gets one of the two signals; one handler serves both, `fleet.node.stop`.)"""
    _recording(tmp_path / "one.mcap")
    args, code = OBSERVERS[name]
    process = subprocess.Popen(
        fleet_cmd(*(a.format(tmp=tmp_path) for a in args), "--connect", black_hole),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        time.sleep(1.5)  # in the handshake by now
        assert process.poll() is None, process.stderr.read() if process.stderr else ""
        sent = time.monotonic()
        process.send_signal(sig)
        _, err = process.communicate(timeout=8)
        took = time.monotonic() - sent
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == code, err
    assert took < 6.0, f"{took:.1f} s after {sig.name}"  # the close's 2 s grace, and margin
    assert "FATAL" not in err and "Traceback" not in err, err
