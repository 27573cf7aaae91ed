"""Episode outcomes and their summary: the paper's indicators (trajectory distance, time,
collision frequency) plus success and timeout rates with Wilson 95 % intervals, clearance,
targets reached and per-target figures. numpy only.

Definitions (docs/evaluation.md):

* an episode ends in *success* (every target reached in order), *collision* (the safety shell
  touched an obstacle or a wall) or *timeout* (``max_steps_per_target`` control steps without
  reaching the active target);
* distance is the length of the true trajectory of the vehicle's centre, sampled every control
  step (0.5 s); time is control steps x 0.5 s; both are averaged over *successful* episodes
  (as the paper's tables: "the distance that the AUV travels when it reaches all the targets");
* the clearance is the hull's distance to the nearest obstacle or wall, its minimum over the
  episode from the plant (checked every internal step, 0.02 s);
* speed, as the BARN challenge scores it (Perille et al. 2020, "Benchmarking Metric Ground
  Navigation"; Xiao et al. 2022, "Autonomous Ground Navigation in Highly Constrained Spaces:
  Lessons Learned from the BARN Challenge at ICRA 2022"): the optimum time OT is the episode's
  map-aware optimum route length over the vehicle's top speed through the water (the current
  is ignored), AT the episode's time; time over optimum is AT / OT (successes), and the
  episode's score is success x OT / clip(AT, 2 OT, 8 OT), at most 1/2 and 0 for a failure.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

OUTCOMES = ("success", "collision", "timeout")
Z95 = 1.959963984540054
BARN_CLIP = (2.0, 8.0)  # AT is clipped to [2 OT, 8 OT]: a success scores between 1/8 and 1/2


def barn_episode_score(success: bool, actual_time_s: float, optimum_time_s: float) -> float:
    """The BARN challenge's per-episode score: success x OT / clip(AT, 2 OT, 8 OT) (module doc)."""
    if not (math.isfinite(optimum_time_s) and optimum_time_s > 0):
        raise ValueError(f"the optimum time must be finite and positive, got {optimum_time_s}")
    if not success:
        return 0.0
    lo, hi = BARN_CLIP
    return optimum_time_s / min(max(actual_time_s, lo * optimum_time_s), hi * optimum_time_s)


@dataclass
class EpisodeResult:
    """One episode, as the runner records it."""

    index: int
    outcome: str  # "success", "collision" or "timeout"
    steps: int
    time_s: float
    distance_m: float
    targets_reached: int
    n_targets: int
    min_clearance_m: float
    leg_time_s: list[float] = field(default_factory=list)  # per reached target, since the previous one
    leg_distance_m: list[float] = field(default_factory=list)
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # north, east, heading_deg (after jitter)
    targets: list[tuple[float, float]] = field(default_factory=list)
    seed: int = 0
    optimum_m: float | None = None  # map-aware optimum of this episode's route, when computed
    trajectory: np.ndarray | None = None  # (steps + 1, 2) north, east, when recorded
    tracked_steps: int | None = None  # steps the route planner's tracker flew, not the controller (None: no tracker)
    navigation: dict | None = None  # the navigation stack's last state, ticks per state and transitions (None: not flown through it)
    optimum_time_s: float | None = None  # OT: the route's optimum at top speed through the water (None: no optimum)

    @property
    def time_over_optimum(self) -> float | None:
        """AT / OT of a successful episode with an optimum (None otherwise)."""
        if self.outcome != "success" or self.optimum_time_s is None:
            return None
        return self.time_s / self.optimum_time_s

    @property
    def barn_score(self) -> float | None:
        """The BARN score (0 for a failure); None without an optimum time."""
        if self.optimum_time_s is None:
            return None
        return barn_episode_score(self.outcome == "success", self.time_s, self.optimum_time_s)

    def to_dict(self, with_trajectory: bool = False) -> dict:
        d = {
            "index": self.index,
            "outcome": self.outcome,
            "steps": self.steps,
            "time_s": self.time_s,
            "distance_m": self.distance_m,
            "targets_reached": self.targets_reached,
            "min_clearance_m": self.min_clearance_m,
            "leg_time_s": list(self.leg_time_s),
            "leg_distance_m": list(self.leg_distance_m),
            "start": list(self.start),
            "seed": self.seed,
        }
        if self.optimum_m is not None:
            d["optimum_m"] = self.optimum_m
        if self.optimum_time_s is not None:
            d["optimum_time_s"] = self.optimum_time_s
            d["time_over_optimum"] = self.time_over_optimum
            d["barn_score"] = self.barn_score
        if self.tracked_steps is not None:
            d["tracked_steps"] = self.tracked_steps
        if self.navigation is not None:
            d["navigation"] = self.navigation
        if with_trajectory and self.trajectory is not None:
            d["trajectory"] = np.round(self.trajectory, 3).tolist()
        return d


