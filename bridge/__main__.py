"""mavlink-bridge command line: ``mavlink-bridge --config NAME --connection URL --arm``."""

from __future__ import annotations

import argparse
import gc
import logging
import sys
from collections.abc import Sequence
from typing import Any

from bridge.config import BridgeConfig, OutputMode, load_bridge_config
from bridge.link import mavutil_v2
from bridge.service import BridgeService, status_key
from interfaces.errors import ConfigError
from interfaces.keys import DEFAULT_NAMESPACE, Keys
from runtime import cli, realtime
from runtime.cli import setup_logging, stop_on_signals
from runtime.session import add_zenoh_arguments, open_session, settings_from_args, zenoh_config

log = logging.getLogger("mavlink-bridge")

_OVERRIDES = (
    # (argparse dest, dotted config field, flag)
    ("connection", "mavlink.connection", "--connection"),
    ("system_id", "mavlink.system_id", "--system-id"),
    ("output_mode", "output.mode", "--output-mode"),
    ("rate", "output.rate_hz", "--rate"),
    ("wrench_timeout", "output.wrench_timeout", "--wrench-timeout"),
    ("voltage", "output.voltage", "--voltage"),
    ("joystick_gain", "output.pilot.joystick_gain", "--joystick-gain"),
    ("state_rate", "telemetry.state_rate_hz", "--state-rate"),
)


def build_parser() -> argparse.ArgumentParser:
    p = cli.ArgumentParser(
        prog="mavlink-bridge",
        description="The real vehicle on the dp-hil Zenoh contract: realises each "
        "geometry_msgs/WrenchStamped from {ns}/wrench as thruster commands on a MAVLink autopilot "
        "(ArduSub) and publishes its telemetry as nav_msgs/Odometry on {ns}/state. Every command "
        "is published on {ns}/thrusters, the link state on {ns}/bridge/status.",
    )
    p.add_argument("--config", type=cli.nonempty, default="bluerov2_heavy",
                   help="bridge config name or .toml (default: bluerov2_heavy)")  # fmt: skip
    p.add_argument("--connection", type=cli.nonempty, metavar="STR",
                   help="pymavlink connection string, e.g. udpin:0.0.0.0:14551, "
                   "udpout:192.168.2.2:14551, tcp:192.168.2.2:5760, /dev/ttyACM0")  # fmt: skip
    p.add_argument("--output-mode", choices=[m.value for m in OutputMode],
                   help="pilot: ArduSub MANUAL mixes the pilot inputs; thrusters: PWM per thruster "
                   "on RC override channels")  # fmt: skip
    p.add_argument("--rate", type=float, metavar="HZ", help="command stream rate (default 50)")
    p.add_argument("--wrench-timeout", type=float, metavar="S",
                   help="no wrench for this long: neutral outputs (default 0.25)")  # fmt: skip
    p.add_argument("--voltage", type=float, metavar="V",
                   help="thruster supply voltage (default 16)")  # fmt: skip
    p.add_argument("--system-id", type=cli.integer(1, 255, what="a MAVLink system id"),
                   metavar="N",
                   help="our MAVLink system id, = ArduSub's SYSID_MYGCS (default 255)")  # fmt: skip
    p.add_argument("--joystick-gain", type=float, metavar="G",
                   help="ArduSub's joystick gain (default 1.0)")  # fmt: skip
    p.add_argument("--state-rate", type=float, metavar="HZ",
                   help="publish {ns}/state at most this often (default 50)")  # fmt: skip
    p.add_argument("--arm", action="store_true",
                   help="arm at start and disarm at exit (default: leave it)")  # fmt: skip
    p.add_argument("--dry-run", action="store_true",
                   help="compute and publish everything but send no actuator message, set no "
                   "mode, arm nothing (the preflight report is logged)")  # fmt: skip
    p.add_argument("--check", action="store_true",
                   help="read the vehicle back (AUTOPILOT_VERSION and the parameters the mapping "
                   "depends on), print the preflight report and exit: 0 the vehicle can be "
                   "driven, 1 it is refused; sends no actuator message, arms nothing")  # fmt: skip
    p.add_argument("-n", "--namespace", type=cli.namespace, default=DEFAULT_NAMESPACE,
                   help="key-expression namespace (default hil/bluerov2)")  # fmt: skip
    p.add_argument(
        "--summary",
        type=cli.nonempty,
        metavar="FILE.json",
        help="write the run's figures here at exit",
    )
    p.add_argument("-v", "--verbose", action="store_true")
    add_zenoh_arguments(p)
    realtime.add_realtime_arguments(p)
    return p


def config_from_args(args: argparse.Namespace) -> BridgeConfig:
    """BridgeConfig from the flags over the config file; ConfigError names the file or flag."""
    overrides = {field: (getattr(args, dest), flag) for dest, field, flag in _OVERRIDES
                 if getattr(args, dest) is not None}  # fmt: skip
    try:
        keys = Keys(args.namespace)
    except ValueError as e:
        msg = f"--namespace: {e}"
        raise ConfigError(msg) from None
    if args.check and args.arm:
        msg = "--check: reads the vehicle back and exits; it cannot --arm"
        raise ConfigError(msg)
    return load_bridge_config(args.config, overrides=overrides, keys=keys,
                              dry_run=args.dry_run or args.check, arm=args.arm)  # fmt: skip


def freeze_start_up_objects() -> None:
    """Move everything start-up made (numba, pymavlink's dialect, zenoh, numpy: some 10^5
    objects) out of the collector's reach (``gc.freeze``). A full collection over them takes
    0.1-0.25 s, a stall of the wrench path whenever one comes, and the interpreter's last
    collections at exit cost as much; the per-wrench objects that remain are few and short-lived.
    """
    mavutil_v2()  # imported now, before the freeze, not when the link opens
    gc.collect()
    gc.freeze()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("mavlink-bridge", args.verbose)
    try:
        cfg = config_from_args(args)
        conf: Any = zenoh_config(settings_from_args(args))  # a zenoh.Config
        rt = realtime.settings_from_args(args)
        if args.summary:
            cli.writable_file(args.summary, "--summary")  # written at exit: refused now, not then
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f"mavlink-bridge: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()

    out = cfg.output
    log.info("%s on %s: %s output (%s) at %g Hz, namespace %s, status on %s%s%s",
             cfg.vehicle.name, cfg.mavlink.connection, out.mode.value,
             out.pilot.transport.value if out.mode is OutputMode.PILOT else "RC passthrough",
             out.rate_hz, cfg.keys.namespace, status_key(cfg.keys),
             ", ARM" if cfg.arm else "", ", DRY RUN" if cfg.dry_run else "")  # fmt: skip
    try:
        session = open_session(conf, until=stop)
    except ConfigError as e:
        print(f"mavlink-bridge: {e}", file=sys.stderr)
        return 2
    if session is None:  # stopped while waiting for a router
        return 0
    realtime.apply(rt)
    with session:
        svc = BridgeService(cfg, session)
        freeze_start_up_objects()
        svc.check_only = args.check
        code = svc.run(stop)
        if args.summary:
            svc.write_summary(args.summary)
    return code


if __name__ == "__main__":
    sys.exit(main())
