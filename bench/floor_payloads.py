"""The bare-Zenoh floor's payloads (`bench.floor`): msgpack maps of the fleet's own sizes."""

from __future__ import annotations

from typing import Any

import msgpack


def _pad_to(body: dict[str, Any], size: int) -> bytes:
    """msgpack `body`, with a ``pad`` bin field if needed to reach `size` bytes."""
    raw = msgpack.packb(body, use_bin_type=True)
    if len(raw) >= size:
        return raw
    pad = max(0, size - len(raw) - 6)  # key "pad" (4 bytes) + bin8 header (2 bytes)
    padded = msgpack.packb({**body, "pad": b"\0" * pad}, use_bin_type=True)
    return padded


def sensor_payload(tick: int, t: float, head: bool, size: int) -> bytes:
    readings = [] if head else [[tick, t, 1.0, 0.01, 0.02]]
    return _pad_to({"schema": 1, "tick": tick, "t": t, "lead_expected": not head,
                    "readings": readings}, size)


def command_payload(tick: int, t: float, size: int, sent: bool) -> bytes:
    body: dict[str, Any] = {"schema": 1, "tick": tick, "t": t,
                            "commands": [[tick, t, 0.3, 0.01]]}
    if sent:
        body["sent"] = [0.3, 0.01]
    return _pad_to(body, size)


def fleet_message_sizes() -> dict[str, Any]:
    """Encoded sizes of the fleet's own sensor and command messages at a typical tick,
    read from `fleet.wire.contract` (best effort: the schema evolves; None where it failed)."""
    out: dict[str, Any] = {"sensor_follower": None, "sensor_head": None, "command": None,
                           "lead": None}
    try:
        from fleet.wire import contract as c

        k, t = 1234, 12.34
        reading = c.Reading(k, t, 1.0, 0.01, 0.02)
        out["sensor_follower"] = len(c.encode_sensor(c.SensorMsg(k, t, (reading,), True)))
        out["sensor_head"] = len(c.encode_sensor(c.SensorMsg(k, t, (), False)))
        command = c.Command(k, t, 0.3, 0.01)
        out["command"] = len(c.encode_command(c.CommandMsg(k, t, (command,), (0.3, 0.01))))
        out["lead"] = len(c.encode_command(c.CommandMsg(k, t, (command,))))
    except Exception as exc:  # a schema change must not break the benchmark
        out["error"] = f"{type(exc).__name__}: {exc}"
    return out


def message_sizes() -> dict[str, int]:
    """The floor's payload sizes: the fleet's own sizes where known, else the floor's."""
    fleet = fleet_message_sizes()
    own = {"sensor": len(sensor_payload(1234, 12.34, False, 0)),
           "sensor_head": len(sensor_payload(1234, 12.34, True, 0)),
           "command": len(command_payload(1234, 12.34, 0, sent=True)),
           "lead": len(command_payload(1234, 12.34, 0, sent=False))}
    return {"sensor": max(own["sensor"], fleet.get("sensor_follower") or 0),
            "sensor_head": max(own["sensor_head"], fleet.get("sensor_head") or 0),
            "command": max(own["command"], fleet.get("command") or 0),
            "lead": max(own["lead"], fleet.get("lead") or 0)}
