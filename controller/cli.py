"""`mapless controller`: the onboard process (companion computer), on its own.

Never imports torch: the vehicle install is `pip install mapless` (no [train] extra).
"""
from __future__ import annotations

import logging

from mapless.cli_types import int_in, mavlink_id, positive_float, positive_int

# DISTANCE_SENSOR.id is a uint8 and the ten sonars take ten consecutive ids from the base
_sonar_id_base = int_in(0, 255 - 9, what="a DISTANCE_SENSOR id")

log = logging.getLogger(__name__)


def add_controller_arguments(p) -> None:
    p.add_argument("--connect", required=True, metavar="URL",
                   help="the autopilot: udpin:0.0.0.0:14551, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyACM0:115200")
    p.add_argument("--baud", type=positive_int, help="serial baud rate (or write it in the URL: /dev/ttyAMA0:921600)")
    p.add_argument("--policy", metavar="FILE.onnx", help="ONNX policy (default: the shipped controller/policies/default.onnx)")
    p.add_argument("--mission", metavar="FILE",
                   help="targets: a JSON file {\"targets\": [[north, east], ...], \"radius\": 3}, a QGroundControl "
                        ".plan, a QGC WPL 110 .waypoints file or a scenario (name or .toml); default: download "
                        "the vehicle's mission")
    p.add_argument("--rate", type=positive_float, default=2.0, metavar="HZ", help="control rate (default 2 Hz, the policy's 0.5 s)")
    p.add_argument("--sysid", type=mavlink_id, help="our system id (default: the vehicle's, --target-system: a component of "
                   "its system, as a companion computer is; ArduSub obeys MANUAL_CONTROL only from SYSID_MYGCS)")
    p.add_argument("--compid", type=mavlink_id, default=191, help="our component id (default 191, onboard computer)")
    p.add_argument("--target-system", type=mavlink_id, default=1)
    p.add_argument("--target-component", type=mavlink_id, default=1)
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing: 64 hex digits or a passphrase")
    p.add_argument("--gcs", metavar="URL", action="append", help="forward telemetry and our status to a ground station, "
                   "e.g. udpout:127.0.0.1:14550; repeatable, one per ground station")
    p.add_argument("--gcs-takeover-params", action="store_true",
                   help="pass on a ground station's writes of SYSID_MYGCS, SYSID_THISMAV and the like, which take the "
                        "vehicle away from the controller (refused by default)")
    p.add_argument("--tlog", metavar="FILE.tlog", help="log of every message (default: mapless-YYYYmmdd-HHMMSS.tlog "
                   "in the current directory; 'none' for none)")
    p.add_argument("--json", dest="json_out", metavar="OUT.json", help="write the run's summary")
    p.add_argument("--timing-csv", metavar="FILE.csv", help="per-tick timing (jitter, sensor age, filter, "
                   "inference, send) of the run")
    p.add_argument("--sensor-timeout", type=positive_float, default=1.5, metavar="S")
    p.add_argument("--link-timeout", type=positive_float, default=1.0, metavar="S")
    p.add_argument("--max-steps-per-target", type=positive_int, metavar="N", help="abort when a target takes more ticks")
    p.add_argument("--max-time", type=positive_float, metavar="S", help="stop after flying this long")
    p.add_argument("--exit-when-done", action="store_true", help="exit (disarmed) when the mission is complete or aborted")
    p.add_argument("--lockstep", action="store_true",
                   help="SITL only: tick on the simulated vehicle's frames instead of the clock")
    p.add_argument("--heartbeat-wait", type=positive_float, default=30.0, metavar="S")
    p.add_argument("--no-collision-abort", action="store_true", help="keep flying when the vehicle reports a collision")
    p.add_argument("--mode", default=None, choices=["MANUAL", "ALT_HOLD", "STABILIZE"],
                   help="ArduSub mode to fly in with --command manual (default MANUAL; ALT_HOLD: the autopilot "
                        "holds depth, z = 500)")
    p.add_argument("--command", dest="command_kind", default="manual", choices=["manual", "guided"],
                   help="how the vehicle is driven: manual = MANUAL_CONTROL (default); guided = the autopilot in "
                        "GUIDED, the policy's action as body-frame velocity and yaw-rate setpoints at 4 Hz "
                        "(an autopilot with a position estimate, e.g. a DVL)")
    p.add_argument("--start", default="mission", choices=["mission", "command"],
                   help="mission: fly the mission as soon as there is one (default); command: hold, disarmed, "
                        "until a ground station sends AUTO, MISSION_START or a GUIDED target")
    p.add_argument("--override-timeout", type=positive_float, default=3.0, metavar="S",
                   help="a pilot override (RC_CHANNELS_OVERRIDE) hands back after this long without pilot input "
                        "(default 3, ArduPilot's RC_OVERRIDE_TIME)")
    p.add_argument("--sonar-id-base", type=_sonar_id_base, default=1, metavar="N",
                   help="DISTANCE_SENSOR id of sonar 1 (default 1, the plant-server; ArduSub's rangefinder instances: 0)")
    p.add_argument("--no-stream-requests", action="store_true",
                   help="do not ask the autopilot for ATTITUDE/LOCAL_POSITION_NED/DISTANCE_SENSOR rates")
    p.add_argument("--no-route", action="store_true",
                   help="fly the policy straight at each target, without the route planner (controller/routing.py) "
                        "that remembers the sonar returns and routes round dead ends")
    p.add_argument("--route-set", metavar="NAME=VALUE", action="append", default=[],
                   help="one of the route planner's parameters (RouteConfig in controller/routing.py, docs/routing.md), "
                        "e.g. shore_run_m=20 in a harbour whose piers stand on the shore; repeatable")
    p.add_argument("--nav", choices=("routing", "stack"), default="routing",
                   help="the navigation layer: routing (controller/routing.py, the default) or stack "
                        "(controller/navigation/: occupancy grid, costmap, D* Lite, behaviours; docs/navigation.md), "
                        "whose state goes out as NAMED_VALUE_INT NAV_STATE and its transitions as STATUSTEXT")
    p.add_argument("--quiet", action="store_true")


