"""`fleet status`: the live processes of a run (liveliness) and the world's view of each
robot (its status queryable): last tick, last error, link counters."""

from __future__ import annotations

import json
import queue
from pathlib import Path
from typing import Any

from fleet.node.inbox import stoppable_session
from fleet.node.session import OBSERVER_OPEN_S, SessionOptions, make_config
from fleet.wire.keys import Keys


def query_status(run_id: str, options: SessionOptions, timeout: float = 1.0
                 ) -> dict[str, Any]:
    """Ask the network: which processes of the run are alive, and what the world says."""
    keys = Keys(run_id)
    with stoppable_session(queue.SimpleQueue(), make_config(options), OBSERVER_OPEN_S
                           ) as session:
        alive = sorted(str(reply.ok.key_expr).removeprefix(f"{keys.prefix}/alive/")
                       for reply in session.liveliness().get(keys.alive_all(), timeout=timeout)
                       if reply.ok is not None)
        world: dict[str, Any] | None = None
        for reply in session.get(keys.status(), timeout=timeout):
            if reply.ok is not None:
                world = json.loads(reply.ok.payload.to_bytes())
    return {"run_id": run_id, "alive": alive, "world": world}


def run_info(run_dir: Path) -> dict[str, Any]:
    """What `fleet run` wrote about how to reach its run (run id, endpoint, mode)."""
    path = Path(run_dir) / "run.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: not a run folder of `fleet run` (no run.json)")
    return json.loads(path.read_text())


def format_status(status: dict[str, Any]) -> str:
    lines = [f"run {status['run_id']}: alive {', '.join(status['alive']) or 'nothing'}"]
    world = status["world"]
    if world is None:
        lines.append("world: no answer (not running, or not reachable)")
        return "\n".join(lines)
    if world.get("busy"):
        lines.append("world: busy, ask again")
        return "\n".join(lines)
    lines.append(f"world: tick {world['tick']}/{world['ticks']} (t = {world['t']:g} s, "
                 f"{world['clock']}, {'running' if world['running'] else 'not running'})")
    lines.append(f"{'robot':>5} {'alive':>5} {'barrier':>7} {'last tick':>9}  "
                 f"links (received/sent)  last error")
    for robot, info in world["robots"].items():
        links = ", ".join(f"{name} {c.get('received', 0)}/{c.get('sent', 0)}"
                          for name, c in info["links"].items())
        last = info["last_command_tick"]
        # The world's own complaint about the robot, then what the robot reported itself
        # (e.g. an axis that dropped out of closed loop, by its DBC error name).
        errors = [e for e in (info["last_error"], info.get("robot_error", "")) if e]
        lines.append(f"{robot:>5} {'yes' if info['alive'] else 'NO':>5} "
                     f"{'yes' if info['in_barrier'] else 'no':>7} "
                     f"{'-' if last is None else last:>9}  {links or '-'}  "
                     f"{'; '.join(errors) or '-'}")
    return "\n".join(lines)
