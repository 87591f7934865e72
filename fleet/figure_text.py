"""The paper's notation on the figures (`fleet.report`), in Unicode rather than mathtext:
R₁, E₁₂, v²/a², 10⁻⁵ and a "→" marker read the same on the figure, and matplotlib's
mathtext parser (pyparsing, ~12 ms a distinct string: ~0.2 s of the paper run's four
figures) is never called."""

from __future__ import annotations

import re

from matplotlib.axis import Axis
from matplotlib.path import Path
from matplotlib.textpath import TextPath
from matplotlib.ticker import LogFormatterSciNotation
from matplotlib.transforms import Affine2D

_SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
_SUP = str.maketrans("0123456789-+", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺")
# What LogFormatterSciNotation writes: $\mathdefault{10^{-5}}$, $\mathdefault{2\times10^{-5}}$,
# $\mathdefault{0.1}$ (sign, coefficient, \times, base, exponent; each part optional).
_SCI = re.compile(r"\$\\mathdefault\{(-?)([0-9.e+-]*?)(\\times)?"
                  r"(?:([0-9.]+)\^\{(-?[0-9]+)\})?\}\$")


def subscript(n: int) -> str:
    return str(n).translate(_SUB)


def robot_label(rid: int) -> str:
    """R₁: robot `rid`."""
    return "R" + subscript(rid)


def pair_label(leader: int, follower: int) -> str:
    """E₁₂: the formation error of the pair; E₁₀,₁₁ once ids reach two digits (E₁₀₁₁
    would be ambiguous)."""
    sep = "," if max(leader, follower) >= 10 else ""
    return f"E{subscript(leader)}{sep}{subscript(follower)}"


class LogFormatter(LogFormatterSciNotation):
    """Matplotlib's own log-axis labels (10⁻⁵, 2×10⁻⁵, 0.1: which ticks get one, and
    their value), written in Unicode instead of mathtext."""

    def __call__(self, x: float, pos: int | None = None) -> str:
        label = super().__call__(x, pos)
        match = _SCI.fullmatch(label)
        if match is None:
            return label  # "" (an unlabelled tick), or a form not foreseen here: as is
        sign, coeff, times, base, exponent = match.groups()
        text = ("−" if sign else "") + coeff + ("×" if times else "")
        return text + (base + exponent.translate(_SUP) if base else "")


def use_log_labels(axis: Axis) -> None:
    """Unicode labels on a log-scaled axis (call after set_yscale("log"))."""
    axis.set_major_formatter(LogFormatter())
    axis.set_minor_formatter(LogFormatter(labelOnlyBase=False))


def arrow_marker() -> Path:
    """The "→" glyph as a marker path, centred and scaled as matplotlib does a "$→$"
    marker (the same glyph of the same font), without the mathtext parser."""
    glyph = TextPath((0, 0), "→")
    box = glyph.get_extents()
    size = max(box.width, box.height)
    return Affine2D().translate(-box.x0 - 0.5 * box.width, -box.y0 - 0.5 * box.height
                                ).scale(1.0 / size).transform_path(glyph)
