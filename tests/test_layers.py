"""The layers of docs/architecture.md hold: `lint-imports` (import-linter, the contracts in
pyproject.toml) passes on the tree, and fails, naming the contract, when a forbidden import
is added to a copy of it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fleet", "robots", "sim_world")


def _lint_imports(tree: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    exe = Path(sys.executable).with_name("lint-imports")
    return subprocess.run([str(exe), "--no-cache"], cwd=tree, env=env, capture_output=True,
                          text=True, timeout=120)


def _copy_tree(dest: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, dest / name,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def test_the_layer_contracts_hold() -> None:
    result = _lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "broken" not in result.stdout.split("Contracts:")[-1].replace("0 broken", "")


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("robots/control.py", "import fleet.launcher", "Robots and worlds stand on the foundation"),
    ("fleet/world/shell.py", "import sim_world.backend", "The world shell drives any world"),
    ("fleet/wire/contract.py", "import zenoh", "Pure layers import no Zenoh"),
    ("fleet/scenario/constraints.py", "import fleet.report", "The foundation imports nothing"),
])
def test_a_forbidden_import_breaks_its_contract(tmp_path: Path, module: str, line: str,
                                                contract: str) -> None:
    tree = _copy_tree(tmp_path)
    path = tree / module
    path.write_text(path.read_text() + f"\n{line}  # added by the test\n")
    result = _lint_imports(tree)
    assert result.returncode != 0
    assert contract in result.stdout
    assert f"{module[:-3].replace('/', '.')} ->" in result.stdout


def test_every_tool_module_is_named_by_the_contracts() -> None:
    """A new fleet/*.py (a tool) must be in the contracts' lists, or the foundation could
    import it unseen: the contracts name tools one by one."""
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    forbidden = set(contracts["contracts"][0]["forbidden_modules"])
    foundation = {"fleet.faults", "fleet.__init__", "fleet.__main__"}
    tools = {f"fleet.{p.stem}" for p in (ROOT / "fleet").glob("*.py")} - foundation
    assert tools <= forbidden, sorted(tools - forbidden)


MAX_MODULE_LINES = 400  # issue 10: a module that grows past this does more than one job
MAX_SHELL_CLASS_LINES = 250  # the world shell stays thin: its work is its collaborators'


def test_no_module_does_more_than_one_job() -> None:
    too_long = {str(path.relative_to(ROOT)): n
                for name in (*PACKAGES, "bench") for path in (ROOT / name).rglob("*.py")
                if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not too_long, f"over {MAX_MODULE_LINES} lines: {too_long}"


def test_the_world_shell_class_is_thin() -> None:
    import ast

    tree = ast.parse((ROOT / "fleet" / "world" / "shell.py").read_text())
    node = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "WorldNode")
    assert node.end_lineno is not None
    assert node.end_lineno - node.lineno + 1 <= MAX_SHELL_CLASS_LINES


def _calls(attr: str, of: str) -> dict[str, list]:
    """Every call `of.attr(...)` in the packages, by module path: the nodes."""
    import ast

    found: dict[str, list] = {}
    for name in PACKAGES:
        for path in (ROOT / name).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.func.attr == attr and isinstance(node.func.value, ast.Name)
                        and node.func.value.id == of):
                    found.setdefault(str(path.relative_to(ROOT)), []).append(node)
    return found


def test_every_program_opens_zenoh_one_way() -> None:
    """`fleet.node.inbox.stoppable_session`: a stop is heard while Zenoh opens or closes
    (a `zenoh.open` of its own waited out a 10 s handshake before its process heard one)."""
    assert set(_calls("open", "zenoh")) == {"fleet/node/inbox.py"}


def test_every_stop_handler_is_installed_one_way() -> None:
    """`fleet.node.stop.install_stop_handlers`: both signals, a stack dump on SIGUSR1. What
    else sets a handler only puts a default back or ignores a signal."""
    import ast

    defaults = {"SIG_IGN", "SIG_DFL", "default_int_handler"}
    own = {path for path, nodes in _calls("signal", "signal").items() for node in nodes
           if not (len(node.args) == 2 and isinstance(node.args[1], ast.Attribute)
                   and node.args[1].attr in defaults)}
    assert own == {"fleet/node/stop.py"}
