"""CAN frames over real Zenoh: a property round trip, and malformed frames in a live run."""

from __future__ import annotations

import json
import math
import queue
import struct
import subprocess
import time
from pathlib import Path

import can
import numpy as np
import pytest
import zenoh
from fleet_helpers import ROOT, fleet_cmd, wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.node.session import SessionOptions, free_loopback_port, make_config
from fleet.wire.can_codec import (
    arbitration_id,
    decode_frame,
    encode_set_input_vel,
    pack_frame,
    unpack_frame,
)
from fleet.wire.contract import CanMsg, decode_can, encode_can
from fleet.wire.keys import Keys
from fleet.wire.wheels import body_velocity, rad_s_to_rev_s, rev_s_to_rad_s, wheel_speeds

PAPER_CAN = ROOT / "configs" / "paper_can.yaml"
FLOAT32_EPS = float(np.finfo(np.float32).eps)


@pytest.fixture(scope="module")
def zenoh_pair():
    """Two sessions on loopback: frames really cross a Zenoh link between them."""
    port = free_loopback_port()
    key = Keys(f"canwire{port}").can_tx(1)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(make_config(SessionOptions("peer", (), (f"tcp/127.0.0.1:{port}",)))) as a, \
            zenoh.open(make_config(SessionOptions("peer", (f"tcp/127.0.0.1:{port}",)))) as b, \
            b.declare_subscriber(key, lambda s: inbox.put(s.payload.to_bytes())), \
            a.declare_publisher(key) as pub:
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, "the subscriber never matched"
            time.sleep(0.01)
        yield key, pub, inbox


@settings(max_examples=60, deadline=None)
@given(v=st.floats(-1.4, 1.4), w=st.floats(-5.6, 5.6), r=st.floats(0.03, 0.3),
       track=st.floats(0.1, 1.0))
def test_encode_frame_bytes_over_zenoh_frame_decode_round_trips(zenoh_pair, v: float, w: float,
                                                                r: float, track: float) -> None:
    key, pub, inbox = zenoh_pair
    omega_l, omega_r = wheel_speeds(v, w, r, track)
    frames = (pack_frame(encode_set_input_vel(0, rad_s_to_rev_s(omega_l))),
              pack_frame(encode_set_input_vel(1, rad_s_to_rev_s(omega_r))))
    pub.put(encode_can(CanMsg(7, 0.07, frames, (v, w))))
    msg = decode_can(key, inbox.get(timeout=5))
    left, right = (decode_frame(unpack_frame(raw)).signals["Input_Vel"] for raw in msg.frames)
    v2, w2 = body_velocity(rev_s_to_rad_s(left), rev_s_to_rad_s(right), r, track)
    tol = 4 * FLOAT32_EPS * (abs(v) + abs(w) * track / 2 + 1e-9)
    assert abs(v2 - v) <= tol and abs(w2 - w) * track / 2 <= tol
    assert msg.sent == (v, w)


def _malformed_frames() -> dict[str, bytes]:
    vel = arbitration_id(2, 0x00D)
    return {
        "refused_bad_envelope": b"\x01\x02 not a frame",
        "refused_wrong_dlc": pack_frame(can.Message(arbitration_id=vel, data=b"\x00" * 4,
                                                    is_extended_id=False)),
        "refused_unknown_id": pack_frame(can.Message(arbitration_id=arbitration_id(2, 0x1F),
                                                     data=b"\x00" * 8, is_extended_id=False)),
        "refused_not_finite": pack_frame(can.Message(
            arbitration_id=vel, data=struct.pack("<ff", math.nan, 0.0), is_extended_id=False)),
        "refused_extended_id": pack_frame(can.Message(arbitration_id=vel, data=b"\x00" * 8,
                                                      is_extended_id=True)),
        "refused_velocity_out_of_range": pack_frame(encode_set_input_vel(2, 1e4)),
    }


def test_malformed_frames_are_refused_counted_and_the_world_keeps_running(
        tmp_path: Path) -> None:
    port = free_loopback_port()
    run_id, endpoint = f"canbad{port}", f"tcp/127.0.0.1:{port}"
    common = [str(PAPER_CAN), "--run-id", run_id, "--duration", "20"]
    out = tmp_path / "run"
    procs = [subprocess.Popen(fleet_cmd("world", *common, "--out", str(out), "--listen",
                                        endpoint), cwd=ROOT, stderr=subprocess.DEVNULL)]
    procs += [subprocess.Popen(fleet_cmd("robot", *common, "--id", str(k), "--connect",
                                         endpoint), cwd=ROOT, stderr=subprocess.DEVNULL)
              for k in (1, 2, 3)]
    bad = _malformed_frames()
    try:
        states = out / "states.csv"
        wait_until(lambda: states.exists() and states.stat().st_size > 2000, 60,
                   "the run to start ticking")
        keys = Keys(run_id)
        with zenoh.open(make_config(SessionOptions("peer", (endpoint,)))) as rogue, \
                rogue.declare_publisher(keys.can_tx(2)) as pub:
            for _ in range(20):
                pub.put(encode_can(CanMsg(0, 0.0, tuple(bad.values()))))
                pub.put(b"\x93garbage envelope")
        assert procs[0].wait(timeout=120) == 0
        for proc in procs[1:]:
            proc.wait(timeout=30)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["ticks_completed"] == 2000
    link = summary["links"]["can/2"]
    for reason in bad:
        assert link.get(reason, 0) > 0, (reason, json.dumps(link))
    assert link["invalid"] > 0  # the garbage envelopes
    assert summary["pairs"]["1->2"]["final_E"] < 1e-3  # robot 2 drove on, unharmed
