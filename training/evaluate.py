"""A policy's tally on the training environment: `evaluate(policy, scenario)` and
`python -m mapless.training.evaluate --policy P.onnx`, the numbers a policy card quotes as
"our env" (controller/policies/default.md): noise-free sensors, the scenario's own start.

`mapless eval` (mapless/evaluation/) is the evaluation with sensor noise, start jitter and
confidence intervals; this one runs :class:`mapless.training.env.VectorAUVEnv` as PPO sees it.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from mapless.controller import contract
from mapless.controller.policy import load_policy
from mapless.plant.scenario import Scenario, load_scenario
from mapless.training.env import VectorAUVEnv


def evaluate(policy, scenario="training", episodes: int = 1000, num_envs: int = 100, seed: int = 12345,
             current: tuple | None = None, random_current: float = 0.0) -> dict:
    """Run `policy` (obs (n, 15) -> actions (n, 2), e.g. a controller.policy.Policy) for exactly `episodes`
    episodes of `scenario` and tally them (deterministic for a given seed).

    A policy with memory (a recurrent Policy) has a method ``reset_state(index=None)``: it is
    called for all vehicles before the first step and for each vehicle whose episode ended (its
    next observation is a new episode's first), so every episode starts from a zero state.

    `current` (north, east) m/s overrides the scenario's constant current. Returns success and
    collision rates, time-outs, mean path length and time of the successful episodes, and the
    targets reached per episode.
    """
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if current is not None:
        scn = scn.with_current(*current)
    num_envs = min(num_envs, episodes)
    env = VectorAUVEnv(scn, num_envs, seed=seed, random_current=random_current)
    obs, _ = env.reset()
    reset_state = getattr(policy, "reset_state", None)
    if reset_state is not None:
        reset_state()
    started = num_envs
    active = np.ones(num_envs, dtype=bool)
    results = []
    while active.any():
        obs, _, _, _, info = env.step(policy(obs))
        if reset_state is not None and info["done"].any():
            reset_state(np.flatnonzero(info["done"]))
        for i in np.flatnonzero(info["done"] & active):
            results.append((bool(info["success"][i]), bool(info["collision"][i]), int(info["targets_reached"][i]),
                            float(info["path_m"][i]), int(info["episode_length"][i])))
            if started < episodes:
                started += 1
            else:
                active[i] = False  # this vehicle's next episodes are not counted
    env.close()
    r = np.array(results, dtype=np.float64).reshape(-1, 5)
    ok = r[:, 0] > 0
    period = contract.CONTROL_PERIOD_S
    return {
        "scenario": scn.name,
        "episodes": len(r),
        "success": float(ok.mean()),
        "collision": float((r[:, 1] > 0).mean()),
        "timeout": float(((r[:, 0] == 0) & (r[:, 1] == 0)).mean()),
        "targets_per_episode": float(r[:, 2].mean()),
        "n_targets": int(scn.n_targets),
        "path_m_success": float(r[ok, 3].mean()) if ok.any() else float("nan"),
        "time_s_success": float(r[ok, 4].mean() * period) if ok.any() else float("nan"),
        "current": [float(scn.current_north), float(scn.current_east)],
        "random_current": float(random_current),
        "seed": int(seed),
    }


def main(argv=None) -> int:
    """`python -m mapless.training.evaluate --policy P.onnx [--scenario S] [--episodes N] [--current N,E]`:
    evaluate an exported policy with this environment (noise-free sensors, the scenario's start;
    a recurrent policy's state is carried per vehicle and zeroed at each episode start)."""
    p = argparse.ArgumentParser(prog="python -m mapless.training.evaluate", description=main.__doc__)
    p.add_argument("--policy", required=True)
    p.add_argument("--scenario", default="training")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--envs", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--current", default=None, help="NORTH,EAST in m/s")
    p.add_argument("--random-current", type=float, default=0.0)
    a = p.parse_args(argv)
    cur = tuple(float(x) for x in a.current.split(",")) if a.current else None
    res = evaluate(load_policy(a.policy), a.scenario, episodes=a.episodes, num_envs=a.envs, seed=a.seed, current=cur,
                   random_current=a.random_current)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
