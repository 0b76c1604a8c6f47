"""dp-service command line: ``dp-service --config bluerov2_heavy --connect ...``."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from dp_service.config import ControllerConfig
from dp_service.configs import controller_config_path
from dp_service.loop import LoopSettings, SetpointLimits
from dp_service.service import DpService, DpServiceConfig
from interfaces.errors import ConfigError
from interfaces.keys import DEFAULT_NAMESPACE, Keys
from interfaces.validation import MAX_RATE_HZ
from physics.scenario import load_scenario
from runtime import cli, realtime
from runtime.cli import setup_logging, stop_on_signals
from runtime.ros2_node import add_ros2_argument, ros2_domain
from runtime.session import add_zenoh_arguments, open_session, settings_from_args, zenoh_config

log = logging.getLogger("dp-service")


def build_parser() -> argparse.ArgumentParser:
    p = cli.ArgumentParser(
        prog="dp-service",
        description="Adaptive backstepping quaternion DP controller: answers each "
        "nav_msgs/Odometry on {ns}/state with a geometry_msgs/WrenchStamped on {ns}/wrench.",
    )
    p.add_argument(
        "--config",
        type=cli.nonempty,
        help="controller config name or .toml (default: the scenario's, else bluerov2_heavy)",
    )
    p.add_argument(
        "--scenario",
        type=cli.nonempty,
        help="scenario name or .toml: its controller config and setpoint schedule",
    )
    p.add_argument(
        "--rate",
        type=cli.rate_hz,
        help="nominal state rate, Hz, for the first dt "
        "and the dt clamp (default: scenario's, else 100)",
    )
    p.add_argument(
        "--status-rate",
        type=cli.number(0.0, MAX_RATE_HZ, what="rate in Hz"),
        default=50.0,
        metavar="HZ",
        help="publish {ns}/controller/status at about this rate "
        "(every round(rate/HZ)-th state; default 50 Hz; 0: every state)",
    )
    p.add_argument(
        "-n",
        "--namespace",
        type=cli.namespace,
        default=DEFAULT_NAMESPACE,
        help=f"key-expression namespace (default {DEFAULT_NAMESPACE})",
    )
    p.add_argument("-v", "--verbose", action="store_true")
    add_zenoh_arguments(p, identity="controller")
    realtime.add_realtime_arguments(p)
    add_ros2_argument(p)
    return p


def config_from_args(args: argparse.Namespace) -> DpServiceConfig:
    sc = load_scenario(args.scenario) if args.scenario else None
    ctrl_path = controller_config_path(args.config or (sc.controller if sc else "bluerov2_heavy"))
    ctrl = ControllerConfig.from_toml(ctrl_path)
    limits = SetpointLimits.from_toml(ctrl_path)
    rate = args.rate if args.rate is not None else (sc.rate_hz if sc else 100.0)
    status_every = max(1, round(rate / args.status_rate)) if args.status_rate > 0 else 1
    loop = LoopSettings(rate_hz=rate, schedule=sc.setpoints if sc else (), setpoint_limits=limits)
    domain = ros2_domain(args, sc.ros2 if sc else None)
    return DpServiceConfig(controller=ctrl, loop=loop, keys=Keys(args.namespace),
                           status_every=status_every, ros2_domain=domain)  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("dp-service", args.verbose)
    try:
        cfg = config_from_args(args)
        conf = zenoh_config(settings_from_args(args))
        rt = realtime.settings_from_args(args)
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f"dp-service: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    try:
        session = open_session(conf, until=stop)
    except ConfigError as e:
        print(f"dp-service: {e}", file=sys.stderr)
        return 2
    if session is None:  # stopped while waiting for a router
        return 0
    realtime.apply(rt)
    with session:
        svc = DpService(cfg, session)
        log.info(
            "controller up on %s (%d scheduled setpoints)",
            cfg.keys.namespace,
            len(cfg.loop.schedule),
        )
        stop.wait()
        log.info(
            "stopping after %d steps, %d rejected inputs (%d states from another source)",
            svc.steps,
            svc.rejects.total,
            svc.sources.refused,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