def config_from_args(args):
    import time

    from mapless.controller.runtime import ControllerConfig
    from mapless.errors import UserError

    if args.command_kind == "guided" and args.mode:
        raise UserError(f"--mode {args.mode}: not with --command guided (the autopilot flies in GUIDED)")
    mode = "GUIDED" if args.command_kind == "guided" else (args.mode or "MANUAL")
    if args.route_set and args.no_route:
        raise UserError(f"--route-set {args.route_set[0]}: not with --no-route")
    if args.nav == "stack" and (args.no_route or args.route_set):
        flag = "--no-route" if args.no_route else f"--route-set {args.route_set[0]}"
        raise UserError(f"{flag}: not with --nav stack (the route planner's options; the stack is the navigation layer)")
    route_set = {}
    if not args.no_route and args.nav == "routing":
        from mapless.controller.routing import parse_settings  # scipy: loaded only with the route planner

        try:
            route_set = parse_settings(args.route_set)
        except ValueError as e:
            raise UserError(str(e)) from None
    key = None
    if args.signing_key:
        from mapless.mavlink.link import load_signing_key

        key = load_signing_key(args.signing_key)
    tlog = args.tlog
    if tlog is None:
        tlog = time.strftime("mapless-%Y%m%d-%H%M%S.tlog")
    elif tlog.lower() == "none":
        tlog = None
    return ControllerConfig(
        connect=args.connect, policy=args.policy, mission=args.mission, rate=args.rate, baud=args.baud,
        sysid=args.sysid, compid=args.compid, target_system=args.target_system,
        target_component=args.target_component, signing_key=key, gcs=args.gcs, tlog=tlog, lockstep=args.lockstep,
        gcs_takeover_params=args.gcs_takeover_params,
        sensor_timeout=args.sensor_timeout, link_timeout=args.link_timeout, exit_when_done=args.exit_when_done,
        max_time=args.max_time, heartbeat_wait=args.heartbeat_wait, max_steps_per_target=args.max_steps_per_target,
        abort_on_collision=not args.no_collision_abort, json_out=args.json_out, quiet=args.quiet,
        sonar_id_base=args.sonar_id_base, request_streams=not args.no_stream_requests, timing_csv=args.timing_csv,
        mode=mode, command=args.command_kind, start=args.start, override_timeout=args.override_timeout,
        route=not args.no_route, route_set=route_set, navigation=args.nav)


def _run(args) -> int:
    from mapless.controller.runtime import Controller

    ctrl = Controller(config_from_args(args))
    summary = ctrl.run()
    if ctrl.stop_signals.signum is not None:
        from mapless.signals import exit_by_signal

        exit_by_signal(ctrl.stop_signals.signum)  # stopped cleanly, then ended by the signal (README section 2)
    return 0 if summary["mission_state"] in ("complete", "idle") or args.max_time else 1


def _reading(surge: float, yaw: float) -> str:
    """An action in words: surge in [-0.2, 1] (-0.2 is full astern), yaw in [-1, 1] (+ to starboard)."""
    thrust = ("full ahead" if surge >= 0.95 else "ahead" if surge > 0.05 else "full astern" if surge <= -0.19
              else "astern" if surge < -0.05 else "no thrust")
    turn = "straight" if abs(yaw) < 0.1 else ("hard " if abs(yaw) >= 0.9 else "") + ("to starboard" if yaw > 0 else "to port")
    return f"{thrust}, {turn}"


