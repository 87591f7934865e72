"""The bare-Zenoh floor of the fleet's lockstep tick.

The same processes and the same message pattern as the fleet, and nothing else: one hub
"world" process and N "robot" processes, the fleet's key shapes (``<prefix>/world/sensor/<j>``,
``<prefix>/robot/<j>/lead``, ``<prefix>/robot/<j>/cmd``), msgpack maps of the fleet's size.
Per tick the world puts one sensor message per robot; the head answers at once; robot j > 1
answers when its leader's ``lead`` of the same tick is in, first ``lead`` (if it has a
follower) then ``cmd``; the tick ends when the world has all N commands, and the world starts
the next one at once. No controller, no validation, no recording, no queue between the Zenoh
callback and the work: the callback that completes a tick does the next step itself.

``--queued`` adds the one structural step the fleet's processes take per message: the Zenoh
callback only puts the payload in a `queue.SimpleQueue` and the main thread does the work
(as `fleet.world.shell` and `robots.node` did), so its cost can be told apart from the rest.

``--one-put`` is the pattern of one publication per robot per tick: robot j puts its
command once, on ``robot/<j>/cmd``, and the world and its follower both subscribe to it (the
fleet's pattern since issue 14); without it, the older pattern of two puts (``lead`` first,
then ``cmd``).

``--head-ahead`` opens the head's tick k + 1 as soon as the head's command of tick k is in
(its message carries no reading), and counts its answer to k + 1 when k + 1 opens for all:
the fleet's lockstep pattern since issue 14 (`fleet.world.lockstep`), one hop fewer in
series per tick.

``--pipelined`` runs the column pipelined (`bench.floor_pipelined`: robot n at tick s - n
in step s, every robot in a step answering its own tick), the fleet's lockstep pattern in a
separable world since issue 14 (`fleet.world.skew`); with ``--one-put``.

``python -m bench.floor world|robot ...`` are the processes; `run_floor` starts them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import queue
import secrets
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgpack

from bench.floor_payloads import command_payload, message_sizes, sensor_payload
from bench.procs import die_with_parent, start, stop
from fleet.node.session import SessionOptions, free_listen_port, make_config

STARTUP_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 10.0  # no tick completed for this long: the run is aborted


# --- the processes -------------------------------------------------------------------------


def _zenoh_config(listen: str | None, connect: str | None) -> Any:
    """The fleet's own session config (`fleet.node.session.make_config`: peers on loopback,
    the same transport), so that floor and fleet differ only in what they do per message."""
    return make_config(SessionOptions("peer", (connect,) if connect else (),
                                      (listen or "tcp/127.0.0.1:0",)))


Handler = Any  # Callable[[bytes], None]


def _callback(handler: Handler, inbox: queue.SimpleQueue | None, key: bool = False) -> Any:
    """A Zenoh callback that runs `handler(payload)` (`key`: `handler((payload, key))`), or
    queues it for the main thread."""
    def data(sample: Any) -> Any:
        payload = sample.payload.to_bytes()
        return (payload, str(sample.key_expr)) if key else payload
    if inbox is None:
        return lambda sample: handler(data(sample))
    return lambda sample: inbox.put((handler, data(sample)))


def _serve(inbox: queue.SimpleQueue | None, stop: threading.Event, timeout: float) -> bool:
    """Wait up to `timeout` for `stop`, running queued handlers meanwhile; True if stopped."""
    if inbox is None:
        return stop.wait(timeout)
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        try:
            handler, payload = inbox.get(timeout=remaining)
        except queue.Empty:
            return stop.is_set()
        handler(payload)
    return True


def _wait_for(predicate: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} after {timeout:g} s")
        time.sleep(0.005)


@contextlib.contextmanager
def hub(prefix: str, n: int, endpoint: str, on_cmd: Any
        ) -> Iterator[tuple[list[Any], Any, float]]:
    """The floor world's session: the robots' commands to `on_cmd` (a Zenoh callback), one
    sensor publisher per robot and the control publisher. Yields (sensor publishers,
    control, start-up s) once every robot is alive and its sensor publisher matched."""
    import zenoh

    lock = threading.Lock()
    alive: set[str] = set()

    def on_alive(sample: zenoh.Sample) -> None:
        with lock:
            if sample.kind == zenoh.SampleKind.PUT:
                alive.add(str(sample.key_expr))
            else:
                alive.discard(str(sample.key_expr))

    with zenoh.open(_zenoh_config(endpoint, None)) as session, \
            session.declare_subscriber(f"{prefix}/robot/*/cmd", on_cmd), \
            session.liveliness().declare_subscriber(f"{prefix}/alive/robot/*", on_alive,
                                                    history=True), \
            session.declare_publisher(f"{prefix}/world/control") as control:
        sensor_pubs = [session.declare_publisher(f"{prefix}/world/sensor/{j}")
                       for j in range(1, n + 1)]
        try:
            t_startup = time.perf_counter()
            _wait_for(lambda: len(alive) >= n and all(p.matching_status.matching
                                                      for p in sensor_pubs),
                      STARTUP_TIMEOUT_S, "robots not alive")
            yield sensor_pubs, control, time.perf_counter() - t_startup
        finally:
            for pub in sensor_pubs:
                pub.undeclare()


def end_run(control: Any, total: int) -> None:
    """The world's `end`, and time for it to leave before the session closes."""
    control.put(msgpack.packb({"schema": 1, "kind": "end", "tick": total - 1}))
    time.sleep(0.05)


