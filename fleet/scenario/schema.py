"""Writes the scenario's JSON Schema: ``python -m fleet.scenario.schema [PATH]`` (default
docs/scenario.schema.json), so that editors validate a scenario YAML as it is typed.

Point an editor at it, e.g. for the YAML language server, as the first line of a scenario:
``# yaml-language-server: $schema=../docs/scenario.schema.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fleet.scenario.model import json_schema

DEFAULT_PATH = Path(__file__).resolve().parents[2] / "docs" / "scenario.schema.json"


def schema_text() -> str:
    """The schema as written to the file (stable: sorted keys, two-space indent)."""
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema",
              "title": "column-fleet scenario", **json_schema()}
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else DEFAULT_PATH
    path.write_text(schema_text())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
