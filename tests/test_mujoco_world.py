"""The MuJoCo world: a rigid-body differential drive per robot behind the same interface."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("mujoco")

from contract_suite import ROOT, WorldContract, _fleet  # noqa: E402
from fleet_helpers import read_rows, run_fleet  # noqa: E402

from fleet.scenario.config import ConfigError, parse_config  # noqa: E402
from fleet.wire.can_codec import CMD_GET_ENCODER_ESTIMATES, decode_frame  # noqa: E402
from robots.can_axis import AxisLifecycle  # noqa: E402
from sim_world.backend import SimWorld  # noqa: E402
from sim_world.kinematics import unicycle_step  # noqa: E402
from sim_world.mujoco_world import MujocoWorld  # noqa: E402

PAPER_MUJOCO = ROOT / "configs" / "paper_mujoco.yaml"
DT = 0.01


def scenario(**top) -> dict:
    """Two robots on wheels V = 2, L = 0.5, r = 0.1, far apart."""
    raw = {"dt": DT, "duration": 5.0, "world": {"kind": "mujoco"},
           "robots": [{"id": 1, "pose": [0, 0, 0], "wheels": {"V": 2.0, "L": 0.5, "r": 0.1}},
                      {"id": 2, "pose": [-3, 2, 1.0], "wheels": {"V": 2.0, "L": 0.5, "r": 0.1},
                       "d": 1.0}]}
    raw.update(top)
    return raw


def drive(world: MujocoWorld, command: tuple[float, float], ticks: int) -> list[tuple]:
    applied = []
    for k in range(ticks):
        world.sense(k, k * DT)
        applied.append(world.actuate({1: command, 2: (0.0, 0.0)}, DT)[1])
    return applied


def test_a_constant_command_follows_the_arc_after_a_lag() -> None:
    world = MujocoWorld(parse_config(scenario()))
    v, w = 0.6, 0.8
    applied = drive(world, (v, w), 300)
    # The wheels start at rest: the first ticks are well short of the command ...
    assert applied[0][0] < 0.5 * v
    # ... and within two seconds the PI velocity loops hold it.
    late = np.array(applied[200:])
    assert np.allclose(late[:, 0], v, rtol=0.05) and np.allclose(late[:, 1], w, rtol=0.05)
    ideal = np.array([[0.0, 0.0, 0.0]])
    for _ in range(300):
        ideal = unicycle_step(ideal, np.array([v]), np.array([w]), DT)
    pose = world.truth()[0]
    drive(world, (v, w), 100)
    later = world.truth()[0]
    # It is on an arc of radius v / w: both poses see the same centre at v / w on their left.
    radius = v / w
    centres = [p[:2] + radius * np.array([-math.sin(p[2]), math.cos(p[2])]) for p in (pose, later)]
    assert np.hypot(*(centres[0] - centres[1])) < 0.02
    # Its start lagged: it is behind the ideal unicycle's arc, but not far.
    assert 0.02 < np.hypot(*(pose[:2] - ideal[0, :2])) < 0.6
    # The robot standing still has not moved.
    assert np.allclose(world.truth()[1], [-3, 2, 1.0], atol=1e-4)


def test_two_worlds_with_the_same_inputs_agree_bit_for_bit() -> None:
    config = parse_config(scenario(noise={"l": 0.01, "psi": 0.01, "beta": 0.01}))
    worlds = [MujocoWorld(config), MujocoWorld(config)]
    trace = []
    for world in worlds:
        readings = []
        for k in range(200):
            readings.append(world.sense(k, k * DT)[2])
            world.actuate({1: (0.8 * math.sin(k / 30), 1.5), 2: (0.3, -0.4)}, DT)
        trace.append((world.truth().tobytes(), readings))
    assert trace[0] == trace[1]


def test_readings_are_the_kinematic_worlds_for_the_same_poses_and_seed() -> None:
    config = parse_config(scenario(seed=7, noise={"l": 0.02, "psi": 0.01, "beta": 0.03}))
    physics, kinematic = MujocoWorld(config), SimWorld(config)
    assert np.allclose(physics.truth(), kinematic.truth(), rtol=0, atol=1e-12)  # at the pose
    for k in range(3):
        kinematic.restore(physics.truth())
        assert physics.sense(k, k * DT) == kinematic.sense(k, k * DT)
        physics.actuate({1: (0.5, 0.5), 2: (0.2, -1.0)}, DT)


def test_a_wheel_command_beyond_V_is_clipped_and_counted() -> None:
    world = MujocoWorld(parse_config(scenario()))
    drive(world, (3.0, 0.0), 150)  # 1.5 V on both wheels
    assert world.saturations() == {1: 300, 2: 0}
    report = world.wheel_report()[1]
    assert report["max_wheel_speed_over_V"] == pytest.approx(1.5)
    # The wheels reach V; a PI loop overshoots a little (the integral is held while the
    # torque saturates, so not by the whole spin-up).
    assert 0.95 < report["max_achieved_wheel_speed_over_V"] < 1.05


def test_with_can_the_drivers_set_points_move_it_and_the_encoders_read_the_joints() -> None:
    config = parse_config(scenario(can={"enabled": True}))
    world = MujocoWorld(config)
    drive1 = world.drives[1]
    # The drives boot IDLE, as ODrive firmware does: the robot's start-up arms them first.
    arming = AxisLifecycle(1, config.robot(1).can_nodes).startup_frames(0.0)
    assert world.deliver_frames(1, arming, 0.0) == [None] * len(arming)
    for k in range(100):
        t = k * DT
        world.sense(k, t)
        for frame in drive1.command_frames(0.5, 0.0, t):
            assert world.deliver_frames(1, [frame], t) == [None]
        world.actuate({}, DT)  # with CAN on, the frames drive the wheels
    travelled = world.truth()[0, 0]
    assert 0.35 < travelled < 0.5  # 1 s at 0.5 m/s, less the spin-up
    assert np.allclose(world.truth()[1], [-3, 2, 1.0], atol=1e-4)  # nobody commanded robot 2
    frames = world.driver_frames(1, 100 * DT)
    encoders = [decode_frame(f) for f in frames
                if decode_frame(f).cmd_id == CMD_GET_ENCODER_ESTIMATES]
    assert len(encoders) == 2
    joint_speeds = world.data.qvel[world._wheel_dof[0]] / (2 * math.pi)
    for estimate, joint_speed in zip(encoders, joint_speeds):
        turns = float(estimate.signals["Pos_Estimate"])
        assert turns * 2 * math.pi * 0.1 == pytest.approx(travelled, abs=0.02)
        speed = float(estimate.signals["Vel_Estimate"])
        assert speed == pytest.approx(joint_speed, rel=1e-6)  # float32 on the wire
        assert speed == pytest.approx(0.5 / (2 * math.pi * 0.1), rel=0.06)


@pytest.mark.parametrize(("world", "key"), [
    ({"kind": "bullet"}, "world.kind"),
    ({"kind": "mujoco", "mass": 5}, "world.mass"),
    ({"kind": "kinematic", "substeps": 4}, "world.substeps"),
    ({"kind": "mujoco", "substeps": 0}, "world.substeps"),
    ({"kind": "mujoco", "torque_limit": -1}, "world.torque_limit"),
])
def test_a_bad_world_names_its_key(world: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(scenario(world=world), "s.yaml")
    assert info.value.key == key


def test_the_cli_refuses_a_bad_world_in_one_line(tmp_path: Path) -> None:
    config = tmp_path / "bad.yaml"
    config.write_text(yaml.safe_dump(scenario(world={"kind": "mujoco", "friction": "sticky"})))
    result = run_fleet("run", str(config), "--out", str(tmp_path / "run"))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "world.friction" in result.stderr


class TestMujocoWorldContract(WorldContract):
    """The contract suite against `fleet world` on the physics world."""

    def start_world(self, config: Path, run_id: str, endpoint: str, out_dir: Path
                    ) -> subprocess.Popen:
        raw = yaml.safe_load(config.read_text())
        raw["world"] = {"kind": "mujoco"}  # robots without wheels: eq. (1) gives V and L
        config.write_text(yaml.safe_dump(raw))
        return subprocess.Popen(
            [*_fleet(), "world", str(config), "--run-id", run_id, "--out", str(out_dir),
             "--listen", endpoint], cwd=ROOT, stdout=subprocess.DEVNULL,
            stderr=open(out_dir.parent / "world.log", "wb"))


def test_paper_mujoco_runs_twice_to_identical_csvs(tmp_path: Path) -> None:
    outputs = []
    for name in ("a", "b"):
        result = run_fleet("run", str(PAPER_MUJOCO), "--out", str(tmp_path / name), "--quiet",
                           "--no-figures", "--duration", "6", timeout=180)
        assert result.returncode == 0, result.stderr
        outputs.append([(tmp_path / name / f).read_bytes()
                        for f in ("states.csv", "errors.csv", "commands.csv")])
    assert outputs[0] == outputs[1]
    rows = read_rows(tmp_path / "a" / "errors.csv")
    assert len(rows) == 2 * 600
    # Rigid bodies are not separable (they may touch): no tick runs pipelined down the
    # column; the head's tick opens as soon as it answered the one before (issue 14; on a
    # loaded machine a tick whose barrier the head's answer completes opens for all).
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["ticks_pipelined"] == 0
    assert summary["ticks_opened_ahead_for_head"] > summary["ticks_completed"] // 2
    # The column closes in from E ~ 1.5 m in these 6 s (docs/physics.md has the full run).
    assert max(float(r["E"]) for r in rows if float(r["t"]) > 5.9) < 0.3


def test_compare_the_two_worlds_in_one_table_and_one_figure(tmp_path: Path) -> None:
    out = tmp_path / "compare"
    result = run_fleet("compare", str(PAPER_MUJOCO), "--worlds", "kinematic,mujoco",
                       "--out", str(out), "--set", "duration=4", timeout=300)
    assert result.returncode == 0, result.stderr
    rows = {r["controller"]: r for r in read_rows(out / "compare.csv")}
    assert list(rows) == ["kinematic", "mujoco"]
    assert [yaml.safe_load((out / k / "config.yaml").read_text())["world"]["kind"]
            for k in rows] == ["kinematic", "mujoco"]
    # Same scenario and seed: only the world differs, and so does the outcome.
    assert rows["kinematic"]["final_E"] != rows["mujoco"]["final_E"]
    # The kinematic world applies what was sent; the physical wheels do not, exactly.
    kinematic = rows["kinematic"]
    assert float(kinematic["max_ellipse_applied"]) == pytest.approx(
        float(kinematic["max_ellipse"]), rel=1e-9)
    assert float(rows["mujoco"]["max_ellipse_applied"]) != float(rows["mujoco"]["max_ellipse"])
    assert (out / "compare.png").read_bytes()[:4] == b"\x89PNG"


def test_compare_refuses_an_unknown_world(tmp_path: Path) -> None:
    result = run_fleet("compare", str(PAPER_MUJOCO), "--worlds", "kinematic,gazebo",
                       "--out", str(tmp_path / "c"))
    assert result.returncode == 2 and "unknown ['gazebo']" in result.stderr