def world_main(prefix: str, n: int, ticks: int, warmup: int, endpoint: str,
               sensor_bytes: int, head_sensor_bytes: int, queued: bool = False,
               dt: float = 0.01, head_ahead: bool = False) -> dict[str, Any]:
    """The hub: runs `warmup + ticks` lockstep ticks; returns the measured tick times."""
    total = warmup + ticks
    lock = threading.Lock()
    done = threading.Event()
    state = {"tick": -1, "count": 0, "t0": 0.0}
    ends: list[float] = [0.0] * total
    starts: list[float] = [0.0] * total
    sensor_pubs: list[Any] = []
    inbox: queue.SimpleQueue | None = queue.SimpleQueue() if queued else None
    head_key = f"{prefix}/robot/1/cmd"
    ahead = {"opened": -1, "answered": -1}  # the head's tick opened early; its early answer

    def open_head(k: int) -> None:  # called with the lock held
        ahead["opened"] = k
        sensor_pubs[0].put(sensor_payload(k, k * dt, True, head_sensor_bytes))

    def begin(k: int) -> None:  # called with the lock held
        state["tick"], state["count"] = k, int(ahead["answered"] == k)
        t = k * dt
        starts[k] = time.perf_counter()
        for j, pub in enumerate(sensor_pubs, start=1):
            if j == 1 and ahead["opened"] == k:
                continue
            pub.put(sensor_payload(k, t, j == 1, head_sensor_bytes if j == 1 else sensor_bytes))
        if ahead["answered"] == k and k + 1 < total:
            open_head(k + 1)

    def on_cmd(data: tuple[bytes, str]) -> None:
        payload, key = data
        k = msgpack.unpackb(payload)["tick"]
        with lock:
            head = key == head_key
            if head and k == state["tick"] + 1 and ahead["opened"] == k:
                ahead["answered"] = k
                return
            if k != state["tick"]:
                return
            state["count"] += 1
            if state["count"] < n:
                if head and head_ahead and k + 1 < total:
                    open_head(k + 1)
                return
            ends[k] = time.perf_counter()
            if k + 1 < total:
                begin(k + 1)
            else:
                done.set()

    with hub(prefix, n, endpoint, _callback(on_cmd, inbox, key=True)) as (sensors, control,
                                                                    startup):
        sensor_pubs.extend(sensors)
        with lock:
            begin(0)
        last, last_tick = time.monotonic(), 0
        while not _serve(inbox, done, 0.05):
            if state["tick"] != last_tick:
                last, last_tick = time.monotonic(), int(state["tick"])
            elif time.monotonic() - last > STALL_TIMEOUT_S:
                raise TimeoutError(f"tick {last_tick} stalled for {STALL_TIMEOUT_S:g} s")
        end_run(control, total)
    per_tick = [ends[k] - starts[k] for k in range(warmup, total)]
    return {"n": n, "ticks": ticks, "warmup": warmup, "startup_s": startup,
            "tick_s": per_tick, "elapsed_s": ends[total - 1] - starts[warmup]}


