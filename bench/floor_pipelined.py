"""The floor's world for the pipelined column (`bench.floor --pipelined`): the fleet's
lockstep pattern in a separable world since issue 14 (`fleet.world.skew`).

Each robot at its own tick: in step s robot n (0-based) is at tick s - n. A step's
participants are the robots whose tick is behind their leader's and before the end; the
step ends when all of them have answered, and the world puts the next step's sensor
messages at once, from the callback that completed it. The robots are `bench.floor`'s (one
put: robot j answers tick k once it has its reading and its leader's ``cmd`` of k). The
tick time is the run's: from the first step that opens tick `warmup` for the head to the
tail's answer of the last tick, over `ticks`.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import msgpack

from bench.floor import STALL_TIMEOUT_S, _callback, end_run, hub
from bench.floor_payloads import sensor_payload


def world_main(prefix: str, n: int, ticks: int, warmup: int, endpoint: str,
               sensor_bytes: int, head_sensor_bytes: int, dt: float = 0.01
               ) -> dict[str, Any]:
    total = warmup + ticks
    lock = threading.Lock()
    done = threading.Event()
    nxt = [0] * n  # each robot's open or next tick
    step: dict[int, int] = {}  # the open step: robot index -> its tick
    state = {"answered": 0, "t_warm": 0.0, "t_end": 0.0, "steps": 0, "progress": 0.0}
    sensor_pubs: list[Any] = []

    def open_step() -> None:  # called with the lock held
        step.clear()
        for i in range(n):
            if nxt[i] < total and (i == 0 or nxt[i] < nxt[i - 1]):
                step[i] = nxt[i]
        state["answered"], state["steps"] = 0, state["steps"] + 1
        state["progress"] = time.monotonic()
        if step.get(0) == warmup:
            state["t_warm"] = time.perf_counter()
        for i, k in step.items():
            sensor_pubs[i].put(sensor_payload(k, k * dt, i == 0,
                                              head_sensor_bytes if i == 0 else sensor_bytes))

    def on_cmd(data: tuple[bytes, str]) -> None:
        payload, key = data
        k = msgpack.unpackb(payload)["tick"]
        i = int(key.rsplit("/", 2)[-2]) - 1
        with lock:
            if step.get(i) != k:
                return
            state["answered"] += 1
            if state["answered"] < len(step):
                return
            for j in step:
                nxt[j] += 1
            if min(nxt) >= total:
                state["t_end"] = time.perf_counter()
                done.set()
                return
            open_step()

    with hub(prefix, n, endpoint, _callback(on_cmd, None, key=True)) as (sensors, control,
                                                                   startup):
        sensor_pubs.extend(sensors)
        with lock:
            open_step()
        while not done.wait(0.05):
            if time.monotonic() - state["progress"] > STALL_TIMEOUT_S:
                raise TimeoutError(f"step {state['steps']} stalled for {STALL_TIMEOUT_S:g} s")
        end_run(control, total)
    elapsed = state["t_end"] - state["t_warm"]
    # One figure per tick (the mean): ticks overlap, so no tick has a time of its own.
    return {"n": n, "ticks": ticks, "warmup": warmup, "startup_s": startup,
            "tick_s": [elapsed / ticks] * ticks, "elapsed_s": elapsed,
            "steps": state["steps"]}
