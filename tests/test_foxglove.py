"""Foxglove, live and recorded, checked with clients this project did not write.

Live: a plain `websockets` client speaking Foxglove's WebSocket protocol (subprotocol
``foxglove.sdk.v1``, as foxglove-sdk 0.30's server offers it) connects to `fleet run --live`,
receives the channel advertisements, subscribes, and decodes ``/tf`` (protobuf, decoded
here by hand from the wire format) into poses that must match states.csv.

Recorded: the same run's ``run.mcap``, read back with the `mcap` reader, holds Foxglove's
well-known schemas, stable topics, and sim-time log times one tick apart.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import struct
import time
from pathlib import Path

import pytest
import websockets
from fleet_helpers import PAPER, PAPER_CAN, read_rows, start_run, stop_processes
from mcap.reader import make_reader

from fleet.mcap.format import read_mcap
from fleet.mcap.rebuild import csvs_from_mcap
from fleet.node.session import free_loopback_port
from fleet.scenario.config import ScenarioConfig

SUBPROTOCOL = "foxglove.sdk.v1"
DT = 0.01
WANTED_TF = 40  # /tf messages the client collects while the run goes


# --- the protobuf wire format, just enough for foxglove.FrameTransforms ----------------------


def _varint(data: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i
        shift += 7


def _fields(data: bytes) -> dict[int, list]:
    """field number -> values (int for varints, float for doubles, bytes for the rest)."""
    out: dict[int, list] = {}
    i = 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(data, i)
        elif wire == 1:
            value, i = struct.unpack_from("<d", data, i)[0], i + 8
        elif wire == 2:
            size, i = _varint(data, i)
            value, i = data[i:i + size], i + size
        elif wire == 5:
            value, i = struct.unpack_from("<f", data, i)[0], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out.setdefault(number, []).append(value)
    return out


def decode_frame_transforms(data: bytes) -> list[dict]:
    """foxglove.FrameTransforms: transforms = 1 (FrameTransform: timestamp 1, parent 2,
    child 3, translation 4 (x 1, y 2, z 3), rotation 5 (x 1, y 2, z 3, w 4))."""
    out = []
    for raw in _fields(data).get(1, []):
        f = _fields(raw)
        stamp = _fields(f.get(1, [b""])[0])
        tr = _fields(f.get(4, [b""])[0])
        rot = _fields(f.get(5, [b""])[0])
        z, w = rot.get(3, [0.0])[0], rot.get(4, [0.0])[0]
        out.append({"t_ns": stamp.get(1, [0])[0] * 1_000_000_000 + stamp.get(2, [0])[0],
                    "parent": f[2][0].decode(), "child": f[3][0].decode(),
                    "x": tr.get(1, [0.0])[0], "y": tr.get(2, [0.0])[0],
                    "theta": 2 * math.atan2(z, w)})
    return out


# --- the client -------------------------------------------------------------------------------


async def _watch(port: int, topics: set[str], wanted: int, timeout: float) -> dict:
    """Connect (retrying while the server comes up), subscribe to `topics` as they are
    advertised, and collect their binary messages until `wanted` of /tf are in."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                          open_timeout=5)
            break
        except (OSError, websockets.InvalidHandshake):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    seen: dict = {"subprotocol": ws.subprotocol, "server_info": None, "channels": {},
                  "messages": []}
    async with ws:
        with contextlib.suppress(websockets.ConnectionClosed):  # the run (and server) ended
            await _collect(ws, seen, topics, wanted, deadline)
    return seen


