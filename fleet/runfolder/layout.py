"""The run folder's layout: every file name, CSV column and summary key, defined once.

A run folder (``fleet run --out DIR``) holds::

    config.yaml      the scenario as resolved (written at the start)
    states.csv       t, robot, x, y, theta, v, w: ground truth and the command applied
    errors.csv       t, leader, follower, x_err, y_err, E, ellipse: each pair per tick
    commands.csv     t, robot, v, w: the commands as the robots sent them
    summary.json     per pair and per run figures (written at the end, and on a clean stop)
    events.jsonl     faults and what they did, one JSON object a line
    run.json         how to reach the run while it lives (`fleet status`)
    can.log          the CAN frames, when CAN is on (or can.blf)
    run.mcap         every message, with ``fleet run --record``
    logs/            one log per process
    figures/         Figs. 5-8 of `fleet report`, column.gif of `--animate`

The CSVs are written with ``\\n`` line ends by `fleet.runfolder.writer` and read by
`fleet.runfolder.reader` only.
"""

from __future__ import annotations

from pathlib import Path

CONFIG_FILE = "config.yaml"
STATES_FILE = "states.csv"
ERRORS_FILE = "errors.csv"
COMMANDS_FILE = "commands.csv"
SUMMARY_FILE = "summary.json"
EVENTS_FILE = "events.jsonl"
RUN_INFO_FILE = "run.json"
MCAP_FILE = "run.mcap"
LOGS_DIR = "logs"
FIGURES_DIR = "figures"
FIGURE_NAMES = (  # in FIGURES_DIR: the paper's Figs. 5-8 (fleet.report draws them)
    "fig5_trajectories.png",
    "fig6_formation_errors.png",
    "fig7_velocities.png",
    "fig8_constraint_ellipses.png",
)
CSV_LINE_END = "\n"

STATES_COLUMNS = ("t", "robot", "x", "y", "theta", "v", "w")
ERRORS_COLUMNS = ("t", "leader", "follower", "x_err", "y_err", "E", "ellipse")
COMMANDS_COLUMNS = ("t", "robot", "v", "w")
CSV_COLUMNS = {STATES_FILE: STATES_COLUMNS, ERRORS_FILE: ERRORS_COLUMNS,
               COMMANDS_FILE: COMMANDS_COLUMNS}
ID_COLUMNS = frozenset({"robot", "leader", "follower"})  # integers; every other is a float

# The summary's thresholds: the paper's Fig. 6 shows the errors essentially gone by t = 20 s,
# and 5 cm is a tenth of a robot length.
SETTLE_THRESHOLD = 0.05  # m: "the time E first stays below"
LATE_WINDOW_START = 20.0  # s: "the largest E after"

# summary.json: top-level keys, and the keys of each pair under PAIRS ("1->2").
OUTCOME = "outcome"
ERROR = "error"
PAIRS = "pairs"
TICKS_COMPLETED = "ticks_completed"
TICKS_PLANNED = "ticks_planned"
WALL_TIME = "wall_time_s"
MESSAGES_DROPPED = "messages_dropped"
WORLD = "world"
SATURATIONS = "saturations"  # under WORLD: robot id -> commands cut to the ellipse
OUTCOME_COMPLETED = "completed"
OUTCOME_STOPPED = "stopped"

FINAL_E = "final_E"
MAX_E_LATE = "max_E_after_20s"
RMS_E = "rms_E"
MAX_ELLIPSE = "max_ellipse"
SETTLING_TIME = "settling_time_E_below_0.05"


def pair_name(leader: int, follower: int) -> str:
    """The key of one pair under the summary's PAIRS."""
    return f"{leader}->{follower}"


def figures_dir(run_dir: Path) -> Path:
    return Path(run_dir) / FIGURES_DIR


def logs_dir(run_dir: Path) -> Path:
    return Path(run_dir) / LOGS_DIR
