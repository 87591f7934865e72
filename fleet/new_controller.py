"""`fleet new-controller NAME`: a minimal installable controller package for the user to edit.

It writes ``NAME/`` with a pyproject that registers the factory under the entry-point group
``column_fleet.controllers`` (so that after ``pip install -e NAME`` a scenario selects it as
``controller: NAME``), the factory (the paper's (24)-(25), written out as the starting
point), and a test of the interface's rules (docs/controllers.md walks through it).
"""

from __future__ import annotations

import re
from pathlib import Path

NAME_RULE = re.compile(r"^[a-z][a-z0-9]*(?:-[a-z0-9]+)*$")

PYPROJECT = '''\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "{name}"
version = "0.1.0"
description = "A column-fleet follower controller: {name}"
requires-python = ">=3.10"
# column-fleet itself is not listed: it is the host that imports this package.
dependencies = []

[project.entry-points."column_fleet.controllers"]
{name} = "{package}.controller:make_controller"

[tool.setuptools]
packages = ["{package}"]

[tool.pytest.ini_options]
pythonpath = ["."]
'''

CONTROLLER = '''\
"""The {name} controller for column-fleet (docs/controllers.md in column-fleet).

`make_controller` is called once per robot process with the follower's spec and returns the
law the robot calls every tick. Start from the paper's (24)-(25) below and change it.
"""

from __future__ import annotations

import math

from robots.api import ControlLaw, FollowerSpec
from robots.control import ellipse_intersections, feedforward, formation_errors


def make_controller(spec: FollowerSpec) -> ControlLaw:
    """spec.a, spec.b: the follower's ellipse v^2/a^2 + w^2/b^2 <= 1; spec.d: its separation
    from the leader (m); spec.params: the scenario's `controller.params` mapping."""
    a, b, d = spec.a, spec.b, spec.d
    gain = float(spec.params.get("gain", 1.0))  # an example parameter: 1 is the paper's law

    def law(l: float, psi: float, beta: float, v_i: float, w_i: float, t: float
            ) -> tuple[float, float]:
        x, y = formation_errors(l, psi, d)  # (9)-(10)
        ff_v, ff_w = feedforward(v_i, beta, d)
        c_v, b_w = ellipse_intersections(v_i, beta, a, b, d)
        lam_x, lam_y = min(gain * abs(x), 1.0), min(gain * abs(y), 1.0)
        v = lam_x / 2.0 * (math.copysign(c_v, x) - ff_v) + ff_v  # (24)
        w = lam_y / 2.0 * (math.copysign(b_w, y) - ff_w) + ff_w  # (25)
        return v, w

    return law
'''

TEST = '''\
"""The rules column-fleet holds a controller to: a finite (v, w) for every reading, inside the
ellipse (3) when Theorem 1 holds, and no motion relative to a leader that is where it should be.
Run: python -m pytest {folder}"""

from __future__ import annotations

import math

from robots.api import FollowerSpec, check_signature, validate_output

from {package}.controller import make_controller

SPEC = FollowerSpec(robot=2, a=math.sqrt(2), b=math.sqrt(32), d=1.0, params={{}})


def test_the_law_takes_the_interface() -> None:
    check_signature("{name}", make_controller(SPEC))


def test_finite_and_inside_the_ellipse_over_a_grid_of_readings() -> None:
    law = make_controller(SPEC)
    for l in (0.2, 1.0, 2.5):
        for psi in (-2.0, -0.3, 0.0, 0.3, 2.0):
            for beta in (-1.0, 0.0, 1.0):
                v, w = validate_output("{name}", law(l, psi, beta, 0.5, 0.1, 0.0))
                assert (v / SPEC.a) ** 2 + (w / SPEC.b) ** 2 <= 1.0 + 1e-9


def test_at_the_target_it_keeps_the_leader_s_pace() -> None:
    v, w = make_controller(SPEC)(SPEC.d, 0.0, 0.0, 0.5, 0.0, 0.0)
    assert math.isclose(v, 0.5) and abs(w) < 1e-12
'''


def write_skeleton(name: str, out: Path | None = None) -> Path:
    """Write the package skeleton into `out` (default ./NAME); returns the folder."""
    if not NAME_RULE.match(name):
        raise ValueError(f"new-controller: NAME must be lower-case letters, digits and "
                         f"single dashes, starting with a letter (e.g. my-controller), got "
                         f"{name!r}")
    folder = Path(out) if out is not None else Path(name)
    if folder.exists() and any(folder.iterdir()):
        raise ValueError(f"new-controller: {folder} exists and is not empty")
    package = name.replace("-", "_")
    fields = {"name": name, "package": package, "folder": folder.name}
    (folder / package).mkdir(parents=True, exist_ok=True)
    (folder / "tests").mkdir(exist_ok=True)
    (folder / "pyproject.toml").write_text(PYPROJECT.format(**fields))
    (folder / package / "__init__.py").write_text(f'"""The {name} controller."""\n')
    (folder / package / "controller.py").write_text(CONTROLLER.format(**fields))
    (folder / "tests" / f"test_{package}.py").write_text(TEST.format(**fields))
    return folder
