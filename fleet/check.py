"""Pre-flight check of a scenario (`fleet check CONFIG`): is it worth running, and what will
it do?

Three parts, all in-process and without Zenoh:

(a) Theorem 1 (with Remark 3) for every leader-follower pair, with its margin
    min{a_j, d_j b_j} - a_i;
(b) the head's trajectory against its own ellipse (3) and against the speed bound
    min{a_j, d_j b_j} of its follower;
(c) a prediction: the same pure cores the distributed run uses (robots.control for every
    follower, sim_world.kinematics for the world), noise off, exact measurements, in the
    lockstep order of the real system (the head first, each follower with its leader's
    command of the same tick as v_i, the world saturating every command onto its ellipse).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fleet.preflight import check_plugins
from fleet.runfolder.layout import SETTLE_THRESHOLD  # the run summary's level
from fleet.runfolder.metrics import settling_time as _settling_time
from fleet.scenario.config import ConfigError, ScenarioConfig, load_checked
from robots.api import GuardedLaw
from robots.control import (
    EQUALITY_RTOL,
    Feasibility,
    ellipse_value,
    formation_errors,
    theorem1_feasibility,
)
from robots.registry import (
    PluginError,
    controller_label,
    follower_spec,
    make_law,
    make_trajectory,
)
from sim_world.kinematics import relative_measurements, saturate_to_ellipse, unicycle_step

# Controllers whose commands are proven to stay inside (3) when Theorem 1 holds; a predicted
# excursion for them is a bug or a broken hypothesis, for the others it is expected.
ELLIPSE_RESPECTING = ("paper", "sign", "paper-predictive")
# Slack on "> 1" so that a command exactly on the boundary, up to rounding, is not a failure.
ELLIPSE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class PairCheck:
    """(a): Theorem 1 for the pair leader -> follower."""

    leader: int
    follower: int
    controller: str
    feasibility: Feasibility


@dataclass(frozen=True)
class HeadCheck:
    """(b): the head's own inputs, sampled at t = 0, dt, ..., duration."""

    robot: int
    samples: int
    max_ellipse: float  # max of v^2/a_1^2 + w^2/b_1^2
    max_ellipse_t: float
    max_speed: float  # max |v_1|
    max_speed_t: float
    a: float  # a_1: Theorem 1 assumes |v_1| <= a_1
    follower: int
    speed_bound: float  # min{a_j, d_j b_j} of the follower


@dataclass(frozen=True)
class FollowerPrediction:
    """(c): what the in-process run predicts for one follower."""

    leader: int
    follower: int
    controller: str
    settling_time: float | None  # first t from which E stays below SETTLE_THRESHOLD
    final_e: float
    max_e: float
    max_ellipse: float  # of the command as sent, before the world saturates it
    saturations: int  # ticks on which the world cut this robot's command
    controller_errors: int = 0  # ticks the law failed on (the robot would stop)
    last_controller_error: str = ""


@dataclass(frozen=True)
class Violation:
    kind: str  # theorem1 | head_ellipse | head_speed | ellipse
    subject: str  # "pair 2->3" or "robot 1"
    message: str


@dataclass(frozen=True)
class PluginCheck:
    """(d): a follower's controller imported, its signature checked, run over PROBES."""

    follower: int
    controller: str
    source: str  # built-in, an entry point, or module:function
    stamps: tuple[str, ...]  # the optional inputs its law takes
    probes_ok: int
    probe_error: str  # "" if every probe gave a finite (v, w)


@dataclass
class CheckReport:
    source: str
    name: str
    dt: float
    duration: float
    ticks: int
    pairs: list[PairCheck]
    head: HeadCheck
    predictions: list[FollowerPrediction]
    head_saturations: int
    plugins: list[PluginCheck] = field(default_factory=list)
    violations: list[Violation] = field(default_factory=list)
    elapsed_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.violations


# --- (a) ---------------------------------------------------------------------------------


def _check_pairs(config: ScenarioConfig) -> tuple[list[PairCheck], list[Violation]]:
    pairs, violations = [], []
    for i_robot, j_robot in zip(config.robots, config.robots[1:]):
        leader, follower = i_robot.id, j_robot.id
        result = theorem1_feasibility(i_robot.a, j_robot.a, j_robot.b,
                                      j_robot.d)  # type: ignore[arg-type]
        pairs.append(PairCheck(leader, follower,
                               controller_label(config.robot(follower).controller), result))
        if not result.feasible:
            violations.append(Violation(
                "theorem1", f"pair {leader}->{follower}",
                f"pair {leader}->{follower} fails Theorem 1 (a_i < min{{a_j, d_j b_j}}): "
                f"{result.reason}, margin {result.margin:.6g}"))
    return pairs, violations


