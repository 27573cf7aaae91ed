"""A replay as an animation (GIF with Pillow, MP4 with ffmpeg) or a PNG strip, with matplotlib.

Each picture is what the page draws at that frame: the scenario's map, the route planner's
grid, the track, the targets (reached or not), the route and subgoal, the vehicle and its ten
sonar cones (bearings and width from controller/contract.py, through scene.sonar_geometry).
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path

from mapless.errors import UserError
from mapless.view.scene import scenario_map, sonar_geometry

STRIP_PANELS = 6


class _Grid:
    """The planner's occupied cells, replayed from the frames' deltas."""

    def __init__(self):
        self.cells: set[int] = set()
        self.origin = None
        self.upto = -1

    def advance(self, frames, idx: int) -> None:
        for f in frames[self.upto + 1: idx + 1]:
            if f.get("grid_reset"):
                self.cells.clear()
            if f.get("grid_origin"):
                self.origin = f["grid_origin"]
            self.cells.update(f.get("grid_add", ()))
            self.cells.difference_update(f.get("grid_del", ()))
        self.upto = max(self.upto, idx)


def _draw(ax, frames, idx: int, grid: _Grid, scene: dict | None, n_cells: int, cell_m: float) -> None:
    from matplotlib.patches import Circle, Polygon, Rectangle, Wedge

    f = frames[idx]
    ax.clear()
    ax.set_aspect("equal")
    ax.set_facecolor("#dbe9f5")
    if scene:
        ax.add_patch(Rectangle((0, 0), scene["east"], scene["north"], facecolor="#e8f1fa",
                               edgecolor="#c62828" if scene["walls"] else "0.6", linewidth=2.5 if scene["walls"] else 1))
        for o in scene["obstacles"]:
            patch = (Circle((o["center"][1], o["center"][0]), o["radius"]) if o["kind"] == "circle"
                     else Polygon([(e, n) for n, e in o["points"]], closed=True))
            patch.set(facecolor="#e57373", edgecolor="#7f0000", linewidth=0.6)
            ax.add_patch(patch)
        ax.set_xlim(-5, scene["east"] + 5)
        ax.set_ylim(-5, scene["north"] + 5)
    else:
        pts = [fr["pose"][:2] for fr in frames if fr.get("pose")] + [tuple(t) for t in f["targets"]]
        ns, es = [p[0] for p in pts], [p[1] for p in pts]
        ax.set_xlim(min(es) - 30, max(es) + 30)
        ax.set_ylim(min(ns) - 30, max(ns) + 30)
    if grid.origin is not None and grid.cells:
        on, oe = grid.origin
        for flat in grid.cells:
            i, j = divmod(flat, n_cells)
            ax.add_patch(Rectangle((oe + j * cell_m, on + i * cell_m), cell_m, cell_m, facecolor="0.2", alpha=0.8,
                                   linewidth=0))
    track = [fr["pose"] for fr in frames[: idx + 1] if fr.get("pose")]
    if track:
        ax.plot([p[1] for p in track], [p[0] for p in track], color="#0d47a1", linewidth=1.0)
    reached = set(f["reached"])
    for i, (n, e) in enumerate(f["targets"]):
        ax.add_patch(Circle((e, n), max(f["radius"], 2.0), facecolor="#2e7d32" if i in reached else "#ef6c00",
                            edgecolor="black" if i == f["current"] else "0.3", linewidth=2 if i == f["current"] else 0.5))
    if f.get("route"):
        ax.plot([p[1] for p in f["route"]], [p[0] for p in f["route"]], "--", color="#1565c0", linewidth=1.5)
    if f.get("subgoal"):
        ax.plot([f["subgoal"][1]], [f["subgoal"][0]], "x", color="#8e24aa", markersize=8, mew=2.5)
    if f.get("pose"):
        n, e, psi = f["pose"][:3]
        sonar = sonar_geometry()
        for b, r in zip(sonar["bearing_deg"], f["sonar"]):
            a = math.degrees(psi) + b  # clockwise from north; matplotlib counts anticlockwise from east
            ax.add_patch(Wedge((e, n), r, 90 - a - sonar["cone_deg"] / 2, 90 - a + sonar["cone_deg"] / 2,
                               facecolor="#e53935" if r < sonar["range_m"] - 0.5 else "#fff176", alpha=0.35, linewidth=0))
        L = 4.0
        c, s = math.cos(psi), math.sin(psi)
        tri = [(e + L * s, n + L * c), (e - L / 2 * s + L * 0.45 * c, n - L / 2 * c - L * 0.45 * s),
               (e - L / 2 * s - L * 0.45 * c, n - L / 2 * c + L * 0.45 * s)]
        ax.add_patch(Polygon(tri, closed=True, facecolor="#b00020" if f["failsafe"] else "#ffeb3b", edgecolor="black"))
    t0 = frames[0]["t"]
    ax.set_title(f"t = {f['t'] - t0:.1f} s   {len(reached)}/{len(f['targets'])} reached   {f['behaviour']}"
                 + ("   FAILSAFE" if f["failsafe"] else ""), fontsize=9)
    ax.tick_params(labelsize=7)


def check_target(out) -> Path:
    """OUT as a path, or UserError when it is not a kind export writes (or MP4 without ffmpeg)."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4", ".png"):
        raise UserError(f"--export {out}: expected a .gif, .mp4 or .png file name")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise UserError(f"--export {out}: MP4 needs ffmpeg on the PATH (not found); write a .gif instead")
    return out


def export(frames: list[dict], out, scn=None, every: int = 4, fps: float = 10.0,
           n_cells: int | None = None, cell_m: float | None = None) -> Path:
    """Write frames to OUT: .gif (Pillow), .mp4 (ffmpeg) or .png (a strip of STRIP_PANELS snapshots)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mapless.controller.routing import RouteConfig

    out = check_target(out)
    suffix = out.suffix.lower()
    cfg = RouteConfig()
    n_cells = n_cells or int(math.ceil(cfg.extent_m / cfg.cell_m))
    cell_m = cell_m or cfg.cell_m
    scene = scenario_map(scn)
    out.parent.mkdir(parents=True, exist_ok=True)
    grid = _Grid()
    aspect = (scene["north"] / scene["east"]) if scene else 1.0
    if suffix == ".png":
        picks = sorted({round(i * (len(frames) - 1) / (STRIP_PANELS - 1)) for i in range(STRIP_PANELS)})
        cols = min(3, len(picks))
        rows = -(-len(picks) // cols)
        fig = Figure(figsize=(5.0 * cols, (5.0 * aspect + 0.5) * rows), dpi=100)
        FigureCanvasAgg(fig)
        for k, idx in enumerate(picks):
            grid.advance(frames, idx)
            _draw(fig.add_subplot(rows, cols, k + 1), frames, idx, grid, scene, n_cells, cell_m)
        fig.tight_layout()
        fig.savefig(out)
        return out
    from matplotlib.animation import FFMpegWriter, PillowWriter

    fig = Figure(figsize=(8.0, 8.0 * aspect + 0.6), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    writer = PillowWriter(fps=fps) if suffix == ".gif" else FFMpegWriter(fps=fps)
    picks = list(range(0, len(frames), every))
    if picks[-1] != len(frames) - 1:
        picks.append(len(frames) - 1)
    with writer.saving(fig, str(out), dpi=80):
        for idx in picks:
            grid.advance(frames, idx)
            _draw(ax, frames, idx, grid, scene, n_cells, cell_m)
            writer.grab_frame()
    return out
