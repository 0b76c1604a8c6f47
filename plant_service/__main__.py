"""plant-service command line: ``plant-service --scenario pitch90 --connect ...``."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

import numpy as np

from interfaces.errors import ConfigError
from interfaces.keys import DEFAULT_NAMESPACE, Keys
from physics.actuation import ActuationSpec, Actuator
from physics.link import LinkSpec, SensorSpec
from physics.scenario import Mode, load_scenario
from physics.vehicle import load_vehicle
from plant_service.service import PlantConfig, PlantService
from runtime import cli, realtime
from runtime.cli import setup_logging, stop_on_signals
from runtime.ros2_node import add_ros2_argument, ros2_domain
from runtime.session import (
    add_zenoh_arguments,
    linger,
    open_session,
    settings_from_args,
    zenoh_config,
)

log = logging.getLogger("plant-service")


UNTIL_STOPPED = "none"
"""``--steps none``: run until SIGINT or SIGTERM, whatever the scenario's duration."""


def _steps(text: str) -> int | str:
    if text == UNTIL_STOPPED:
        return UNTIL_STOPPED
    return cli.integer(0, what="a number of periods (or none)")(text)


def build_parser() -> argparse.ArgumentParser:
    p = cli.ArgumentParser(
        prog="plant-service",
        description="Simulated 6-DOF vehicle (Fossen model, RK4) publishing nav_msgs/Odometry "
        "state on {ns}/state and applying geometry_msgs/WrenchStamped from {ns}/wrench.",
    )
    p.add_argument(
        "--scenario",
        type=cli.nonempty,
        help="scenario name or .toml: initial state, current, rate, mode, duration",
    )
    p.add_argument(
        "--vehicle",
        type=cli.nonempty,
        help="vehicle name or .toml (default: the scenario's, else bluerov2_heavy)",
    )
    p.add_argument(
        "--mode",
        choices=[m.value for m in Mode],
        help="lockstep or realtime (default: scenario's, else realtime)",
    )
    p.add_argument(
        "--rate",
        type=cli.rate_hz,
        help="state rate, Hz (default: scenario's, else 100; up to 2000)",
    )
    p.add_argument(
        "--plant-step",
        type=cli.number(0.0, 0.005, lo_open=True, what="step in s"),
        help="RK4 internal step, s (default 0.001, at most 0.005)",
    )
    p.add_argument(
        "--steps",
        type=_steps,
        help="stop after this many periods (default: scenario duration; none: run until stopped)",
    )
    p.add_argument(
        "--wrench-timeout",
        type=cli.seconds(),
        help="realtime: zero thrust when the last wrench is older than this, s (default 0.1)",
    )
    p.add_argument(
        "--no-wait",
        action="store_true",
        help="realtime: start at once instead of waiting for the controller's liveliness token",
    )
    p.add_argument(
        "-n",
        "--namespace",
        type=cli.namespace,
        default=DEFAULT_NAMESPACE,
        help=f"key-expression namespace (default {DEFAULT_NAMESPACE})",
    )
    p.add_argument(
        "--summary",
        type=cli.nonempty,
        metavar="FILE.json",
        help="write the run's figures (steps, latency, late periods) here at exit",
    )
    p.add_argument("-v", "--verbose", action="store_true")
    add_zenoh_arguments(p, identity="plant")
    realtime.add_realtime_arguments(p)
    add_ros2_argument(p)
    return p


def config_from_args(args: argparse.Namespace) -> PlantConfig:
    """PlantConfig from flags over the scenario over defaults; ConfigError on bad values."""
    sc = load_scenario(args.scenario) if args.scenario else None
    vehicle = load_vehicle(args.vehicle or (sc.vehicle if sc else "bluerov2_heavy"))
    mode = Mode(args.mode) if args.mode else (sc.mode if sc else Mode.REALTIME)
    rate = args.rate if args.rate is not None else (sc.rate_hz if sc else 100.0)
    h = args.plant_step if args.plant_step is not None else (sc.plant_step if sc else 0.001)
    if args.steps == UNTIL_STOPPED:
        steps = None
    else:
        steps = args.steps if args.steps is not None else (sc.steps if sc else None)
    if args.summary:
        cli.writable_file(args.summary, "--summary")  # written at exit: refused now, not then
    timeout = (args.wrench_timeout if args.wrench_timeout is not None
               else (sc.wrench_timeout if sc else 0.1))  # fmt: skip
    eta0 = sc.eta0 if sc else np.array([0.0, 0, 0, 1, 0, 0, 0])
    actuation = sc.actuation if sc else ActuationSpec()
    Actuator(actuation, vehicle, 1.0 / rate)  # refused now (a vehicle without thrusters), not later
    return PlantConfig(
        vehicle=vehicle, mode=mode, rate_hz=rate, plant_step=h,
        current=sc.current if sc else np.zeros(3), eta0=eta0,
        nu0=sc.nu0 if sc else np.zeros(6), steps=steps, wrench_timeout=timeout,
        keys=Keys(args.namespace), wait_for_controller=not args.no_wait,
        ros2_domain=ros2_domain(args, sc.ros2 if sc else None),
        link=sc.link if sc else LinkSpec(), sensors=sc.sensors if sc else SensorSpec(),
        seed=sc.seed if sc else 0, actuation=actuation,
    )  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("plant-service", args.verbose)
    try:
        cfg = config_from_args(args)
        conf = zenoh_config(settings_from_args(args))
        rt = realtime.settings_from_args(args)
    except (ConfigError, ValueError) as e:
        print(f"plant-service: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    try:
        session = open_session(conf, until=stop)
    except ConfigError as e:
        print(f"plant-service: {e}", file=sys.stderr)
        return 2
    if session is None:  # stopped while waiting for a router
        return 0
    realtime.apply(rt)
    log.info("%s, %s at %g Hz, plant step %g ms, namespace %s", cfg.vehicle.name, cfg.mode.value,
             cfg.rate_hz, cfg.plant_step * 1e3, cfg.keys.namespace)  # fmt: skip
    with session:
        svc = PlantService(cfg, session)
        code = svc.run(stop)
        if args.summary:  # before lingering: the summary is of the run, not of its aftermath
            svc.write_summary(args.summary)
        if not stop.is_set():  # the run ended by itself: a recorder still reading gets the end
            linger(5.0, grace_s=0.1, stop=stop)
    return code


if __name__ == "__main__":
    sys.exit(main())
