"""The real fleet, run as a user runs it: ``python -m fleet run CFG ...`` as a subprocess.

Scenario files for N robots are generated here: a straight column, the head on a constant
trajectory, every follower 1 m behind its leader (its desired separation d = 1 m), the speed
bounds a rising down the column so that Theorem 1 (a_i < min{a_j, d_j b_j}, strict) holds
for every pair.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import time
from pathlib import Path
from typing import Any

import yaml

from bench.procs import ROOT, cmdline, cpu_seconds, descendants, rss_kib, start, stop

HEAD_A = 0.5
FOLLOWER_A0 = 1.0  # robot 2; each further follower a step more, so a_leader < a_follower
A_STEP = 0.05  # the step up to 40 robots; for more, steps that keep every a below 3 < d b
B = 4.0
D = 1.0


def column_config(n: int, *, dt: float = 0.01, duration: float = 5.0,
                  clock: str = "lockstep", name: str | None = None,
                  zenoh_mode: str = "auto", topology: str = "auto") -> dict[str, Any]:
    """An N-robot column scenario as a YAML-ready mapping (see configs/paper.yaml)."""
    if n < 2:
        raise ValueError(f"a column needs at least 2 robots, got {n}")
    step = min(A_STEP, 2.0 / n)
    robots: list[dict[str, Any]] = [{
        "id": 1, "pose": [0.0, 0.0, 0.0], "a": HEAD_A, "b": B,
        "trajectory": {"kind": "constant", "v": 0.3, "w": 0.0},
    }]
    for j in range(2, n + 1):
        robots.append({"id": j, "pose": [-(j - 1) * D, 0.0, 0.0],
                       "a": FOLLOWER_A0 + step * (j - 2), "b": B, "d": D,
                       "noise": {"l": 0.0, "psi": 0.0, "beta": 0.0}})
    return {"name": name or f"bench-column-{n}", "seed": 0, "clock": clock, "dt": dt,
            "duration": duration, "controller": "paper",
            # (no topology key when auto: an older tree, `--baseline`, knows none)
            "zenoh": {"mode": zenoh_mode, **({} if topology == "auto" else
                                             {"topology": topology})},
            "robots": robots}


def write_column_config(path: Path, n: int, **kwargs: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(column_config(n, **kwargs), sort_keys=False))
    return path


FIRST_ROWS_BYTES = 256  # states.csv past its header: ticks are being recorded


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def command_to_all_alive(out_dir: Path, t0_wall: float) -> float | None:
    """Seconds from the command (wall clock `t0_wall`) to the last ``robot_joined`` event of
    the world's events.jsonl; None if the events are not there (best effort)."""
    try:
        lines = (out_dir / "events.jsonl").read_text().splitlines()
        joined = [e["wall"] for e in map(json.loads, lines)
                  if e.get("kind") == "robot_joined" and "wall" in e]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return max(joined) - t0_wall if joined else None


def _read_summary(out_dir: Path) -> dict[str, Any]:
    path = out_dir / "summary.json"
    if not path.exists():
        raise RuntimeError(f"no summary.json in {out_dir} (see {out_dir / 'logs'})")
    return json.loads(path.read_text())


