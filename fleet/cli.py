"""The `fleet` command. Argument parsing lives here only; each subcommand calls a typed main."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from fleet.node.idclaim import ClaimRefused
from fleet.node.logs import LEVELS, level_from
from fleet.node.logs import configure as configure_logging
from fleet.node.session import (
    SessionOptions,
    add_run_id_argument,
    add_zenoh_arguments,
    options_from_args,
    robot_options,
    world_options,
)
from fleet.scenario.catalog import CatalogError
from fleet.scenario.config import ConfigError, ScenarioConfig, load_config, parse_set

# Exit codes, distinct and documented in README.md ("Exit codes"): scripts tell a usage
# mistake from a broken scenario from a failed run from an interrupted one.
EXIT_OK = 0
EXIT_FAILED = 1  # the run failed (a process died, outcome not completed), a check violated
EXIT_CONFIG = 2  # a bad scenario, path or value: one line naming the file and the key
EXIT_WORLD = 3  # `fleet world` / `fleet gateway`: the run did not complete
EXIT_UNREACHABLE = 4  # nobody answered in time (no world, no router, axes never armed)
EXIT_REFUSED = 5  # --id auto: the world has no id left for this robot
EXIT_USAGE = 64  # a bad flag or argument (sysexits' EX_USAGE)
EXIT_INTERRUPTED = 130  # SIGINT/SIGTERM


def _parse_set(items: list[str]) -> dict[str, Any]:
    """``--set key=value`` pairs; the value is read as YAML (numbers, lists, strings)."""
    return parse_set(items)


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="scenario YAML, e.g. configs/paper.yaml")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--duration", type=float, help="override the duration, s")
    p.add_argument("--clock", choices=("lockstep", "realtime"), help="override the clock")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, e.g. --set robots[1].noise.l=0.01")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="run a pair that fails Theorem 1 (with a warning)")


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(p)
    add_run_id_argument(p)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides = _parse_set(args.set)
    for key in ("seed", "duration", "clock"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    return overrides


def _load(args: argparse.Namespace, *, resources: bool = False
          ) -> tuple[ScenarioConfig, dict[str, Any]]:
    """The loading step (fleet.preflight): the model, the registry, Theorem 1; with
    `resources` (fleet run) the resource pre-flight too."""
    from fleet.preflight import load_scenario

    overrides = _overrides(args)
    config = load_scenario(args.config, overrides,
                           allow_infeasible=True if args.allow_infeasible else None,
                           resources=resources,
                           force_resources=getattr(args, "force_resources", False))
    return config, overrides


def _session_options(args: argparse.Namespace, config: ScenarioConfig,
                     own_config: str | None = None) -> SessionOptions:
    """The CLI's network options, else the scenario's; `own_config` is the process's own
    Zenoh config in the scenario (its credentials), before the shared one."""
    z = config.zenoh
    return options_from_args(args, SessionOptions(
        mode="peer" if z.mode == "auto" else z.mode, connect=z.connect, listen=z.listen,
        config_file=own_config or z.config_file))


def _robot_id(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or auto, got {text!r}") from None


def _die_with_parent() -> None:
    """A process started by `fleet run` ends when its parent does: no orphans (Linux)."""
    from fleet.node.children import die_with_parent

    parent = os.environ.get("FLEET_PARENT_PID")
    if parent and not die_with_parent(int(parent)):
        sys.exit(1)


def cmd_run(args: argparse.Namespace) -> int:
    from fleet.launcher import run_fleet

    config, overrides = _load(args, resources=True)
    from fleet.check import head_warnings

    for warning in head_warnings(config):  # `fleet check` fails on these; a run warns
        logging.getLogger("fleet").warning("%s", warning)
    result = run_fleet(config, args.config, out_dir=args.out, overrides=overrides,
                       allow_infeasible=args.allow_infeasible,
                       show_progress=not args.quiet and sys.stderr.isatty() and not args.json,
                       router=args.router, record=args.record, force=args.force,
                       live_port=args.live)
    try:
        if args.json:  # the summary alone on stdout, for scripts
            print(json.dumps(result.summary, indent=2))
            return result.exit_code
        _report_run(args, result)
    except KeyboardInterrupt:  # the run and its summary are done: its exit code stands
        print("interrupted: figures not drawn", file=sys.stderr)
    return result.exit_code


def _report_run(args: argparse.Namespace, result: Any) -> None:
    figures: list[Path] = []
    if result.summary is not None and not args.no_figures:
        from fleet.report import write_figures
        try:
            figures = write_figures(result.out_dir)
            if args.animate:
                from fleet.animate import write_animation

                figures.append(write_animation(result.out_dir))
        except (ValueError, FileNotFoundError) as exc:
            print(f"figures not drawn: {exc}", file=sys.stderr)
    _print_result(result.out_dir, result.summary, figures)
    for failure in result.failures:
        print(f"error: {failure}", file=sys.stderr)


def _print_result(out_dir: Path, summary: dict[str, Any] | None, figures: list[Path]) -> None:
    if summary is None:
        print(f"run folder: {out_dir} (no summary: the world did not finish)")
        return
    print(f"outcome: {summary['outcome']}  ticks: {summary.get('ticks_completed')}/"
          f"{summary.get('ticks_planned')}  wall: {summary.get('wall_time_s')}")
    if summary.get("error"):
        print(f"error:   {summary['error']}")
    if summary.get("data_refused"):
        print(f"refused: {summary.get('refused')} {summary.get('invalid_messages')}")
    print(f"{'pair':>8} {'final E':>12} {'max E>20s':>12} {'max ellipse':>12} {'settle s':>9}")
    late = (summary.get("ticks_planned") or 0) * summary.get("dt", 0.01) > 20.0
    for name, pair in summary.get("pairs", {}).items():
        settle = pair["settling_time_E_below_0.05"]
        # A run shorter than 20 s has no "after 20 s": n/a, not a misleading 0.
        after = f"{pair['max_E_after_20s']:12.3e}" if late else f"{'n/a':>12}"
        print(f"{name:>8} {pair['final_E']:12.3e} {after} "
              f"{pair['max_ellipse']:12.4f} {settle if settle is not None else '-':>9}")
    saturations = summary.get("world", {}).get("saturations", {})
    if any(saturations.values()):
        print(f"saturated commands (world limit): {saturations}")
    if any(summary.get("controller_errors", {}).values()):
        print(f"controller errors (robot commanded a stop): {summary['controller_errors']}")
    print(f"run folder: {out_dir}")
    if figures:
        print(f"figures:    {figures[0].parent}/ ({', '.join(f.name for f in figures)})")


def cmd_world(args: argparse.Namespace) -> int:
    from fleet.world import shell as world_node
    from fleet.worlds import create_backend

    _die_with_parent()
    config, _ = _load(args)
    options = world_options(config.zenoh.world_endpoint,
                            _session_options(args, config, config.zenoh.world_config))
    summary = world_node.main(
        config, run_id=args.run_id, out_dir=Path(args.out), options=options,
        backend=create_backend(config),
        progress=sys.stdout if args.progress else None, startup_timeout=args.startup_timeout,
        resume=args.resume)
    if summary["outcome"] == "completed":
        return 0
    logging.getLogger("fleet.world").error("run %s: %s", summary["outcome"], summary["error"])
    return 130 if summary["outcome"] == "stopped" else 3


def cmd_gateway(args: argparse.Namespace) -> int:
    import can

    from fleet.world import shell as world_node
    from fleet.world.gateway import GatewayWorld, ScriptedReadings

    _die_with_parent()
    config, _ = _load(args)
    options = world_options(config.zenoh.world_endpoint, _session_options(args, config))
    bus = None
    if args.interface:
        bus = can.Bus(interface=args.interface, channel=args.channel,
                      **_parse_set(args.bus_option))
    try:
        backend = GatewayWorld(config, ScriptedReadings(args.readings), bus)
        summary = world_node.main(config, run_id=args.run_id, out_dir=Path(args.out),
                                  options=options, backend=backend,
                                  startup_timeout=args.startup_timeout)
    finally:
        if bus is not None:
            bus.shutdown()
    return 0 if summary["outcome"] == "completed" else 3


def cmd_robot(args: argparse.Namespace) -> int:
    from robots import node

    _die_with_parent()
    config, _ = _load(args)
    if args.id == "auto":  # fleet.node.idclaim: the world hands out the id
        from fleet.node.idclaim import claim_over, default_claim_key
        key = args.claim_key or default_claim_key()
        args.id = claim_over(robot_options(config.zenoh.world_endpoint, _session_options(
            args, config)), args.run_id, key, args.startup_timeout)
        logging.getLogger("fleet.robot").info("claim key %r: robot id %d", key, args.id)
    if not 1 <= args.id <= len(config.robots):
        raise ConfigError(args.config, "--id", f"the scenario has robots 1..{len(config.robots)}"
                                                f", got {args.id}")
    options = robot_options(config.zenoh.world_endpoint, _session_options(
        args, config, config.robot(args.id).zenoh_config))
    node.main(config, args.id, run_id=args.run_id, options=options,
              startup_timeout=args.startup_timeout)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from fleet.report import write_figures

    run_dir = Path(args.run)
    try:
        if run_dir.suffix == ".mcap":
            from fleet.report import report_from_mcap

            run_dir, figures = report_from_mcap(run_dir)
            print(f"rebuilt from the recording alone: {run_dir}")
        else:
            figures = write_figures(run_dir)
    except (ValueError, OSError, EOFError) as exc:  # a cut recording, a missing table
        print(f"error: {args.run}: cannot report: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.animate:
        from fleet.animate import write_animation

        figures.append(write_animation(run_dir))
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    _print_result(run_dir, summary, figures)
    return 0


def cmd_can_bridge(args: argparse.Namespace) -> int:
    from fleet import can_bridge

    _die_with_parent()
    config, _ = _load(args)
    options = robot_options(config.zenoh.world_endpoint, _session_options(args, config))
    bus_options = _parse_set(args.bus_option)
    return can_bridge.main(config, args.id, run_id=args.run_id, options=options,
                           interface=args.interface, channel=args.channel,
                           bus_options=bus_options, duration=args.bridge_duration)


def cmd_router(args: argparse.Namespace) -> int:
    from fleet import router

    _die_with_parent()
    listen = tuple(args.listen) or (() if args.zenoh_config else ("tcp/127.0.0.1:7447",))
    options = SessionOptions("router", tuple(args.connect), listen, args.zenoh_config)
    return router.main(options, ready=sys.stdout if args.ready else None)


def cmd_status(args: argparse.Namespace) -> int:
    from fleet.status import format_status, query_status, run_info

    run_id, connect = args.run_id, tuple(args.connect)
    if args.run:
        info = run_info(Path(args.run))
        run_id, connect = run_id or info["run_id"], connect or (info["endpoint"],)
    if not run_id or not connect:
        print("error: give a run folder, or --run-id and --connect", file=sys.stderr)
        return EXIT_CONFIG
    import zenoh

    try:
        status = query_status(run_id, SessionOptions("client", connect, (), args.zenoh_config),
                              timeout=args.timeout)
    except zenoh.ZError as exc:
        print(f"error: cannot reach run {run_id} at {', '.join(connect)}: {exc}",
              file=sys.stderr)
        return 1
    print(json.dumps(status, indent=2) if args.json else format_status(status))
    return 0 if status["world"] is not None else 1


def cmd_compare(args: argparse.Namespace) -> int:
    from fleet.compare import format_table, run_compare

    load_config(args.config)  # a broken config fails here, naming the key, before any run
    out = args.out or Path("runs") / f"compare-{Path(args.config).stem}"
    try:
        rows, paths = run_compare(args.config, args.controllers.split(","), Path(out),
                                  overrides=_parse_set(args.set),
                                  worlds=args.worlds.split(",") if args.worlds else None)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.json:
        print(json.dumps({"rows": rows, "table": str(paths[0]), "figure": str(paths[1])},
                         indent=2, default=str))
    else:
        print(format_table(rows))
        print(f"table: {paths[0]}\nfigure: {paths[1]}")
    return 0 if all("run" in r and r["outcome"] == "completed" for r in rows) else 1


def cmd_record(args: argparse.Namespace) -> int:
    from fleet.mcap import record as mcap_record

    _die_with_parent()
    return mcap_record.run_from_args(args)


def cmd_replay(args: argparse.Namespace) -> int:
    from fleet.mcap import replay

    _die_with_parent()
    return replay.run_from_args(args)


def cmd_check(args: argparse.Namespace) -> int:
    from fleet.check import run_check

    code, text = run_check(args.config, _overrides(args))
    print(json.dumps({"ok": code == 0, "exit_code": code, "report": text}) if args.json
          else text)
    return code


# --- the package and the viewer: `fleet examples`, `fleet init`, `fleet view` ----------------


def cmd_examples(args: argparse.Namespace) -> int:
    from fleet.scenario.catalog import examples_root, list_examples

    examples = list_examples()
    width = max((len(name) for name, _ in examples), default=0)
    for name, description in examples:
        print(f"{name:<{width}}  {description}")
    print(f"(in {examples_root()}; run one with `fleet run NAME`, copy them with "
          "`fleet init DIR`)")
    return 0


def cmd_init(args: argparse.Namespace) -> int:
    from fleet.scenario.catalog import copy_examples

    written = copy_examples(args.dir)
    print(f"copied {len(written)} files to {args.dir}/ (try: fleet run "
          f"{Path(args.dir) / 'paper.yaml'})")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from fleet.mcap import live

    _die_with_parent()
    return live.run_from_args(args)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("column-fleet")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def _add_package_commands(sub: Any) -> None:
    from fleet.mcap import live

    p = sub.add_parser("view", help="serve a running run live to Foxglove (WebSocket, "
                                    "127.0.0.1), from its Zenoh traffic")
    live.add_arguments(p)
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("examples", help="list the example scenarios shipped with fleet")
    p.set_defaults(func=cmd_examples)

    p = sub.add_parser("init", help="copy the example scenarios into a folder, to edit")
    p.add_argument("dir", type=Path, help="the folder to copy them into (made if absent)")
    p.set_defaults(func=cmd_init)


def cmd_new_controller(args: argparse.Namespace) -> int:
    from fleet.new_controller import write_skeleton

    try:
        folder = write_skeleton(args.name, Path(args.out) if args.out else None)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(f"wrote {folder}/ (pip install -e {folder}; then controller: {args.name})")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse, with its usage errors on their own exit code (EXIT_USAGE, not 2: 2 is a
    broken scenario's)."""

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _global_options(parser: argparse.ArgumentParser, *, top: bool) -> None:
    """-v/-q/--log-level, accepted before or after the subcommand: a subcommand's copy does
    not overwrite what was given before it (SUPPRESS as its default)."""
    default: Any = None if top else argparse.SUPPRESS
    parser.add_argument("-v", "--verbose", action="count", default=0 if top else default,
                        help="debug logging (every process of a run)")
    parser.add_argument("-q", "--quiet", action="count", default=0 if top else default,
                        help="warnings only, no progress bar")
    parser.add_argument("--log-level", choices=LEVELS, default=default,
                        help="the log level of every process (overrides -v/-q)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="fleet", description="Column formation control as a multi-process fleet over Zenoh")
    _global_options(parser, top=True)
    parser.add_argument("--version", action="version", version=f"fleet {_version()}")
    import shtab

    shtab.add_argument_to(parser, "--print-completion", help="print a shell completion script "
                                                             "(bash, zsh, tcsh)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("run", help="run a scenario: the world and every robot as processes")
    _scenario_args(p)
    p.add_argument("--out", type=Path, help="run folder (default runs/<name>-<time>); "
                                            "refused if it holds files, unless --force")
    p.add_argument("--force", action="store_true",
                   help="clear the --out run folder of an earlier run first")
    p.add_argument("--json", action="store_true",
                   help="print the summary as JSON on stdout (no table, no progress bar)")
    p.add_argument("--no-figures", action="store_true", help="skip drawing the figures")
    p.add_argument("--router", action="store_true",
                   help="run a Zenoh router and every process as its client (no peer mesh)")
    p.add_argument("--animate", action="store_true", help="also write figures/column.gif")
    p.add_argument("--force-resources", action="store_true",
                   help="start a fleet the resource pre-flight says is too big for this "
                        "machine")
    p.add_argument("--record", action="store_true",
                   help="record every message to run.mcap (with the run folder's tables)")
    from fleet.mcap.live import DEFAULT_PORT, port_number

    p.add_argument("--live", nargs="?", const=DEFAULT_PORT, type=port_number, metavar="PORT",
                   help=f"serve the run live to Foxglove on ws://127.0.0.1:PORT "
                        f"(default {DEFAULT_PORT})")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("world", help="run the world process by hand")
    _scenario_args(p)
    _zenoh_args(p)
    p.add_argument("--out", default="runs/world", help="run folder")
    p.add_argument("--progress", action="store_true", help="JSON progress lines on stdout")
    p.add_argument("--startup-timeout", type=float, default=60.0,
                   help="s to wait for every robot to be alive")
    p.add_argument("--resume", action="store_true",
                   help="continue the run recorded in --out from its last complete tick")
    p.set_defaults(func=cmd_world)

    p = sub.add_parser("gateway", help="a hardware-gateway world: readings from a source, "
                                       "wheel frames to a python-can bus")
    _scenario_args(p)
    _zenoh_args(p)
    p.add_argument("--out", default="runs/gateway", help="run folder")
    p.add_argument("--readings", required=True,
                   help="CSV t,robot,l,psi,beta: the scripted reading source")
    p.add_argument("--interface", help="python-can interface for the wheel frames "
                                       "(socketcan on a real robot)")
    p.add_argument("--channel", default="can0", help="python-can channel")
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra python-can Bus argument, e.g. port=43117")
    p.add_argument("--startup-timeout", type=float, default=60.0,
                   help="s to wait for every robot to be alive")
    p.set_defaults(func=cmd_gateway)

    p = sub.add_parser("robot", help="run one robot process by hand")
    _scenario_args(p)
    _zenoh_args(p)
    p.add_argument("--id", type=_robot_id, required=True,
                   help="robot id, 1 = the head; auto: claim the next free one from the world")
    p.add_argument("--claim-key", help="with --id auto: who claims (default: the host name, "
                                       "a container's id); the same key gets the same id")
    p.add_argument("--startup-timeout", type=float, default=60.0,
                   help="s to wait for the world (and the follower) to subscribe")
    p.set_defaults(func=cmd_robot)

    p = sub.add_parser("can-bridge", help="bridge one robot's CAN frames between Zenoh and a "
                                          "python-can bus (socketcan on a real robot)")
    _scenario_args(p)
    _zenoh_args(p)
    p.add_argument("--id", type=int, required=True, help="the robot whose frames to bridge")
    p.add_argument("--interface", default="socketcan",
                   help="python-can interface: socketcan, virtual, udp_multicast, ...")
    p.add_argument("--channel", default="can0", help="python-can channel, e.g. can0")
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra python-can Bus argument, e.g. port=43117 or bitrate=500000")
    p.add_argument("--bridge-duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=cmd_can_bridge)

    p = sub.add_parser("router", help="run a Zenoh router (clients of a fleet connect to it)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on (default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="a Zenoh JSON5 config (authentication, access control, TLS)")
    p.add_argument("--ready", action="store_true", help="print a JSON line once listening")
    p.add_argument("--no-multicast-scouting", action="store_true",
                   help="zenohd's flag, taken so that one command runs either router: "
                        "multicast scouting is always off here")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("status", help="the live processes of a run and the world's view")
    p.add_argument("run", nargs="?", help="run folder of `fleet run` (has run.json)")
    add_run_id_argument(p, default=None, help="the run's id (default: from the run folder)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="the world's or the router's endpoint (default: from the run folder)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config (credentials)")
    p.add_argument("--timeout", type=float, default=1.0, help="s to wait for answers")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_status)

    from fleet import sweep_runner

    p = sub.add_parser("sweep", help="a grid of runs over any config keys (faults, noise, "
                                     "...) x seeds, in parallel: a table and plots")
    sweep_runner.add_arguments(p)
    p.set_defaults(func=sweep_runner.run_from_args)

    p = sub.add_parser("compare", help="run one scenario with several controllers: a table "
                                       "and a figure side by side")
    p.add_argument("config", help="scenario YAML")
    p.add_argument("--controllers", default="paper,linear,l-psi",
                   help="comma-separated controller names: paper, sign, linear, l-psi, "
                        "paper-predictive, an installed plugin, or module:function")
    p.add_argument("--worlds", help="comma-separated world kinds (kinematic, mujoco): one run "
                                    "per world with the scenario's controller, instead")
    p.add_argument("--out", type=Path, help="folder (default runs/compare-<name>)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, for every run")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("new-controller", help="write an installable controller package "
                                              "skeleton (pyproject, factory, test)")
    p.add_argument("name", help="the controller's name, e.g. my-controller")
    p.add_argument("--out", help="folder to create (default ./<name>)")
    p.set_defaults(func=cmd_new_controller)

    p = sub.add_parser("check", help="pre-flight check: Theorem 1 per pair, the head's "
                                     "trajectory, a predicted run; non-zero on a violation")
    _scenario_args(p)  # --allow-infeasible is accepted: the check reports, never refuses
    p.set_defaults(func=cmd_check)

    from fleet.mcap import record as mcap_record
    from fleet.mcap import replay

    p = sub.add_parser("record", help="record every message of a run to MCAP (Foxglove)")
    mcap_record.add_arguments(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="republish a recorded run on Zenoh, at its pace or faster")
    replay.add_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("report", help="redraw the figures of a finished run")
    p.add_argument("run", help="run folder, or a run.mcap recording (figures from it alone)")
    p.add_argument("--animate", action="store_true",
                   help="also write figures/column.gif: the column and each command in its "
                        "ellipse")
    p.set_defaults(func=cmd_report)
    _add_package_commands(sub)
    for name, command in sub.choices.items():
        _global_options(command, top=False)
        if name in ("check", "compare"):
            command.add_argument("--json", action="store_true", help="print JSON on stdout")
    return parser


def _check_arguments(args: argparse.Namespace) -> None:
    """What argparse cannot see: flag values a child process or Zenoh would otherwise refuse
    with a traceback (a Zenoh config that does not exist, an endpoint that does not parse, a
    run id that is no key chunk)."""
    from fleet.scenario.load import endpoint_problem
    from fleet.wire.contract import Keys

    for flag in ("connect", "listen"):
        for endpoint in getattr(args, flag, None) or ():
            problem = endpoint_problem(endpoint, listen=flag == "listen")
            if problem:
                raise ConfigError(f"--{flag}", endpoint, problem)
    for flag in ("zenoh_config", "readings"):
        path = getattr(args, flag, None)
        if path and not Path(path).is_file():
            raise ConfigError(f"--{flag.replace('_', '-')}", str(path), "no such file")
    run_id = getattr(args, "run_id", None)
    if run_id is not None:
        try:
            Keys(run_id)
        except ValueError as exc:
            raise ConfigError("--run-id", run_id, str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        _check_arguments(args)
        if isinstance(getattr(args, "config", None), str):  # `fleet run paper`: a shipped one
            from fleet.scenario.catalog import resolve_scenario

            args.config = resolve_scenario(args.config)
        configure_logging(level_from(args.verbose, args.quiet, args.log_level),
                          args.command if args.command not in ("robot",)
                          else f"robot-{getattr(args, 'id', '?')}")
        return args.func(args)
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except CatalogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except TimeoutError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 4
    except ClaimRefused as exc:
        print(f"error: id claim refused: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except OSError as exc:  # a path the user named: missing, unreadable, unwritable
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