def _check(args) -> int:
    from mapless.controller.contract import ACTION_HIGH, ACTION_LOW, CONTROLLER_INPUTS
    from mapless.controller.policy import load_policy, probe_observations, probe_situations

    policy = load_policy(args.policy, supplies=CONTROLLER_INPUTS)  # what `mapless controller` would fly
    batch = "batch fixed at 1 (run one observation at a time, as onboard)" if policy.batch_one else "any batch size"
    log.info(f"ok: {policy.describe()}")
    log.info(f"actions inside the contract's ranges on {len(probe_observations())} probe observations; {batch}")
    speed = 0.5
    if policy.inputs:
        log.info(f"optional inputs {', '.join(policy.inputs)} (the controller supplies them); probed in still water, "
                 f"the previous action the one that holds {speed:g} m/s")
    situations = probe_situations(speed, policy.inputs)
    actions = policy.act_batch([obs for _, obs in situations])
    width = max(len(name) for name, _ in situations)
    (s_lo, y_lo), (s_hi, y_hi) = ACTION_LOW, ACTION_HIGH
    log.info(f"its action, moving ahead at {speed:g} m/s (surge {s_lo:g}..{s_hi:g}, yaw {y_lo:g}..{y_hi:g}, "
             "+ to starboard):")
    for (name, _), (surge, yaw) in zip(situations, actions):
        log.info(f"  {name:<{width}}  surge {surge:+.2f}  yaw {yaw:+.2f}  {_reading(float(surge), float(yaw))}")
    return 0


def _health(args) -> int:
    """Listen where the controller's --gcs points; healthy = its heartbeat, loop rate, no failsafe."""
    import time

    from mapless.errors import UserError
    from mapless.mavlink import link
    from mapless.mavlink.link import mavlink

    conn = link.connect(args.listen, 254, 190)
    values_by_source, hb, vehicle = {}, None, None
    end = time.monotonic() + args.timeout
    try:
        def heard():  # the NAMED_VALUE_FLOATs of the controller whose heartbeat was heard
            return values_by_source.get((hb.get_srcSystem(), hb.get_srcComponent()), {}) if hb else {}

        while time.monotonic() < end and not (hb and vehicle and {"loop_hz", "failsafe", "overruns"} <= set(heard())):
            link.wait_readable([conn], 0.2)
            for m in link.recv_messages(conn):
                kind = m.get_type()
                if (kind == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
                        and args.sysid in (None, m.get_srcSystem())):
                    hb = m
                elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    vehicle = m
                elif kind == "NAMED_VALUE_FLOAT":
                    values_by_source.setdefault((m.get_srcSystem(), m.get_srcComponent()), {})[m.name] = m.value
    finally:
        conn.close()
    values = heard()
    if hb is None:
        raise UserError(f"no controller heartbeat on {args.listen} within {args.timeout:.0f} s "
                        "(is `mapless controller --gcs` pointed here?)")
    problems = []
    if vehicle is None:
        problems.append("no vehicle heartbeat forwarded")
    rate = values.get("loop_hz")
    if rate is None or abs(rate - args.rate) > 0.2 * args.rate:
        problems.append(f"loop rate {rate if rate is not None else '?'} Hz, expected {args.rate}")
    if values.get("failsafe", 0) > 0:
        problems.append(f"{int(values['failsafe'])} failsafe(s) active")
    if hb.system_status == mavlink.MAV_STATE_CRITICAL:
        problems.append("controller state CRITICAL")
    shown = ", ".join(f"{k}={v:.3g}" for k, v in sorted(values.items()))
    log.info(f"{'healthy' if not problems else 'UNHEALTHY: ' + '; '.join(problems)} ({shown})")
    return 0 if not problems else 1


def register(sub) -> None:
    p = sub.add_parser("controller", help="the onboard controller: ONNX policy at 2 Hz over MAVLink (no torch)")
    add_controller_arguments(p)
    p.set_defaults(func=_run)
    c = sub.add_parser("check-policy", help="load and check an ONNX policy as the controller does at start")
    c.add_argument("policy", nargs="?", help="FILE.onnx (default: the shipped policy)")
    c.set_defaults(func=_check)
    h = sub.add_parser("controller-health", help="check a running controller through its --gcs telemetry")
    h.add_argument("--listen", default="udpin:127.0.0.1:14550", metavar="URL",
                   help="where the controller's --gcs sends (default udpin:127.0.0.1:14550)")
    h.add_argument("--rate", type=positive_float, default=2.0, help="the loop rate expected (Hz)")
    h.add_argument("--sysid", type=mavlink_id, help="the controller's system id (default: whichever onboard controller "
                   "is heard)")
    h.add_argument("--timeout", type=positive_float, default=5.0, metavar="S")
    h.set_defaults(func=_health)