# --- (b) ---------------------------------------------------------------------------------


def head_warnings(config: ScenarioConfig) -> list[str]:
    """What `fleet check` fails on about the head's own trajectory, for `fleet run` to warn
    of: the head leaves its ellipse, or outruns its follower's bound."""
    if len(config.robots) < 2:
        return []
    return [v.message for v in _check_head(config)[1]]


def _check_head(config: ScenarioConfig) -> tuple[HeadCheck, list[Violation]]:
    head, follower = config.robots[0], config.robots[1]
    trajectory = make_trajectory(head.trajectory)
    # Every tick the run commands, plus t = duration itself: the check covers [0, duration].
    times = np.arange(config.n_ticks + 1) * config.dt
    inputs = np.array([trajectory(float(t)) for t in times])
    v, w = inputs[:, 0], inputs[:, 1]
    ellipse = (v / head.a) ** 2 + (w / head.b) ** 2
    speed = np.abs(v)
    k_e, k_v = int(np.argmax(ellipse)), int(np.argmax(speed))
    bound = min(follower.a, follower.d * follower.b)  # type: ignore[operator]
    check = HeadCheck(
        robot=head.id, samples=len(times),
        max_ellipse=float(ellipse[k_e]), max_ellipse_t=float(times[k_e]),
        max_speed=float(speed[k_v]), max_speed_t=float(times[k_v]), a=head.a,
        follower=follower.id, speed_bound=bound,
    )
    violations = []
    if check.max_ellipse > 1.0 + ELLIPSE_TOLERANCE:
        violations.append(Violation(
            "head_ellipse", f"robot {head.id}",
            f"robot {head.id} (the head) leaves its ellipse (3): v^2/a^2 + w^2/b^2 = "
            f"{check.max_ellipse:.6g} > 1 at t = {check.max_ellipse_t:g} s "
            f"(a = {head.a:.6g}, b = {head.b:.6g})"))
    # Equality is Remark 3's admissible case, hence the relative tolerance.
    if check.max_speed > bound and not math.isclose(check.max_speed, bound,
                                                    rel_tol=EQUALITY_RTOL):
        violations.append(Violation(
            "head_speed", f"pair {head.id}->{follower.id}",
            f"pair {head.id}->{follower.id}: the head's |v| reaches {check.max_speed:.6g} at "
            f"t = {check.max_speed_t:g} s, above its follower's bound min{{a_j, d_j b_j}} = "
            f"{bound:.6g}: the feedforward point can leave robot {follower.id}'s ellipse"))
    return check, violations


# --- (c) ---------------------------------------------------------------------------------


def _simulate(config: ScenarioConfig) -> tuple[list[FollowerPrediction], int]:
    robots = config.robots
    n, ticks, dt = len(robots), config.n_ticks, config.dt
    trajectory = make_trajectory(robots[0].trajectory)
    controllers = [make_law(r.controller, follower_spec(r), f"robots[{n + 1}].controller")
                   for n, r in enumerate(robots[1:])]
    d = [float(r.d) for r in robots[1:]]  # type: ignore[arg-type]
    a = np.array([r.a for r in robots])
    b = np.array([r.b for r in robots])
    followers = np.arange(1, n)
    leaders = followers - 1
    poses = np.array([r.pose for r in robots], dtype=float)
    e = np.empty((ticks, n - 1))
    ellipse = np.empty((ticks, n - 1))
    cut = np.zeros(n, dtype=int)
    v = np.empty(n)
    w = np.empty(n)
    for k in range(ticks):
        # Python floats from here on: the robots compute in floats, and numpy scalars in a
        # per-tick loop would only be slower.
        l_all, psi_all, beta_all = (arr.tolist() for arr in
                                    relative_measurements(poses, leaders, followers))
        v[0], w[0] = trajectory(k * dt)
        for m, controller in enumerate(controllers):
            x_ij, y_ij = formation_errors(l_all[m], psi_all[m], d[m])
            e[k, m] = math.hypot(x_ij, y_ij)
            # v_i is the leader's command as sent, as the robot node receives it; the
            # reading and the leader's command are of this tick (no delay).
            t_k = k * dt
            v[m + 1], w[m + 1] = controller(l_all[m], psi_all[m], beta_all[m], float(v[m]),
                                            float(w[m]), t_k, t_k, t_k)
            ellipse[k, m] = ellipse_value(float(v[m + 1]), float(w[m + 1]),
                                          robots[m + 1].a, robots[m + 1].b)
        v_sat, w_sat, saturated = saturate_to_ellipse(v, w, a, b)
        cut += saturated
        poses = unicycle_step(poses, v_sat, w_sat, dt)
    t = np.arange(ticks) * dt
    predictions = []
    for m, robot in enumerate(robots[1:]):
        finite = e[:, m][np.isfinite(e[:, m])]
        predictions.append(FollowerPrediction(
            leader=robot.id - 1, follower=robot.id, controller=controller_label(robot.controller),
            settling_time=_settling_time(t, e[:, m], SETTLE_THRESHOLD),
            final_e=float(e[-1, m]),
            max_e=float(finite.max()) if len(finite) else math.nan,
            max_ellipse=float(np.nanmax(ellipse[:, m])) if np.isfinite(ellipse[:, m]).any()
            else math.nan,
            saturations=int(cut[m + 1]),
            controller_errors=controllers[m].errors,
            last_controller_error=controllers[m].last_error,
        ))
    return predictions, int(cut[0])


