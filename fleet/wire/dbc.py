"""The DBC as a whole: a run's ``can.dbc`` for every node id, and the value tables' names.

Why: ``fleet/odrive.dbc`` is the one template (node 0, names without a prefix). A DBC tool
looks frames up by their full 11-bit id, so a log with nodes 0..5 decodes only with a
database that lists every node's messages. Like ODrive's own generator, :func:`run_database`
emits each template message once per node as ``Axis<N>_<Message>`` with the node id in the
frame id (``N << 5 | cmd``) and the sender/receiver ``ODrive_Axis<N>``; the value tables
(axis state, errors, modes) come along with every signal.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from os import PathLike
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Node

from fleet.wire.can_codec import CMD_HEARTBEAT, MAX_NODE_ID, arbitration_id, load_database

TEMPLATE_NODE = "ODrive_Axis0"
HOST_NODE = "Master"


def _axis_node(node_id: int) -> str:
    return f"ODrive_Axis{node_id}"


def _for_node(template: Message, node_id: int) -> Message:
    """One template message re-addressed to ``node_id`` (a deep copy: signals, choices)."""
    msg = copy.deepcopy(template)
    msg.frame_id = arbitration_id(node_id, template.frame_id)
    msg.name = f"Axis{node_id}_{template.name}"
    rename = {TEMPLATE_NODE: _axis_node(node_id)}
    msg.senders[:] = [rename.get(s, s) for s in msg.senders]
    for signal in msg.signals:
        signal.receivers[:] = [rename.get(r, r) for r in signal.receivers]
    return msg


def run_database(node_ids: Iterable[int]) -> Database:
    """The template's messages for each node id (sorted, deduplicated), as one database."""
    nodes = sorted(set(node_ids))
    for node in nodes:
        if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node <= MAX_NODE_ID:
            raise ValueError(f"node id must be an int in 0..{MAX_NODE_ID}, got {node!r}")
    template = load_database()
    messages = [_for_node(m, node) for node in nodes for m in template.messages]
    db = Database(messages=messages,
                  nodes=[Node(HOST_NODE)] + [Node(_axis_node(n)) for n in nodes],
                  version="")
    db.refresh()
    return db


def write_run_dbc(path: str | PathLike[str], node_ids: Iterable[int]) -> Path:
    """Write :func:`run_database` as a DBC file; returns the path."""
    out = Path(path)
    out.write_text(run_database(node_ids).as_dbc_string(), encoding="utf-8")
    return out


# ---------------------------------------------------------------------------------------------
# Names from the value tables
# ---------------------------------------------------------------------------------------------


def _choices(cmd_id: int, signal: str) -> dict[int, str]:
    sig = load_database().get_message_by_frame_id(cmd_id).get_signal_by_name(signal)
    return {int(k): str(v) for k, v in (sig.choices or {}).items()}


def state_name(state: int) -> str:
    """``Axis_State`` by its value-table name (``IDLE``, ``CLOSED_LOOP_CONTROL``...)."""
    return _choices(CMD_HEARTBEAT, "Axis_State").get(int(state), f"STATE_{int(state)}")


def error_names(axis_error: int) -> list[str]:
    """Each set bit of ``Axis_Error`` by its value-table name (hex for a bit not in it).

    The field is a bit set while a DBC value table maps whole values, so the bits are looked
    up one at a time; 0 is ``[]``.
    """
    table = _choices(CMD_HEARTBEAT, "Axis_Error")
    value = int(axis_error)
    return [table.get(1 << bit, f"0x{1 << bit:X}") for bit in range(32) if value >> bit & 1]


def error_bit(name: str) -> int:
    """The ``Axis_Error`` bit of a value-table name; ValueError naming the known ones."""
    table = {v: k for k, v in _choices(CMD_HEARTBEAT, "Axis_Error").items() if k}
    if name not in table:
        raise ValueError(f"unknown ODrive error {name!r}; one of {', '.join(sorted(table))}")
    return table[name]


def load_run_dbc(path: str | PathLike[str]) -> Database:
    """A run's ``can.dbc`` back, strict as any DBC tool would read it."""
    db = cantools.database.load_file(str(path), database_format="dbc")
    assert isinstance(db, Database)  # a DBC file is a CAN database
    return db
