"""Honest tuning of the reactive planners: random search on *generated* worlds only.

The worlds come from mapless.worlds.generate_world (every family, seeds from TUNE_SEED0 up,
three targets each); the bundled scenarios (training, single-target, multi-target) are never
used, so the baseline's scores on them are out-of-sample like the policies'. The score of a
parameter set is the mean over worlds of (targets reached / targets) minus twice the collision
rate; ties are broken by the distance ratio to the map-aware optimum.

    python -m mapless.evaluation.tuning --planner vfh --configs 30 --out out/tune-vfh.json

prints the best parameters; they are pasted into planners.TUNED by hand (with the score), so a
tuning run never changes the shipped planner silently.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

from mapless import logs
from mapless.evaluation.planners import ReactiveParams, tuned_params
from mapless.evaluation.runner import EvalSpec, evaluate

# named, not __name__: run as `python -m`, __name__ is "__main__", outside the project's log (mapless/logs.py)
log = logging.getLogger("mapless.evaluation.tuning")

TUNE_SEED0 = 2000
SPACE = {  # (low, high); ints where the default is an int
    "d_block": (4.0, 10.0),
    "safety_m": (1.0, 4.0),
    "w_bow": (0.0, 0.5),
    "w_prev": (0.0, 0.6),
    "kp": (1.0, 4.0),
    "kd": (0.0, 4.0),
    "d_slow": (8.0, 18.0),
    "d_stop": (1.0, 5.0),
    "min_surge": (0.1, 0.4),
    "near_target_m": (10.0, 30.0),
    "d_follow": (3.0, 9.0),
    "stall_steps": (20, 120),
    "follow_max_steps": (150, 600),
    "leave_margin_m": (1.0, 5.0),
    "apf_d0": (6.0, 18.0),
    "apf_k": (10.0, 200.0),
}


def tuning_worlds(n_per_family: int = 2, n_targets: int = 3):
    from mapless.worlds import family_names, generate_world

    return [generate_world(f, TUNE_SEED0 + k, n_targets) for f in family_names() for k in range(n_per_family)]


def score(planner: str, params: ReactiveParams, worlds, episodes: int = 2, seed: int = 0) -> dict:
    parts, ratios = [], []
    for w in worlds:
        s, _ = evaluate(EvalSpec(w, planner=planner, planner_params=params.to_dict(), episodes=episodes, seed=seed,
                                 optimum=True), workers=1)
        parts.append(s["targets_reached_mean"] / max(1, s["n_targets"]) - 2.0 * s["collision_rate"])
        if s["distance_ratio_to_optimum"]:
            ratios.append(s["distance_ratio_to_optimum"])
    return {"score": float(np.mean(parts)), "ratio": float(np.mean(ratios)) if ratios else math.inf,
            "per_world": parts}


def random_params(rng, base: ReactiveParams, planner: str) -> ReactiveParams:
    d = base.to_dict()
    types = {f.name: f.type for f in fields(ReactiveParams)}
    for k, (lo, hi) in SPACE.items():
        if planner != "apf" and k.startswith("apf_"):
            continue
        if planner == "apf" and k in ("stall_steps", "follow_max_steps", "leave_margin_m", "d_block", "safety_m",
                                      "w_bow", "w_prev", "d_follow"):
            continue
        v = rng.uniform(lo, hi)
        d[k] = int(round(v)) if types[k] in (int, "int") else float(round(v, 3))
    if d["d_stop"] >= d["d_slow"]:
        d["d_stop"] = 0.5 * d["d_slow"]
    return ReactiveParams.from_dict(d)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mapless.evaluation.tuning")
    ap.add_argument("--planner", default="vfh", choices=("vfh", "apf"))
    ap.add_argument("--configs", type=int, default=30)
    ap.add_argument("--per-family", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    t0 = time.time()
    worlds = tuning_worlds(a.per_family)
    rng = np.random.default_rng(a.seed)
    base = tuned_params(a.planner)
    trials = []
    for k in range(a.configs + 1):
        params = base if k == 0 else random_params(rng, base, a.planner)
        s = score(a.planner, params, worlds, a.episodes)
        trials.append({"params": params.to_dict(), **s})
        best = max(trials, key=lambda t: (t["score"], -t["ratio"]))
        log.info(f"[{time.time() - t0:6.0f} s] config {k:3d}: score {s['score']:.3f} ratio {s['ratio']:.3f}   "
                 f"best {best['score']:.3f} / {best['ratio']:.3f}")
        if a.out:
            Path(a.out).parent.mkdir(parents=True, exist_ok=True)
            from mapless.worlds import GENERATOR_VERSION

            Path(a.out).write_text(json.dumps({"planner": a.planner, "generator_version": GENERATOR_VERSION,
                                               "worlds": [w.name for w in worlds],
                                               "best": best, "trials": trials}, indent=1))
    # the run's result, machine-readable on stdout whatever the verbosity: print, not the log
    print(json.dumps(best["params"], indent=1))
    return 0


if __name__ == "__main__":
    logs.configure()  # the `mapless` command's console log; run alone, this module sets it up
    raise SystemExit(main())
