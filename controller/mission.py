"""The mission: targets in order, reach detection on the navigation estimate.

A mission comes from the vehicle (downloaded with the MAVLink mission protocol: what a ground
station uploaded, or what a SITL scenario preloads), from a ground station's GUIDED target
(controller/ground_station.py), or from `--mission FILE` (controller/mission_files.py: the
project's JSON, QGroundControl's .plan, QGC WPL 110 .waypoints, or a scenario).

Targets are metres in the vehicle's local frame (north, east). Geographic targets (a .plan, a
.waypoints file) are placed when the vehicle's HOME_POSITION is known (`needs_home`,
`localise`): the home's latitude and longitude are its local (x, y), so a target's local
position is the home's plus its flat-earth offset from the home (link.LocalOrigin).

States: "idle" (no mission), "active", "complete", "aborted". Complete and aborted mean
thrust to zero; the loop says so on the log, in a STATUSTEXT, and in its summary.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from mapless.controller.contract import OBSERVATION_LIMITS

DEFAULT_RADIUS = 3.0
# A target farther than this from the local origin is refused: the policy's observation check
# refuses a target this far from the vehicle anyway (contract.OBSERVATION_LIMITS "target_body").
MAX_TARGET_M = OBSERVATION_LIMITS["target_body"][1]


def target_problem(north, east) -> str | None:
    """What is wrong with a local target (not a finite number, too far); None if it is fine."""
    for name, x in (("north", north), ("east", east)):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return f"{name} = {x!r} is not a number"
        if not math.isfinite(x):
            return f"{name} = {x!r} is not a finite number"
        if abs(x) > MAX_TARGET_M:
            return f"{name} = {x:g} m is more than {MAX_TARGET_M:g} m from the local origin"
    return None


def geo_problem(lat, lon) -> str | None:
    """What is wrong with a latitude/longitude (degrees); None if it is fine."""
    for name, x, limit in (("latitude", lat, 90.0), ("longitude", lon, 180.0)):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return f"{name} = {x!r} is not a number"
        if not math.isfinite(x) or abs(x) > limit:
            return f"{name} = {x!r} is outside [-{limit:g}, {limit:g}] degrees"
    return None


@dataclass(frozen=True)
class Home:
    """The vehicle's home (HOME_POSITION): latitude/longitude (deg) and its local north/east (m)."""

    lat: float
    lon: float
    north: float = 0.0
    east: float = 0.0

    @classmethod
    def from_message(cls, msg) -> "Home | None":
        """From a HOME_POSITION; None when its values are not a usable home."""
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if geo_problem(lat, lon) or target_problem(msg.x, msg.y):
            return None
        return cls(lat, lon, float(msg.x), float(msg.y))

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        from mapless.mavlink.link import LocalOrigin

        dn, de = LocalOrigin(self.lat, self.lon).to_local(lat, lon)
        return self.north + dn, self.east + de


@dataclass
class Mission:
    targets: list[tuple[float, float]] = field(default_factory=list)
    radius: float = DEFAULT_RADIUS
    max_steps_per_target: int | None = None  # abort when a target takes longer (None: never)
    source: str = ""
    fence: tuple[float, float, float, float] | None = None  # operating area (north_min, north_max, east_min, east_max)
    geo: list[tuple[float, float]] | None = None  # (lat, lon) of each target until localise() places them
    seqs: list[int] | None = None  # the mission seq of each target (the vehicle's, or the file's): home is seq 0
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
        return len(self.targets) or len(self.geo or ())

    @property
    def needs_home(self) -> bool:
        """Geographic targets not yet placed in the local frame."""
        return bool(self.geo) and not self.targets

    def localise(self, home: Home) -> str | None:
        """Place the geographic targets at the vehicle's home; returns what is wrong, or None."""
        targets = []
        for i, (lat, lon) in enumerate(self.geo or ()):
            north, east = home.to_local(lat, lon)
            problem = target_problem(north, east)
            if problem:
                return f"target {i + 1} ({lat:.7f}, {lon:.7f}) lies {problem.split(' is ', 1)[-1]} (home {home.lat:.7f}, {home.lon:.7f})"
            targets.append((north, east))
        self.targets = targets
        if self.state == "idle":
            self.state = "active"
        return None

    def restart(self, index: int = 0) -> None:
        """Fly again from target `index` (AUTO after the mission ended, MISSION_START)."""
        self.index = max(0, min(index, self.total - 1))
        self.state = "active" if self.targets else "idle"
        self.reached, self.skipped = [], []
        self.steps_on_target = 0
        self.abort_reason = ""

    def seq_of(self, index: int) -> int:
        """The mission seq of target `index` (the index itself where no seqs are given; past the
        last target: one past the last seq, the "complete" seq)."""
        if self.seqs is None:
            return index
        return self.seqs[index] if 0 <= index < len(self.seqs) else (self.seqs[-1] + 1 if self.seqs else 0)

    def index_of(self, seq: int) -> int | None:
        """The target index of mission seq `seq`, or None when it is not one of the targets."""
        if self.seqs is not None:
            return self.seqs.index(seq) if seq in self.seqs else None
        return seq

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
