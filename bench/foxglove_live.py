"""Does the live Foxglove viewer slow the lockstep run? `python -m bench.foxglove_live`.

Runs the paper scenario (lockstep) as a user does, ``python -m fleet run paper``, in three
modes, interleaved, `repeats` times each: without the viewer, with ``--live`` and no client,
and with ``--live`` and a WebSocket client (the `websockets` package, subprotocol
``foxglove.sdk.v1``) subscribed to every channel. Prints the world's tick wall time (mean,
p50, p99 from summary.json's ``tick_wall_ms``), the simulation's wall time, its ratio to
the run without the viewer, and what the client received. Figures, not a pass/fail: the
machine is shared.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.procs import ROOT

MODES = ("off", "live, no client", "live + client")


async def _client(port: int, stop: threading.Event, counts: dict[str, int]) -> None:
    import websockets
    from websockets.typing import Subprotocol

    deadline = time.monotonic() + 60
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}",
                                          subprotocols=[Subprotocol("foxglove.sdk.v1")],
                                          open_timeout=2)
            break
        except (OSError, websockets.InvalidHandshake):
            if stop.is_set() or time.monotonic() > deadline:
                return
            await asyncio.sleep(0.05)
    async with ws:
        while not stop.is_set():
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except asyncio.TimeoutError:
                continue
            except websockets.ConnectionClosed:
                return
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in op["channels"]]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[0] == 0x01:
                counts["messages"] = counts.get("messages", 0) + 1
                counts["bytes"] = counts.get("bytes", 0) + len(frame)
                struct.unpack_from("<IQ", frame, 1)


def one_run(mode: str, duration: float, out: Path) -> dict[str, float]:
    from fleet.node.session import free_loopback_port

    port = free_loopback_port()
    args = [sys.executable, "-m", "fleet", "run", "paper", "--duration", str(duration),
            "--out", str(out), "--quiet", "--no-figures"]
    if mode != "off":
        args += ["--live", str(port)]
    stop, counts = threading.Event(), dict[str, int]()
    client = None
    if mode == "live + client":
        client = threading.Thread(target=lambda: asyncio.run(_client(port, stop, counts)))
        client.start()
    try:
        subprocess.run(args, cwd=ROOT, check=True, capture_output=True, timeout=600)
    finally:
        stop.set()
        if client is not None:
            client.join(10)
    summary = json.loads((out / "summary.json").read_text())
    ticks = summary["tick_wall_ms"]
    return {"mean": ticks["mean"], "p50": ticks["p50"], "p99": ticks["p99"],
            "sim_s": summary["wall_time_s"]["simulation"],
            "messages": counts.get("messages", 0), "bytes": counts.get("bytes", 0)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated s per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per mode")
    args = parser.parse_args(argv)
    results: dict[str, list[dict[str, float]]] = {m: [] for m in MODES}
    with tempfile.TemporaryDirectory() as tmp:
        for n in range(args.repeats):
            for mode in MODES:
                results[mode].append(one_run(mode, args.duration, Path(tmp) / f"{n}-{len(mode)}"))
    base = statistics.median(r["sim_s"] for r in results["off"])
    ticks = int(args.duration / 0.01)
    print(f"paper, lockstep, {ticks} ticks, {args.repeats} runs per mode (medians)")
    print(f"{'mode':<17} {'tick mean ms':>12} {'p50':>7} {'p99':>7} {'sim wall s':>10} "
          f"{'x off':>6} {'client msgs':>11}")
    for mode in MODES:
        rows = results[mode]
        med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        print(f"{mode:<17} {med['mean']:12.3f} {med['p50']:7.3f} {med['p99']:7.3f} "
              f"{med['sim_s']:10.3f} {med['sim_s'] / base:6.3f} {int(med['messages']):>11}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