def path_length(north: Sequence[float], east: Sequence[float]) -> float:
    """Length of the polyline through the points (m)."""
    n = np.asarray(north, dtype=float)
    e = np.asarray(east, dtype=float)
    if n.size < 2:
        return 0.0
    return float(np.sum(np.hypot(np.diff(n), np.diff(e))))


def set_optimum_times(results: Sequence[EpisodeResult], top_speed_mps: float,
                      optimum_m: float | None = None) -> None:
    """Give each episode its optimum time OT: `optimum_m` (a route the same for every episode) or
    the episode's own ``optimum_m``, over the top speed through the water; episodes without a
    finite, positive optimum get None."""
    if not (math.isfinite(top_speed_mps) and top_speed_mps > 0):
        raise ValueError(f"the top speed must be finite and positive, got {top_speed_mps}")
    for r in results:
        length = optimum_m if optimum_m is not None else r.optimum_m
        ok = length is not None and math.isfinite(length) and length > 0
        r.optimum_time_s = length / top_speed_mps if ok else None


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (95 % by default); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def _mean(xs) -> float | None:
    xs = [float(x) for x in xs]
    return float(np.mean(xs)) if xs else None


def _std(xs) -> float | None:
    xs = [float(x) for x in xs]
    return float(np.std(xs, ddof=1)) if len(xs) > 1 else (0.0 if xs else None)


def _rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"count": k, "rate": (k / n) if n else None, "ci95": [lo, hi]}


def summarize(results: Sequence[EpisodeResult], optimum_m: float | None = None, max_speed_mps: float | None = None) -> dict:
    """The summary the JSON carries: the issue's keys at least.

    `optimum_m`: the map-aware optimum of the route when it is the same for every episode
    (fixed targets); otherwise the per-episode ``optimum_m`` fields are used when present.
    `max_speed_mps`: the vehicle's top speed through the water, for the time lower bound.
    """
    n = len(results)
    counts = {o: sum(1 for r in results if r.outcome == o) for o in OUTCOMES}
    ok = [r for r in results if r.outcome == "success"]
    n_targets = max((r.n_targets for r in results), default=0)
    rates = {o: _rate(counts[o], n) for o in OUTCOMES}
    out = {
        "episodes": n,
        "success_rate": rates["success"]["rate"],
        "collision_rate": rates["collision"]["rate"],
        "timeout_rate": rates["timeout"]["rate"],
        "success_ci95": rates["success"]["ci95"],
        "collision_ci95": rates["collision"]["ci95"],
        "timeout_ci95": rates["timeout"]["ci95"],
        "successes": counts["success"],
        "collisions": counts["collision"],
        "timeouts": counts["timeout"],
        "mean_distance_m": _mean(r.distance_m for r in ok),
        "std_distance_m": _std(r.distance_m for r in ok),
        "mean_time_s": _mean(r.time_s for r in ok),
        "std_time_s": _std(r.time_s for r in ok),
        "min_clearance_m": min((r.min_clearance_m for r in results), default=None),
        "mean_min_clearance_m": _mean(r.min_clearance_m for r in results),
        "targets_reached_mean": _mean(r.targets_reached for r in results),
        "n_targets": n_targets,
    }
    tracked = [r for r in results if r.tracked_steps is not None]
    if tracked:
        # through the route planner: the share of all steps its tracker flew instead of the controller
        out["tracked_step_share"] = sum(r.tracked_steps for r in tracked) / max(1, sum(r.steps for r in tracked))
        out["tracked_episodes"] = sum(1 for r in tracked if r.tracked_steps > 0)
    # the map-aware optimum and each episode's distance as a ratio to it
    ratios = []
    if optimum_m is not None and math.isfinite(optimum_m) and optimum_m > 0:
        ratios = [r.distance_m / optimum_m for r in ok]
        out["optimum_m"] = optimum_m
    else:
        per = [r for r in ok if r.optimum_m is not None and math.isfinite(r.optimum_m) and r.optimum_m > 0]
        ratios = [r.distance_m / r.optimum_m for r in per]
        opt = [r.optimum_m for r in results if r.optimum_m is not None and math.isfinite(r.optimum_m)]
        out["optimum_m"] = _mean(opt)
    out["distance_ratio_to_optimum"] = _mean(ratios)
    if max_speed_mps and out["optimum_m"]:
        out["optimum_time_s"] = out["optimum_m"] / max_speed_mps
    # speed against the optimum (set_optimum_times gave the episodes their OT): AT / OT of the
    # successes, and the BARN score averaged over every episode with an OT (failures score 0)
    timed = [r for r in results if r.optimum_time_s is not None]
    out["mean_time_over_optimum"] = _mean(r.time_over_optimum for r in timed if r.outcome == "success")
    out["std_time_over_optimum"] = _std(r.time_over_optimum for r in timed if r.outcome == "success")
    out["mean_barn_score"] = _mean(r.barn_score for r in timed)
    out["barn_episodes"] = len(timed)
    # per target, for multi-target scenarios
    if n_targets > 1:
        per_target = []
        for k in range(n_targets):
            reached = [r for r in results if r.targets_reached > k]
            first = results[0].targets[k] if results and len(results[0].targets) > k else None
            fixed = first is not None and all(len(r.targets) > k and tuple(r.targets[k]) == tuple(first) for r in results)
            row = {
                "target": k + 1,
                "reached": len(reached),
                "reached_rate": (len(reached) / n) if n else None,
                "reached_ci95": list(wilson_interval(len(reached), n)),
                "mean_leg_distance_m": _mean(r.leg_distance_m[k] for r in reached),
                "mean_leg_time_s": _mean(r.leg_time_s[k] for r in reached),
                # of the episodes that got this target active, how they failed on it
                "collisions_on_leg": sum(1 for r in results if r.targets_reached == k and r.outcome == "collision"),
                "timeouts_on_leg": sum(1 for r in results if r.targets_reached == k and r.outcome == "timeout"),
            }
            if fixed:
                row["position"] = [float(first[0]), float(first[1])]
            per_target.append(row)
        out["per_target"] = per_target
    return out


