"""Would Ray actors collecting rollouts speed up one PPO run? The measurement behind the answer
in docs/ray.md ("Distributed rollouts") and BENCHMARKS.md.

    python -m mapless.training.rollout_scaling [--repeats 5] [--json OUT.json]

At the run's batch (PPOConfig's num_envs x num_steps, 128 x 64 by default) it times one rollout
(Trainer.rollout: the policy's forward pass and sampling for every vehicle, the batch plant's
step, the observation normalisation and GAE) three ways:

* local: one Trainer in this process, as `mapless train` collects;
* ray x1: one Ray actor holding its own Trainer, with all the vehicles; the learner's weights are
  sent to it before each rollout and the batch comes back, as a distributed learner would do;
* ray x2: two such actors with half the vehicles each, in parallel.

and one update's gradient steps (Trainer.learn on a batch: update_epochs x num_minibatches),
which stay on the learner whatever the number of rollout workers. The rollout share of an
update bounds what any number of rollout workers can give (Amdahl's law):
speed-up <= (t_rollout + t_learn) / t_learn.
"""
from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from dataclasses import asdict

from mapless import logs

# named, not __name__: run as `python -m`, __name__ is "__main__", outside the project's log (mapless/logs.py)
log = logging.getLogger("mapless.training.rollout_scaling")


class RolloutWorker:
    """A Ray actor's state: its own Trainer (VectorAUVEnv over its own BatchPlant, the agent)."""

    def __init__(self, cfg: dict):
        from mapless.training.ppo import PPOConfig, Trainer

        self.trainer = Trainer(PPOConfig.from_dict(cfg))

    def rollout(self, weights: dict) -> dict:
        self.trainer.agent.load_state_dict(weights)
        batch, _episodes, _sim_s = self.trainer.rollout()
        return batch


def _median_rate(steps: int, seconds: list[float]) -> float:
    return steps / statistics.median(seconds)


def measure(repeats: int = 5, num_envs: int = 128, num_steps: int = 64, address: str | None = None) -> dict:
    import ray

    from mapless.evaluation.ray_backend import connect
    from mapless.training.ppo import PPOConfig, Trainer

    cfg = PPOConfig(num_envs=num_envs, num_steps=num_steps, progress=False)
    steps = cfg.batch_size
    learner = Trainer(cfg)
    weights = learner.agent.state_dict()
    learner.rollout()  # warm-up (first calls allocate)
    t_local, t_learn = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        batch, _, _ = learner.rollout()
        t_local.append(time.perf_counter() - t0)
    for _ in range(max(1, repeats // 2)):
        t0 = time.perf_counter()
        learner.learn(batch)
        t_learn.append(time.perf_counter() - t0)
    out = {"date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "batch": steps, "num_envs": num_envs,
           "num_steps": num_steps, "repeats": repeats, "local_env_steps_per_s": _median_rate(steps, t_local),
           "learn_s": statistics.median(t_learn), "rollout_local_s": statistics.median(t_local)}
    with connect(address, flag="--ray"):
        actor = ray.remote(num_cpus=1)(RolloutWorker)
        for k in (1, 2):
            half = asdict(cfg) | {"num_envs": num_envs // k}
            workers = [actor.remote(half | {"seed": cfg.seed + j}) for j in range(k)]
            ray.get([w.rollout.remote(weights) for w in workers])  # warm-up: the actors start and allocate
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                w_ref = ray.put(weights)
                ray.get([w.rollout.remote(w_ref) for w in workers])
                times.append(time.perf_counter() - t0)
            out[f"ray_x{k}_env_steps_per_s"] = _median_rate(num_envs // k * k * num_steps, times)
            for w in workers:
                ray.kill(w)
    t_roll, t_learn_ = out["rollout_local_s"], out["learn_s"]
    out["rollout_share_of_update"] = t_roll / (t_roll + t_learn_)
    out["update_speedup_bound"] = (t_roll + t_learn_) / t_learn_
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mapless.training.rollout_scaling", description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5, help="timed rollouts per configuration (default 5)")
    p.add_argument("--envs", type=int, default=128, help="vehicles in all (default 128, the training default)")
    p.add_argument("--rollout", type=int, default=64, help="steps per vehicle (default 64)")
    p.add_argument("--ray", metavar="ADDRESS", default=None, help="the Ray cluster (default: a local one)")
    p.add_argument("--json", metavar="OUT.json", help="write the figures as JSON")
    args = p.parse_args(argv)
    res = measure(args.repeats, args.envs, args.rollout, args.ray)
    log.info(f"rollout of {res['batch']} env-steps ({res['num_envs']} vehicles x {res['num_steps']}), median of "
             f"{res['repeats']}:")
    for key, name in (("local_env_steps_per_s", "local (one Trainer)"), ("ray_x1_env_steps_per_s", "Ray, 1 actor"),
                      ("ray_x2_env_steps_per_s", "Ray, 2 actors")):
        log.info(f"  {name:<22} {res[key]:>9,.0f} env-steps/s")
    log.info(f"one update's gradient steps: {res['learn_s']:.2f} s; rollout share of an update "
             f"{100 * res['rollout_share_of_update']:.1f} %; no number of rollout workers speeds an update up by "
             f"more than x{res['update_speedup_bound']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    logs.configure()  # the `mapless` command's console log; run alone, this module sets it up
    sys.exit(main())
