"""``python -m bench``: run every benchmark, print a table, write JSON.

``--quick`` runs the smallest sizes only, with few ticks (a smoke run, not a measurement).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.costs import robot_hop_us, thread_handoff_us, world_record_us
from bench.fleet_runs import (
    column16,
    compare_topologies,
    fleet_lockstep_tick,
    paper_end_to_end,
    realtime_100,
    realtime_at_scale,
    topology_table,
)
from bench.floor import run_floor
from bench.floor_payloads import fleet_message_sizes
from bench.goals import goal_table
from bench.procs import ROOT
from bench.world_step import bench_backend_tick, bench_world_step

DEFAULT_JSON = ROOT / "bench" / "results.json"


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0..100), linear interpolation between closest ranks."""
    ordered = sorted(values)
    if not ordered:
        return math.nan
    pos = (len(ordered) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version
        zenoh_version = version("eclipse-zenoh")
    except Exception:
        zenoh_version = "unknown"
    import msgpack
    import numpy
    return {"nproc": os.cpu_count(), "cpu_model": cpu, "python": platform.python_version(),
            "zenoh": zenoh_version, "numpy": numpy.__version__,
            "msgpack": ".".join(map(str, msgpack.version)), "platform": platform.platform()}


# --- the parts -----------------------------------------------------------------------------


def lockstep(sizes: list[int], reps: int, floor_ticks: int, fleet_duration: float,
             work: Path, log: Any, baseline: Path | None = None) -> list[dict[str, Any]]:
    """Floor and fleet at each N, interleaved: floor, queued floor, one-put floor, one-put
    floor pipelined (the fleet's own pattern), fleet, (the baseline tree's fleet), floor,
    ..."""
    floors: dict[int, list[dict[str, Any]]] = {n: [] for n in sizes}
    queued: dict[int, list[dict[str, Any]]] = {n: [] for n in sizes}
    one_put: dict[int, list[dict[str, Any]]] = {n: [] for n in sizes}
    pipelined: dict[int, list[dict[str, Any]]] = {n: [] for n in sizes}
    fleets: dict[int, list[dict[str, Any]]] = {n: [] for n in sizes}
    befores: dict[int, list[dict[str, Any]]] = {n: [] for n in sizes}
    warmup = max(5, min(50, floor_ticks // 10))
    for rep in range(reps):
        for n in sizes:
            log(f"lockstep N={n} rep {rep + 1}/{reps}: floor")
            floors[n].append(run_floor(n, floor_ticks, warmup=warmup))
            log(f"lockstep N={n} rep {rep + 1}/{reps}: floor, queued")
            queued[n].append(run_floor(n, floor_ticks, warmup=warmup, queued=True))
            log(f"lockstep N={n} rep {rep + 1}/{reps}: floor, one put")
            one_put[n].append(run_floor(n, floor_ticks, warmup=warmup, one_put=True))
            log(f"lockstep N={n} rep {rep + 1}/{reps}: floor, one put, pipelined")
            pipelined[n].append(run_floor(n, floor_ticks, warmup=warmup, one_put=True,
                                          pipelined=True))
            log(f"lockstep N={n} rep {rep + 1}/{reps}: fleet")
            fleets[n].append(fleet_lockstep_tick(n, fleet_duration, work))
            if baseline is not None:
                log(f"lockstep N={n} rep {rep + 1}/{reps}: fleet of {baseline}")
                befores[n].append(fleet_lockstep_tick(n, fleet_duration, work, root=baseline))
    def floor_stats(runs: list[dict[str, Any]]) -> dict[str, Any]:
        ticks = [x for run in runs for x in run["tick_s"]]
        return {"runs": len(runs), "ticks": len(ticks),
                "p50_ms": 1e3 * percentile(ticks, 50), "p99_ms": 1e3 * percentile(ticks, 99),
                "mean_ms": 1e3 * sum(r["elapsed_s"] for r in runs) / len(ticks),
                "startup_s": statistics.median(r["startup_s"] for r in runs),
                "message_bytes": runs[0]["message_bytes"]}

    out = []
    for n in sizes:
        floor, floor_q = floor_stats(floors[n]), floor_stats(queued[n])
        floor_one, floor_own = floor_stats(one_put[n]), floor_stats(pipelined[n])
        floor_mean = floor["mean_ms"] / 1e3
        fleet_mean = (sum(r["simulation_s"] for r in fleets[n])
                      / sum(r["ticks"] for r in fleets[n]))
        before_mean = (sum(r["simulation_s"] for r in befores[n])
                       / sum(r["ticks"] for r in befores[n])) if befores[n] else None
        paired = [fl["mean_tick_s"] / (fr["elapsed_s"] / fr["ticks"])
                  for fr, fl in zip(floors[n], fleets[n])]
        out.append({
            "n": n,
            "floor": floor,
            "floor_queued": floor_q,
            "fleet": {"runs": len(fleets[n]), "ticks": sum(r["ticks"] for r in fleets[n]),
                      "mean_ms": 1e3 * fleet_mean,
                      # the world's tick-to-tick wall times (summary tick_wall_ms), median
                      # over the runs
                      "p50_ms": _median_of(fleets[n], "p50_tick_s"),
                      "p99_ms": _median_of(fleets[n], "p99_tick_s"),
                      "startup_s": statistics.median(r["startup_s"] for r in fleets[n]),
                      "tick_timeouts": sum(r["tick_timeouts"] for r in fleets[n])},
            "ratio_fleet_over_floor_mean": fleet_mean / floor_mean,
            "ratio_fleet_over_floor_queued_mean": fleet_mean / (floor_q["mean_ms"] / 1e3),
            "floor_one_put": floor_one,
            "ratio_fleet_over_floor_one_put_mean": fleet_mean / (floor_one["mean_ms"] / 1e3),
            "floor_pipelined": floor_own,
            "ratio_fleet_over_floor_pipelined_mean": fleet_mean / (floor_own["mean_ms"] / 1e3),
            "baseline_mean_ms": None if before_mean is None else 1e3 * before_mean,
            "ratio_baseline_over_floor_mean": (None if before_mean is None
                                               else before_mean / floor_mean),
            "ratio_per_pair": paired,
        })
    return out


def _median_of(runs: list[dict[str, Any]], key: str) -> float | None:
    values = [r[key] for r in runs if r.get(key) is not None]
    return 1e3 * statistics.median(values) if values else None


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def cpu_per_tick(n: int, work: Path, log: Any, short: int = 200, long: int = 1000
                 ) -> dict[str, Any]:
    """CPU seconds per tick of every process (floor, fleet) at N robots, by difference:
    (CPU of a long run - CPU of a short run) / (ticks long - ticks short), so that start-up
    and teardown cancel. CPU from getrusage(RUSAGE_CHILDREN) (every waited-for descendant)."""
    out: dict[str, Any] = {"n": n}
    for kind in ("floor", "fleet"):
        runs = []
        for ticks in (short, long):
            log(f"CPU per tick N={n}: {kind}, {ticks} ticks")
            c0 = _children_cpu_s()
            if kind == "floor":
                r = run_floor(n, ticks, warmup=10)
                wall, done = r["elapsed_s"], r["ticks"] + 10
            else:
                r = fleet_lockstep_tick(n, ticks * 0.01, work)
                wall, done = r["simulation_s"], r["ticks"]
            runs.append((_children_cpu_s() - c0, done, wall / r["ticks"]))
        (cpu0, k0, _), (cpu1, k1, wall_tick) = runs
        cpu_tick = (cpu1 - cpu0) / (k1 - k0)
        out[kind] = {"cpu_ms_per_tick": 1e3 * cpu_tick, "wall_ms_per_tick": 1e3 * wall_tick,
                     "cores_busy": cpu_tick / wall_tick}
    return out


def run_all(quick: bool, work: Path, log: Any, baseline: Path | None = None
            ) -> dict[str, Any]:
    t0 = time.perf_counter()
    results: dict[str, Any] = {"meta": {**machine(), "quick": quick,
                                        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                        "fleet_message_bytes": fleet_message_sizes(),
                                        "loadavg_start": list(os.getloadavg())}}
    if quick:
        results["lockstep"] = lockstep([3], reps=1, floor_ticks=50, fleet_duration=0.5,
                                       work=work, log=log)
    else:
        results["lockstep"] = lockstep([3, 10, 20], reps=2, floor_ticks=1000,
                                       fleet_duration=5.0, work=work, log=log,
                                       baseline=baseline)
        log("lockstep, 16-robot column, the default topology, 3 runs")
        results["column16"] = column16(work)
        results["topologies"] = compare_topologies(16, 2, 5.0, work, log)
    results["cpu_per_tick"] = ([] if quick else
                               [cpu_per_tick(3, work, log, 200, 3000),
                                cpu_per_tick(20, work, log, 200, 1500)])
    log("paper scenario end to end")
    results["paper"] = paper_end_to_end(work, duration=1.0 if quick else None)
    sizes = [10] if quick else [10, 100, 1000, 10000]
    log(f"world step M={sizes}")
    results["world_step"] = [bench_world_step(m, batches=3 if quick else 7) for m in sizes]
    results["world_backend_tick"] = [bench_backend_tick(m, batches=3 if quick else 5)
                                     for m in sizes]
    log("in-process Python costs")
    results["costs"] = {"robot_hop": robot_hop_us(1000 if quick else 5000),
                        "world_record": [world_record_us(n, 200 if quick else 1000)
                                         for n in ([3] if quick else [3, 10, 20])],
                        "thread_handoff": thread_handoff_us(300 if quick else 2000)}
    rt_sizes = [3] if quick else [10, 20, 50]
    results["realtime"] = []
    for n in rt_sizes:
        log(f"realtime N={n}")
        results["realtime"].append(realtime_at_scale(n, 1.0 if quick else 4.0, work))
    if not quick:
        results["realtime100"] = realtime_100(work, log)
    # Not in --quick: the smoke run has a time budget, and bench.physics has its own --quick.
    if not quick and importlib.util.find_spec("mujoco") is not None:
        from bench import physics

        log("physics world")
        results["physics"] = physics.run(work, quick)
    results["meta"]["bench_wall_s"] = time.perf_counter() - t0
    results["meta"]["loadavg_end"] = list(os.getloadavg())
    return results


# --- the table -----------------------------------------------------------------------------


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _load(values: list[float]) -> str:
    return "/".join(f"{x:.2f}" for x in values)


def _p50_p99(fleet: dict[str, Any]) -> str:
    if fleet.get("p50_ms") is None:
        return "n/a"
    return f"{fleet['p50_ms']:.3f}/{fleet['p99_ms']:.3f}"


def table(results: dict[str, Any]) -> str:
    m = results["meta"]
    lines = [f"machine: {m['nproc']} vCPU, {m['cpu_model']}; Python {m['python']}, "
             f"zenoh {m['zenoh']}, numpy {m['numpy']}{'  (QUICK)' if m['quick'] else ''}",
             "",
             "1-2. lockstep tick, ms (floor: bare Zenoh, same processes/keys/sizes; "
             "fleet: python -m fleet run)",
             f"{'N':>4} {'floor p50':>10} {'floor p99':>10} {'floor mean':>11} "
             f"{'+queue p50':>11} {'+queue mean':>12} "
             f"{'fleet mean':>11} {'fleet p50/p99':>14} {'fleet/floor':>12} {'fleet/+queue':>13}"]
    for row in results["lockstep"]:
        f, q, g = row["floor"], row["floor_queued"], row["fleet"]
        lines.append(f"{row['n']:>4} {_ms(f['p50_ms']):>10} {_ms(f['p99_ms']):>10} "
                     f"{_ms(f['mean_ms']):>11} {_ms(q['p50_ms']):>11} {_ms(q['mean_ms']):>12} "
                     f"{_ms(g['mean_ms']):>11} {_p50_p99(g):>14} "
                     f"{row['ratio_fleet_over_floor_mean']:>11.2f}x "
                     f"{row['ratio_fleet_over_floor_queued_mean']:>12.2f}x")
    lines.append("   fleet p50/p99: the world's tick-to-tick wall times (summary tick_wall_ms); "
                 "the ratios are mean over mean")
    lines.append("   +queue: the floor with the fleet's callback -> SimpleQueue -> main-thread "
                 "hand-off per message")
    lines.append("   one-put floor (the fleet's pattern since issue 14: the follower hears the "
                 "leader's cmd), mean ms / fleet over it / baseline fleet mean ms, over the floor: "
                 + "; ".join(f"N={r['n']} {r['floor_one_put']['mean_ms']:.3f} / "
                             f"{r['ratio_fleet_over_floor_one_put_mean']:.2f}x / "
                             f"{_ms(r.get('baseline_mean_ms'))}"
                             + ("" if r.get("ratio_baseline_over_floor_mean") is None else
                                f", {r['ratio_baseline_over_floor_mean']:.2f}x")
                             for r in results["lockstep"] if "floor_one_put" in r))
    lines.append("   own-pattern floor (one put, the column pipelined: robot n at tick s - n in "
                 "step s, the fleet's lockstep in a kinematic world since issue 14), mean ms / "
                 "fleet over it: "
                 + "; ".join(f"N={r['n']} {r['floor_pipelined']['mean_ms']:.3f} / "
                             f"{r['ratio_fleet_over_floor_pipelined_mean']:.2f}x"
                             for r in results["lockstep"] if "floor_pipelined" in r))
    if results["cpu_per_tick"]:
        lines += ["", "   CPU per tick, all processes (long run - short run), ms: "
                  + "; ".join(f"N={c['n']} floor {c['floor']['cpu_ms_per_tick']:.2f} "
                              f"({c['floor']['cores_busy']:.2f} cores), fleet "
                              f"{c['fleet']['cpu_ms_per_tick']:.2f} "
                              f"({c['fleet']['cores_busy']:.2f} cores)"
                              for c in results["cpu_per_tick"])]
    p = results["paper"]
    lines += ["", "3. paper scenario end to end (python -m fleet run configs/paper.yaml "
                  "--quiet, figures on), s",
              f"   ticks {p['ticks']}: total {p['total_s']:.2f} = start-up {p['startup_s']:.2f}"
              f" + simulation {p['simulation_s']:.2f} + rest {p['rest_s']:.2f} "
              "(launch and imports, teardown, writing, figures)",
              f"   for scale: `fleet report` (figures alone, own start-up) "
              f"{p['figures_redraw_s']:.2f}; bare `python -c pass` {p['python_start_s']:.3f}"]
    lines += ["", "4. world step per call, us (project vs inline numpy floor)",
              f"{'M':>6} {'unicycle':>10} {'floor':>10} {'ratio':>7} "
              f"{'rel_meas':>10} {'floor':>10} {'ratio':>7} {'SimWorld tick':>14} {'ratio':>7}"]
    backend = {b["m"]: b for b in results["world_backend_tick"]}
    for w in results["world_step"]:
        b = backend.get(w["m"], {})
        bt = f"{1e6 * b['backend_tick_s']:.1f}" if "backend_tick_s" in b else "error"
        br = f"{b['ratio']:.2f}" if "ratio" in b else "-"
        lines.append(f"{w['m']:>6} {1e6 * w['unicycle_step_s']:>10.1f} "
                     f"{1e6 * w['unicycle_floor_s']:>10.1f} {w['unicycle_ratio']:>7.2f} "
                     f"{1e6 * w['relative_measurements_s']:>10.1f} "
                     f"{1e6 * w['relative_floor_s']:>10.1f} {w['relative_ratio']:>7.2f} "
                     f"{bt:>14} {br:>7}")
    lines.append("   SimWorld tick = what the shell calls each tick: sense_arrays + the readings' "
                 "tolist() + actuate_arrays (with saturation), vs both numpy floors")
    extra = [f"M={b['m']} {b['dict_ratio']:.2f}x / {b['with_rows_ratio']:.2f}x"
             for b in results["world_backend_tick"] if "dict_ratio" in b and "with_rows_ratio" in b]
    if extra:
        lines.append("   same run, over the floors: the per-robot dict path / the array path + the "
                     "tick's ground-truth rows: " + ", ".join(extra))
    c = results["costs"]
    hop = c["robot_hop"]
    rec = ", ".join(f"N={r['n']} {r['record_us']:.0f}" for r in c["world_record"]
                    if "record_us" in r) or "error"
    lines += ["", "in-process Python costs, us (no Zenoh; explain the fleet/floor gap)",
              f"   robot per hop: fleet {hop.get('fleet_us', math.nan):.1f} vs floor "
              f"{hop['floor_us']:.1f}; world errors+CSV per tick: {rec}; "
              f"queue hand-off p50 {c['thread_handoff']['p50_us']:.0f} "
              f"p99 {c['thread_handoff']['p99_us']:.0f}"]
    lines += ["", "5. real time (--clock realtime), dt = 0.02 s",
              f"{'N':>4} {'ticks':>6} {'late %':>7} {'worst %':>8} {'RSS/robot MiB':>14} "
              f"{'fleet CPU cores':>16} {'CPU total s':>12} {'startup s':>10} "
              f"{'cmd->alive s':>13}"]
    for r in results["realtime"]:
        lines.append(f"{r['n']:>4} {r['ticks']:>6} {r['late_pct']:>7.2f} "
                     f"{r['worst_robot_late_pct']:>8.2f} {r['rss_per_robot_mib']:>14.1f} "
                     f"{r['cpu_cores_during_simulation']:>16.2f} {r['cpu_total_s']:>12.2f} "
                     f"{r['startup_s']:>10.2f} {_s(r.get('command_to_all_alive_s')):>13}")
    lines.append(f"   (of {m['nproc']} cores; CPU cores = utime+stime of every fleet process "
                 "over the simulation / its wall time; startup = summary wall_time_s.startup,"
                 " from the world's session open; cmd->alive = from the command, by "
                 "events.jsonl)")
    if results.get("topologies"):
        lines += ["", *topology_table(results["topologies"], 0.01)]
    r100 = results.get("realtime100")
    if r100 and "error" not in r100:
        lines += ["", f"7. realtime, 100 robots, dt = {r100['dt']:g} s, through the router: "
                      f"{r100['late_pct']:.2f} % late (worst robot "
                      f"{r100['worst_robot_late_pct']:.2f} %), command -> all alive "
                      f"{_s(r100.get('command_to_all_alive_s'))} s, start-up "
                      f"{r100['startup_s']:.2f} s, {r100['rss_per_robot_mib']:.1f} MiB per robot,"
                      f" {r100['cpu_cores_during_simulation']:.2f} cores"]
    elif r100:
        lines += ["", f"7. realtime, 100 robots through the router: {r100['error']}"]
    lines += ["", goal_table(results)]
    if "physics" in results:
        from bench import physics

        lines.append("\n" + physics.table(results["physics"]))
    lines.append(f"\nbenchmark wall time: {m['bench_wall_s']:.1f} s; load average (1, 5, 15 min)"
                 f" at start {_load(m['loadavg_start'])}, at end {_load(m['loadavg_end'])}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    p.add_argument("--quick", action="store_true", help="smallest sizes, few ticks")
    p.add_argument("--json", type=Path, default=DEFAULT_JSON, help="where to write results")
    p.add_argument("--keep", action="store_true", help="keep the run folders (printed)")
    p.add_argument("--baseline", type=Path, default=None,
                   help="a checkout of an older tree: its fleet runs beside this one's")
    args = p.parse_args(argv)

    def log(message: str) -> None:
        print(f"[bench] {message}", file=sys.stderr, flush=True)

    work = Path(tempfile.mkdtemp(prefix="bench-"))
    try:
        results = run_all(args.quick, work, log, args.baseline)
    finally:
        if args.keep:
            log(f"run folders kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(table(results))
    print(f"\nJSON: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
