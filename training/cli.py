"""`mapless train` and `mapless export`. PyTorch is imported inside the handlers only."""
from __future__ import annotations

import logging

from pathlib import Path

from mapless.cli_types import float_in, positive_float, positive_int, seed
from mapless.errors import UserError

log = logging.getLogger(__name__)

CURRICULA = ("model1", "model2", "model3", "model4")


def register(sub) -> None:
    p = sub.add_parser("train", help="train a policy with PPO (Eq. 14 reward, Table 1 curricula)",
                       description="Train a policy with PPO on a scenario; writes config.json, progress.csv, "
                       "TensorBoard events and checkpoints under --out.")
    p.add_argument("--curriculum", choices=CURRICULA, default="model3", help="reward curriculum of Table 1 (default model3)")
    p.add_argument("--scenario", default="training", help="bundled scenario name or .toml file (default training)")
    p.add_argument("--steps", type=positive_int, default=None, help="environment steps in total (default 1e7)")
    p.add_argument("--seed", type=seed, default=1, help="random seed (default 1): the same seed gives the same run")
    p.add_argument("--out", required=True, help="run directory, e.g. runs/NAME")
    p.add_argument("--resume", metavar="CHECKPOINT", help="continue from a checkpoint (its config; --steps may extend it)")
    p.add_argument("--stop-at", type=positive_int, default=None, metavar="STEPS",
                   help="end this session once the run reaches STEPS steps, with checkpoints/latest.pt; --resume it "
                        "later to go on exactly as if it had not stopped (a run spanning sessions)")
    p.add_argument("--random-current", type=float, default=0.0, metavar="V",
                   help="draw a current per episode: any direction, speed uniform in [0, V] m/s (default 0: the scenario's)")
    p.add_argument("--current-variation", type=float_in(0.0, 1.0), default=0.0, metavar="A",
                   help="with --random-current: the speed varies by this share through an episode, a sinusoid of "
                        "60-600 s period (default 0: constant)")
    p.add_argument("--random-sonar-noise", type=float_in(0.0, 5.0), default=0.0, metavar="M",
                   help="sonar range noise drawn per episode, 1 sigma uniform in [0, M] m (default 0; not with --sonar-noise)")
    p.add_argument("--random-sonar-dropout", type=float_in(0.0, 1.0), default=0.0, metavar="P",
                   help="sonar dropout probability drawn per episode, uniform in [0, P] (a dropout reads the full range)")
    p.add_argument("--random-ins-noise", type=float_in(0.0, 10.0), default=0.0, metavar="K",
                   help="INS noise drawn per episode: uniform in [0, K] times the onboard filter's sigmas "
                        "(0.5 m, 0.02 rad, 0.05 m/s, 0.01 rad/s; default 0: exact)")
    p.add_argument("--wall-starts", type=float_in(0.0, 1.0), default=0.0, metavar="P",
                   help="share of episodes that start beside a wall or obstacle (within 3 m of the safety shell)")
    p.add_argument("--inputs", default="", metavar="LIST",
                   help="the contract's optional policy inputs beyond the 15: current_estimate, prev_action "
                        "(comma-separated; default none)")
    p.add_argument("--worlds", default="", metavar="MIXTURE",
                   help="mix generated worlds into training, e.g. 'bars:2,rocks,mixed' (mapless.worlds families)")
    p.add_argument("--world-pool", type=positive_int, default=48, metavar="K", help="how many generated worlds (default 48)")
    p.add_argument("--near-wall-targets", type=float, default=0.0, metavar="P",
                   help="share of random targets drawn within 5 m of the scenario's minimum clearance from a wall "
                        "or obstacle (default 0: uniform)")
    p.add_argument("--sonar-noise", type=float, default=0.0, metavar="M",
                   help="sonar range noise in training, 1 sigma in m (default 0; `mapless eval` tests with 0.1)")
    p.add_argument("--route", action="store_true",
                   help="train through the onboard route planner, as `mapless controller` flies (its subgoals, "
                        "ranges and reversing guard; the reward stays the true target's)")
    p.add_argument("--nav", choices=("routing", "stack"), default=None,
                   help="train through this navigation layer: routing (= --route) or stack (controller/navigation/, "
                        "as `mapless eval --nav stack` and `mapless controller --nav stack` fly)")
    p.add_argument("--route-set", action="append", default=[], metavar="NAME=VALUE",
                   help="with --route: change one of the planner's parameters (repeatable; see docs/routing.md)")
    p.add_argument("--init-from", metavar="CHECKPOINT",
                   help="warm start a new run from a checkpoint's networks, normalisation and curriculum state")
    p.add_argument("--envs", type=positive_int, default=None, help="vehicles stepped together (default 128)")
    p.add_argument("--rollout", type=positive_int, default=None, help="steps per vehicle per update (default 64)")
    p.add_argument("--epochs", type=positive_int, default=None, help="PPO epochs per update (default 6)")
    p.add_argument("--minibatches", type=positive_int, default=None, help="minibatches per epoch (default 32)")
    p.add_argument("--lr", type=positive_float, default=None, help="learning rate (default 3e-4; the paper's is 1e-5)")
    p.add_argument("--gamma", type=float_in(0.0, 1.0, low_open=True), default=None, help="discount (default 0.99)")
    p.add_argument("--threads", type=positive_int, default=None, help="torch threads (default 1: on a shared 2-core machine 2 threads collapse under load)")
    p.add_argument("--checkpoint-every", type=positive_int, default=None, help="updates between checkpoints (default 50)")
    p.add_argument("--recurrent", choices=("gru",), default=None,
                   help="a policy with memory: encoder -> GRU -> actor and critic heads (default: the paper's MLPs)")
    p.add_argument("--gru-hidden", type=positive_int, default=None, metavar="N", help="GRU hidden state size (default 256)")
    p.add_argument("--prev-action", action="store_true",
                   help="with --recurrent: the previous action as an extra network input (a state of the exported graph)")
    p.add_argument("--bf16", action="store_true", help="gradient steps under bfloat16 autocast (faster on AMX CPUs; experimental)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)

    e = sub.add_parser("export", help="export a trained policy to ONNX (deterministic actor, normalisation inside)",
                       description="Export the deterministic actor of a run or checkpoint to ONNX, with the "
                       "observation normalisation and the action clipping inside the graph.")
    e.add_argument("source", metavar="RUN_OR_CHECKPOINT", help="a run directory (uses checkpoints/final.pt or latest.pt) or a .pt file")
    e.add_argument("--out", required=True, help="the .onnx file to write")
    e.set_defaults(func=_export)


def _train(args) -> int:
    from mapless.plant.scenario import load_scenario

    out = Path(args.out)
    if args.resume:
        if args.route or args.route_set or args.nav:
            raise UserError("--route, --nav and --route-set: not with --resume (a resumed run flies its checkpoint's planner "
                            "settings; start a new run with --init-from to change them)")
        ckpt = Path(args.resume)
        from mapless.training.checkpoint import check_archive
        from mapless.training.ppo import train

        check_archive(ckpt, f"--resume {ckpt}")

        trainer = train(out_dir=out, resume=ckpt, total_steps=args.steps, progress=not args.no_progress,
                        stop_at=args.stop_at)
        log.info(f"resumed to {trainer.global_step} steps in {trainer.wall_s:.0f} s; checkpoints in {out / 'checkpoints'}")
        return 0
    load_scenario(args.scenario)  # a bad name or file fails here with one line
    if not 0.0 <= args.random_current <= 2.0:
        raise UserError(f"--random-current {args.random_current}: must be in [0, 2] m/s")
    if (out / "checkpoints" / "latest.pt").exists():
        raise UserError(f"{out}: already holds a run (use --resume {out / 'checkpoints' / 'latest.pt'} or another --out)")
    from mapless.evaluation_cli import route_settings
    from mapless.training.ppo import PPOConfig, train

    if args.init_from:
        from mapless.training.checkpoint import check_archive

        check_archive(Path(args.init_from), f"--init-from {args.init_from}")
    from mapless.controller.contract import check_inputs

    try:
        inputs = ",".join(check_inputs(args.inputs))
    except ValueError as e:
        raise UserError(f"--inputs {args.inputs}: {e}") from None
    if args.current_variation and not args.random_current:
        raise UserError("--current-variation: only with --random-current (it varies the drawn current)")
    if args.random_sonar_noise and args.sonar_noise:
        raise UserError("--random-sonar-noise: not with --sonar-noise (one sonar noise: fixed, or drawn per episode)")
    route = route_settings(args)  # refuses --nav stack with --route
    cfg = PPOConfig(scenario=args.scenario, curriculum=args.curriculum, seed=args.seed, random_current=args.random_current,
                    init_from=str(args.init_from) if args.init_from else None, sonar_noise=args.sonar_noise,
                    worlds=args.worlds, world_pool=args.world_pool, near_wall_targets=args.near_wall_targets,
                    route={} if args.nav == "stack" else route, navigation="stack" if args.nav == "stack" else "routing",
                    current_variation=args.current_variation, random_sonar_noise=args.random_sonar_noise,
                    random_sonar_dropout=args.random_sonar_dropout, random_ins_noise=args.random_ins_noise,
                    wall_starts=args.wall_starts, inputs=inputs)
    if not 0.0 <= cfg.near_wall_targets <= 1.0:
        raise UserError(f"--near-wall-targets {cfg.near_wall_targets}: must be a share in [0, 1]")
    if not 0.0 <= cfg.sonar_noise <= 5.0:
        raise UserError(f"--sonar-noise {cfg.sonar_noise}: must be in [0, 5] m")
    for opt, name in (("steps", "total_steps"), ("envs", "num_envs"), ("rollout", "num_steps"), ("epochs", "update_epochs"),
                      ("minibatches", "num_minibatches"), ("lr", "learning_rate"), ("gamma", "gamma"),
                      ("threads", "threads"), ("checkpoint_every", "checkpoint_every")):
        v = getattr(args, opt)
        if v is not None:
            setattr(cfg, name, v)
    cfg.progress = not args.no_progress
    cfg.bf16 = bool(args.bf16)
    if args.prev_action and "prev_action" in inputs:
        raise UserError("--prev-action and --inputs prev_action: the previous action once (the graph's state or the input)")
    if (args.gru_hidden is not None or args.prev_action) and not args.recurrent:
        raise UserError("--gru-hidden and --prev-action need --recurrent gru")
    if args.recurrent:
        cfg.recurrent, cfg.prev_action = args.recurrent, bool(args.prev_action)
        if args.gru_hidden is not None:
            cfg.gru_hidden = args.gru_hidden
        if cfg.num_envs % cfg.num_minibatches:
            raise UserError(f"--minibatches {cfg.num_minibatches} must divide --envs {cfg.num_envs} with --recurrent "
                            "(a minibatch is whole vehicles' rollouts)")
    if cfg.batch_size % cfg.num_minibatches:
        raise UserError(f"--minibatches {cfg.num_minibatches} must divide envs x rollout = {cfg.batch_size}")
    trainer = train(cfg, out_dir=out, stop_at=args.stop_at)
    log.info(f"trained {trainer.global_step} steps in {trainer.wall_s:.0f} s; checkpoints in {out / 'checkpoints'}")
    return 0


def _export(args) -> int:
    from mapless.training.export import export_onnx, resolve_checkpoint

    ckpt = resolve_checkpoint(args.source)
    path = export_onnx(ckpt, args.out)
    log.info(f"wrote {path} (from {ckpt})")
    return 0
