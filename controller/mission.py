"""The mission: targets in order, reach detection on the navigation estimate.

A mission comes from the vehicle (downloaded with the MAVLink mission protocol: what a ground
station uploaded, or what a SITL scenario preloads), or from `--mission FILE`:

* JSON: {"targets": [[north, east], ...], "radius": 3.0, "max_steps_per_target": 500}
  (metres in the vehicle's local frame; radius and max_steps optional), or
* a scenario: a bundled name (multi-target) or a .toml file; its targets in order.

States: "idle" (no mission), "active", "complete", "aborted". Complete and aborted mean
thrust to zero; the loop says so on the log, in a STATUSTEXT, and in its summary.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from mapless.errors import UserError

DEFAULT_RADIUS = 3.0


@dataclass
class Mission:
    targets: list[tuple[float, float]] = field(default_factory=list)
    radius: float = DEFAULT_RADIUS
    max_steps_per_target: int | None = None  # abort when a target takes longer (None: never)
    source: str = ""
    fence: tuple[float, float, float, float] | None = None  # operating area (north_min, north_max, east_min, east_max)
    index: int = 0
    state: str = "idle"
    reached: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    steps_on_target: int = 0
    abort_reason: str = ""

    def __post_init__(self):
        self.targets = [(float(n), float(e)) for n, e in self.targets]
        if self.targets and self.state == "idle":
            self.state = "active"

    @property
    def total(self) -> int:
        return len(self.targets)

    @property
    def active(self) -> bool:
        return self.state == "active"

    @property
    def done(self) -> bool:
        return self.state in ("complete", "aborted")

    def current(self) -> tuple[float, float] | None:
        return self.targets[self.index] if self.active and self.index < len(self.targets) else None

    def distance(self, north: float, east: float) -> float:
        t = self.current()
        return math.hypot(t[0] - north, t[1] - east) if t else float("nan")

    def step(self, north: float, east: float) -> list[str]:
        """One control step at the estimated position; returns the events (text) it caused."""
        events = []
        if not self.active:
            return events
        self.steps_on_target += 1
        if self.distance(north, east) <= self.radius:
            events.append(self.mark_reached(self.index))
        elif self.max_steps_per_target and self.steps_on_target > self.max_steps_per_target:
            events.append(self.abort(f"target {self.index + 1} not reached in {self.max_steps_per_target} steps"))
        return [e for e in events if e]

    def mark_reached(self, seq: int, by: str = "estimate") -> str:
        """Target `seq` reached (by the estimate, or as the vehicle reports it)."""
        if not self.active or seq != self.index:
            return ""
        self.reached.append(seq)
        text = f"target {seq + 1}/{self.total} reached ({by})"
        self._advance()
        if self.state == "complete":
            text += f"; mission complete: {len(self.reached)}/{self.total} targets"
        return text

    def _advance(self) -> None:
        self.index += 1
        self.steps_on_target = 0
        if self.index >= len(self.targets):
            self.state = "complete"

    def abort(self, reason: str) -> str:
        if self.done:
            return ""
        self.state = "aborted"
        self.abort_reason = reason
        return f"mission aborted: {reason}"

    def summary(self) -> dict:
        return {"state": self.state, "targets_total": self.total, "targets_reached_estimate": len(self.reached),
                "index": self.index, "abort_reason": self.abort_reason, "source": self.source}


def load_mission_file(path) -> Mission:
    """A mission from a JSON file or a scenario (bundled name or .toml)."""
    p = Path(path)
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError:
            raise UserError(f"mission {p}: no such file") from None
        except json.JSONDecodeError as exc:
            raise UserError(f"mission {p}: not valid JSON ({exc})") from None
        if not isinstance(data, dict) or not isinstance(data.get("targets"), list) or not data["targets"]:
            raise UserError(f"mission {p}: expected {{\"targets\": [[north, east], ...]}} with at least one target")
        targets = []
        for i, t in enumerate(data["targets"]):
            if not (isinstance(t, (list, tuple)) and len(t) == 2 and all(isinstance(x, (int, float)) for x in t)):
                raise UserError(f"mission {p}: targets[{i}] = {t!r}: expected [north, east] in metres")
            targets.append((float(t[0]), float(t[1])))
        radius = data.get("radius", DEFAULT_RADIUS)
        if not isinstance(radius, (int, float)) or radius <= 0:
            raise UserError(f"mission {p}: radius = {radius!r}: expected a positive number of metres")
        unknown = set(data) - {"targets", "radius", "max_steps_per_target", "fence"}
        if unknown:
            raise UserError(f"mission {p}: unknown key(s) {', '.join(sorted(unknown))}")
        fence = data.get("fence")
        if fence is not None:
            if not (isinstance(fence, list) and len(fence) == 4 and all(isinstance(x, (int, float)) for x in fence)
                    and fence[0] < fence[1] and fence[2] < fence[3]):
                raise UserError(f"mission {p}: fence = {fence!r}: expected [north_min, north_max, east_min, east_max] "
                                "in metres, each minimum below its maximum")
            fence = tuple(float(x) for x in fence)
            outside = [i for i, (n, e) in enumerate(targets) if not (fence[0] < n < fence[1] and fence[2] < e < fence[3])]
            if outside:
                raise UserError(f"mission {p}: targets[{outside[0]}] = {list(targets[outside[0]])} lies outside the fence {list(fence)}")
        return Mission(targets, float(radius), data.get("max_steps_per_target"), source=str(p), fence=fence)
    from mapless.plant.scenario import load_scenario

    scn = load_scenario(path)
    if not scn.target_points:
        raise UserError(f"mission {path}: the scenario has no fixed targets (they are drawn per episode)")
    return Mission(list(scn.target_points), scn.target_radius, scn.max_steps_per_target, source=scn.source,
                   fence=scenario_fence(scn))


def scenario_fence(scn) -> tuple[float, float, float, float] | None:
    """A walled scenario's operating area: its boundary, which the route planner treats as a wall
    before the sonars have seen it (an open world: None)."""
    return (0.0, float(scn.world_north), 0.0, float(scn.world_east)) if scn.walls else None
