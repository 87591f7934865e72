"""docs/physics.png and the figures of docs/physics.md, from two finished run folders:
`python docs/physics_figure.py KINEMATIC_RUN MUJOCO_RUN [P_ONLY_RUN]`."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

OUT = Path(__file__).resolve().parent / "physics.png"


def errors(run: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    with open(run / "errors.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    out = {}
    for follower in sorted({r["follower"] for r in rows}):
        mine = [r for r in rows if r["follower"] == follower]
        out[follower] = (np.array([float(r["t"]) for r in mine]),
                         np.array([float(r["E"]) for r in mine]))
    return out


def figures(run: Path) -> dict[str, object]:
    """E band after 20 s, settling, ellipse as sent and as applied, wheel report."""
    summary = json.loads((run / "summary.json").read_text())
    late = [e[t >= 20.0] for t, e in errors(run).values()]
    with open(run / "states.csv", newline="") as f:
        states = [r for r in csv.DictReader(f) if r["robot"] != "1"]
    # Section V's ellipse v^2/2 + w^2/32 <= 1, of (v, w) as the wheels achieved it.
    applied = max(float(r["v"]) ** 2 / 2 + float(r["w"]) ** 2 / 32 for r in states)
    return {"E_band_after_20s": [float(min(x.min() for x in late)),
                                 float(max(x.max() for x in late))],
            "settling_s": {k: p["settling_time_E_below_0.05"]
                           for k, p in summary["pairs"].items()},
            "max_ellipse_sent": max(p["max_ellipse"] for p in summary["pairs"].values()),
            "max_ellipse_applied": applied,
            "saturations": summary["world"]["saturations"],
            "wheels": summary["world"]["wheels"]}


def main(kinematic: Path, mujoco: Path, p_only: Path | None = None) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 3.4), layout="constrained")
    styles = [(kinematic, "kinematic", "-"), (mujoco, "MuJoCo (PI loops)", "-")]
    if p_only is not None:
        styles.append((p_only, "MuJoCo, P loops only", ":"))
    colours = {"2": "tab:orange", "3": "tab:green"}
    for run, label, ls in styles:
        width = 0.9 if label == "kinematic" else 1.4
        for follower, (t, e) in errors(run).items():
            alpha = 0.55 if label == "kinematic" else 1.0
            ax.semilogy(t, np.maximum(e, 1e-9), ls=ls, lw=width, alpha=alpha,
                        color=colours.get(follower),
                        label=f"$E_{{{int(follower) - 1}{follower}}}$ {label}")
    ax.axhline(0.05, color="0.5", ls="--", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("E (m)")
    ax.set_ylim(1e-7, 3)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc="lower left")
    ax.set_title("Section V: kinematic world against the MuJoCo world", fontsize=10)
    fig.savefig(OUT, dpi=100)
    for run, label, _ in styles:
        print(label, json.dumps(figures(run), indent=1))
    print(f"{OUT}: {OUT.stat().st_size} bytes")


if __name__ == "__main__":
    main(*(Path(a) for a in sys.argv[1:4]))
