"""`mapless eval` and `mapless report`. numpy/onnxruntime only: no torch, nothing of training/.

Heavy imports happen inside the handlers; bad arguments raise UserError (one line, status 2).
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from mapless.cli_types import seed
from mapless.errors import UserError


def register(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate a policy or a planner over N seeded episodes of a scenario (or a fixed suite of worlds)",
        description="Run N episodes of a scenario on the plant (batch path, all cores) with the ONNX policy "
        "(default: the shipped one) or a classical reactive planner, and print the paper's indicators with "
        "95%% Wilson intervals and the map-aware optimum; --json writes them with every episode. "
        "--suite generalisation instead runs the shipped policy, any further --policy files and the --planner "
        "baseline side by side on 6 world families x 10 held-out generated worlds and prints a family x "
        "controller table.",
    )
    p.add_argument("--scenario", help="bundled scenario name (training, single-target, multi-target) or a .toml file")
    p.add_argument("--suite", metavar="NAME", help="instead of --scenario: a fixed suite of held-out generated worlds, "
                   "several controllers side by side: generalisation (docs/evaluation.md), wide (held out too: 200 "
                   "worlds per family, seeds 910000+, one episode each with --episodes-per-family 200), or "
                   "development (60 other worlds per family, seeds 700000+, for tuning)")
    p.add_argument("--policy", metavar="FILE.onnx", action="append",
                   help="ONNX policy (default: the shipped controller/policies/default.onnx); with --suite: a further "
                   "policy beside the shipped one (repeatable; recurrent policies with h_in/h_out are fine)")
    p.add_argument("--planner", metavar="NAME", help="classical reactive planner instead of a policy: vfh or apf; with "
                   "--suite: the baseline(s) beside the policies, comma-separated (default vfh; none for none)")
    p.add_argument("--route", action="store_true",
                   help="fly through the onboard route planner (controller/routing.py: an obstacle memory from the "
                        "sonars and a shortest route on it, for dead ends); with --suite: adds a '+route' column "
                        "for every controller")
    p.add_argument("--route-set", metavar="NAME=VALUE", action="append", default=[],
                   help="with --route: one of the route planner's parameters (controller/routing.py RouteConfig, "
                        "docs/routing.md), e.g. shore_run_m=20; repeatable")
    p.add_argument("--nav", choices=("routing", "stack"), default=None,
                   help="the navigation layer in front of the controller: routing (the same as --route) or stack "
                        "(controller/navigation/: occupancy grid, costmap, D* Lite, behaviours; docs/navigation.md); "
                        "with --suite, stack adds a '+nav' column for every controller (beside '+route' with --route)")
    p.add_argument("--episodes", type=_positive_int, default=None, help="episodes (default 100; the paper uses 1000)")
    p.add_argument("--episodes-per-family", metavar="N", default=None,
                   help="--suite: episodes per world family and controller, spread over its worlds (default 200)")
    p.add_argument("--no-default-policy", action="store_true", help="--suite: leave the shipped policy out")
    p.add_argument("--seed", type=seed, default=0, help="seed of the episodes' jitter, targets and sensor noise (default 0)")
    p.add_argument("--current", metavar="NORTH,EAST", help="constant current in m/s, e.g. -0.25,0 (default: the scenario's)")
    p.add_argument("--oracle-current", action="store_true",
                   help="ablation, not what the vehicle has: with --nav stack, give the safety filter the scenario's "
                        "true current instead of the onboard estimate (controller/current_estimate.py, the default; "
                        "docs/evaluation.md)")
    p.add_argument("--json", metavar="OUT.json", help="write the summary and every episode as JSON")
    p.add_argument("--workers", type=_positive_int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the episodes (with --suite: the worlds) as tasks on a Ray cluster instead of local "
                        "worker processes, with the same results: the cluster at ADDRESS (HOST:PORT as `ray start "
                        "--head` prints it), or without one RAY_ADDRESS, this machine's cluster or a new local one "
                        "(pip install 'mapless[ray]'; docs/ray.md)")
    p.add_argument("--sonar-noise", type=_nonneg_float, default=0.1, metavar="M", help="sonar range noise, 1 sigma (default 0.1 m)")
    p.add_argument("--jitter-m", type=_nonneg_float, default=1.0, metavar="M", help="start position jitter radius (default 1 m)")
    p.add_argument("--jitter-deg", type=_nonneg_float, default=5.0, metavar="DEG", help="start heading jitter (default +-5 deg)")
    p.add_argument("--record", type=_nonneg_int, default=0, metavar="K", help="keep the trajectories of the first K episodes in the JSON")
    p.add_argument("--mavlink", action="store_true",
                   help="sense and act through the MAVLink fields (sonar in cm, float32 INS, per-mille commands) and "
                        "the controller's navigation filter, as `mapless sitl` flies (docs/evaluation.md)")
    p.add_argument("--plot", metavar="OUT.png", help="draw the map with the recorded trajectories (implies --record 1 at least)")
    p.add_argument("--no-optimum", action="store_true", help="skip the map-aware optimum (shortest path with clearance)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_eval, _parser=p)
    # `--current -0.25,0` must read as a value, not as an option: widen argparse's idea of a
    # negative number to "-digits with commas" (this parser has no option that looks like one)
    p._negative_number_matcher = re.compile(r"^-\d*\.?\d+(?:[eE][-+]?\d+)?(?:,\s*-?\d*\.?\d+(?:[eE][-+]?\d+)?)*$")

    r = sub.add_parser(
        "report",
        help="write the Markdown report: Tables 2-5, Figs. 7-10, baselines and the optimum",
        description="Evaluate the shipped Models 1-4 policies and the reactive baseline on the bundled scenarios, "
        "with and without the 0.25 m/s current, and write report.md with PNG figures (trains nothing).",
    )
    r.add_argument("--out", required=True, help="output directory, e.g. report/")
    r.add_argument("--episodes", type=_positive_int, default=1000, help="episodes per table cell (default 1000, the paper's)")
    r.add_argument("--seed", type=seed, default=0, help="seed (default 0)")
    r.add_argument("--policies", metavar="DIR", help="directory with model1.onnx .. model4.onnx and their training CSVs "
                   "(default: controller/policies/curricula, the shipped ones; the shipped default policy is always added)")
    r.add_argument("--planner", default="vfh", help="reactive baseline(s), comma-separated (default vfh; e.g. vfh,apf)")
    r.add_argument("--workers", type=_positive_int, default=None, help="worker processes (default: all cores)")
    r.add_argument("--worlds", type=_nonneg_int, default=5, metavar="K",
                   help="also evaluate on K generated worlds per family (default 5; 0: skip)")
    r.add_argument("--suite-json", metavar="FILE",
                   help="add the Generalisation section from `mapless eval --suite generalisation --json FILE` "
                   "(replaces the --worlds section)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=_report)


# ------------------------------------------------------------------------- arg parsing ---
def _positive_int(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v.is_integer() or v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive whole number, got {text!r}")
    return int(v)


def _nonneg_int(text: str) -> int:
    if text.strip() == "0":
        return 0
    return _positive_int(text)


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def parse_current(text: str) -> tuple[float, float]:
    """'NORTH,EAST' in m/s -> (north, east); refuses anything else with one line."""
    parts = [t.strip() for t in str(text).split(",")]
    if len(parts) != 2:
        raise UserError(f"--current {text}: expected NORTH,EAST in m/s, e.g. -0.25,0")
    try:
        n, e = float(parts[0]), float(parts[1])
    except ValueError:
        raise UserError(f"--current {text}: expected two numbers NORTH,EAST in m/s, e.g. -0.25,0") from None
    if not (math.isfinite(n) and math.isfinite(e)):
        raise UserError(f"--current {text}: components must be finite")
    if math.hypot(n, e) > 2.0:
        raise UserError(f"--current {text}: {math.hypot(n, e):.3g} m/s is faster than the vehicle (max 2 m/s)")
    return n, e


def resolve_controller(policy: str | None, planner: str | None) -> tuple[str | None, str | None]:
    """(policy path, planner name); the shipped policy when neither is given."""
    from mapless.evaluation.planners import PLANNERS

    if planner:
        if planner.lower() not in PLANNERS:
            raise UserError(f"--planner {planner}: unknown planner (known: {', '.join(sorted(PLANNERS))})")
        return None, planner.lower()
    if policy:
        path = Path(policy)
        if not path.is_file():
            raise UserError(f"--policy {policy}: no such file")
        return str(path), None
    from mapless.controller.policy import DEFAULT_POLICY

    if not DEFAULT_POLICY.is_file():
        raise UserError(
            f"the shipped policy {DEFAULT_POLICY} is not there (not trained or exported yet): pass --policy FILE.onnx "
            "or --planner vfh"
        )
    return str(DEFAULT_POLICY), None


# ------------------------------------------------------------------------------ eval ---
def _eval(args) -> int:
    if args.suite is not None:
        return _eval_suite(args)
    from mapless.evaluation.metrics import format_summary
    from mapless.evaluation.runner import EvalSpec, evaluate
    from mapless.plant.scenario import load_scenario

    if args.scenario is None:
        raise UserError("give --scenario NAME_OR_FILE (one scenario) or --suite generalisation (the held-out worlds)")
    for flag, value in (("--episodes-per-family", args.episodes_per_family),
                        ("--no-default-policy", args.no_default_policy or None)):
        if value is not None:
            raise UserError(f"{flag}: only with --suite")
    policies = args.policy or []
    if policies and args.planner:  # as the mutually exclusive group it was
        args._parser.error("argument --planner: not allowed with argument --policy")
    if len(policies) > 1:
        raise UserError(f"--policy: one policy per scenario run, got {len(policies)} (several: with --suite)")
    args.episodes = 100 if args.episodes is None else args.episodes
    scenario = load_scenario(args.scenario)  # ScenarioError (a UserError) on a bad name or file
    if args.current is not None:
        scenario = scenario.with_current(*parse_current(args.current))
    policy, planner = resolve_controller(policies[0] if policies else None, args.planner)
    out_json = Path(args.json) if args.json else None
    if out_json is not None and out_json.is_dir():
        raise UserError(f"--json {args.json}: is a directory; give a file name")
    out_png = Path(args.plot) if args.plot else None
    record = max(args.record, 1 if out_png else 0)
    route = route_settings(args)  # refuses --nav stack with --route
    if args.oracle_current and args.nav != "stack":
        raise UserError("--oracle-current: only with --nav stack (its safety filter is what takes a current)")
    spec = EvalSpec(
        scenario=scenario, policy=policy, planner=planner, episodes=args.episodes, seed=args.seed,
        jitter_m=args.jitter_m, jitter_deg=args.jitter_deg, sonar_noise_std=args.sonar_noise, record=record,
        optimum=not args.no_optimum, route={} if args.nav == "stack" else route,
        navigation="stack" if args.nav == "stack" else "routing", mavlink=args.mavlink,
        navigation_current="oracle" if args.oracle_current else "estimated",
    )
    progress = not args.no_progress and sys.stderr.isatty()
    if args.ray is not None:
        from mapless.evaluation import ray_backend

        _refuse_workers_with_ray(args)
        with ray_backend.connect(args.ray or None) as cluster:
            summary, results = evaluate(spec, progress=progress, executor=ray_backend.RayExecutor())
        print(f"ran on the Ray cluster {cluster.address}: {cluster.nodes} node(s), {cluster.cpus} CPU(s)")
    else:
        summary, results = evaluate(spec, workers=args.workers, progress=progress)
    print(f"{scenario.name} ({scenario.source}), {spec.controller_name()}, seed {args.seed}, current "
          f"{scenario.current_north:g},{scenario.current_east:g} m/s, navigation's current: {spec.current_seen()}")
    print(format_summary(summary))
    if out_json is not None:
        write_json(out_json, summary, results, record)
        print(f"wrote {out_json}")
    if out_png is not None:
        from mapless.plant.plot import plot_scenario

        trajs = [(f"episode {r.index} ({r.outcome})", r.trajectory[:, 0], r.trajectory[:, 1])
                 for r in results if r.trajectory is not None]
        out_png.parent.mkdir(parents=True, exist_ok=True)
        plot_scenario(scenario, out_png, trajectories=trajs)
        print(f"wrote {out_png}")
    return 0


def route_settings(args) -> dict | None:
    """--route's planner overrides ({} for its defaults), or None without --route (`mapless eval`
    and `mapless train`)."""
    from mapless.controller.routing import parse_settings

    if args.route_set and not args.route:
        raise UserError(f"--route-set {args.route_set[0]}: only with --route")
    if getattr(args, "nav", None) == "routing":
        args.route = True
    if getattr(args, "nav", None) == "stack" and args.route and not getattr(args, "suite", None):
        raise UserError("--nav stack: not with --route (one navigation layer per run; --suite takes both)")
    if not args.route:
        return None
    try:
        return parse_settings(args.route_set)
    except ValueError as e:
        raise UserError(str(e)) from None


def _eval_suite(args) -> int:
    """`mapless eval --suite generalisation`: see mapless.evaluation.suite."""
    from mapless.evaluation import suite as S

    if args.suite not in S.SUITES:
        raise UserError(f"--suite {args.suite}: unknown suite (known: {', '.join(S.SUITES)})")
    if args.scenario is not None:
        raise UserError(f"--scenario {args.scenario}: not with --suite (the suite brings its own worlds)")
    for flag, given in (("--episodes", args.episodes is not None), ("--current", args.current is not None),
                        ("--record", args.record > 0), ("--plot", args.plot is not None), ("--mavlink", args.mavlink),
                        ("--oracle-current", args.oracle_current)):
        if given:
            hint = " (use --episodes-per-family N)" if flag == "--episodes" else ""
            raise UserError(f"{flag}: not with --suite{hint}")
    n = S.check_episodes_per_family(S.DEFAULT_EPISODES_PER_FAMILY if args.episodes_per_family is None
                                    else args.episodes_per_family)
    out_json = Path(args.json) if args.json else None
    if out_json is not None and out_json.is_dir():
        raise UserError(f"--json {args.json}: is a directory; give a file name")
    controllers = S.resolve_controllers(args.policy or [], args.planner, default_policy=not args.no_default_policy,
                                        route=route_settings(args), nav_stack=args.nav == "stack")
    kwargs = dict(seed=args.seed, sonar_noise_std=args.sonar_noise, jitter_m=args.jitter_m, jitter_deg=args.jitter_deg,
                  optimum=not args.no_optimum, progress=not args.no_progress and sys.stderr.isatty(), suite=args.suite)
    if args.ray is not None:
        from mapless.evaluation import ray_backend

        _refuse_workers_with_ray(args)
        with ray_backend.connect(args.ray or None) as cluster:
            doc = S.run_suite(controllers, n, workers=cluster.cpus, executor=ray_backend.RayExecutor(), **kwargs)
        doc["run"]["ray"] = cluster.to_dict()
        where = f"the Ray cluster {cluster.address} ({cluster.nodes} node(s), {cluster.cpus} CPU(s))"
    else:
        doc = S.run_suite(controllers, n, workers=args.workers, **kwargs)
        where = f"{doc['run']['workers']} worker(s)"
    print("\n".join(S.header_lines(doc)))
    print(S.format_table(doc))
    print(f"wall time {doc['run']['wall_s']:.1f} s on {where}")
    if out_json is not None:
        out_json.parent.mkdir(parents=True, exist_ok=True)
        out_json.write_text(json.dumps(_finite(doc), indent=1, default=_jsonable, allow_nan=False) + "\n")
        print(f"wrote {out_json}")
    return 0


def _refuse_workers_with_ray(args) -> None:
    if args.workers is not None:
        raise UserError(f"--workers {args.workers}: not with --ray (the cluster's CPUs run the tasks)")


def write_json(path: Path, summary: dict, results, record: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = dict(summary)
    doc["episode_results"] = [r.to_dict(with_trajectory=r.index < record) for r in results]
    path.write_text(json.dumps(_finite(doc), indent=1, default=_jsonable, allow_nan=False) + "\n")


def _finite(x):
    """Non-finite floats (an unreachable optimum) as null: the JSON stays strict."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _jsonable(x):
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


# ---------------------------------------------------------------------------- report ---
def _report(args) -> int:
    from mapless.evaluation.report import write_report

    path = write_report(
        Path(args.out), episodes=args.episodes, seed=args.seed,
        policies_dir=Path(args.policies) if args.policies else None, planner=args.planner,
        workers=args.workers, progress=not args.no_progress and sys.stderr.isatty(), worlds_per_family=args.worlds,
        suite_json=Path(args.suite_json) if args.suite_json else None,
    )
    print(f"wrote {path}")
    return 0
