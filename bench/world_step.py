"""The world's per-tick numerics against a bare numpy floor, for M robots.

`sim_world.kinematics.unicycle_step` (eq. (2) integrated exactly: the chord form) and
`relative_measurements` (the sensor's true l, psi, beta) are timed next to inline floors
that do the same arithmetic with the fewest numpy calls, into preallocated buffers. Both
are timed in the same run, in alternating batches; each figure is the median per-call time
over the batches. The floors' results are checked against the project's.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sim_world.kinematics import relative_measurements, unicycle_step

TWO_PI = 2.0 * np.pi


class UnicycleFloor:
    """Exact unicycle step, x += v dt sinc(w dt / 2) cos(theta + w dt / 2) etc., in place."""

    def __init__(self, m: int) -> None:
        self.half = np.empty(m)
        self.mid = np.empty(m)
        self.tmp = np.empty(m)
        self.out = np.empty((m, 3))

    def __call__(self, poses: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float
                 ) -> np.ndarray:
        half, mid, tmp, out = self.half, self.mid, self.tmp, self.out
        np.multiply(w, 0.5 * dt / np.pi, out=tmp)
        chord = np.sinc(tmp)  # the one allocation: np.sinc takes no out=
        chord *= v
        chord *= dt
        np.multiply(w, 0.5 * dt, out=half)
        theta = poses[:, 2]
        np.add(theta, half, out=mid)
        np.cos(mid, out=tmp)
        np.multiply(chord, tmp, out=tmp)
        np.add(poses[:, 0], tmp, out=out[:, 0])
        np.sin(mid, out=tmp)
        np.multiply(chord, tmp, out=tmp)
        np.add(poses[:, 1], tmp, out=out[:, 1])
        np.multiply(w, dt, out=tmp)
        tmp += theta
        tmp += np.pi
        np.mod(tmp, TWO_PI, out=tmp)
        np.subtract(tmp, np.pi, out=out[:, 2])
        return out


class RelativeFloor:
    """The true (l, psi, beta) of each robot's leader (the column: leader = the robot ahead)."""

    def __init__(self, m: int) -> None:
        self.dx = np.empty(m - 1)
        self.dy = np.empty(m - 1)
        self.l = np.empty(m - 1)
        self.psi = np.empty(m - 1)
        self.beta = np.empty(m - 1)

    def __call__(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        dx, dy, l_ij, psi, beta = self.dx, self.dy, self.l, self.psi, self.beta
        np.subtract(poses[:-1, 0], poses[1:, 0], out=dx)  # leaders are a slice: no gather
        np.subtract(poses[:-1, 1], poses[1:, 1], out=dy)
        np.hypot(dx, dy, out=l_ij)
        np.arctan2(dy, dx, out=psi)
        for angle, base in ((psi, psi), (beta, poses[:-1, 2])):
            np.subtract(base, poses[1:, 2], out=angle)
            angle += np.pi
            np.mod(angle, TWO_PI, out=angle)
            angle -= np.pi
        return l_ij, psi, beta


def _time_pair(a: Callable[[], Any], b: Callable[[], Any], batches: int, min_batch_s: float
               ) -> tuple[float, float]:
    """Median per-call seconds of a and b, in alternating batches sized to ~min_batch_s."""
    calls = 1
    while True:  # size the batch on a
        t0 = time.perf_counter()
        for _ in range(calls):
            a()
        if time.perf_counter() - t0 >= min_batch_s or calls >= 1 << 20:
            break
        calls *= 2
    per_a: list[float] = []
    per_b: list[float] = []
    for _ in range(batches):
        for fn, into in ((a, per_a), (b, per_b)):
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            into.append((time.perf_counter() - t0) / calls)
    return statistics.median(per_a), statistics.median(per_b)


def bench_world_step(m: int, batches: int = 7, min_batch_s: float = 0.02, seed: int = 0
                     ) -> dict[str, Any]:
    """unicycle_step and relative_measurements vs their numpy floors at M robots."""
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(-50, 50, m), rng.uniform(-50, 50, m),
                             rng.uniform(-np.pi, np.pi, m)])
    v = rng.uniform(0.0, 1.0, m)
    w = rng.uniform(-1.0, 1.0, m)
    w[::7] = 0.0  # straight-line robots: the sinc branch at w = 0
    dt = 0.01
    leaders = np.arange(0, m - 1)
    followers = np.arange(1, m)
    step_floor = UnicycleFloor(m)
    rel_floor = RelativeFloor(m)

    ours, floor = unicycle_step(poses, v, w, dt), step_floor(poses, v, w, dt)
    step_err = float(np.max(np.abs(ours - floor)))
    rel_ours, rel_flr = relative_measurements(poses, leaders, followers), rel_floor(poses)
    rel_err = float(max(np.max(np.abs(x - y)) for x, y in zip(rel_ours, rel_flr)))
    if step_err > 1e-9 or rel_err > 1e-9:
        raise AssertionError(f"floor disagrees with the project: {step_err}, {rel_err}")

    step_s, step_floor_s = _time_pair(lambda: unicycle_step(poses, v, w, dt),
                                      lambda: step_floor(poses, v, w, dt), batches, min_batch_s)
    rel_s, rel_floor_s = _time_pair(lambda: relative_measurements(poses, leaders, followers),
                                    lambda: rel_floor(poses), batches, min_batch_s)
    return {"m": m,
            "unicycle_step_s": step_s, "unicycle_floor_s": step_floor_s,
            "unicycle_ratio": step_s / step_floor_s, "unicycle_max_abs_diff": step_err,
            "relative_measurements_s": rel_s, "relative_floor_s": rel_floor_s,
            "relative_ratio": rel_s / rel_floor_s, "relative_max_abs_diff": rel_err}