async def _collect(ws: websockets.ClientConnection, seen: dict, topics: set[str], wanted: int,
                   deadline: float) -> None:
    by_sub: dict[int, str] = {}
    while sum(t == "/tf" for t, _, _ in seen["messages"]) < wanted:
        frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                seen["server_info"] = op
            elif op["op"] == "advertise":
                subs = []
                for channel in op["channels"]:
                    seen["channels"][channel["topic"]] = channel
                    if channel["topic"] in topics:
                        sub_id = len(by_sub) + 1
                        by_sub[sub_id] = channel["topic"]
                        subs.append({"id": sub_id, "channelId": channel["id"]})
                if subs:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        elif frame[0] == 0x01:  # message data: opcode, subscription id, log time, payload
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            seen["messages"].append((by_sub[sub_id], log_time, bytes(frame[13:])))


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """One lockstep run of the paper, live (--live) and recorded (--record)."""
    out = tmp_path_factory.mktemp("live") / "run"
    port = free_loopback_port()
    proc = start_run(PAPER, out, "--duration", "12", "--live", str(port), "--record")
    try:
        seen = asyncio.run(_watch(port, {"/tf", "/errors/1_2"}, WANTED_TF, timeout=90.0))
        proc.wait(timeout=120)
    finally:
        stop_processes([proc])
    assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""
    return out, seen


def _states(out: Path) -> dict[tuple[float, int], dict[str, str]]:
    return {(round(float(r["t"]), 6), int(r["robot"])): r
            for r in read_rows(out / "states.csv")}


def _assert_poses_match(transforms: list[dict], states: dict, t: float) -> int:
    matched = 0
    for tf in transforms:
        if not tf["child"].startswith("robot_"):
            continue
        row = states[(round(t, 6), int(tf["child"].removeprefix("robot_")))]
        assert tf["parent"] == "world"
        assert tf["x"] == pytest.approx(float(row["x"]), abs=1e-9)
        assert tf["y"] == pytest.approx(float(row["y"]), abs=1e-9)
        dtheta = math.remainder(tf["theta"] - float(row["theta"]), 2 * math.pi)
        assert abs(dtheta) < 1e-9
        matched += 1
    return matched


