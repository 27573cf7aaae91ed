"""A scenario's map as a PNG: east to the right, north up, equal aspect; walls, obstacles,
targets numbered in order, the start pose as an arrow, and optional trajectories."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from mapless.plant.scenario import Scenario

OBSTACLE_COLOR = "#d62728"
TARGET_COLOR = "#2ca02c"
START_COLOR = "#1f77b4"


def plot_scenario(
    scenario: Scenario,
    out_png: str | Path,
    trajectories: Sequence[tuple[str, Sequence[float], Sequence[float]]] | None = None,
) -> Path:
    """Draw `scenario` (and `trajectories`, a list of (label, north_array, east_array)) to out_png."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, FancyArrow, Polygon, Rectangle

    W, H = scenario.world_east, scenario.world_north
    fig = Figure(figsize=(12.0, 12.0 * H / W * 1.0 + 1.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    margin = 0.03 * max(W, H)

    # walls: the boundary is an obstacle when walls are on
    if scenario.walls:
        ax.add_patch(Rectangle((0, 0), W, H, fill=False, edgecolor=OBSTACLE_COLOR, linewidth=4, zorder=3))
    else:
        ax.add_patch(Rectangle((0, 0), W, H, fill=False, edgecolor="0.5", linestyle="--", linewidth=1, zorder=3))

    for o in scenario.obstacles:
        if o.kind == "circle":
            n, e = o.center
            patch = Circle((e, n), o.radius)
        else:
            patch = Polygon([(e, n) for n, e in o.vertices()], closed=True)
        patch.set_facecolor(OBSTACLE_COLOR)
        patch.set_edgecolor("#7f0000")
        patch.set_linewidth(0.8)
        patch.set_zorder(2)
        ax.add_patch(patch)

    # targets, numbered in the order they are visited
    label_offset = max(2.5, 1.3 * scenario.target_radius)
    for k, (n, e) in enumerate(scenario.target_points or (), start=1):
        ax.add_patch(Circle((e, n), scenario.target_radius, facecolor=TARGET_COLOR, edgecolor="#145214", zorder=4))
        ax.annotate(
            str(k), (e, n), xytext=(e + label_offset, n + label_offset), fontsize=11, fontweight="bold",
            color="#145214", zorder=6,
        )

    # start pose ("position 0"): an arrow along the heading
    if scenario.start_north is not None:
        n, e, psi = scenario.start_north, scenario.start_east, math.radians(scenario.start_heading_deg)
        length = 0.035 * W
        ax.add_patch(
            FancyArrow(
                e - 0.3 * length * math.sin(psi), n - 0.3 * length * math.cos(psi),
                length * math.sin(psi), length * math.cos(psi),
                width=0.006 * W, head_width=0.02 * W, head_length=0.018 * W, length_includes_head=True,
                color=START_COLOR, zorder=5,
            )
        )
        if scenario.target_points:
            ax.annotate("0", (e, n), xytext=(e + label_offset, n + label_offset), fontsize=11,
                        fontweight="bold", color=START_COLOR, zorder=6)

    for label, north, east in trajectories or ():
        ax.plot(np.asarray(east, dtype=float), np.asarray(north, dtype=float), linewidth=1.6, label=label, zorder=7)

    notes = []
    if scenario.start_random:
        notes.append("random start")
    if scenario.target_points is None:
        notes.append(f"{scenario.target_random} random target{'s' if scenario.target_random != 1 else ''} per episode")
    if scenario.current_north or scenario.current_east:
        notes.append(f"current N {scenario.current_north:g}, E {scenario.current_east:g} m/s")
    title = scenario.name + (f" ({'; '.join(notes)})" if notes else "")
    ax.set_title(title)
    ax.set_xlim(-margin, W + margin)
    ax.set_ylim(-margin, H + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    if trajectories:
        ax.legend(loc="upper left", fontsize=9)
    fig.tight_layout()
    out = Path(out_png)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