def _column_of(m: int, template: Any) -> Any:
    """A parsed 3-robot column config grown to M robots by copying its last follower (past
    32 robots the default CAN node ids leave 0..63 and the reader refuses the config; the
    numerics do not care)."""
    import dataclasses

    follower = template.robots[-1]
    robots = [template.robots[0]] + [
        dataclasses.replace(follower, id=j, pose=(-(j - 1) * 1.0, 0.0, 0.0),
                            a=1.0 + 2.0 * (j - 2) / m)
        for j in range(2, m + 1)]
    return dataclasses.replace(template, robots=tuple(robots))


def bench_backend_tick(m: int, batches: int = 5, min_batch_s: float = 0.02) -> dict[str, Any]:
    """The world's whole step per tick at M robots, as the shell drives it: the array path
    (`SimWorld.sense_arrays`, the rows' `tolist()` the sensor side makes each robot's
    message from, `SimWorld.actuate_arrays` with the ellipse saturation, from the held
    command arrays), against both numpy floors, in one run. Beside it, for scale: the dict
    path (`sense` + `actuate`, one Python object per robot, what the shell used before), and
    the array path plus the rows the shell makes each tick (`truth`, `formation_errors` and
    `TickRows.of`, their one conversion for the CSV rows and the truth message; the CSV
    writing itself is `bench.costs.world_record_us`). Best effort: a failure is reported,
    not raised."""
    try:
        from bench.fleet_runs import column_config
        from fleet.runfolder.writer import TickRows
        from fleet.scenario.config import parse_config
        from sim_world.backend import SimWorld

        config = _column_of(m, parse_config(column_config(3), "<bench column>"))
        worlds = {name: SimWorld(config) for name in ("arrays", "dicts", "rows", "check")}
        commands = {r: (0.3, 0.01) for r in worlds["arrays"].robot_ids}
        held_v, held_w = np.full(m, 0.3), np.full(m, 0.01)
        state = {"arrays": 0, "dicts": 0, "rows": 0}

        def arrays(name: str = "arrays") -> None:
            world, k = worlds[name], state[name]
            sensed = world.sense_arrays(k, k * 0.01)
            sensed.l.tolist(), sensed.psi.tolist(), sensed.beta.tolist()
            world.actuate_arrays(held_v, held_w, 0.01)
            state[name] = k + 1

        def dicts() -> None:
            world, k = worlds["dicts"], state["dicts"]
            world.sense(k, k * 0.01)
            world.actuate(commands, 0.01)
            state["dicts"] = k + 1

        def rows() -> None:
            world, k = worlds["rows"], state["rows"]
            sensed = world.sense_arrays(k, k * 0.01)
            sensed.l.tolist(), sensed.psi.tolist(), sensed.beta.tolist()
            poses, errors = world.truth(), world.formation_errors()
            TickRows.of(poses, world.actuate_arrays(held_v, held_w, 0.01), errors)
            state["rows"] = k + 1

        # The two paths are one world: the same readings and poses, number for number.
        check = worlds["check"]
        for k in range(3):
            sensed = check.sense_arrays(k, k * 0.01)
            readings = worlds["dicts"].sense(k, k * 0.01)
            if [readings[r] for r in check.robot_ids[1:]] != [
                    (k, k * 0.01, *row) for row in zip(sensed.l.tolist(), sensed.psi.tolist(),
                                                        sensed.beta.tolist())]:
                raise AssertionError("SimWorld.sense and sense_arrays disagree")
            check.actuate_arrays(held_v, held_w, 0.01)
            worlds["dicts"].actuate(commands, 0.01)
            if not np.array_equal(check.truth(), worlds["dicts"].truth()):
                raise AssertionError("SimWorld.actuate and actuate_arrays disagree")

        floor_step, floor_rel = UnicycleFloor(m), RelativeFloor(m)
        poses = worlds["arrays"].truth()
        v, w = np.full(m, 0.3), np.full(m, 0.01)

        def floor() -> None:
            floor_rel(poses)
            floor_step(poses, v, w, 0.01)

        tick_s, floor_s = _time_pair(arrays, floor, batches, min_batch_s)
        dict_s, floor_s2 = _time_pair(dicts, floor, batches, min_batch_s)
        rows_s, floor_s3 = _time_pair(rows, floor, batches, min_batch_s)
        floor_s = statistics.median([floor_s, floor_s2, floor_s3])
        return {"m": m, "backend_tick_s": tick_s, "numpy_floor_s": floor_s,
                "ratio": tick_s / floor_s,
                "dict_tick_s": dict_s, "dict_ratio": dict_s / floor_s,
                "with_rows_s": rows_s, "with_rows_ratio": rows_s / floor_s}
    except Exception as exc:
        return {"m": m, "error": f"{type(exc).__name__}: {exc}"}