def test_websocket_client_gets_the_poses_of_states_csv(live_run: tuple[Path, dict]) -> None:
    out, seen = live_run
    assert seen["subprotocol"] == SUBPROTOCOL
    assert seen["server_info"] is not None
    tf = seen["channels"]["/tf"]
    assert (tf["encoding"], tf["schemaName"]) == ("protobuf", "foxglove.FrameTransforms")
    for topic in ("/scene", "/ellipses", "/errors/1_2", "/errors/2_3", "/commands/2"):
        assert topic in seen["channels"], sorted(seen["channels"])
    assert seen["channels"]["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    states = _states(out)
    matched = 0
    tf_messages = [(t, data) for topic, t, data in seen["messages"] if topic == "/tf"]
    assert len(tf_messages) >= WANTED_TF, (len(seen["messages"]), sorted(seen["channels"]))
    for log_time, data in tf_messages:
        transforms = decode_frame_transforms(data)
        assert {tf["t_ns"] for tf in transforms} == {log_time}  # stamped with sim time
        matched += _assert_poses_match(transforms, states, log_time / 1e9)
    assert matched == 3 * len(tf_messages)
    errors = {round(float(r["t"]), 6): r for r in read_rows(out / "errors.csv")
              if r["follower"] == "2"}
    plotted = [json.loads(data) for topic, _, data in seen["messages"] if topic == "/errors/1_2"]
    assert plotted
    for e in plotted:
        assert e["E"] == pytest.approx(float(errors[round(e["t"], 6)]["E"]), abs=1e-12)


def test_mcap_has_well_known_schemas_and_sim_time(live_run: tuple[Path, dict]) -> None:
    out, _ = live_run
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        by_topic: dict[str, list] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((schema, channel, message))
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    for name in ("foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log"):
        assert schemas.get(name) == "protobuf", schemas
    run_id = metadata["fleet.foxglove"]["run_id"]
    assert run_id and not any(run_id in topic for topic in by_topic), sorted(by_topic)
    assert "simulated" in metadata["fleet.time"]["log_time"]
    assert metadata["fleet.time"]["clock"] == "lockstep"
    assert {"/tf", "/scene", "/ellipses", "/events", "/errors/1_2", "/commands/3",
            "/world/sensor/2", "/robot/2/cmd", "/world/truth"} <= set(by_topic)

    # /tf: one message per tick, log time = simulated time, evenly spaced from 0.
    tf = by_topic["/tf"]
    ticks = len(read_rows(out / "states.csv")) // 3
    assert len(tf) == ticks
    times = [m.log_time for _, _, m in tf]
    assert times == [round(k * DT * 1e9) for k in range(ticks)]
    states = _states(out)
    for _, _, m in tf[::97]:
        assert _assert_poses_match(decode_frame_transforms(m.data), states, m.log_time / 1e9)
    # Every channel is in time order in the file, the raw ones too.
    for topic, items in by_topic.items():
        log_times = [m.log_time for _, _, m in items]
        assert log_times == sorted(log_times), topic
    assert all(m.log_time < 10**12 for _, _, m in by_topic["/world/sensor/2"])
    assert by_topic["/events"], "the run's events as foxglove.Log"

    # The raw channels still give the run back: the keys, and the run folder byte for byte.
    keys = {msg.topic for msg in read_mcap(out / "run.mcap")}
    assert f"fleet/{run_id}/world/sensor/2" in keys
    rebuilt = out.parent / "rebuilt"
    csvs_from_mcap(out / "run.mcap", rebuilt)
    assert (rebuilt / "states.csv").read_bytes() == (out / "states.csv").read_bytes()


def test_layout_names_topics_the_recording_has() -> None:
    layout = json.loads((Path(__file__).parent.parent / "docs" / "foxglove" /
                         "layout.json").read_text())
    text = json.dumps(layout)
    for topic in ("/tf", "/scene", "/ellipses", "/errors/1_2", "/events"):
        assert topic in text


def test_mcap_decodes_the_can_frames_per_node(tmp_path: Path,
                                             paper_can_config: ScenarioConfig) -> None:
    """The CAN run's frames as signals per ODrive node: each follower's Set_Input_Vel is
    the wheel speed of the command it sent (commands.csv), in rev/s as float32."""
    out = tmp_path / "can"
    proc = start_run(PAPER_CAN, out, "--duration", "1", "--record")
    try:
        proc.wait(timeout=120)
    finally:
        stop_processes([proc])
    assert proc.returncode == 0
    sent = {(round(float(r["t"]), 6), int(r["robot"])): (float(r["v"]), float(r["w"]))
            for r in read_rows(out / "commands.csv")}
    with open(out / "run.mcap", "rb") as f:
        by_topic: dict[str, list[dict]] = {}
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic.startswith("/can/"):
                by_topic.setdefault(channel.topic, []).append(json.loads(message.data))
    for spec in paper_can_config.robots[1:]:
        wheels = spec.wheels
        for node, sign in zip(spec.can_nodes, (-1, 1)):
            assert f"/can/{node}/Heartbeat" in by_topic, sorted(by_topic)
            frames = by_topic[f"/can/{node}/Set_Input_Vel"]
            assert len(frames) == 100
            for frame in frames:
                v, w = sent[(round(frame["t"], 6), spec.id)]
                rev_s = (v + sign * w * wheels.L / 2) / wheels.r / (2 * math.pi)
                assert frame["robot"] == spec.id and frame["direction"] == "tx"
                assert frame["Input_Vel"] == pytest.approx(rev_s, rel=1e-6, abs=1e-6)


def test_a_viewer_on_any_free_port_names_the_port_it_serves_on() -> None:
    """`--port 0`: the ready line names a real port (it said 0, which no client can use);
    the server itself starts with the run's first tick."""
    import signal
    import subprocess

    from fleet_helpers import fleet_cmd

    viewer = subprocess.Popen(fleet_cmd("view", "--run-id", "anyport", "--port", "0",
                                        "--ready-line"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert viewer.stdout is not None
        ready = json.loads(viewer.stdout.readline())
        viewer.send_signal(signal.SIGTERM)
        _, err = viewer.communicate(timeout=10)
    finally:
        if viewer.poll() is None:
            viewer.kill()
            viewer.wait()
    assert 0 < ready["port"] < 65536 and ready["ready"] == f"ws://127.0.0.1:{ready['port']}"
    assert viewer.returncode == 0, err
