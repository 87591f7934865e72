"""Heatmaps of a three-key sweep: one per value of its first key (the controller, say), each
over the two others, so that `controller: [paper, paper-predictive]` x loss x delay gives the
two loss x delay maps side by side (docs/controllers.md)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def facet_heatmaps(spec: Any, stats: Sequence[Any], fig_dir: Path,
                   heatmap: Callable[[Any, Sequence[Any], Path], Path],
                   format_value: Callable[[Any], str], safe: Callable[[str], str]
                   ) -> list[Path]:
    """`heatmap_<first key's value>.png` for each value of the first swept key, drawn by
    `heatmap(spec, stats, path)` of the sweep's two-key plot (passed in: no import cycle)."""
    first, *rest = spec.keys
    paths = []
    for value in spec.grid[first]:
        shown = format_value(value)
        sub = dataclasses.replace(spec, name=f"{spec.name}, {first} = {shown}",
                                  grid={k: spec.grid[k] for k in rest})
        cells = [dataclasses.replace(st, values=st.values[1:]) for st in stats
                 if format_value(st.values[0]) == shown]
        paths.append(heatmap(sub, cells, fig_dir / f"heatmap_{safe(shown)}.png"))
    return paths
