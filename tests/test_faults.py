"""Each fault model acts as specified, reproducibly, and its config is validated."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.faults import (
    FaultPlan,
    FaultyLink,
    GilbertElliott,
    LinkFaultSpec,
    ProcessFault,
    SensorFaults,
    SensorFaultSpec,
    build_link,
    build_sensor,
    fault_event,
    rng_for,
)

DT = 0.01
WHERE = "configs/x.yaml"
ROOT = Path(__file__).resolve().parents[1]


def within_binomial(count: int, n: int, p: float, sigmas: float = 6.0) -> bool:
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1.0 - p))


def link(spec: LinkFaultSpec, seed: int = 1, name: str = "sensor/2") -> FaultyLink:
    return FaultyLink(spec, rng_for(seed, name), name)


def run_ticks(lk: FaultyLink, n: int, extra_ticks: int = 0) -> list[tuple[int, list[object]]]:
    """Offer message k at tick k for k < n; return (tick, due payloads) for every tick."""
    out = []
    for k in range(n + extra_ticks):
        if k < n:
            lk.offer(k, k * DT)
        out.append((k, lk.due(k * DT)))
    return out


def drain(lk: FaultyLink) -> list[tuple[float, object]]:
    """Every remaining (delivery time, payload), via next_due."""
    out = []
    while (t := lk.next_due()) is not None:
        out.extend((t, p) for p in lk.due(t))
    return out


def lost_flags(lk: FaultyLink, n: int) -> list[bool]:
    """Offer n messages one tick apart; True where a message was lost (any cause)."""
    flags = []
    for k in range(n):
        before = lk.offered - lk.delivered - lk.pending
        lk.offer(k, k * DT)
        lk.due(k * DT + 1e3)  # drain everything so pending stays 0
        flags.append(lk.offered - lk.delivered - lk.pending - before > 0)
    return flags


def runs_of_true(flags: list[bool]) -> list[int]:
    runs, current = [], 0
    for f in flags:
        if f:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    if current:
        runs.append(current)
    return runs


# --- delay and lockstep timing -----------------------------------------------------------


def test_50ms_delay_at_10ms_ticks_arrives_exactly_5_ticks_later() -> None:
    lk = link(LinkFaultSpec(delay=0.05))
    for tick, payloads in run_ticks(lk, 200, extra_ticks=10):
        assert payloads == ([tick - 5] if 5 <= tick < 205 else []), tick
    assert lk.stats()["delivered"] == 200


def test_delay_from_0_1_is_due_at_15_times_dt() -> None:
    lk = link(LinkFaultSpec(delay=0.05))
    lk.offer("x", 0.1)
    assert lk.due(14 * 0.01) == []
    assert lk.due(15 * 0.01) == ["x"]


@settings(max_examples=300, deadline=None)
@given(k=st.integers(0, 1_000_000), m=st.integers(0, 200),
       dt=st.sampled_from([0.01, 0.001, 0.005, 0.02, 0.1, 1 / 60]) | st.floats(1e-3, 0.1))
def test_delay_of_m_ticks_is_due_exactly_m_ticks_later(k: int, m: int, dt: float) -> None:
    lk = link(LinkFaultSpec(delay=m * dt))
    lk.offer("x", k * dt)
    if m > 0:
        assert lk.due((k + m - 1) * dt) == []
    assert lk.due((k + m) * dt) == ["x"]


@settings(max_examples=100, deadline=None)
@given(payloads=st.lists(st.integers(), max_size=30),
       steps=st.lists(st.integers(0, 5), min_size=30, max_size=30))
def test_all_zero_spec_is_transparent(payloads: list[int], steps: list[int]) -> None:
    lk = link(LinkFaultSpec())
    assert LinkFaultSpec().is_transparent
    tick = 0
    for payload, step in zip(payloads, steps, strict=False):
        tick += step
        lk.offer(payload, tick * DT)
        assert lk.due(tick * DT) == [payload]
    stats = lk.stats()
    assert stats["offered"] == stats["delivered"] == len(payloads)
    assert sum(v for k, v in stats.items() if k not in ("offered", "delivered")) == 0


def test_ties_come_out_in_offer_order() -> None:
    lk = link(LinkFaultSpec(delay=0.02))
    for i in range(5):
        lk.offer(i, 0.1)
    lk.offer("later", 0.1 + 1e-12)  # same nanosecond: a tie, after the others
    assert lk.due(0.12) == [0, 1, 2, 3, 4, "later"]


def test_next_due_is_exact_for_due() -> None:
    lk = link(LinkFaultSpec(delay=0.05, jitter=0.01))
    for k in range(50):
        lk.offer(k, k * DT)
    seen = []
    while (t := lk.next_due()) is not None:
        got = lk.due(t)
        assert got
        seen.extend(got)
    assert sorted(seen) == list(range(50))
    assert lk.next_due() is None


# --- jitter ------------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(delay=st.floats(0, 0.2), jitter=st.floats(0, 0.2), reorder=st.floats(0, 1),
       duplicate=st.floats(0, 1), seed=st.integers(0, 2**32))
def test_nothing_arrives_before_it_was_sent_plus_delay(
        delay: float, jitter: float, reorder: float, duplicate: float, seed: int) -> None:
    spec = LinkFaultSpec(delay=delay, jitter=jitter, reorder=reorder, reorder_delay=0.03,
                         duplicate=duplicate)
    lk = link(spec, seed)
    for k in range(100):
        lk.offer(k, k * DT)
    for t, k in drain(lk):
        assert t >= k * DT + delay - 1e-9


def test_jitter_spreads_delays_as_a_half_normal() -> None:
    jitter = 0.01
    lk = link(LinkFaultSpec(jitter=jitter))
    n = 20_000
    for k in range(n):
        lk.offer(k, float(k))  # 1 s apart: no overlap between messages
    extra = np.array([t - k for t, k in drain(lk)])
    assert extra.min() >= 0.0
    # Half-normal: mean sigma sqrt(2/pi), std sigma sqrt(1 - 2/pi).
    mean, std = jitter * math.sqrt(2 / math.pi), jitter * math.sqrt(1 - 2 / math.pi)
    assert abs(extra.mean() - mean) < 6 * std / math.sqrt(n)
    assert abs(extra.std() - std) < 0.05 * std


# --- loss --------------------------------------------------------------------------------


def test_bernoulli_loss_count_is_within_binomial_bounds() -> None:
    n, p = 20_000, 0.3
    lk = link(LinkFaultSpec(loss=p))
    delivered = sum(len(payloads) for _, payloads in run_ticks(lk, n))
    stats = lk.stats()
    assert within_binomial(stats["lost_random"], n, p)
    assert delivered == stats["delivered"] == n - stats["lost_random"]
    assert stats["lost_burst"] == stats["lost_partition"] == 0


def test_gilbert_elliott_gives_bursts_at_the_stationary_rate() -> None:
    ge = GilbertElliott(p_good_to_bad=0.05, p_bad_to_good=0.25, loss_good=0.0, loss_bad=1.0)
    n = 50_000
    lk = link(LinkFaultSpec(burst=ge))
    flags = lost_flags(lk, n)
    runs = runs_of_true(flags)
    assert lk.stats()["lost_burst"] == sum(flags)
    # Sojourns in "bad" are geometric: mean 1/0.25 = 4, std sqrt(0.75)/0.25 per burst.
    assert abs(np.mean(runs) - 4.0) < 6 * (math.sqrt(0.75) / 0.25) / math.sqrt(len(runs))
    assert ge.stationary_loss == pytest.approx(0.05 / 0.30)
    # The chain is correlated (lambda = 0.7), so the rate's variance is (1+l)/(1-l) larger.
    lam = 1 - 0.05 - 0.25
    var = ge.p_bad * (1 - ge.p_bad) * (1 + lam) / (1 - lam) / n
    assert abs(sum(flags) / n - ge.stationary_loss) < 6 * math.sqrt(var)
    # Independent loss at the same rate would give runs of mean 1 / (1 - 1/6) = 1.2.
    bernoulli_runs = runs_of_true(lost_flags(link(LinkFaultSpec(loss=1 / 6), 9), n))
    assert np.mean(bernoulli_runs) < 1.4 < 3.0 < np.mean(runs)


def test_gilbert_elliott_with_lossy_good_state() -> None:
    ge = GilbertElliott(p_good_to_bad=0.1, p_bad_to_good=0.4, loss_good=0.02, loss_bad=0.5)
    n = 50_000
    flags = lost_flags(link(LinkFaultSpec(burst=ge)), n)
    assert ge.stationary_loss == pytest.approx(0.2 * 0.5 + 0.8 * 0.02)
    assert abs(sum(flags) / n - ge.stationary_loss) < 0.02


# --- duplication and reordering ----------------------------------------------------------


def test_duplication_within_binomial_bounds_and_the_copy_arrives() -> None:
    n, p = 20_000, 0.2
    lk = link(LinkFaultSpec(duplicate=p))
    ticks = run_ticks(lk, n)
    assert within_binomial(lk.duplicated, n, p)
    doubled = [payloads for _, payloads in ticks if len(payloads) == 2]
    assert len(doubled) == lk.duplicated
    assert all(a == b for a, b in doubled)
    assert lk.delivered == n + lk.duplicated


def test_reordering_delivers_out_of_order() -> None:
    n, p = 5_000, 0.1
    lk = link(LinkFaultSpec(reorder=p, reorder_delay=0.035))
    ticks = run_ticks(lk, n, extra_ticks=10)
    lateness = [tick - k for tick, payloads in ticks for k in payloads]
    # Held back 35 ms: due at the first tick after k + 3.5, so at k + 4; all others at k.
    assert set(lateness) == {0, 4}
    assert lateness.count(4) == lk.reordered
    assert within_binomial(lk.reordered, n, p)
    order = [k for _, payloads in ticks for k in payloads]
    assert sorted(order) == list(range(n))
    inversions = sum(1 for a, b in zip(order, order[1:], strict=False) if a > b)
    assert inversions > 0.5 * lk.reordered


# --- partitions --------------------------------------------------------------------------


def test_partition_passes_nothing_inside_and_everything_outside() -> None:
    lk = link(LinkFaultSpec(partitions=((0.3, 0.6), (1.0, math.inf))))
    delivered = {x for _, payloads in run_ticks(lk, 150) for x in payloads}
    inside = set(range(30, 60)) | set(range(100, 150))
    assert delivered == set(range(150)) - inside
    assert lk.lost_partition == len(inside)


def test_message_in_flight_when_a_partition_starts_still_arrives() -> None:
    lk = link(LinkFaultSpec(delay=0.05, partitions=((0.1, 0.2),)))
    got = {k: payloads for k, payloads in run_ticks(lk, 30, extra_ticks=5)}
    assert got[14] == [9]  # sent at 0.09, before the window, due inside it
    assert all(got[k] == [] for k in range(15, 25))
    assert got[25] == [20]  # t_end is exclusive


# --- determinism and independence --------------------------------------------------------

FULL = LinkFaultSpec(delay=0.02, jitter=0.01, loss=0.1, duplicate=0.1, reorder=0.1,
                     reorder_delay=0.03, partitions=((1.0, 1.5),),
                     burst=GilbertElliott(0.02, 0.3))


def test_same_seed_gives_identical_outcomes() -> None:
    a, b = link(FULL, 42), link(FULL, 42)
    assert run_ticks(a, 3000, 10) == run_ticks(b, 3000, 10)
    assert a.stats() == b.stats()
    assert run_ticks(link(FULL, 43), 3000, 10) != run_ticks(link(FULL, 42), 3000, 10)


def test_changing_one_probability_does_not_shift_other_decisions() -> None:
    base = lost_flags(link(LinkFaultSpec(loss=0.3), 5), 5000)
    more = lost_flags(link(LinkFaultSpec(loss=0.3, duplicate=0.5, reorder=0.5,
                                         reorder_delay=0.1, jitter=0.1), 5), 5000)
    assert base == more


def test_different_link_names_give_independent_streams() -> None:
    n, p = 20_000, 0.3
    a = lost_flags(link(LinkFaultSpec(loss=p), 7, "sensor/1"), n)
    b = lost_flags(link(LinkFaultSpec(loss=p), 7, "sensor/2"), n)
    both = sum(x and y for x, y in zip(a, b, strict=True))
    assert a != b
    assert within_binomial(both, n, p * p)


def test_rng_for_is_stable_across_processes_and_hash_seeds() -> None:
    here = rng_for(3, "lead/1->2").random(4).tolist()
    code = ("import json; from fleet.faults import rng_for; "
            "print(json.dumps(rng_for(3, 'lead/1->2').random(4).tolist()))")
    for hash_seed in ("0", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True,
                             capture_output=True, text=True).stdout
        assert json.loads(out) == here
    assert rng_for(3, "lead/1->2").random() != rng_for(4, "lead/1->2").random()


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
def test_rng_for_rejects_bad_seeds(seed: object) -> None:
    with pytest.raises(ValueError, match="seed"):
        rng_for(seed, "x")  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(loss=st.floats(0, 1), duplicate=st.floats(0, 1), reorder=st.floats(0, 1),
       jitter=st.floats(0, 0.05), p_gb=st.floats(0, 1), p_bg=st.floats(0, 1),
       seed=st.integers(0, 2**32))
def test_counters_balance(loss: float, duplicate: float, reorder: float, jitter: float,
                          p_gb: float, p_bg: float, seed: int) -> None:
    spec = LinkFaultSpec(loss=loss, duplicate=duplicate, reorder=reorder, reorder_delay=0.02,
                         jitter=jitter, burst=GilbertElliott(p_gb, p_bg),
                         partitions=((0.5, 0.7),))
    lk = link(spec, seed)
    ticks = run_ticks(lk, 200)
    rest = drain(lk)
    s = lk.stats()
    lost = s["lost_random"] + s["lost_burst"] + s["lost_partition"]
    assert s["offered"] == 200
    assert s["delivered"] == sum(len(p) for _, p in ticks) + len(rest)
    assert s["delivered"] == s["offered"] - lost + s["duplicated"]
    assert s["lost_partition"] == 20
    assert [t for t, _ in rest] == sorted(t for t, _ in rest)


# --- config validation -------------------------------------------------------------------


@pytest.mark.parametrize(("entry", "message"), [
    ({"loss": 1.5}, "configs/x.yaml: faults.links[0].loss: must be in [0, 1], got 1.5"),
    ({"duplicate": -0.1}, "faults.links[0].duplicate: must be in [0, 1]"),
    ({"reorder": float("nan"), "reorder_delay": 0.1}, "faults.links[0].reorder: must be finite"),
    ({"delay": -0.01}, "faults.links[0].delay: must be a finite number >= 0"),
    ({"jitter": "fast"}, "faults.links[0].jitter: must be a number or an expression"),
    ({"jitter": "1/0"}, "faults.links[0].jitter: must be a number or an expression such as "
                        "sqrt(2): division by zero, got '1/0'"),
    ({"loss": True}, "faults.links[0].loss: must be a number, got True"),
    ({"lose": 0.1}, "faults.links[0].lose: unknown key (did you mean 'loss'?)"),
    ({"partitions": [[2.0, 1.0]]}, "faults.links[0].partitions[0]: t_end must be > t_start"),
    ({"partitions": [[1.0, 1.0]]}, "faults.links[0].partitions[0]: t_end must be > t_start"),
    ({"partitions": [[1.0]]}, "faults.links[0].partitions[0]: must be a [t_start, t_end] pair"),
    ({"partitions": [[-1.0, 1.0]]}, "faults.links[0].partitions[0][0]: must be a finite"),
    ({"partitions": 3}, "faults.links[0].partitions: must be a list"),
    ({"reorder": 0.2}, "faults.links[0].reorder_delay: must be > 0 when reorder > 0"),
    ({"burst": {"p_good_to_bad": 0.1}}, "faults.links[0].burst.p_bad_to_good: required"),
    ({"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 2}},
     "faults.links[0].burst.p_bad_to_good: must be in [0, 1], got 2"),
    ({"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.2, "loss_bda": 1}},
     "faults.links[0].burst.loss_bda: unknown key"),
    ({"burst": 0.3}, "faults.links[0].burst: must be a mapping, got 0.3"),
])
def test_link_config_errors_name_the_key(entry: dict, message: str) -> None:
    with pytest.raises(ValueError) as info:
        FaultPlan.from_mapping({"links": [{"match": "sensor/*", **entry}]}, WHERE)
    assert message in str(info.value)
    assert str(info.value).startswith(WHERE + ": ")


def test_link_spec_from_mapping_alone() -> None:
    spec = LinkFaultSpec.from_mapping({"delay": 0.05, "partitions": [[1, 2]]}, WHERE)
    assert spec == LinkFaultSpec(delay=0.05, partitions=((1.0, 2.0),))
    with pytest.raises(ValueError, match=r"^configs/x.yaml: loss: must be in \[0, 1\], got 7$"):
        LinkFaultSpec.from_mapping({"loss": 7}, WHERE)
    assert LinkFaultSpec.from_mapping({"delay": "50e-3", "loss": None}, WHERE).delay == 0.05


@pytest.mark.parametrize(("plan", "message"), [
    ([], "faults: must be a mapping, got []"),
    ({"link": []}, "faults.link: unknown key (did you mean 'links'?)"),
    ({"links": {"match": "x"}}, "faults.links: must be a list"),
    ({"links": [{"loss": 0.1}]}, "faults.links[0].match: required key missing"),
    ({"links": [{"match": ""}]}, "faults.links[0].match: must be a non-empty string"),
    ({"links": [None]}, "faults.links[0]: must be a mapping, got None"),
    ({"sensors": [{"bias": {"l": 1}}]}, "faults.sensors[0].robot: required key missing"),
    ({"sensors": [{"robot": 0}]}, "faults.sensors[0].robot: must be a robot id >= 1"),
    ({"sensors": [{"robot": "2"}]}, "faults.sensors[0].robot: must be a robot id"),
    ({"sensors": [{"robot": 2, "bias": {"x": 1}}]}, "faults.sensors[0].bias.x: unknown key"),
    ({"sensors": [{"robot": 2, "noise_std": {"psi": -1}}]},
     "faults.sensors[0].noise_std.psi: must be a finite number >= 0"),
    ({"sensors": [{"robot": 2, "bias": {"l": math.inf}}]},
     "faults.sensors[0].bias.l: must be finite"),
    ({"sensors": [{"robot": 2, "dropout": 3}]}, "faults.sensors[0].dropout: must be in [0, 1]"),
    ({"sensors": [{"robot": 2, "outages": [[5, 4]]}]},
     "faults.sensors[0].outages[0]: t_end must be > t_start, got [5, 4]"),
    ({"sensors": [{"robot": 2, "frozen": [[5, 4]]}]}, "faults.sensors[0].frozen[0]: t_end"),
    ({"sensors": [{"robot": 2, "dorpout": 0.1}]}, "faults.sensors[0].dorpout: unknown key"),
    ({"processes": [{"target": "robot:2"}]}, "faults.processes[0].kill_at: required key"),
    ({"processes": [{"kill_at": 1}]}, "faults.processes[0].target: required key"),
    ({"processes": [{"target": "robot2", "kill_at": 1}]},
     "faults.processes[0].target: must be \"world\" or \"robot:<id>\""),
    ({"processes": [{"target": "robot:0", "kill_at": 1}]}, "faults.processes[0].target"),
    ({"processes": [{"target": "world", "kill_at": -1}]}, "faults.processes[0].kill_at"),
    ({"processes": [{"target": "world", "kill_at": 2, "restart_at": 2}]},
     "faults.processes[0].restart_at: must be > kill_at (2.0), got 2"),
    ({"processes": [{"target": "world", "kill_at": 2, "restrat_at": 3}]},
     "faults.processes[0].restrat_at: unknown key (did you mean 'restart_at'?)"),
    ({"processes": [{"target": "robot:2", "kill_at": 1, "restart_at": 3},
                    {"target": "robot:2", "kill_at": 2}]},
     "faults.processes[1].kill_at: overlaps processes[0]"),
    ({"processes": [{"target": "robot:2", "kill_at": 5},
                    {"target": "robot:2", "kill_at": 1, "restart_at": 6}]},
     "faults.processes[1].kill_at: overlaps processes[0]"),
])
def test_plan_config_errors_name_the_key(plan: object, message: str) -> None:
    with pytest.raises(ValueError) as info:
        FaultPlan.from_mapping(plan, WHERE)
    assert message in str(info.value)
    assert str(info.value).startswith(WHERE + ": ")


def test_plan_parses_and_first_match_wins() -> None:
    plan = FaultPlan.from_mapping({
        "links": [
            {"match": "lead/1->2", "delay": 0.1},
            {"match": "lead/*", "loss": 0.5},
            {"match": "sensor/[23]", "jitter": 0.01},
        ],
        "sensors": [{"robot": 3, "bias": {"psi": 0.1}}, {"robot": "*", "dropout": 0.2}],
        "processes": [{"target": "robot:02", "kill_at": 1, "restart_at": 2},
                      {"target": "robot:2", "kill_at": 2.0},
                      {"target": "world", "kill_at": 10}],
    }, WHERE)
    assert plan.spec_for("lead/1->2") == LinkFaultSpec(delay=0.1)
    assert plan.spec_for("lead/2->3") == LinkFaultSpec(loss=0.5)
    assert plan.spec_for("sensor/2") == LinkFaultSpec(jitter=0.01)
    assert plan.spec_for("sensor/4") is None
    assert plan.spec_for("cmd/2") is None
    assert plan.sensor_spec_for(3) == SensorFaultSpec(bias=(0.0, 0.1, 0.0))
    assert plan.sensor_spec_for(1) == SensorFaultSpec(dropout=0.2)
    assert [p.target for p in plan.processes] == ["robot:2", "robot:2", "world"]
    assert [p.robot_id for p in plan.processes] == [2, 2, None]
    assert plan.processes[1].restart_at is None
    assert isinstance(build_link(plan, "lead/1->2", 1), FaultyLink)
    assert build_link(plan, "can/1", 1) is None
    assert isinstance(build_sensor(plan, 1, 1), SensorFaults)


@pytest.mark.parametrize("empty", [None, {}, {"links": None, "sensors": [], "processes": None}])
def test_empty_plan(empty: object) -> None:
    plan = FaultPlan.from_mapping(empty, WHERE)
    assert plan == FaultPlan()
    assert plan.spec_for("sensor/1") is None
    assert plan.sensor_spec_for(1) is None


# --- sensor faults -----------------------------------------------------------------------

READING = (1.0, 0.2, -0.1)


def sensor(spec: SensorFaultSpec, seed: int = 1) -> SensorFaults:
    return SensorFaults(spec, rng_for(seed, "sensor-faults/2"))


def test_no_sensor_faults_is_transparent() -> None:
    sf = sensor(SensorFaultSpec())
    assert all(sf.apply(READING, k * DT) == READING for k in range(100))
    assert sf.apply(None, 1.0) is None


def test_bias_shifts_and_noise_spreads() -> None:
    spec = SensorFaultSpec.from_mapping(
        {"bias": {"l": 0.5, "beta": -0.05}, "noise_std": {"psi": 0.02}}, WHERE)
    assert spec.bias == (0.5, 0.0, -0.05) and spec.noise_std == (0.0, 0.02, 0.0)
    sf = sensor(spec)
    n = 10_000
    out = np.array([sf.apply(READING, k * DT) for k in range(n)])
    assert np.allclose(out[:, 0], 1.5) and np.allclose(out[:, 2], -0.15)
    assert abs(out[:, 1].mean() - 0.2) < 6 * 0.02 / math.sqrt(n)
    assert abs(out[:, 1].std() - 0.02) < 0.05 * 0.02


def test_dropout_rate_within_binomial_bounds() -> None:
    n, p = 20_000, 0.15
    sf = sensor(SensorFaultSpec(dropout=p))
    nones = sum(sf.apply(READING, k * DT) is None for k in range(n))
    assert nones == sf.dropped
    assert within_binomial(nones, n, p)


def test_outage_gives_none_inside_the_window_only() -> None:
    sf = sensor(SensorFaultSpec(outages=((0.5, 1.0),)))
    out = [sf.apply(READING, k * DT) for k in range(150)]
    assert all(out[k] is None for k in range(50, 100))
    assert all(out[k] == READING for k in [*range(50), *range(100, 150)])
    assert sf.outage == 50


def test_frozen_repeats_the_last_reading_from_before_the_window() -> None:
    sf = sensor(SensorFaultSpec(noise_std=(0.1, 0.1, 0.1), frozen=((0.5, 1.0),)))
    out = [sf.apply((k * 0.01, 0.0, 0.0), k * DT) for k in range(150)]
    assert all(out[k] == out[49] for k in range(50, 100))
    assert len(set(out[:50])) == 50 and out[100] != out[49]
    assert sf.stale == 50 and sf.fresh == 100


def test_frozen_after_a_dropout_repeats_the_last_published_reading() -> None:
    sf = sensor(SensorFaultSpec(outages=((0.4, 0.5),), frozen=((0.5, 0.7),)))
    out = [sf.apply((float(k), 0.0, 0.0), k * DT) for k in range(80)]
    assert all(out[k] == (39.0, 0.0, 0.0) for k in range(50, 70))


def test_frozen_with_nothing_before_gives_none() -> None:
    sf = sensor(SensorFaultSpec(frozen=((0.0, 0.1),)))
    assert [sf.apply(READING, k * DT) for k in range(12)] == [None] * 10 + [READING] * 2
    assert sf.frozen_no_data == 10


@settings(max_examples=40, deadline=None)
@given(dropout=st.floats(0, 1), seed=st.integers(0, 2**32),
       inputs=st.lists(st.booleans(), min_size=1, max_size=200))
def test_sensor_counters_balance_and_seed_reproduces(
        dropout: float, seed: int, inputs: list[bool]) -> None:
    spec = SensorFaultSpec(dropout=dropout, noise_std=(0.1, 0.0, 0.0),
                           outages=((0.3, 0.4),), frozen=((0.6, 0.9),))
    a, b = sensor(spec, seed), sensor(spec, seed)
    for k, present in enumerate(inputs):
        reading = READING if present else None
        assert a.apply(reading, k * DT) == b.apply(reading, k * DT)
    s = a.stats()
    assert s == b.stats()
    assert s["calls"] == len(inputs) == sum(v for key, v in s.items() if key != "calls")


def test_sensor_spec_accepts_sequences_and_rejects_bad_values() -> None:
    assert SensorFaultSpec(bias=[1, 2, 3]).bias == (1.0, 2.0, 3.0)  # type: ignore[arg-type]
    assert SensorFaultSpec.from_mapping({"bias": [1, "pi", 3]}, WHERE).bias == (
        1.0, math.pi, 3.0)
    with pytest.raises(ValueError, match=r"^configs/x.yaml: noise_std\[0\]: must be a finite"):
        SensorFaultSpec.from_mapping({"noise_std": [-1.0, 0.0, 0.0]}, WHERE)
    with pytest.raises(ValueError, match="bias: must be a mapping with keys l, psi, beta"):
        SensorFaultSpec.from_mapping({"bias": [1.0, 2.0]}, WHERE)


# --- process faults and events -----------------------------------------------------------


def test_process_fault_direct_construction_validates() -> None:
    assert ProcessFault("robot:07", 1.0, 2.0) == ProcessFault("robot:7", 1, 2)
    assert ProcessFault("world", 3.0).down_until == math.inf
    with pytest.raises(ValueError, match="restart_at: must be > kill_at"):
        ProcessFault("world", 3.0, 1.0)
    with pytest.raises(ValueError, match="target"):
        ProcessFault("robot:-1", 3.0)


def test_fault_event_is_a_flat_serialisable_record() -> None:
    event = fault_event(np.float64(1.25), "kill", "robot:2", restart_at=np.float64(3.0),
                        signal="SIGKILL")
    assert event == {"t": 1.25, "kind": "kill", "target": "robot:2",
                     "params": {"restart_at": 3.0, "signal": "SIGKILL"}}
    assert type(event["t"]) is float and type(event["params"]["restart_at"]) is float
    json.dumps(event)
    assert fault_event(0, "partition_start", "sensor/2")["params"] == {}
