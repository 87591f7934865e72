"""Issue 14's goal table: each figure of one `python -m bench` run beside its goal."""

from __future__ import annotations

from typing import Any

DT_COLUMN16 = 0.01  # s: the simulated time of one tick of `bench.fleet_runs.column_config`

MIB = 1 << 20


def _verdict(value: float | None, goal: float, below: bool = True) -> str:
    if value is None:
        return "not measured"
    return "met" if (value <= goal if below else value >= goal) else "not met"


def _ratios(rows: list[dict[str, Any]], key: str) -> tuple[str, float | None]:
    values = [r[key] for r in rows if r.get(key) is not None]
    shown = ", ".join(f"N={r['n']} {r[key]:.2f}x" for r in rows if r.get(key) is not None)
    return shown or "-", max(values) if values else None


def goals(results: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """(figure, measured, goal, verdict) rows; a figure the run did not measure says so."""
    rows: list[tuple[str, str, str, str]] = []
    lock = results.get("lockstep", [])
    shown, worst = _ratios(lock, "ratio_fleet_over_floor_mean")
    rows.append(("lockstep tick, fleet / floor of the two-put pattern", shown, "<= 1.0x",
                 _verdict(worst, 1.0)))
    shown, worst = _ratios(lock, "ratio_fleet_over_floor_pipelined_mean")
    rows.append(("lockstep tick, fleet / floor of its own pattern (one put, pipelined)",
                 shown, "<= 1.2x", _verdict(worst, 1.2)))
    col = results.get("column16")
    speed = None if not col else DT_COLUMN16 / col["mean_tick_s"]
    rows.append(("lockstep, 16-robot column, simulated / wall time",
                 "-" if speed is None else f"{speed:.2f}x real time", ">= 3x",
                 _verdict(speed, 3.0, below=False)))
    paper = results.get("paper")
    total = None if not paper or results["meta"].get("quick") else paper["total_s"]
    rows.append(("paper scenario end to end, figures on",
                 "-" if total is None else f"{total:.2f} s", "<= 4 s", _verdict(total, 4.0)))
    by_n = {r["n"]: r for r in results.get("realtime", [])}
    r50 = by_n.get(50)
    rows.append(("realtime, 50 robots at 50 Hz through the router",
                 "-" if r50 is None else f"{r50['late_pct']:.2f} % late", "< 0.1 % late",
                 _verdict(None if r50 is None else r50["late_pct"], 0.1)))
    r100 = results.get("realtime100")
    if r100 is None:
        rows.append(("realtime, 100 robots at 20 Hz through the router", "-",
                     "< 1 % late, all alive <= 10 s", "not measured (not run by --quick)"))
    elif "error" in r100:
        rows.append(("realtime, 100 robots at 20 Hz through the router", r100["error"][:34],
                     "< 1 % late, all alive <= 10 s", "not met (did not run)"))
    else:
        alive = r100.get("command_to_all_alive_s")
        met = (_verdict(r100["late_pct"], 1.0) == "met"
               and _verdict(alive, 10.0) == "met")
        rows.append(("realtime, 100 robots at 20 Hz through the router",
                     f"{r100['late_pct']:.2f} % late, alive "
                     + ("?" if alive is None else f"{alive:.1f} s"),
                     "< 1 % late, all alive <= 10 s", "met" if met else "not met"))
    rss = [r["rss_per_robot_mib"] for r in results.get("realtime", [])
           if r.get("rss_per_robot_mib")]
    worst_rss = max(rss) if rss else None
    # The goal is in MB (10^6 bytes), /proc says kB = KiB: compare like with like.
    worst_mb = None if worst_rss is None else worst_rss * MIB / 1e6
    rows.append(("memory per robot process (largest VmRSS, mean over robots)",
                 "-" if worst_rss is None or worst_mb is None
                 else f"{worst_rss:.1f} MiB = {worst_mb:.1f} MB (worst N)", "<= 40 MB",
                 _verdict(worst_mb, 40.0)))
    tick = {b["m"]: b for b in results.get("world_backend_tick", [])}.get(10000)
    ratio = None if not tick or "ratio" not in tick else tick["ratio"]
    rows.append(("whole world tick, M = 10 000, / numpy floor",
                 "-" if ratio is None else f"{ratio:.2f}x", "<= 2x", _verdict(ratio, 2.0)))
    return rows


def goal_table(results: dict[str, Any]) -> str:
    rows = goals(results)
    width = max(len(r[0]) for r in rows)
    lines = ["goals (issue 14), this run:",
             f"   {'figure':<{width}}  {'measured':<34} {'goal':<30} verdict"]
    lines += [f"   {f:<{width}}  {m:<34} {g:<30} {v}" for f, m, g, v in rows]
    return "\n".join(lines)
