"""What each `fleet` subcommand does, given its parsed arguments (`fleet.cli` parses them):
load the scenario through the loading step, call the typed main of the layer that does the
work, print the result."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

# Exit codes, distinct and documented in README.md ("Exit codes"): scripts tell a usage
# mistake from a broken scenario from a failed run from an interrupted one.
from fleet.exit_codes import EXIT_CONFIG
from fleet.node.session import (
    SessionOptions,
    options_from_args,
    robot_options,
    world_options,
    zenoh_problem,
)
from fleet.scenario.errors import ConfigError
from fleet.scenario.runtime import ScenarioConfig

# (fleet.scenario.config, the YAML loader, is imported where a command loads a file: a
# robot that `fleet run` started gets its scenario already loaded, issue 14.)

if TYPE_CHECKING:
    pass


def _parse_set(items: list[str]) -> dict[str, Any]:
    """``--set key=value`` pairs; the value is read as YAML (numbers, lists, strings)."""
    if not items:
        return {}
    from fleet.scenario.config import parse_set

    return parse_set(items)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides = _parse_set(args.set)
    for key in ("seed", "duration", "clock"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    return overrides


def _load(args: argparse.Namespace, *, resources: bool = False
          ) -> tuple[ScenarioConfig, dict[str, Any]]:
    """The loading step (fleet.preflight): the model, the registry, Theorem 1; with
    `resources` (fleet run) the resource pre-flight too. A robot that `fleet run` started
    reads the scenario the launcher loaded instead (`--resolved-fd`, fleet.scenario.handoff)."""
    overrides = _overrides(args)
    fd = getattr(args, "resolved_fd", None)
    if fd is not None:
        if overrides or args.allow_infeasible:
            raise ConfigError("--resolved-fd", str(fd), "the scenario handed over is final: "
                                                        "no --set, --seed, --duration, --clock "
                                                        "or --allow-infeasible with it")
        from fleet.scenario.handoff import read_fd

        return read_fd(fd, args.config), {}
    from fleet.preflight import load_scenario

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
        config_file=own_config or z.config_file, gossip=z.topology != "chain"))


def _die_with_parent() -> None:
    """A process started by `fleet run` ends when its parent does: no orphans (Linux)."""
    from fleet.node.children import die_with_launcher

    if not die_with_launcher():
        sys.exit(1)


def cmd_run(args: argparse.Namespace) -> int:
    from fleet.run_command import run  # the launch, its warnings, figures and printout

    return run(args, _load)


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
        from fleet.node.stop import install_stop_handlers, interrupt
        key = args.claim_key or default_claim_key()
        restore = install_stop_handlers(interrupt)  # until the robot's own: exit 130
        try:
            args.id = claim_over(robot_options(config.zenoh.world_endpoint, _session_options(
                args, config)), args.run_id, key, args.startup_timeout)
        finally:
            restore()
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
    from fleet.figure_worker import Figures

    run_dir = Path(args.run)
    prepared = Figures()
    if run_dir.suffix != ".mcap" and run_dir.is_dir():
        prepared.prepare()  # the worker draws them on two cores
    try:
        if run_dir.suffix == ".mcap":
            from fleet.report import report_from_mcap

            run_dir, figures = report_from_mcap(run_dir)
            print(f"rebuilt from the recording alone: {run_dir}")
        else:
            figures = prepared.draw(run_dir)
    except (ValueError, OSError, EOFError) as exc:  # a cut recording, a missing table
        print(f"error: {args.run}: cannot report: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    finally:
        prepared.close()
    if args.animate:
        from fleet.animate import write_animation

        figures.append(write_animation(run_dir))
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    from fleet.run_command import print_result

    print_result(run_dir, summary, figures)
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

    from fleet.node.stop import install_stop_handlers, interrupt

    install_stop_handlers(interrupt)  # a stop is heard while Zenoh waits: exit 130
    try:
        status = query_status(run_id, SessionOptions("client", connect, (), args.zenoh_config),
                              timeout=args.timeout)
    except (zenoh.ZError, TimeoutError) as exc:
        print(f"error: cannot reach run {run_id} at {', '.join(connect)}: "
              f"{zenoh_problem(exc)}", file=sys.stderr)
        return 1
    print(json.dumps(status, indent=2) if args.json else format_status(status))
    return 0 if status["world"] is not None else 1


def cmd_compare(args: argparse.Namespace) -> int:
    from fleet.compare import format_table, run_compare
    from fleet.scenario.config import load_config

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


def cmd_sweep(args: argparse.Namespace) -> int:
    from fleet import sweep_runner

    return sweep_runner.run_from_args(args)


def cmd_view(args: argparse.Namespace) -> int:
    from fleet.mcap import live

    _die_with_parent()
    return live.run_from_args(args)


def cmd_new_controller(args: argparse.Namespace) -> int:
    from fleet.new_controller import write_skeleton

    try:
        folder = write_skeleton(args.name, Path(args.out) if args.out else None)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(f"wrote {folder}/ (pip install -e {folder}; then controller: {args.name})")
    return 0
