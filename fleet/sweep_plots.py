"""The figures of a sweep: final E against each swept key, and a heatmap for two keys."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fleet.sweep import SweepSpec, _safe, _short_key, format_value
from fleet.sweep_tables import PointStats

# More lines than this in one plot are unreadable; the other keys are then pooled.
MAX_LINES_PER_PLOT = 8


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _positions(values: Sequence[Any]) -> list[float]:
    return [float(v) for v in values] if _numeric(values) else list(range(len(values)))


def write_figures(spec: SweepSpec, stats: Sequence[PointStats], fig_dir: Path) -> list[Path]:
    """final E against each swept value, and a heatmap for exactly two swept keys."""
    import matplotlib

    matplotlib.use("Agg")  # headless: CI, ssh, a sweep left running overnight
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    finite = [e for st in stats for e in st.final_e]
    if not finite:
        return []
    floor = max(min((e for e in finite if e > 0), default=1e-12) / 10.0, 1e-300)
    paths = []
    for i, key in enumerate(spec.keys):
        grid_values = spec.grid[key]
        xs = _positions(grid_values)
        x_of = {format_value(v): x for v, x in zip(grid_values, xs)}
        others = [k for k in spec.keys if k != key]
        groups: dict[tuple[str, ...], list[PointStats]] = {}
        for st in stats:
            rest = tuple(format_value(v) for n, v in enumerate(st.values) if n != i)
            groups.setdefault(rest, []).append(st)
        if len(groups) > MAX_LINES_PER_PLOT:
            groups = {("pooled",): list(stats)}
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for rest, members in groups.items():
            by_x: dict[float, list[float]] = {}
            for st in members:
                by_x.setdefault(x_of[format_value(st.values[i])], []).extend(st.final_e)
            pts = sorted((x, es) for x, es in by_x.items() if es)
            if not pts:
                continue
            if rest == ("pooled",):
                label = f"mean over seeds and {', '.join(others)}"
            elif others:
                label = ", ".join(f"{k}={v}" for k, v in zip(others, rest))
            else:
                label = f"mean over {len(spec.seeds)} seed(s)"
            (line,) = ax.plot([x for x, _ in pts],
                              [max(sum(es) / len(es), floor) for _, es in pts],
                              marker="o", label=label)
            ax.scatter([x for x, es in pts for _ in es],
                       [max(e, floor) for _, es in pts for e in es],
                       s=14, alpha=0.5, color=line.get_color())
        ax.axhline(spec.converged_below, color="red", linestyle="--", linewidth=1,
                   label=f"converged below {spec.converged_below:g}")
        ax.set_yscale("log")
        ax.set_xlabel(key)
        if not _numeric(grid_values):
            ax.set_xticks(xs, [format_value(v) for v in grid_values], rotation=20)
        ax.set_ylabel("final E (max over the pairs)")
        ax.set_title(f"{spec.name}: final E vs {key}\n(lines: mean over seeds; dots: each seed)",
                     fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = fig_dir / f"final_E_vs_{_short_key(key, spec.keys)}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    if len(spec.keys) == 2:
        paths.append(_heatmap(spec, stats, fig_dir / "heatmap.png", plt))
    if len(spec.keys) == 3:  # one heatmap per value of the first key
        from fleet.sweep_facets import facet_heatmaps

        def heatmap(spec: SweepSpec, stats: Sequence[PointStats], path: Path) -> Path:
            return _heatmap(spec, stats, path, plt)

        paths += facet_heatmaps(spec, stats, fig_dir, heatmap, format_value, _safe)
    return paths


def _heatmap(spec: SweepSpec, stats: Sequence[PointStats], path: Path, plt: Any) -> Path:
    import numpy as np

    k0, k1 = spec.keys
    rows_v, cols_v = spec.grid[k0], spec.grid[k1]
    by_values = {tuple(format_value(v) for v in st.values): st for st in stats}
    frac = np.full((len(rows_v), len(cols_v)), np.nan)
    log_e = np.full_like(frac, np.nan)
    cells: dict[tuple[int, int], PointStats] = {}
    for r, v0 in enumerate(rows_v):
        for c, v1 in enumerate(cols_v):
            st = by_values.get((format_value(v0), format_value(v1)))
            if st is None:
                continue
            cells[(r, c)] = st
            frac[r, c] = st.converged_fraction
            if st.final_e and st.median_e > 0:
                log_e[r, c] = math.log10(st.median_e)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    panels = ((frac, "fraction of seeds converged", "RdYlGn", 0.0, 1.0),
              (log_e, "log10 median final E", "viridis_r", None, None))
    for ax, (data, title, cmap, vmin, vmax) in zip(axes, panels):
        image = ax.imshow(np.ma.masked_invalid(data), origin="lower", aspect="auto", cmap=cmap,
                          vmin=vmin, vmax=vmax)
        fig.colorbar(image, ax=ax)
        ax.set_xticks(range(len(cols_v)), [format_value(v) for v in cols_v])
        ax.set_yticks(range(len(rows_v)), [format_value(v) for v in rows_v])
        ax.set_xlabel(k1)
        ax.set_ylabel(k0)
        ax.set_title(title, fontsize=10)
        for (r, c), st in cells.items():
            text = (f"{st.converged}/{st.runs}" if data is frac
                    else (f"{st.median_e:.1e}" if st.final_e else "failed"))
            ax.text(c, r, text, ha="center", va="center", fontsize=8,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "alpha": 0.6, "lw": 0})
    fig.suptitle(f"{spec.name}: converged = final E < {spec.converged_below:g}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
