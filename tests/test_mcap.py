"""MCAP recording, run-folder round trip and replay, on real fleets over real Zenoh."""

from __future__ import annotations

import json
import queue
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import zenoh
from fleet_helpers import PAPER, ROOT, fleet_cmd, kill_all, wait_until
from mcap.reader import make_reader

from fleet.mcap.format import read_mcap
from fleet.mcap.rebuild import csvs_from_mcap, record_run_folder
from fleet.node.session import SessionOptions, free_loopback_port, make_config
from fleet.report import report_from_mcap
from fleet.wire.contract import decode_command, decode_control, decode_sensor, decode_stats
from fleet.wire.keys import Keys
from fleet.wire.truth_msg import decode_truth

RUN_ID = "mcaptest"
ROBOTS = (1, 2, 3)


def recorder_cmd(run_id: str, out: Path, endpoint: str, ready: Path) -> list[str]:
    # --wait-for alive/world: ready only once linked to the world, so robots start after it.
    return [sys.executable, "-m", "fleet", "record", "--run-id", run_id, "--out", str(out),
            "--mode", "client", "--connect", endpoint, "--wait-for", "alive/world",
            "--ready-file", str(ready),
            "--duration", "60"]


def start_fleet(tmp: Path, run_id: str, duration: str, recording: Path
                ) -> tuple[subprocess.Popen, list[subprocess.Popen]]:
    """The recorder and the world at once, the robots once the recorder is linked."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    ready = tmp / "recorder.ready"
    logs = tmp / "logs"
    logs.mkdir(exist_ok=True)

    def popen(name: str, cmd: list[str]) -> subprocess.Popen:
        return subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL,
                                stdout=open(logs / f"{name}.out", "wb"),
                                stderr=open(logs / f"{name}.err", "wb"))

    recorder = popen("recorder", recorder_cmd(run_id, recording, endpoint, ready))
    fleet = [popen("world", fleet_cmd("world", str(PAPER), "--run-id", run_id, "--out",
                                      str(tmp / "run"), "--listen", endpoint,
                                      "--duration", duration))]
    try:
        wait_until(ready.exists, 30, "the recorder to see the world")
        fleet += [popen(f"robot-{k}", fleet_cmd("robot", str(PAPER), "--id", str(k),
                                                "--run-id", run_id, "--connect", endpoint,
                                                "--duration", duration))
                  for k in ROBOTS]
    except BaseException:
        kill_all([p.pid for p in [recorder, *fleet]])
        raise
    return recorder, fleet


def wait_all(processes: list[subprocess.Popen], timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    return [p.wait(max(0.1, deadline - time.monotonic())) for p in processes]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A real 3 s paper run with the recorder on: (run folder, recording)."""
    tmp = tmp_path_factory.mktemp("recorded")
    recording = tmp / "run.mcap"
    recorder, fleet = start_fleet(tmp, RUN_ID, "3", recording)
    try:
        assert wait_all(fleet, 60) == [0, 0, 0, 0], (tmp / "logs").as_posix()
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(10) == 0
    finally:
        kill_all([p.pid for p in [recorder, *fleet]])
    return tmp / "run", recording


def decode(key: str, payload: bytes, keys: Keys) -> object:
    rel = key[len(keys.prefix) + 1:]
    if rel.startswith("world/sensor/"):
        return decode_sensor(key, payload)
    if rel == "world/control":
        return decode_control(key, payload)
    if rel.endswith("/stats"):
        return decode_stats(key, payload, keys.robot_of(key))
    if rel == "world/truth":
        return decode_truth(key, payload)
    assert rel.endswith("/cmd"), key
    return decode_command(key, payload)