# (l/d, psi, beta, v_i, w_i): at the target, off to each side, far, close, behind, turning.
PROBES = ((1.0, 0.0, 0.0, 0.5, 0.0), (1.5, 0.4, 0.3, 0.8, 0.2), (0.6, -0.7, -0.5, 0.2, -0.3),
          (3.0, 2.5, 1.0, 0.0, 0.0), (1.0, math.pi, -math.pi / 2, 1.0, 0.5))


def _check_plugins(config: ScenarioConfig) -> tuple[list[PluginCheck], list[Violation]]:
    """(d): a fresh law per follower (its state kept apart from (c)'s), over PROBES."""
    from robots.registry import known_names

    names = known_names()
    checks, violations = [], []
    for n, robot in enumerate(config.robots[1:]):
        label = controller_label(robot.controller)
        law: GuardedLaw = make_law(robot.controller, follower_spec(robot),
                                   f"robots[{n + 1}].controller")
        source = (f"module {robot.controller.entry}" if robot.controller.entry
                  else names.get(robot.controller.kind, "?"))
        d = float(robot.d)  # type: ignore[arg-type]
        for k, (l_d, psi, beta, v_i, w_i) in enumerate(PROBES):
            t = k * config.dt
            law(l_d * d, psi, beta, v_i, w_i, t, t, t)
        checks.append(PluginCheck(robot.id, label, source, law.stamps,
                                  len(PROBES) - law.errors, law.last_error))
        if law.errors:
            violations.append(Violation(
                "controller", f"robot {robot.id}",
                f"robot {robot.id}: controller {label!r} failed {law.errors} of "
                f"{len(PROBES)} probe readings ({law.last_error})"))
    return checks, violations


def _check_predictions(predictions: list[FollowerPrediction]) -> list[Violation]:
    violations = []
    for p in predictions:
        if p.controller_errors:
            violations.append(Violation(
                "controller", f"robot {p.follower}",
                f"robot {p.follower}: controller {p.controller!r} failed on "
                f"{p.controller_errors} predicted ticks (it would stop there); first failure "
                f"logged, last: {p.last_controller_error}"))
        if p.controller in ELLIPSE_RESPECTING and not p.max_ellipse <= 1.0 + ELLIPSE_TOLERANCE:
            violations.append(Violation(
                "ellipse", f"pair {p.leader}->{p.follower}",
                f"pair {p.leader}->{p.follower}: controller {p.controller!r} is predicted to "
                f"command robot {p.follower} outside its ellipse (3): largest "
                f"v^2/a^2 + w^2/b^2 = {p.max_ellipse:.6g} > 1 "
                f"({p.saturations} saturated ticks)"))
    return violations


def check_scenario(config: ScenarioConfig) -> CheckReport:
    """Run (a), (b) and (c) on a loaded scenario; the violations say what fails and by how
    much."""
    start = time.perf_counter()
    pairs, violations = _check_pairs(config)
    head, head_violations = _check_head(config)
    plugins, plugin_violations = _check_plugins(config)
    predictions, head_saturations = _simulate(config)
    report = CheckReport(
        source=config.source, name=config.name, dt=config.dt, duration=config.duration,
        ticks=config.n_ticks, pairs=pairs, head=head, predictions=predictions,
        head_saturations=head_saturations, plugins=plugins,
        violations=violations + head_violations + plugin_violations
        + _check_predictions(predictions),
    )
    report.elapsed_s = time.perf_counter() - start
    return report