def robot_main(prefix: str, n: int, robot: int, endpoint: str, command_bytes: int,
               lead_bytes: int, lifetime: float, queued: bool = False,
               one_put: bool = False) -> None:
    """One robot: answers every sensor tick (after its leader's lead of the same tick)."""
    import zenoh

    head, has_follower = robot == 1, robot < n
    lock = threading.Lock()
    end = threading.Event()
    sensors: set[int] = set()
    leads: set[int] = set()
    pubs: dict[str, Any] = {}
    inbox: queue.SimpleQueue | None = queue.SimpleQueue() if queued else None

    def answer(k: int) -> None:  # called with the lock held
        t = k * 0.01
        if has_follower and not one_put:
            pubs["lead"].put(command_payload(k, t, lead_bytes, sent=False))
        pubs["cmd"].put(command_payload(k, t, command_bytes, sent=True))

    def try_answer(k: int) -> None:
        if k in sensors and k in leads:
            sensors.discard(k)
            leads.discard(k)
            answer(k)

    def on_sensor(payload: bytes) -> None:
        k = msgpack.unpackb(payload)["tick"]
        with lock:
            if head:
                answer(k)
            else:
                sensors.add(k)
                try_answer(k)

    def on_lead(payload: bytes) -> None:
        k = msgpack.unpackb(payload)["tick"]
        with lock:
            leads.add(k)
            try_answer(k)

    def on_control(_sample: zenoh.Sample) -> None:
        end.set()

    with zenoh.open(_zenoh_config(None, endpoint)) as session, \
            session.declare_subscriber(f"{prefix}/world/sensor/{robot}",
                                       _callback(on_sensor, inbox)), \
            session.declare_subscriber(f"{prefix}/world/control", on_control):
        lead_sub = follower_sub = None
        if not head:
            lead_key = "cmd" if one_put else "lead"
            lead_sub = session.declare_subscriber(f"{prefix}/robot/{robot - 1}/{lead_key}",
                                                  _callback(on_lead, inbox))
        try:
            pubs["cmd"] = session.declare_publisher(f"{prefix}/robot/{robot}/cmd")
            if has_follower and not one_put:
                pubs["lead"] = session.declare_publisher(f"{prefix}/robot/{robot}/lead")
            # One put: the cmd publisher matches once the world subscribes; the follower's
            # token (declared after its subscriptions) says it hears us too, as in the fleet.
            follower_in = threading.Event()
            if one_put and has_follower:
                follower_sub = session.liveliness().declare_subscriber(
                    f"{prefix}/alive/robot/{robot + 1}",
                    lambda s: follower_in.set() if s.kind == zenoh.SampleKind.PUT else None,
                    history=True)
            else:
                follower_in.set()
            _wait_for(lambda: all(p.matching_status.matching for p in pubs.values())
                      and follower_in.is_set(), STARTUP_TIMEOUT_S,
                      f"robot {robot}: no subscriber")
            with session.liveliness().declare_token(f"{prefix}/alive/robot/{robot}"):
                _serve(inbox, end, lifetime)
        finally:
            if follower_sub is not None:
                follower_sub.undeclare()
            if lead_sub is not None:
                lead_sub.undeclare()
            for pub in pubs.values():
                pub.undeclare()


# --- the launcher --------------------------------------------------------------------------