def test_recording_holds_every_message_of_the_run(recorded: tuple[Path, Path]) -> None:
    run_dir, recording = recorded
    keys = Keys(RUN_ID)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    ticks = summary["ticks_completed"]
    assert ticks == 300

    # With the mcap library itself: the clean stop wrote the summary and its statistics.
    with open(recording, "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        by_topic = Counter(channel.topic for _, channel, _ in reader.iter_messages())
    assert stats.message_count == sum(by_topic.values())
    assert stats.chunk_count >= 2  # small chunks: a kill costs little

    counts = Counter()
    items = Counter()
    for key, _, payload, _ in read_mcap(recording):
        msg = decode(key, payload, keys)  # raises on anything off-contract
        counts[key] += 1
        items[key] += len(getattr(msg, "readings", getattr(msg, "commands", ())))
    for k in ROBOTS:
        # One envelope per tick on every sensor and command key...
        assert counts[keys.sensor(k)] == ticks
        assert counts[keys.command(k)] == ticks
        assert counts[keys.stats(k)] == 1
        # ...and the data items in them are what the summary says was sent on each link.
        assert items[keys.sensor(k)] == summary["links"][f"sensor/{k}"]["sent"]
        assert items[keys.command(k)] == summary["links"][f"cmd/{k}"]["sent"]
    for leader in ROBOTS[:-1]:  # one publication per tick: the follower hears the cmd
        assert summary["links"][f"lead/{leader}->{leader + 1}"]["sent"] == ticks
    assert counts[keys.control()] == 1
    assert counts[keys.truth()] == ticks  # the world's ground truth, once per tick
    assert len(counts) == 3 * 3 + 1 + 1
    assert by_topic[keys.sensor(1)] == ticks  # the library sees the same channels
    liveliness = [m for m in read_mcap(recording, sources=("liveliness",))]
    assert {m.topic for m in liveliness} >= {keys.alive_world(), keys.alive_robot(1)}


def test_a_killed_recorder_leaves_a_readable_prefix(tmp_path: Path) -> None:
    recording = tmp_path / "killed.mcap"
    recorder, fleet = start_fleet(tmp_path, "mcapkill", "20", recording)
    try:
        # Past the first flushed chunks, well before the 2000-tick run ends.
        wait_until(lambda: recording.exists() and recording.stat().st_size > 40_000, 30,
                   "the recorder to flush some chunks")
        recorder.kill()
        recorder.wait(5)
        size = recording.stat().st_size
        assert wait_all(fleet, 60) == [0, 0, 0, 0]  # the run does not need the recorder
    finally:
        kill_all([p.pid for p in [recorder, *fleet]])
    assert recording.stat().st_size == size
    keys = Keys("mcapkill")
    ticks: dict[str, list[int]] = {}
    for key, _, payload, _ in read_mcap(recording):
        msg = decode(key, payload, keys)
        ticks.setdefault(key, []).append(msg.tick)  # type: ignore[attr-defined]
    assert ticks, "nothing readable before the cut"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    for key, seen in ticks.items():
        # A prefix of every key's traffic, nothing missing before the cut.
        assert seen == list(range(len(seen))), key
        assert len(seen) < summary["ticks_completed"]


def test_run_folder_comes_back_from_the_recording(recorded: tuple[Path, Path],
                                                  tmp_path: Path) -> None:
    run_dir, original = recorded
    recording = tmp_path / "run.mcap"
    shutil.copy(original, recording)
    before = Counter(m.topic for m in read_mcap(recording))
    record_run_folder(run_dir, recording)
    record_run_folder(run_dir, recording)  # again: replaces, never duplicates
    assert Counter(m.topic for m in read_mcap(recording)) == before
    rows = Counter(m.topic for m in read_mcap(recording, sources=("run",)))
    assert rows == {"/run/states": 3 * 300, "/run/errors": 2 * 300}

    rebuilt = tmp_path / "rebuilt"
    written = csvs_from_mcap(recording, rebuilt)
    names = {p.name for p in written}
    assert names >= {"states.csv", "errors.csv", "config.yaml", "summary.json"}
    for name in names:
        assert (rebuilt / name).read_bytes() == (run_dir / name).read_bytes(), name

    folder, figures = report_from_mcap(recording, tmp_path / "report")
    assert len(figures) == 4 and all(f.read_bytes()[:4] == b"\x89PNG" for f in figures)
    assert (folder / "states.csv").read_bytes() == (run_dir / "states.csv").read_bytes()


@pytest.mark.parametrize("speed", ["1", "0"])
def test_replay_gives_every_message_back(recorded: tuple[Path, Path], speed: str) -> None:
    _, recording = recorded
    new_id = f"replay{speed}"
    expected = [(Keys(new_id).prefix + m.topic[len(Keys(RUN_ID).prefix):], m.payload, m.log_time_ns)
                for m in read_mcap(recording)]
    span = (expected[-1][2] - expected[0][2]) / 1e9
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    replayer = subprocess.Popen([sys.executable, "-m", "fleet", "replay", str(recording),
                                 "--run-id", new_id, "--speed", speed, "--listen", endpoint],
                                cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    got: list[tuple[str, bytes]] = []
    arrivals: list[float] = []
    try:
        conf = make_config(SessionOptions(connect=(endpoint,)))
        with zenoh.open(conf) as session, session.declare_subscriber(
                f"{Keys(new_id).prefix}/**",
                lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes()))):
            deadline = time.monotonic() + 30
            while len(got) < len(expected) and time.monotonic() < deadline:
                try:
                    got.append(inbox.get(timeout=0.2))
                    arrivals.append(time.monotonic())
                except queue.Empty:
                    pass
            time.sleep(0.2)  # anything extra would show up now
            while not inbox.empty():
                got.append(inbox.get())
        assert replayer.wait(15) == 0, replayer.stderr.read() if replayer.stderr else ""
    finally:
        kill_all([replayer.pid])
        replayer.communicate()
    assert len(got) == len(expected)
    assert got == [(key, payload) for key, payload, _ in expected]  # order, keys and bytes
    if speed == "1":
        assert arrivals[-1] - arrivals[0] >= 0.8 * span