# --- output ------------------------------------------------------------------------------


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows)]
    def line(cells: list[str]) -> str:
        return "  ".join(str(c).ljust(wd) for c, wd in zip(cells, widths)).rstrip()
    return [line(header), line(["-" * wd for wd in widths])] + [line(r) for r in rows]


def _g(value: float | None, spec: str = ".4g") -> str:
    return "never" if value is None else format(value, spec)


def format_report(report: CheckReport) -> str:
    """The report as readable text: three tables, then the verdict and its violations."""
    out = [f"fleet check: {report.name} ({report.source}); {report.ticks} ticks of "
           f"dt = {report.dt:g} s, {report.duration:g} s", "",
           "(a) Theorem 1: a_i < min{a_j, d_j b_j} (Remark 3: a_i = min{a_j, d_j b_j}, "
           "a_j != d_j b_j)"]
    out += _table(
        ["pair", "controller", "bound", "margin", "verdict"],
        [[f"{p.leader}->{p.follower}", p.controller, f"{p.feasibility.bound:.6g}",
          f"{p.feasibility.margin:.6g}",
          ("ok (Remark 3 equality)" if p.feasibility.by_remark_3 else "ok")
          if p.feasibility.feasible else f"FAIL: {p.feasibility.reason}"]
         for p in report.pairs])
    h = report.head
    out += ["", f"(b) head, robot {h.robot}: {h.samples} samples over [0, {report.duration:g}] s"]
    out += _table(
        ["quantity", "largest", "at t (s)", "limit", "verdict"],
        [["v^2/a^2 + w^2/b^2", f"{h.max_ellipse:.6g}", f"{h.max_ellipse_t:g}", "1",
          "ok" if h.max_ellipse <= 1.0 + ELLIPSE_TOLERANCE else "FAIL"],
         [f"|v| vs min{{a_j, d_j b_j}} of robot {h.follower}", f"{h.max_speed:.6g}",
          f"{h.max_speed_t:g}", f"{h.speed_bound:.6g}",
          "ok" if not any(v.kind == "head_speed" for v in report.violations) else "FAIL"]])
    out += ["", "(c) prediction: the pure cores in-process, noise off, exact measurements; "
                f"E settles below {SETTLE_THRESHOLD:g} m"]
    out += _table(
        ["pair", "controller", "settling (s)", "final E (m)", "max E (m)", "max ellipse",
         "saturated ticks"],
        [[f"{p.leader}->{p.follower}", p.controller, _g(p.settling_time, ".2f"),
          f"{p.final_e:.3g}", f"{p.max_e:.3g}", f"{p.max_ellipse:.4g}", str(p.saturations)]
         for p in report.predictions])
    out.append(f"head (robot {report.head.robot}) saturated ticks: {report.head_saturations}")
    out += ["", f"(d) controllers: imported, signature checked, {len(PROBES)} probe readings"]
    out += _table(
        ["robot", "controller", "from", "stamps", "probes ok", "predicted failures"],
        [[str(c.follower), c.controller, c.source, ",".join(c.stamps) or "-",
          f"{c.probes_ok}/{len(PROBES)}", str(p.controller_errors)]
         for c, p in zip(report.plugins, report.predictions)])
    out.append("")
    if report.ok:
        out.append(f"PASS: no violation ({report.elapsed_s:.3f} s)")
    else:
        out.append(f"FAIL: {len(report.violations)} violation(s) ({report.elapsed_s:.3f} s)")
        out += [f"  - {v.message}" for v in report.violations]
    return "\n".join(out) + "\n"


def run_check(path: str, overrides: dict[str, Any] | None = None) -> tuple[int, str]:
    """Load `path` (an infeasible pair is reported, not refused; any other broken value
    raises ConfigError), check it; returns (0 if no violation else 1, the report's text)."""
    config = load_checked(path, overrides, allow_infeasible=True, check=check_plugins)
    try:
        report = check_scenario(config)
    except PluginError as exc:  # unknown or unloadable: the same line as `fleet run` gives
        raise ConfigError(config.source, exc.key, exc.rule) from exc
    return (0 if report.ok else 1), format_report(report)