def main() -> None:
    """`python -m bench.world_step`: the world's tick at M = 10 .. 10 000, ratios to the
    numpy floor side by side (goal of issue 14: the array path within 2x at M = 10 000)."""
    print(f"{'M':>6} {'floor us':>10} {'arrays us':>10} {'ratio':>6} {'dicts us':>10} "
          f"{'ratio':>6} {'+rows us':>10} {'ratio':>6}")
    for m in (10, 100, 1000, 10000):
        b = bench_backend_tick(m)
        if "error" in b:
            print(f"{m:>6} error: {b['error']}")
            continue
        print(f"{m:>6} {1e6 * b['numpy_floor_s']:>10.1f} {1e6 * b['backend_tick_s']:>10.1f} "
              f"{b['ratio']:>6.2f} {1e6 * b['dict_tick_s']:>10.1f} {b['dict_ratio']:>6.2f} "
              f"{1e6 * b['with_rows_s']:>10.1f} {b['with_rows_ratio']:>6.2f}")
    print("arrays = sense_arrays + the rows' tolist() + actuate_arrays (saturation): what the "
          "shell calls per tick;\ndicts = sense + actuate (one object per robot, the path "
          "before); +rows = arrays plus truth, formation_errors and TickRows.of (their "
          "rows for the CSVs and the truth message)")


if __name__ == "__main__":
    main()
