"""The `fleet` command. Argument parsing lives here only; each subcommand's work is a
function of `fleet.commands`."""


from __future__ import annotations

import argparse
import gc
import signal
import sys
from pathlib import Path
from typing import Any, NoReturn

import zenoh

# Exit codes, distinct and documented in README.md ("Exit codes"): scripts tell a usage
# mistake from a broken scenario from a failed run from an interrupted one.
from fleet.commands import (
    cmd_can_bridge,
    cmd_check,
    cmd_compare,
    cmd_examples,
    cmd_gateway,
    cmd_init,
    cmd_new_controller,
    cmd_record,
    cmd_replay,
    cmd_report,
    cmd_robot,
    cmd_router,
    cmd_run,
    cmd_status,
    cmd_sweep,
    cmd_view,
    cmd_world,
)
from fleet.exit_codes import (
    EXIT_CONFIG,
    EXIT_INTERRUPTED,
    EXIT_NETWORK,
    EXIT_REFUSED,
    EXIT_USAGE,
)
from fleet.mcap import options as mcap_options
from fleet.node.idclaim import ClaimRefused
from fleet.node.logs import LEVELS, level_from
from fleet.node.logs import configure as configure_logging
from fleet.node.session import (
    add_run_id_argument,
    add_zenoh_arguments,
    zenoh_problem,
)
from fleet.scenario.catalog import CatalogError
from fleet.scenario.errors import ConfigError
from fleet.scenario.network import TOPOLOGIES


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


def _robot_id(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or auto, got {text!r}") from None


class _Version(argparse._VersionAction):
    """`--version`, the installed distribution's: importlib.metadata is read only when it is
    asked for, since every process of a run builds this parser (issue 14: importing it costs
    each robot ~4.6 MiB)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        from importlib.metadata import PackageNotFoundError, version

        try:
            self.version = f"fleet {version('column-fleet')}"
        except PackageNotFoundError:  # run from a checkout that was never installed
            self.version = "fleet unknown (not installed)"
        super().__call__(parser, namespace, values, option_string)


COMPLETION_SHELLS = ("bash", "zsh", "tcsh", "fish", "powershell")  # shtab 1.14's; checked on use


class _PrintCompletion(argparse.Action):
    """`--print-completion SHELL`: shtab is imported only when it is asked for (issue 14:
    with the hashlib it loads, ~9 MiB in every robot process, which builds this parser)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        import shtab

        if values not in shtab.SUPPORTED_SHELLS:
            parser.error(f"--print-completion: shtab {shtab.__version__} writes "
                         f"{', '.join(shtab.SUPPORTED_SHELLS)}, not {values}")
        print(shtab.complete(parser, values))
        parser.exit(0)


def _add_package_commands(sub: Any) -> None:
    p = sub.add_parser("view", help="serve a running run live to Foxglove (WebSocket, "
                                    "127.0.0.1), from its Zenoh traffic")
    mcap_options.add_live_arguments(p)
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("examples", help="list the example scenarios shipped with fleet")
    p.set_defaults(func=cmd_examples)

    p = sub.add_parser("init", help="copy the example scenarios into a folder, to edit")
    p.add_argument("dir", type=Path, help="the folder to copy them into (made if absent)")
    p.set_defaults(func=cmd_init)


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
    parser.add_argument("--version", action=_Version)
    parser.add_argument("--print-completion", choices=COMPLETION_SHELLS, action=_PrintCompletion,
                        help="print a shell completion script (bash, zsh, tcsh)")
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
                   help="run a Zenoh router and every process as its client (no peer mesh); "
                        "short for --topology router")
    p.add_argument("--topology", choices=TOPOLOGIES,
                   help="how the processes are linked (default: the scenario's zenoh.topology):"
                        " mesh of peers, clients of a router, or a chain of peers, each robot "
                        "linked to the world, its leader and its follower")
    p.add_argument("--animate", action="store_true", help="also write figures/column.gif")
    p.add_argument("--force-resources", action="store_true",
                   help="start a fleet the resource pre-flight says is too big for this "
                        "machine")
    p.add_argument("--record", action="store_true",
                   help="record every message to run.mcap (with the run folder's tables)")
    p.add_argument("--live", nargs="?", const=mcap_options.DEFAULT_PORT,
                   type=mcap_options.port_number, metavar="PORT",
                   help=f"serve the run live to Foxglove on ws://127.0.0.1:PORT "
                        f"(default {mcap_options.DEFAULT_PORT})")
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
    p.add_argument("--resolved-fd", type=int, help=argparse.SUPPRESS)  # fleet run's hand-off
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
    # `fleet run`'s own: the scenario it loaded, in an inherited fd (fleet.scenario.handoff)
    p.add_argument("--resolved-fd", type=int, help=argparse.SUPPRESS)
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

    p = sub.add_parser("sweep", help="a grid of runs over any config keys (faults, noise, "
                                     "...) x seeds, in parallel: a table and plots")
    p.add_argument("sweep", help="sweep YAML, e.g. configs/sweeps/loss_delay.yaml")
    p.add_argument("--out", help="sweep folder (default runs/sweep-<name>-<time>; with "
                                 "--resume, the latest such folder)")
    p.add_argument("--workers", type=int, help="runs in parallel (default: the sweep's "
                                               "workers, else min(cores, 2))")
    p.add_argument("--resume", action="store_true",
                   help="skip the runs already in the folder's results.csv")
    p.set_defaults(func=cmd_sweep)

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

    p = sub.add_parser("record", help="record every message of a run to MCAP (Foxglove)")
    mcap_options.add_record_arguments(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="republish a recorded run on Zenoh, at its pace or faster")
    mcap_options.add_replay_arguments(p)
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
    from fleet.scenario.network import endpoint_problem
    from fleet.wire.keys import Keys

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
    code = _main(argv)
    # The exit code is final (a run's summary says it): a signal while the interpreter shuts
    # down, when Python has put back the default handlers, must not turn it into -SIGINT.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    # The process ends now, its files closed: leave its objects to the OS rather than to the
    # garbage collections of the interpreter's shutdown, 0.1-0.15 s once numpy, matplotlib or
    # Zenoh are loaded (issue 14: `fleet run` waits for the world's exit, then for its own).
    gc.freeze()
    return code


def _main(argv: list[str] | None) -> int:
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
    except zenoh.ZError as exc:  # a port in use, an endpoint Zenoh cannot parse or bind
        print(f"error: zenoh: {zenoh_problem(exc)}", file=sys.stderr)
        return EXIT_NETWORK
    except OSError as exc:  # a path the user named: missing, unreadable, unwritable
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