def test_any_cut_of_a_recording_reads_as_a_prefix(recorded: tuple[Path, Path],
                                                  tmp_path: Path) -> None:
    _, recording = recorded
    data = recording.read_bytes()
    full = [(m.topic, m.payload) for m in read_mcap(recording)]
    cut = tmp_path / "cut.mcap"
    lengths = []
    for size in [0, 5, 8, 40, *range(100, len(data), max(1, len(data) // 23)), len(data) - 1]:
        cut.write_bytes(data[:size])
        got = [(m.topic, m.payload) for m in read_mcap(cut)]
        assert got == full[:len(got)], size
        lengths.append(len(got))
    assert lengths == sorted(lengths) and 0 < lengths[-2] and lengths[-1] == len(full)
    cut.write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(read_mcap(cut))


def test_json_view_is_strict_json_and_keeps_the_bytes() -> None:
    import base64

    import msgpack

    from fleet.mcap.format import json_view, schema_name_for

    key = Keys(RUN_ID).command(2)
    payload = msgpack.packb({"schema": 1, "tick": 3, "t": float("nan"), "blob": b"\x00\x01",
                             "commands": [[3, 0.03, float("inf"), 0.5]], "sent": [1.0, 2.0]})
    view = json_view(schema_name_for(RUN_ID, key), payload)
    text = json.dumps(view, allow_nan=False)  # Foxglove reads strict JSON only
    assert json.loads(text)["commands"] == [{"tick": 3, "t": 0.03, "v": None, "w": 0.5}]
    assert view["sent"] == {"v": 1.0, "w": 2.0} and view["t"] is None
    assert base64.b64decode(view["_msgpack"]) == payload
    garbage = json_view(schema_name_for(RUN_ID, key), b"\xc1\xc1")
    assert base64.b64decode(garbage["_msgpack"]) == b"\xc1\xc1" and "_error" in garbage