def format_summary(s: dict) -> str:
    """The summary as a few human lines."""

    def pct(key):
        v, ci = s[key.replace("_ci95", "_rate")], s[key]
        return "n/a" if v is None else f"{100 * v:.1f} % [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"

    def num(v, unit, fmt="{:.2f}"):
        return "n/a" if v is None else fmt.format(v) + f" {unit}"

    targets_unit = f"of {s['n_targets']} (mean)"
    lines = [
        f"episodes          {s['episodes']}",
        f"success           {pct('success_ci95')}",
        f"collision         {pct('collision_ci95')}",
        f"timeout           {pct('timeout_ci95')}",
        f"distance (succ.)  {num(s['mean_distance_m'], 'm')}" + (f" +- {s['std_distance_m']:.2f}" if s.get("std_distance_m") else ""),
        f"time (succ.)      {num(s['mean_time_s'], 's')}" + (f" +- {s['std_time_s']:.2f}" if s.get("std_time_s") else ""),
        f"min clearance     {num(s['min_clearance_m'], 'm', '{:.3f}')} (mean of episode minima {num(s['mean_min_clearance_m'], 'm', '{:.2f}')})",
        f"targets reached   {num(s['targets_reached_mean'], targets_unit)}",
    ]
    if s.get("tracked_step_share") is not None:
        lines.append(f"route tracker     flew {100 * s['tracked_step_share']:.1f} % of the steps, in {s['tracked_episodes']} "
                     f"of {s['episodes']} episodes (the controller flew the rest)")
    if s.get("optimum_m"):
        r = s.get("distance_ratio_to_optimum")
        lines.append(f"optimum route     {s['optimum_m']:.2f} m (map-aware, clearance {s.get('optimum_clearance_m', 0.5):g} m)"
                     + (f"; distance / optimum {r:.3f}" if r else ""))
        if s.get("optimum_time_s"):
            lines.append(f"optimum time      {s['optimum_time_s']:.2f} s (OT: the optimum at top speed through the water)"
                         + (f"; with the current's speed added {s['optimum_time_lower_bound_s']:.2f} s, a lower bound"
                            if s.get("optimum_time_lower_bound_s") else ""))
    if s.get("barn_episodes"):
        t = s.get("mean_time_over_optimum")
        lines.append(f"time / optimum    {num(t, '', '{:.3f}').strip()} (AT / OT, successful episodes)")
        lines.append(f"BARN score        {s['mean_barn_score']:.3f} (success x OT / clip(AT, 2 OT, 8 OT), at most 0.5; "
                     f"mean of {s['barn_episodes']} episodes)")
    for row in s.get("per_target", []):
        lines.append(
            f"  target {row['target']:2d}: reached {100 * (row['reached_rate'] or 0):5.1f} %"
            + (f", leg {row['mean_leg_distance_m']:.1f} m / {row['mean_leg_time_s']:.1f} s" if row["mean_leg_distance_m"] is not None else "")
        )
    return "\n".join(lines)
