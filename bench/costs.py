"""In-process Python costs that explain the fleet/floor gap of the lockstep tick.

Each is timed in one process, no Zenoh: what one robot does per hop in the fleet (decode and
validate its reading and its leader's message, run the controller, encode two messages)
against what the floor's robot does (msgpack unpack twice, pack once); what the world does
per tick besides messaging (ground-truth errors plus the CSV rows of `RunRecorder`); and
the thread hand-off the fleet's processes make per message (a Zenoh callback thread puts
the sample in a `queue.SimpleQueue`, the main thread takes it). Best effort: the fleet's
APIs evolve, so a failure is reported, not raised.
"""

from __future__ import annotations

import queue
import statistics
import tempfile
import threading
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np


def _per_call_us(fn: Callable[[], Any], number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=3)) / number * 1e6


def robot_hop_us(number: int = 5000) -> dict[str, Any]:
    """Per-hop Python work of a fleet robot vs a floor robot, microseconds."""
    from bench.floor_payloads import command_payload, sensor_payload

    floor_s, floor_c = sensor_payload(1234, 12.34, False, 0), command_payload(1234, 12.34, 0, True)

    def floor() -> None:
        msgpack.unpackb(floor_s)
        msgpack.unpackb(floor_c)
        command_payload(1234, 12.34, 0, True)

    out: dict[str, Any] = {"floor_us": _per_call_us(floor, number)}
    try:
        from fleet.wire import contract as c
        from robots.control import create_controller, formation_errors

        k, t = 1234, 12.34
        sensor = c.encode_sensor(c.SensorMsg(k, t, (c.Reading(k, t, 1.0, 0.01, 0.02),), True))
        lead = c.encode_command(c.CommandMsg(k, t, (c.Command(k, t, 0.3, 0.01),), (0.3, 0.01)))
        controller = create_controller("paper", 1.0, 4.0, 1.0, 1.0, 1.0)

        def fleet() -> None:
            c.decode_sensor("s", sensor)
            c.decode_command("l", lead)
            x, y = formation_errors(1.0, 0.01, 1.0)
            v, w = controller(x, y, 0.3, 0.02)
            command = c.Command(k, t, v, w)
            c.encode_command(c.CommandMsg(k, t, (command,), (v, w)))  # one put (issue 14)

        out["fleet_us"] = _per_call_us(fleet, number)
    except Exception as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"
    return out


def world_record_us(n: int, number: int = 1000) -> dict[str, Any]:
    """Per-tick ground-truth errors + `RunRecorder.record_tick` (states, errors and the
    commands as sent) at N robots, microseconds."""
    try:
        from bench.fleet_runs import column_config
        from fleet.runfolder.writer import RunRecorder, TickRows
        from fleet.scenario.config import parse_config
        from sim_world.kinematics import formation_errors_truth

        config = parse_config(column_config(n), f"<bench column {n}>")
        # Numbers of a real run's kind (17 significant digits, small errors): a float's text
        # costs more than that of 0.0 or -1.0.
        rng = np.random.default_rng(0)
        poses = rng.normal(size=(n, 3))
        poses[:, 0] -= np.arange(n, dtype=float)
        applied = (rng.normal(0.3, 0.1, n), rng.normal(0.0, 0.1, n))  # arrays, as held
        ellipses = {r: float(rng.random()) for r in range(1, n + 1)}
        sent = {r: (float(v), float(w)) for r, v, w in zip(range(1, n + 1), *applied)}
        leaders = np.arange(n - 1)
        followers, d = leaders + 1, np.ones(n - 1)
        tick = [0]
        with tempfile.TemporaryDirectory(prefix="bench-rec-") as tmp:
            recorder = RunRecorder(Path(tmp), config)
            recorder.open()
            try:
                def one() -> None:
                    tick[0] += 1
                    errors = formation_errors_truth(poses, leaders, followers, d)
                    recorder.record_tick(tick[0] * 0.01, TickRows.of(poses, applied, errors),
                                         ellipses, sent)

                us = _per_call_us(one, number)
            finally:
                recorder.close()
        return {"n": n, "record_us": us}
    except Exception as exc:
        return {"n": n, "error": f"{type(exc).__name__}: {exc}"}


def thread_handoff_us(samples: int = 2000) -> dict[str, Any]:
    """Latency of a SimpleQueue hand-off to a waiting thread, microseconds (p50, p99)."""
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    back: queue.SimpleQueue = queue.SimpleQueue()

    def worker() -> None:
        for _ in range(samples):
            sent = inbox.get(timeout=5.0)
            back.put(time.perf_counter() - sent)

    thread = threading.Thread(target=worker, daemon=True)
    thread.start()
    lat = []
    for _ in range(samples):
        inbox.put(time.perf_counter())
        lat.append(back.get(timeout=5.0))
        time.sleep(0.0002)  # let the worker block again, as between messages
    thread.join(5.0)
    lat.sort()
    return {"p50_us": 1e6 * statistics.median(lat), "p99_us": 1e6 * lat[int(0.99 * len(lat))]}
