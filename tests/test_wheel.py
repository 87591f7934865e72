"""The package works outside its checkout: build the wheel, install it into a fresh venv
outside the repository, and run a shipped scenario by name from an empty folder.

The fresh venv gets the dependencies already installed beside this interpreter through a
.pth line (offline and fast) but nothing of the repository: the `fleet` it imports is the
wheel's, which the test checks (`fleet.__file__`). The editable install, where
``fleet.examples`` is mapped onto configs/, is checked the same way.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest
from fleet_helpers import ROOT

BUILD_TIMEOUT = 300


def _copy_tracked(dest: Path) -> Path:
    """The tree as git sees it (committed and modified files), built away from the
    worktree so that no build/ or egg-info lands in it."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                            "--exclude-standard"], cwd=ROOT, capture_output=True,
                           check=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def _fresh_venv(path: Path) -> Path:
    venv.EnvBuilder(with_pip=False, symlinks=True).create(path)
    python = path / "bin" / "python"
    site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()"
                           "['purelib'])"], capture_output=True, text=True,
                          check=True).stdout.strip()
    # The dependencies from here, without this interpreter's .pth files (so no editable
    # finder of a checkout): a plain path line is added to sys.path, nothing more.
    Path(site, "deps_from_test.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


def _clean_env(venv_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = f"{venv_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return env


def _pip(python: Path, *args: str) -> None:
    # --force-reinstall: the fresh venv sees the test's own site-packages (the dependencies),
    # where column-fleet 0.1.0 is installed too; pip may then call the wheel "already
    # installed" and put nothing in the venv (seen once in CI). Where the code then comes
    # from is checked by the tests (`_fleet_location`).
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                    "--no-deps", "--force-reinstall", *args], check=True,
                   timeout=BUILD_TIMEOUT, capture_output=True)


def _fleet_location(python: Path, cwd: Path, env: dict[str, str]) -> dict[str, str]:
    code = ("import json, fleet, fleet.scenario.catalog as c; "
            "print(json.dumps({'fleet': fleet.__file__, 'examples': str(c.examples_root())}))")
    out = subprocess.run([python, "-c", code], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    src = _copy_tracked(tmp_path_factory.mktemp("src"))
    dist = tmp_path_factory.mktemp("dist")
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                          str(dist), str(src)], capture_output=True, text=True,
                         timeout=BUILD_TIMEOUT)
    assert out.returncode == 0, out.stderr[-2000:]
    (path,) = dist.glob("column_fleet-*.whl")
    return path


def test_wheel_holds_every_package_and_the_examples(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {p.parent.relative_to(ROOT).as_posix()
                for top in ("fleet", "robots", "sim_world")
                for p in (ROOT / top).rglob("__init__.py")}
    for package in packages:
        assert f"{package}/__init__.py" in names, f"{package} is not in the wheel"
    for config in (ROOT / "configs").rglob("*"):
        if config.is_file():
            rel = config.relative_to(ROOT / "configs").as_posix()
            assert f"fleet/examples/{rel}" in names, f"configs/{rel} is not in the wheel"
    assert "fleet/wire/odrive.dbc" in names
    metadata = zipfile.ZipFile(wheel).read(
        next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "License-Expression: MIT" in metadata and "Classifier: " in metadata


def test_wheel_runs_a_packaged_scenario_from_an_empty_folder(wheel: Path,
                                                             tmp_path: Path) -> None:
    venv_dir = tmp_path / "venv"
    python = _fresh_venv(venv_dir)
    _pip(python, str(wheel))
    empty = tmp_path / "empty"
    empty.mkdir()
    env = _clean_env(venv_dir)
    where = _fleet_location(python, empty, env)
    assert Path(where["fleet"]).is_relative_to(venv_dir), where  # the wheel's code runs
    assert Path(where["examples"]).is_relative_to(venv_dir), where

    fleet = str(venv_dir / "bin" / "fleet")
    version = subprocess.run([fleet, "--version"], cwd=empty, env=env, capture_output=True,
                             text=True, timeout=60)
    assert version.returncode == 0 and version.stdout.strip() == "fleet 0.1.0", version
    listed = subprocess.run([fleet, "examples"], cwd=empty, env=env, capture_output=True,
                            text=True, timeout=60)
    assert listed.returncode == 0 and "paper" in listed.stdout.split(), listed
    run = subprocess.run([fleet, "run", "paper", "--duration", "2", "--out", "out",
                          "--no-figures", "--quiet"], cwd=empty, env=env,
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads((empty / "out" / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["ticks_completed"] == 200
    assert sorted(p.name for p in empty.iterdir()) == ["out"]  # nothing else written here

    init = subprocess.run([fleet, "init", "mine"], cwd=empty, env=env, capture_output=True,
                          text=True, timeout=60)
    assert init.returncode == 0, init.stderr
    assert (empty / "mine" / "paper.yaml").read_bytes() == \
        (ROOT / "configs" / "paper.yaml").read_bytes()
    again = subprocess.run([fleet, "init", "mine"], cwd=empty, env=env, capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 2 and "already exists" in again.stderr
    assert "Traceback" not in again.stderr


def test_editable_install_reads_configs_in_place(tmp_path: Path) -> None:
    src = _copy_tracked(tmp_path / "src")
    venv_dir = tmp_path / "venv"
    python = _fresh_venv(venv_dir)
    _pip(python, "-e", str(src))
    env = _clean_env(venv_dir)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = _fleet_location(python, elsewhere, env)
    assert Path(where["fleet"]).is_relative_to(src), where
    assert Path(where["examples"]) == src / "configs"
    check = subprocess.run([python, "-m", "fleet", "check", "faults/loss30"], cwd=elsewhere,
                           env=env, capture_output=True, text=True, timeout=120)
    assert "cannot read" not in check.stdout + check.stderr, check