def run_fleet_cli(config: Path, out_dir: Path, extra: list[str], timeout: float,
                  root: Path = ROOT) -> tuple[float, dict[str, Any]]:
    """``python -m fleet run CONFIG --out OUT_DIR --quiet EXTRA``: (wall s, summary)."""
    proc: subprocess.Popen | None = None
    try:
        t0 = time.perf_counter()
        proc = start(["-m", "fleet", "run", str(config), "--out", str(out_dir), "--quiet",
                      *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, root=root)
        out, err = proc.communicate(timeout=timeout)
        wall = time.perf_counter() - t0
    finally:
        if proc is not None:
            stop([proc])
    if proc.returncode != 0:
        # The run folder goes with the bench's work folder: keep the failed process's last
        # log lines in the figure, where they can still be read.
        tails = [f"{log.name}: {' | '.join(log.read_text(errors='replace').splitlines()[-3:])}"
                 for log in sorted((out_dir / "logs").glob("*.log"))
                 if log.stem in (out + err).decode(errors="replace")]
        raise RuntimeError(f"fleet run {config} exited with {proc.returncode}: "
                           f"{(out + err).decode(errors='replace')[-2000:]}"
                           + "".join(f"\n{t}" for t in tails))
    return wall, _read_summary(out_dir)


def fleet_lockstep_tick(n: int, duration: float, work: Path, timeout: float = 300.0,
                        root: Path = ROOT, topology: str | None = None) -> dict[str, Any]:
    """The fleet's mean lockstep tick at N robots: wall_time_s.simulation / ticks.

    Peers by default, as the floor is (the same topology on both sides of the ratio);
    `topology` (mesh, router, chain) runs that one instead (`fleet run --topology`), and
    "auto" the scenario's default (`zenoh.topology: auto`).
    """
    tag = f"n{n}-{time.monotonic_ns()}"
    config = write_column_config(work / f"{tag}.yaml", n, duration=duration,
                                 zenoh_mode="peer" if topology is None else "auto")
    named = topology is not None and topology != "auto"
    extra = ["--no-figures", *(("--topology", topology) if named else ())]
    wall, summary = run_fleet_cli(config, work / tag, extra, timeout, root)
    ticks = summary["ticks_completed"]
    if summary["outcome"] != "completed" or ticks <= 0:
        raise RuntimeError(f"fleet N={n}: {summary['outcome']}: {summary.get('error')}")
    sim = summary["wall_time_s"]["simulation"]
    timeouts = sum(summary["world"].get("tick_timeouts", {}).values())
    out = {"n": n, "topology": topology or "mesh", "ticks": ticks, "simulation_s": sim,
           "mean_tick_s": sim / ticks,
           "startup_s": summary["wall_time_s"]["startup"], "command_wall_s": wall,
           "tick_timeouts": timeouts}
    per_tick = summary.get("tick_wall_ms")  # the world's own tick-to-tick wall times
    if per_tick:
        out.update(p50_tick_s=per_tick["p50"] / 1e3, p99_tick_s=per_tick["p99"] / 1e3)
    return out


def column16(work: Path, runs: int = 3) -> dict[str, Any]:
    """The goal's 16-robot column as a user runs it (the scenario's default topology, `auto`:
    a chain in lockstep above 10 robots), over `runs` runs: one 500-tick run moves by 25 %
    from run to run on this machine."""
    each = [fleet_lockstep_tick(16, 5.0, work, topology="auto") for _ in range(runs)]
    ticks = sum(r["ticks"] for r in each)
    simulation = sum(r["simulation_s"] for r in each)
    return {"n": 16, "topology": "auto", "runs": len(each), "ticks": ticks,
            "simulation_s": simulation, "mean_tick_s": simulation / ticks,
            "mean_tick_s_each": [r["mean_tick_s"] for r in each],
            "tick_timeouts": sum(r["tick_timeouts"] for r in each)}


def _timed_cli(args: list[str], timeout: float) -> float:
    """Wall time of ``python ARGS`` from the command to exit; raises if it fails."""
    proc: subprocess.Popen | None = None
    try:
        t0 = time.perf_counter()
        proc = start(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _, err = proc.communicate(timeout=timeout)
        wall = time.perf_counter() - t0
    finally:
        if proc is not None:
            stop([proc])
    if proc.returncode != 0:
        raise RuntimeError(f"python {' '.join(args)} exited with {proc.returncode}: "
                           f"{err.decode(errors='replace')[-2000:]}")
    return wall


def paper_end_to_end(work: Path, duration: float | None = None, timeout: float = 300.0
                     ) -> dict[str, Any]:
    """Wall time of ``python -m fleet run configs/paper.yaml --out DIR --quiet`` (figures on),
    split into start-up, simulation (summary.json wall_time_s) and the rest. To apportion the
    rest, ``python -m fleet report DIR`` (redraw the figures alone) and a bare interpreter
    start (``python -c pass``) are timed after it."""
    out_dir = work / f"paper-{time.monotonic_ns()}"
    extra = [] if duration is None else ["--duration", str(duration)]
    wall, summary = run_fleet_cli(ROOT / "configs" / "paper.yaml", out_dir, extra, timeout)
    startup = summary["wall_time_s"]["startup"]
    sim = summary["wall_time_s"]["simulation"]
    ticks = summary["ticks_completed"]
    redraw = _timed_cli(["-m", "fleet", "report", str(out_dir)], timeout)
    python = _timed_cli(["-c", "pass"], timeout)
    return {"duration_s": duration if duration is not None else ticks * summary.get("dt", 0.01),
            "ticks": summary["ticks_completed"], "total_s": wall, "startup_s": startup,
            "simulation_s": sim, "rest_s": wall - startup - sim,
            "figures_redraw_s": redraw, "python_start_s": python,
            "figures": sorted(p.name for p in (out_dir / "figures").glob("*.png"))}


def realtime_at_scale(n: int, duration: float, work: Path, dt: float = 0.02,
                      timeout: float = 300.0, topology: str | None = None) -> dict[str, Any]:
    """``fleet run --clock realtime`` at period dt: % late commands, robot RSS, fleet CPU.

    While it runs, /proc is sampled: VmRSS of every robot process (largest seen) and
    utime + stime of every process of the fleet over the simulation (first sample after
    states.csv has rows past its header, last sample before summary.json appears). The
    whole command's CPU (every process, start to exit) is getrusage(RUSAGE_CHILDREN).
    `topology` (mesh, router, chain) is passed as `fleet run --topology`, else the
    scenario's `auto` decides.
    """
    tag = f"rt-n{n}-{time.monotonic_ns()}"
    config = write_column_config(work / f"{tag}.yaml", n, dt=dt, duration=duration,
                                 clock="realtime")
    out_dir = work / tag
    usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    rss: dict[int, int] = {}
    cpu_first: dict[int, float] = {}
    cpu_last: dict[int, float] = {}
    window: list[float] = []
    proc: subprocess.Popen | None = None
    try:
        t0, t0_wall = time.perf_counter(), time.time()
        proc = start(["-m", "fleet", "run", str(config), "--out", str(out_dir), "--quiet",
                      "--no-figures", *(() if topology is None else ("--topology", topology))],
                     stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            simulating = (_size(out_dir / "states.csv") > FIRST_ROWS_BYTES
                          and not (out_dir / "summary.json").exists())
            now = time.perf_counter()
            for pid in [proc.pid, *descendants(proc.pid)]:
                args = cmdline(pid)
                if "robot" in args:
                    kib = rss_kib(pid)
                    if kib is not None:
                        rss[pid] = max(rss.get(pid, 0), kib)
                if simulating:
                    cpu = cpu_seconds(pid)
                    if cpu is not None:
                        cpu_first.setdefault(pid, cpu)
                        cpu_last[pid] = cpu
            if simulating:
                window = [window[0] if window else now, now]
            time.sleep(0.1)
        out, err = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
        wall = time.perf_counter() - t0
    finally:
        if proc is not None:
            stop([proc])
    usage1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"realtime N={n} exited with {proc.returncode}: "
                           f"{(out + err).decode(errors='replace')[-2000:]}")
    summary = _read_summary(out_dir)
    ticks = summary["ticks_completed"]
    missing = summary["world"].get("missing_commands", {})
    total_missing = sum(missing.values())
    span = window[1] - window[0] if len(window) == 2 else 0.0
    cpu_sim = sum(cpu_last[p] - cpu_first[p] for p in cpu_last)
    cpu_total = (usage1.ru_utime + usage1.ru_stime) - (usage0.ru_utime + usage0.ru_stime)
    return {
        "n": n, "dt": dt, "topology": topology or "auto", "ticks": ticks,
        "command_wall_s": wall,
        "late_pct": 100.0 * total_missing / (ticks * n) if ticks else float("nan"),
        "worst_robot_late_pct": 100.0 * max(missing.values(), default=0) / ticks
        if ticks else float("nan"),
        "rss_per_robot_mib": (sum(rss.values()) / len(rss) / 1024.0) if rss else float("nan"),
        "rss_robot_processes": len(rss),
        "cpu_cores_during_simulation": cpu_sim / span if span > 0 else float("nan"),
        "cpu_sample_window_s": span,
        "cpu_total_s": cpu_total,
        "startup_s": summary["wall_time_s"]["startup"],
        "command_to_all_alive_s": command_to_all_alive(out_dir, t0_wall),
        "nproc": os.cpu_count(),
    }


TOPOLOGIES = ("mesh", "router", "chain")


def compare_topologies(n: int, reps: int, duration: float, work: Path, log: Any
                       ) -> list[dict[str, Any]]:
    """The lockstep tick of an N-robot column in each topology, alternating (mesh, router,
    chain, mesh, ...) so that the machine's load hits all three alike."""
    runs: dict[str, list[dict[str, Any]]] = {t: [] for t in TOPOLOGIES}
    failed: dict[str, list[str]] = {t: [] for t in TOPOLOGIES}
    for rep in range(reps):
        for topology in TOPOLOGIES:
            log(f"topology N={n} rep {rep + 1}/{reps}: {topology}")
            try:
                runs[topology].append(fleet_lockstep_tick(n, duration, work, topology=topology))
            except RuntimeError as exc:  # a run that fails is a figure too: say it, go on
                log(f"topology N={n} {topology}: {exc}")
                failed[topology].append(str(exc).splitlines()[0])
    out = []
    for topology, rows in runs.items():
        if not rows:
            out.append({"topology": topology, "n": n, "runs": 0, "failed": failed[topology]})
            continue
        mean = sum(r["simulation_s"] for r in rows) / sum(r["ticks"] for r in rows)
        out.append({"topology": topology, "n": n, "runs": len(rows), "mean_ms": 1e3 * mean,
                    "run_means_ms": [1e3 * r["mean_tick_s"] for r in rows],
                    "p50_ms": [1e3 * r["p50_tick_s"] for r in rows if "p50_tick_s" in r],
                    "tick_timeouts": sum(r["tick_timeouts"] for r in rows),
                    "failed": failed[topology]})
    return out


def topology_table(rows: list[dict[str, Any]], dt: float) -> list[str]:
    if not rows:
        return []
    lines = [f"6. topology, lockstep, {rows[0]['n']}-robot column (alternating runs), ms per "
             "tick",
             f"{'topology':>9} {'mean':>8} {'runs (mean each)':>24} {'p50 each':>18} "
             f"{'x real time':>12}"]
    for r in rows:
        if not r["runs"]:
            lines.append(f"{r['topology']:>9} every run failed: {r['failed'][0]}")
            continue
        each = " / ".join(f"{x:.2f}" for x in r["run_means_ms"])
        p50 = " / ".join(f"{x:.2f}" for x in r["p50_ms"]) or "-"
        lines.append(f"{r['topology']:>9} {r['mean_ms']:>8.2f} {each:>24} {p50:>18} "
                     f"{1e3 * dt / r['mean_ms']:>11.2f}x")
    for r in rows:
        if r["runs"] and r["failed"]:
            lines.append(f"   {r['topology']}: {len(r['failed'])} run(s) failed: {r['failed'][0]}")
    lines.append("   mesh: peers, gossip links every pair; router: every process a client of "
                 "one router; chain: each robot linked to the world, its leader, its follower")
    return lines


REALTIME100_TIMEOUT_S = 240.0  # start-up of 100 interpreters on 2 cores, 4 s of run, exit


def realtime_100(work: Path, log: Any) -> dict[str, Any]:
    """Issue 14's goal: 100 robots at 20 Hz through the router. A failure to start (the
    world's start-up timeout, the bound above) is a figure, not a crash of the bench."""
    log("realtime N=100, dt = 0.05, through the router")
    try:
        return realtime_at_scale(100, 4.0, work, dt=0.05, timeout=REALTIME100_TIMEOUT_S,
                                 topology="router")
    except (RuntimeError, OSError, ValueError, subprocess.TimeoutExpired) as exc:
        return {"n": 100, "dt": 0.05, "error": " ".join(str(exc).split())[:300]}
