"""`mapless bench train`: how fast training runs on this machine, and where the time goes.

Measures, with the default PPOConfig (or the options given):
- the rollout: env-steps/s of the simulator alone (the batch plant + reward + observations)
  and of the whole rollout (simulator + actor/critic forward passes + sampling);
- the update: samples/s through the PPO gradient steps (epochs x minibatches);
and projects the wall time of a 10^7-step run from them (JSON key `projected_1e7_minutes`),
also as the shares of the simulator and of the networks.
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

from mapless.controller.contract import check_inputs
from mapless.errors import UserError

log = logging.getLogger(__name__)


def add_arguments(parser) -> None:
    parser.add_argument("--json", metavar="OUT.json", help="also write the results as JSON")
    parser.add_argument("--scenario", default="training", help="scenario (default training)")
    parser.add_argument("--envs", type=int, default=None, help="vehicles (default: PPOConfig's)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: PPOConfig's)")
    parser.add_argument("--minibatches", type=int, default=None, help="minibatches per epoch (default: PPOConfig's)")
    parser.add_argument("--epochs", type=int, default=None, help="epochs per update (default: PPOConfig's)")
    parser.add_argument("--bf16", action="store_true", help="gradient steps under bfloat16 autocast")
    parser.add_argument("--updates", type=int, default=3, help="PPO updates to time (default 3, after one warm-up)")
    parser.add_argument("--worlds", default="", metavar="MIXTURE", help="generated worlds mixed in, as `mapless train --worlds`")
    parser.add_argument("--route", action="store_true", help="through the onboard route planner, as `mapless train --route`")
    parser.add_argument("--nav", choices=("routing", "stack"), default=None,
                        help="through this navigation layer, as `mapless train --nav` (routing = --route)")
    parser.add_argument("--rollout", type=int, default=None, help="steps per vehicle per update (default: PPOConfig's)")
    parser.add_argument("--inputs", default="", metavar="NAMES",
                        help="the contract's optional inputs beyond the 15, as `mapless train --inputs`")


def bench_train(args) -> dict:
    import numpy as np
    import torch

    from mapless.training.ppo import PPOConfig, Trainer

    cfg = PPOConfig(scenario=getattr(args, "scenario", "training"), progress=False)
    if getattr(args, "envs", None):
        cfg.num_envs = int(args.envs)
    if getattr(args, "threads", None):
        cfg.threads = int(args.threads)
    if getattr(args, "minibatches", None):
        cfg.num_minibatches = int(args.minibatches)
    if getattr(args, "epochs", None):
        cfg.update_epochs = int(args.epochs)
    cfg.bf16 = bool(getattr(args, "bf16", False))
    cfg.worlds = str(getattr(args, "worlds", "") or "")
    nav = getattr(args, "nav", None)
    cfg.route = {} if getattr(args, "route", False) or nav else None
    cfg.navigation = "stack" if nav == "stack" else "routing"
    try:
        cfg.inputs = ",".join(check_inputs(getattr(args, "inputs", "") or ""))
    except ValueError as e:
        raise UserError(f"--inputs {args.inputs}: {e}") from None
    if getattr(args, "rollout", None):
        cfg.num_steps = int(args.rollout)
    n_updates = max(1, int(getattr(args, "updates", 3) or 3))
    trainer = Trainer(cfg)

    # simulator alone: random actions through the vector env
    env = trainer.env
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (200, cfg.num_envs, 2)).astype(np.float32)
    env.step(actions[0])
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    sim_sps = len(actions) * cfg.num_envs / (time.perf_counter() - t0)

    trainer.update()  # warm-up (allocations, first-call costs)
    roll_s = upd_s = sim_s = 0.0
    for _ in range(n_updates):
        row = trainer.update()
        roll_s += row["rollout_s"]
        upd_s += row["update_s"]
        sim_s += row["sim_s"]
    steps = n_updates * cfg.batch_size
    rollout_sps = steps / roll_s
    update_sps = steps * cfg.update_epochs / upd_s  # samples through gradient steps per second
    per_step_s = roll_s / steps + upd_s / steps
    projected = 1e7 * per_step_s / 60.0
    sim_share = (sim_s / steps) / per_step_s
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    result = {
        "benchmark": "train",
        "rollout_env_steps_per_s": round(rollout_sps, 1),
        "simulator_env_steps_per_s": round(sim_sps, 1),
        "update_samples_per_s": round(update_sps, 1),
        "train_env_steps_per_s": round(1.0 / per_step_s, 1),
        "projected_1e7_minutes": round(projected, 2),
        "share_simulator": round(sim_share, 4),
        "share_networks": round(1.0 - sim_share, 4),
        "num_envs": cfg.num_envs,
        "num_steps": cfg.num_steps,
        "update_epochs": cfg.update_epochs,
        "minibatch_size": cfg.minibatch_size,
        "network": f"{cfg.layers}x{cfg.hidden} SiLU, actor + critic",
        "bf16": cfg.bf16,
        "worlds": cfg.worlds,
        "route": cfg.route is not None,
        "navigation": cfg.navigation if cfg.route is not None else "none",
        "inputs": cfg.inputs,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(load, 2),
        "updates_timed": n_updates,
        "goal_1e7_minutes": 60,
    }
    env.close()
    return result


def main(args) -> int:
    """Handler for `mapless bench train` (printing and --json)."""
    result = bench_train(args)
    for k, v in result.items():
        log.info(f"{k:28s} {v}")
    if getattr(args, "json", None):
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(result, indent=2) + "\n")
    return 0
