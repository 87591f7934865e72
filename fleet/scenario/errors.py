"""The one error style of every file the fleet reads: ``configs/x.yaml: robots[1].d: must be
> 0, got -1``, one line."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

from fleet.scenario.expr import shorten


class ConfigError(ValueError):
    """A config value that breaks a rule: names the file, the key and the rule."""

    def __init__(self, source: str, key: str, rule: str) -> None:
        # One line, whatever the rule quotes (a YAML error, a multi-line value).
        rule = " ".join(rule.split())
        super().__init__(f"{source}: {key}: {rule}")
        self.source = source
        self.key = key
        self.rule = rule


def join_key(path: str, key: str | int) -> str:
    """``robots`` + 1 -> ``robots[1]``; ``robots[1]`` + ``d`` -> ``robots[1].d``."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def got(value: object) -> str:
    return f"got {shorten(value)}"


def unknown_key_rule(key: str, allowed: Iterable[str]) -> str:
    """'unknown key (did you mean ...?); allowed keys: ...'."""
    allowed = sorted(allowed)
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown key{hint}; allowed keys: {', '.join(allowed)}"
