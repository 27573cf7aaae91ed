"""`mapless hil`: the controller and the plant over a real link with impairments, in real time.

    mapless hil --scenario NAME --link serial|udp [--baud 57600]
                [--impair loss=0.1,delay=0.05,jitter=0.02,reorder=0.01,corrupt=0.001,outage=20:2]
                [--duration S] [--json OUT.json]
    mapless hil --budget [--baud 57600] [--signing]      the telemetry budget at a baud rate
    mapless hil --fuzz N [--json OUT.json]               N random and mutated frames into both ends
"""
from __future__ import annotations

import logging

from mapless.cli_types import positive_float, positive_int, seed

log = logging.getLogger(__name__)


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="single-target", metavar="NAME_OR_FILE",
                   help="a scenario with fixed targets (default single-target)")
    p.add_argument("--link", choices=("serial", "udp"), default="serial",
                   help="serial: a pseudo-terminal pair at --baud (as a UART); udp: datagrams on loopback")
    p.add_argument("--baud", type=positive_int, default=57600, help="serial baud rate (default 57600: 5760 bytes/s)")
    p.add_argument("--impair", metavar="SPEC", default="",
                   help="loss=P,delay=S,jitter=S,reorder=P,corrupt=P_PER_BYTE,outage=START:DURATION,seed=N; "
                        "down.KEY or up.KEY for one direction")
    p.add_argument("--seed", type=seed, default=0, help="the impairments' seed (default 0)")
    p.add_argument("--duration", type=positive_float, metavar="S", help="fly this many seconds (default: until the mission ends)")
    p.add_argument("--policy", metavar="FILE.onnx", help="default: the shipped controller/policies/default.onnx")
    p.add_argument("--rate", type=positive_float, default=2.0, metavar="HZ", help="control rate (default 2)")
    p.add_argument("--telemetry-period", type=positive_float, default=0.1, metavar="S", help="the plant's real-time step")
    p.add_argument("--signing-key", metavar="FILE", help="sign the link on both ends")
    p.add_argument("--out", default="out/hil", help="directory for timing.csv, latency.png, logs (default out/hil)")
    p.add_argument("--json", dest="json_out", metavar="OUT.json")
    p.add_argument("--timeout", type=positive_float, metavar="S", help="wall-clock limit of the whole run")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--budget", action="store_true", help="show the telemetry budget at --baud and exit")
    p.add_argument("--signing", action="store_true", help="--budget: with MAVLink 2 signatures (13 bytes a frame)")
    p.add_argument("--fuzz", type=positive_int, metavar="N", help="fuzz both ends' parsers with N frames and exit")


def _main(args) -> int:
    import json
    from pathlib import Path

    from mapless.errors import UserError

    if args.budget:
        from mapless.hil.budget import budget, format_budget

        b = budget(args.baud, signed=args.signing, telemetry_period=args.telemetry_period, control_rate=args.rate)
        log.info(format_budget(b))
        if args.json_out:
            Path(args.json_out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json_out).write_text(json.dumps(b, indent=1))
        return 0 if b["fits"] else 1
    if args.fuzz is not None:
        from mapless.hil.fuzz import format_fuzz, fuzz, signing_lockout_check

        r = fuzz(args.fuzz, seed=args.seed)
        r["signing_lockout"] = signing_lockout_check()
        log.info(format_fuzz(r))
        if r["signing_lockout"]["locked_out"]:
            log.info("fuzz: note: one signed frame with a forged timestamp locks its stream out (pymavlink stores the "
                     "timestamp before checking the signature)")
        if args.json_out:
            Path(args.json_out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json_out).write_text(json.dumps(r, indent=1, default=str))
        return 0 if r["ok"] else 1
    from mapless.hil.impair import LinkImpairment
    from mapless.hil.run import HilConfig, run_hil

    impair = LinkImpairment.parse(args.impair, seed=args.seed)
    if args.policy and not Path(args.policy).exists():
        raise UserError(f"--policy {args.policy}: no such file")
    if not args.policy:
        from mapless.controller.policy import DEFAULT_POLICY

        if not DEFAULT_POLICY.exists():
            raise UserError(f"no policy: the shipped {DEFAULT_POLICY} is not there yet; pass --policy FILE.onnx")
    key = None
    if args.signing_key:
        if not Path(args.signing_key).exists():
            raise UserError(f"--signing-key {args.signing_key}: no such file")
        key = args.signing_key
    cfg = HilConfig(scenario=args.scenario, link=args.link, baud=args.baud,
                    impair=impair, duration=args.duration,
                    policy=args.policy, rate=args.rate, out_dir=args.out, json_out=args.json_out, signing_key=key,
                    telemetry_period=args.telemetry_period, timeout=args.timeout, plot=not args.no_plot,
                    quiet=args.quiet)
    s = run_hil(cfg)
    if s.get("stopped_by"):
        import signal

        from mapless.signals import exit_by_signal

        exit_by_signal(signal.Signals[s["stopped_by"]])
    ok = s["controller_exit"] == 0 and not s["timed_out"]
    return 0 if ok else 1


def register(sub) -> None:
    p = sub.add_parser("hil", help="controller and plant as two processes over a real, impaired link (real time)")
    add_arguments(p)
    p.set_defaults(func=_main)
