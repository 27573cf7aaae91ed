"""`mapless demo`: the main job on the shipped default policy.

Flies the `multi-target` mission in software-in-the-loop: the FMU plant as a MAVLink vehicle and
the onboard controller (ONNX policy, 2 Hz loop) as two processes over UDP on loopback, faster than
real time; writes the summary JSON, the trajectory PNG and the .tlog under --out.
"""
from __future__ import annotations

import logging
import os

from mapless.errors import UserError

log = logging.getLogger(__name__)


def run(args) -> int:
    from mapless.controller.policy import DEFAULT_POLICY
    from mapless.plant.scenario import load_scenario

    try:
        from mapless.mavlink.sitl import run_sitl
    except ModuleNotFoundError as exc:
        raise UserError(f"the SITL runner is not available ({exc.name} missing)") from exc
    policy = args.policy or str(DEFAULT_POLICY)
    if not os.path.exists(policy):
        raise UserError(f"policy {policy} not found: train one with `mapless train` and `mapless export`")
    scenario = load_scenario(args.scenario)
    os.makedirs(args.out, exist_ok=True)
    summary = run_sitl(scenario, policy, realtime=False, gcs=args.gcs,
                       json_out=os.path.join(args.out, "summary.json"), out_dir=args.out)
    ok = summary.get("targets_reached") == summary.get("targets_total") and not summary.get("collided")
    log.info(f"demo: {'mission complete' if ok else 'mission NOT complete'}; outputs in {args.out}")
    return 0 if ok else 1


def register(sub) -> None:
    p = sub.add_parser("demo", help="fly multi-target in SITL with the shipped policy (what `make demo` runs)")
    p.add_argument("--scenario", default="multi-target")
    p.add_argument("--policy", help="ONNX policy (default: the shipped controller/policies/default.onnx)")
    p.add_argument("--gcs", help="forward telemetry to a ground station, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--out", default="out/demo")
    p.set_defaults(func=run)
