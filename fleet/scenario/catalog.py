"""The example scenarios shipped with the package: `fleet run paper`, `fleet examples`,
`fleet init DIR`.

They are the repository's ``configs/`` folder. A wheel carries it as the package data of
``fleet.examples`` (``pyproject.toml`` maps that package onto ``configs/``); a source
checkout (or an editable install) reads ``configs/`` beside the ``fleet`` folder. A bare
name (``paper``, ``faults/loss30``) names a scenario there; anything that exists as a file,
or looks like a path, is left alone.
"""

from __future__ import annotations

from pathlib import Path

SCENARIO_SUFFIXES = (".yaml", ".yml")
#: Scenarios of their own kind, not runnable by `fleet run` (sweep grids).
NOT_SCENARIOS = ("sweeps",)


class CatalogError(ValueError):
    """An example that does not exist, or a copy that would overwrite a file."""


def examples_root() -> Path:
    """The folder holding the shipped scenarios."""
    checkout = Path(__file__).resolve().parents[2]  # fleet/scenario/catalog.py
    if (checkout / "configs").is_dir() and (checkout / "pyproject.toml").is_file():
        return checkout / "configs"
    import importlib.util  # (here: every process of a run imports this module, issue 14)

    try:
        # A data-only package (no __init__.py): a namespace package, with a folder.
        spec = importlib.util.find_spec("fleet.examples")
    except ModuleNotFoundError:
        spec = None
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    if not locations:
        raise CatalogError("this installation ships no example scenarios "
                           "(no fleet.examples package, no configs/ folder)")
    return Path(locations[0])


def list_examples() -> list[tuple[str, str]]:
    """(name, first comment line) of every runnable example, sorted by name."""
    root = examples_root()
    out = []
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if path.suffix not in SCENARIO_SUFFIXES or rel.parts[0] in NOT_SCENARIOS:
            continue
        name = rel.with_suffix("").as_posix()
        out.append((name, _description(path)))
    return out


def _description(path: Path) -> str:
    for line in path.read_text(encoding="utf-8").splitlines():
        text = line.lstrip("# ").strip()
        if line.startswith("#") and text:
            return text
        if line.strip() and not line.startswith("#"):
            break
    return ""


def resolve_scenario(name_or_path: str) -> str:
    """The path of a scenario: `name_or_path` itself if it is a file or looks like a path
    (has a suffix), else the shipped example of that name."""
    path = Path(name_or_path)
    if path.exists() or path.suffix or not name_or_path:
        return name_or_path
    try:
        candidate = examples_root() / f"{name_or_path}.yaml"
    except CatalogError:
        return name_or_path
    # A name that is not shipped stays as given: load_config says "cannot read" about it.
    return str(candidate) if candidate.is_file() else name_or_path


def copy_examples(dest: Path | str) -> list[Path]:
    """Copy every shipped file (scenarios, sweeps, security configs) into `dest`, keeping
    the folders; refuses to overwrite a file that is already there."""
    import shutil

    root, dest = examples_root(), Path(dest)
    files = [p for p in sorted(root.rglob("*"))
             if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".py"]
    clashes = [dest / p.relative_to(root) for p in files if (dest / p.relative_to(root)).exists()]
    if clashes:
        raise CatalogError(f"{clashes[0]}: already exists (fleet init never overwrites; "
                           f"{len(clashes)} file(s) in the way)")
    written = []
    for path in files:
        target = dest / path.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target)
        written.append(target)
    return written