def run_floor(n: int, ticks: int, warmup: int = 20, timeout: float = 120.0,
              queued: bool = False, one_put: bool = False, head_ahead: bool = False,
              pipelined: bool = False) -> dict[str, Any]:
    """Start the floor's world and N robots as processes, run it, stop them all."""
    prefix = f"bench/floor-{secrets.token_hex(4)}"
    endpoint = f"tcp/127.0.0.1:{free_listen_port()}"  # as fleet run: robots connect early
    sizes = message_sizes()
    common = ["-m", "bench.floor", "--prefix", prefix, "--n", str(n), "--endpoint", endpoint,
              *(["--queued"] if queued else []), *(["--one-put"] if one_put else []),
              *(["--head-ahead"] if head_ahead else []),
              *(["--pipelined"] if pipelined else [])]
    procs: list[subprocess.Popen] = []
    try:
        world = start([*common, "world", "--ticks", str(ticks), "--warmup", str(warmup),
                       "--sensor-bytes", str(sizes["sensor"]),
                       "--sensor-head-bytes", str(sizes["sensor_head"])],
                      stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(world)
        for j in range(1, n + 1):
            procs.append(start([*common, "robot", "--id", str(j), "--command-bytes",
                                str(sizes["command"]), "--lead-bytes", str(sizes["lead"]),
                                "--lifetime", str(timeout)]))
        out, err = world.communicate(timeout=timeout)
        if world.returncode != 0:
            raise RuntimeError(f"floor world exited with {world.returncode}: "
                               f"{err.decode(errors='replace')[-2000:]}")
        result = json.loads(out.decode().strip().splitlines()[-1])
        result["message_bytes"] = sizes
        result["queued"] = queued
        result["one_put"] = one_put
        result["head_ahead"] = head_ahead
        result["pipelined"] = pipelined
        return result
    finally:
        stop(procs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.floor", description=__doc__)
    p.add_argument("--prefix", required=True)
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--endpoint", required=True)
    p.add_argument("--queued", action="store_true",
                   help="callbacks queue to the main thread, as the fleet's processes did")
    p.add_argument("--one-put", action="store_true",
                   help="one publication per robot per tick: the follower hears the cmd")
    p.add_argument("--head-ahead", action="store_true",
                   help="the head's tick opens as soon as it answered the one before")
    p.add_argument("--pipelined", action="store_true",
                   help="the column pipelined: robot n at tick s - n in step s")
    sub = p.add_subparsers(dest="role", required=True)
    w = sub.add_parser("world")
    w.add_argument("--ticks", type=int, required=True)
    w.add_argument("--warmup", type=int, default=20)
    w.add_argument("--sensor-bytes", type=int, default=0)
    w.add_argument("--sensor-head-bytes", type=int, default=0)
    r = sub.add_parser("robot")
    r.add_argument("--id", type=int, required=True)
    r.add_argument("--command-bytes", type=int, default=0)
    r.add_argument("--lead-bytes", type=int, default=0)
    r.add_argument("--lifetime", type=float, default=120.0)
    args = p.parse_args(argv)
    die_with_parent()
    if args.role == "world":
        if args.pipelined:
            from bench.floor_pipelined import world_main as pipelined_world

            result = pipelined_world(args.prefix, args.n, args.ticks, args.warmup,
                                     args.endpoint, args.sensor_bytes, args.sensor_head_bytes)
        else:
            result = world_main(args.prefix, args.n, args.ticks, args.warmup, args.endpoint,
                                args.sensor_bytes, args.sensor_head_bytes, args.queued,
                                head_ahead=args.head_ahead)
        if not all(math.isfinite(x) and x > 0 for x in result["tick_s"]):
            print("non-positive tick time", file=sys.stderr)
            return 1
        print(json.dumps(result))
    else:
        robot_main(args.prefix, args.n, args.id, args.endpoint, args.command_bytes,
                   args.lead_bytes, args.lifetime, args.queued, args.one_put)
    return 0


if __name__ == "__main__":
    sys.exit(main())
