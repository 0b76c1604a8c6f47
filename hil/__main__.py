"""The ``hil`` command: run scenarios in process or as separate processes over Zenoh."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from interfaces.errors import ConfigError, EncodingError
from interfaces.keys import DEFAULT_NAMESPACE
from interfaces.validation import MAX_DURATION_S
from physics.scenario import MAX_ANGLE_DEG, MAX_POSITION_M, Scenario
from runtime import cli, realtime
from runtime.ros2_node import add_ros2_argument, ros2_domain
from runtime.session import add_zenoh_arguments

__all__ = ["main"]


def _fmt_s(v: float | None) -> str:
    return "never" if v is None else f"{v:.2f} s"


def cmd_sim(args: argparse.Namespace) -> int:
    """In-process closed loop of a scenario; prints the summary."""
    from hil.sim import simulate
    from physics.scenario import check_steps, load_scenario

    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = _with_duration(sc, args.duration)
        check_steps(sc.duration, sc.rate_hz, "--duration")
    print(f"scenario {sc.name}: {sc.description}")
    print(f"  plant {sc.vehicle}, controller {sc.controller}, {sc.duration:g} s at "
          f"{sc.rate_hz:g} Hz, plant step {sc.plant_step * 1e3:g} ms, in process")  # fmt: skip
    res = simulate(sc)
    m = res.metrics()
    n_sing = int(res.singular.sum())
    print(
        f"  simulated {sc.duration:g} s ({sc.steps} control steps) in {res.wall_time_s:.2f} s wall"
    )
    print(f"  final position error  {m.final_position_error_m * 100:8.3f} cm   "
          f"settled (< {sc.position_tol_m * 100:g} cm) "
          f"after {_fmt_s(m.position_settling_s)}")  # fmt: skip
    print(f"  final attitude error  {m.final_attitude_error_deg:8.4f} deg  "
          f"settled (< {sc.attitude_tol_deg:g} deg) "
          f"after {_fmt_s(m.attitude_settling_s)}")  # fmt: skip
    print(f"  max errors {m.max_position_error_m:.3f} m, {m.max_attitude_error_deg:.1f} deg; "
          f"thrust saturated {res.saturated.mean() * 100:.1f} % of steps; "
          f"singularity bound used in {n_sing} steps; all finite: {m.finite}")  # fmt: skip
    ok = m.finite and m.position_settling_s is not None and m.attitude_settling_s is not None
    return 0 if ok else 1


def cmd_run(args: argparse.Namespace) -> int:
    """Separate-process run over Zenoh; prints progress and the summary."""
    from hil.run import EXIT_NOT_SETTLED, EXIT_PROCESS_DIED, RunFailed, RunOptions, run_scenario
    from physics.scenario import Mode, check_steps, load_scenario

    rt = realtime.settings_from_args(args).args()  # both services, not this launcher
    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = _with_duration(sc, args.duration)
    if args.mode:
        sc = dataclasses.replace(sc, mode=Mode(args.mode))
    if args.rate is not None:
        sc = dataclasses.replace(sc, rate_hz=args.rate)
    check_steps(sc.duration, sc.rate_hz, "--duration, --rate")
    _check_files(sc)
    log_dir = cli.writable_dir(args.log_dir, "--log-dir")
    if not args.no_record:  # the recorder creates it, but a failure there would be exit 3
        record = Path(args.record)
        if record.suffix == ".mcap":
            cli.writable_file(record, "--record")
        else:
            cli.writable_dir(record, "--record")
    print(f"scenario {sc.name}: {sc.description}")
    print(f"  plant {sc.vehicle}, controller {sc.controller}, {sc.duration:g} s at "
          f"{sc.rate_hz:g} Hz, {sc.mode.value}, as separate processes over Zenoh")  # fmt: skip
    try:
        domain = ros2_domain(args, sc.ros2)
    except ConfigError as e:
        print(f"hil run: error: {e}", file=sys.stderr)
        return 2
    ros2 = [] if domain is None else ["--ros2", str(domain)]
    viewer = None
    if args.foxglove is not None:
        if args.secure:
            print("hil run: error: --foxglove: not with --secure (the viewer has no certificate)",
                  file=sys.stderr)  # fmt: skip
            return 2
        viewer = _start_viewer(args.namespace, args.foxglove, log_dir)
        if isinstance(viewer, str):
            print(f"hil run: FAILED: {viewer}", file=sys.stderr)
            return EXIT_PROCESS_DIED
        ros2 = [*ros2, "--connect", viewer[1]]
    opts = RunOptions(port=args.port, namespace=args.namespace, log_dir=log_dir,
                      secure=args.secure,
                      progress=sys.stderr,
                      extra_args={"plant": [*rt, *ros2], "controller": [*rt, *ros2]},
                      recording=None if args.no_record else Path(args.record))  # fmt: skip
    try:
        res = run_scenario(sc, opts)
    except RunFailed as e:
        print(f"hil run: FAILED: {e}", file=sys.stderr)
        return EXIT_PROCESS_DIED
    finally:
        if viewer is not None and not isinstance(viewer, str):
            viewer[0].terminate()
            viewer[0].wait(10)
    m = res.metrics()
    ps = res.plant_summary
    st = res.controller_status
    steps = len(res.t)
    print(f"  {steps} states in {res.wall_time_s:.2f} s wall"
          + (f"; loop {ps['rate_hz']:.0f} steps/s" if ps.get("rate_hz") else ""))  # fmt: skip
    print(f"  final position error  {m.final_position_error_m * 100:8.3f} cm   "
          f"settled (< {sc.position_tol_m * 100:g} cm) "
          f"after {_fmt_s(m.position_settling_s)}")  # fmt: skip
    print(f"  final attitude error  {m.final_attitude_error_deg:8.4f} deg  "
          f"settled (< {sc.attitude_tol_deg:g} deg) "
          f"after {_fmt_s(m.attitude_settling_s)}")  # fmt: skip
    if ps.get("latency_us_p50") is not None:
        print(f"  state-to-wrench latency p50 {ps['latency_us_p50']:.0f} us, "
              f"p99 {ps['latency_us_p99']:.0f} us; "
              f"late periods {ps.get('late_periods', 0)}, "
              f"zero-thrust periods {ps.get('zero_thrust_periods', 0)}")  # fmt: skip
    rej_c = st.rejected_total if st else 0
    print(f"  rejected messages: controller {rej_c}, plant {ps.get('rejected_total', 0)}")
    foreign_states = (
        dict(zip(st.reject_reasons, st.reject_counts, strict=True)).get("foreign_state_source", 0)
        if st
        else 0
    )
    foreign_wrenches = ps.get("rejected", {}).get("foreign_wrench_source", 0)
    if foreign_states or foreign_wrenches:
        print(
            f"  a second source was refused: {foreign_states} states (controller), "
            f"{foreign_wrenches} wrenches (plant)",
            file=sys.stderr,
        )
    print(f"  logs: {', '.join(str(p) for p in res.logs.values())}")
    recorded = _print_recording(res.recording, res.recorder_error)
    ok = m.finite and m.position_settling_s is not None and m.attitude_settling_s is not None
    if not ok:
        print("  the errors did not settle inside the scenario's bands", file=sys.stderr)
    if not recorded:
        return EXIT_RECORDING_FAILED
    return 0 if ok else EXIT_NOT_SETTLED


EXIT_RECORDING_FAILED = 4


def _print_recording(recording: Path | None, error: str | None) -> bool:
    """Print the recording's and its report's paths (writing the report); False if it failed."""
    if recording is None:
        return True
    if error is not None:
        print(f"  recording FAILED: {error}", file=sys.stderr)
        return False
    from recordings.report import report_file

    print(f"  recording: {recording}")
    try:
        _, png = report_file(recording)
    except (OSError, ValueError) as e:  # McapScanError is a ValueError
        print(f"  report FAILED: {e}", file=sys.stderr)
        return False
    print(f"  report: {png} (hil report {recording} prints the metrics)")
    return True


def _start_viewer(namespace: str, port: int, log_dir: Path) -> tuple[Any, str] | str:
    """A ``recordings.view`` process listening on a free loopback endpoint (the services of the
    run connect to it), once its server is up: (process, endpoint), or why it did not start."""
    import subprocess

    from recordings.view import view_command
    from runtime.session import free_tcp_port

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    log = (log_dir / "foxglove-view.log").open("w")
    proc = subprocess.Popen([*view_command(namespace, port, ()), "--listen", endpoint],
                            stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL,
                            text=True)  # fmt: skip
    assert proc.stdout is not None
    line = proc.stdout.readline()  # its one line once serving; "" if it exited
    if not line.startswith("foxglove:"):
        proc.wait(10)
        log.close()
        why = (log_dir / "foxglove-view.log").read_text().strip().splitlines()[-1:]
        return f"the Foxglove viewer did not start: {' '.join(why) or 'no output'}"
    print(f"  {line.strip()}", file=sys.stderr)
    return proc, endpoint


def cmd_view(args: argparse.Namespace) -> int:
    """Serve a running namespace to Foxglove."""
    from recordings.view import run_args

    return run_args(args)


def cmd_record(args: argparse.Namespace) -> int:
    """The recorder, in the foreground until Ctrl-C."""
    from recordings.recorder_cli import run_args

    return run_args(args)


def cmd_replay(args: argparse.Namespace) -> int:
    """Re-run the controller over a recording and compare the wrenches."""
    from recordings.replay import run_args

    return run_args(args)


def cmd_play(args: argparse.Namespace) -> int:
    """Republish a recording onto Zenoh."""
    from recordings.play import run_args

    return run_args(args)


def cmd_recover(args: argparse.Namespace) -> int:
    """Rewrite an unfinished recording as a complete one."""
    from recordings.recover import run_args

    return run_args(args)


def cmd_report(args: argparse.Namespace) -> int:
    """Metrics and a figure of a recording."""
    from recordings.report import run_args

    return run_args(args)


def cmd_setpoint(args: argparse.Namespace) -> int:
    """Publish one setpoint into a running system and wait until the controller applied it.

    dp-service applies a setpoint just before it answers the next state and publishes it then on
    ``{ns}/controller/input``; that record, which every recorder of the run receives from the
    controller with its wrenches, is the acknowledgement, and where ``hil replay`` applies it.
    """
    import math
    import threading
    import time

    import numpy as np

    from interfaces.keys import Keys
    from interfaces.messages import ControllerInput, Setpoint
    from physics.quaternion import quat_from_euler
    from runtime.session import (
        declare_publishers,
        linger,
        open_session,
        settings_from_args,
        wait_for_subscribers,
        zenoh_config,
    )

    keys = Keys(args.namespace)
    q = quat_from_euler(*(math.radians(a) for a in (args.roll, args.pitch, args.yaw)))
    eta_d = np.array([args.x, args.y, args.z, *q.tolist()])
    payload = Setpoint(stamp_ns=time.time_ns(), eta_d=eta_d).to_bytes()  # the stamp tells it apart
    settings = settings_from_args(args)
    applied: list[ControllerInput] = []
    got = threading.Event()

    def on_input(sample: Any) -> None:
        try:
            rec = ControllerInput.from_bytes(sample.payload.to_bytes())
        except EncodingError:
            return
        if rec.kind == ControllerInput.SETPOINT and rec.payload == payload:
            applied.append(rec)
            got.set()

    with open_session(zenoh_config(settings)) as session:
        if not _wait_controller(session, keys, args.wait):
            print(f"hil setpoint: no controller alive on {keys.namespace} within {args.wait:g} s "
                  f"(connect with --connect tcp/HOST:PORT)", file=sys.stderr)  # fmt: skip
            return 1
        session.declare_subscriber(keys.controller_input, on_input)
        pubs = declare_publishers(session, [keys.setpoint])
        # the controller's token is no proof that its setpoint subscriber has reached us yet
        if wait_for_subscribers(pubs, args.wait):
            print(f"hil setpoint: no subscriber of {keys.setpoint} within {args.wait:g} s",
                  file=sys.stderr)  # fmt: skip
            return 1
        pubs[keys.setpoint].put(payload)
        confirmed = got.wait(args.wait)
        linger(2.0)
    where = (f"position {args.x:g} {args.y:g} {args.z:g} m (NED), roll {args.roll:g} pitch "
             f"{args.pitch:g} yaw {args.yaw:g} deg")  # fmt: skip
    if not confirmed:
        print(f"hil setpoint: sent to {keys.setpoint} ({where}), but the controller did not apply "
              f"it within {args.wait:g} s (it does at its next state: is the vehicle side "
              "running?)", file=sys.stderr)  # fmt: skip
        return 1
    rec = applied[0]
    if rec.refused:
        print(f"hil setpoint: the controller refused the setpoint ({where}): {rec.refused}",
              file=sys.stderr)  # fmt: skip
        return 1
    print(f"setpoint applied by the controller after step {rec.steps}: {where}")
    return 0


def _wait_controller(session: object, keys: object, timeout: float) -> bool:
    import time

    from interfaces.keys import Role

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        replies = list(session.liveliness().get(keys.alive(Role.CONTROLLER), timeout=0.5))  # type: ignore[attr-defined]
        if any(r.ok is not None for r in replies):
            return True
    return False


def _check_files(sc: Scenario) -> None:
    """The services' vehicle and controller files, read here: a bad one is a ConfigError now
    rather than a service that dies at start."""
    from dp_service.configs import load_controller_config
    from physics.vehicle import load_vehicle

    load_vehicle(sc.vehicle)
    load_controller_config(sc.controller)


def _with_duration(sc: Scenario, duration: float) -> Scenario:
    return dataclasses.replace(sc, duration=duration)


def cmd_scenarios(args: argparse.Namespace) -> int:
    """List built-in scenarios with their descriptions."""
    from physics.scenario import builtin_scenarios, load_scenario

    for name in builtin_scenarios():
        sc = load_scenario(name)
        print(f"{name:24s} {sc.duration:6g} s  {sc.mode.value:9s} {sc.description}")
    return 0


def _add_run_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--duration",
        type=_DURATION,
        help=f"override the scenario's duration, s (at most {MAX_DURATION_S:g})",
    )
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="override the scenario's mode")
    p.add_argument("--rate", type=cli.rate_hz, help="override the scenario's state rate, Hz")
    p.add_argument("--port", type=cli.port, default=7447,
                   help="loopback port the run listens on; "
                   "`hil setpoint --connect tcp/127.0.0.1:PORT` "
                   "reaches it (default 7447; in use: an error; 0 picks a free one and "
                   "prints it)")  # fmt: skip
    p.add_argument(
        "-n",
        "--namespace",
        type=cli.namespace,
        default=DEFAULT_NAMESPACE,
        help="key-expression namespace",
    )
    p.add_argument(
        "--log-dir",
        type=cli.nonempty,
        default="recordings/logs",
        help="where the services' logs go",
    )
    p.add_argument("--record", "-o", type=cli.nonempty, default="recordings",
                   metavar="DIR|FILE.mcap",
                   help="where the recorder writes the run (a folder: <time>-<scenario>.mcap in "
                   "it; default recordings); the report figure goes to reports/")  # fmt: skip
    p.add_argument("--no-record", action="store_true", help="run without the recorder")
    add_ros2_argument(p)
    p.add_argument("--foxglove", nargs="?", const=8765, type=cli.port, metavar="PORT",
                   help="serve the run live to the Foxglove app on ws://127.0.0.1:PORT "
                   "(default 8765; as `hil view` does)")  # fmt: skip
    p.add_argument("--secure", type=cli.nonempty, metavar="DIR",
                   help="mutual TLS and access control for every process, with the certificates in "
                   "DIR (make them with scripts/make-test-certs.sh DIR)")  # fmt: skip
    realtime.add_realtime_arguments(p)


_DURATION = cli.seconds(hi=MAX_DURATION_S)
_ANGLE = cli.number(-MAX_ANGLE_DEG, MAX_ANGLE_DEG, what="angle in deg")
_POSITION = cli.number(-MAX_POSITION_M, MAX_POSITION_M, what="position in m")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hil`` (also used to render --help in the README)."""
    p = cli.ArgumentParser(
        prog="hil",
        description="dp-hil: run the adaptive backstepping DP controller against a simulated "
        "BlueROV2 Heavy (in process, or as separate processes over Zenoh).",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    d = sub.add_parser(
        "demo",
        help="the headline case: 90 deg pitch hold from level, as separate "
        "processes over Zenoh (same as: hil run pitch90)",
    )
    _add_run_flags(d)
    d.set_defaults(func=cmd_run, scenario="pitch90")

    r = sub.add_parser(
        "run", help="run a scenario as separate processes (plant-service, dp-service) over Zenoh"
    )
    r.add_argument(
        "scenario",
        type=cli.nonempty,
        help="built-in scenario name (see `hil scenarios`) or path to a .toml",
    )
    _add_run_flags(r)
    r.set_defaults(func=cmd_run)

    sp = sub.add_parser("setpoint", help="publish a setpoint into a running system")
    for name, unit in (("x", "m, north"), ("y", "m, east"), ("z", "m, down"), ("roll", "deg"),
                       ("pitch", "deg"), ("yaw", "deg")):  # fmt: skip
        sp.add_argument(name, type=_ANGLE if unit == "deg" else _POSITION, help=unit)
    sp.add_argument("-n", "--namespace", type=cli.namespace, default=DEFAULT_NAMESPACE)
    sp.add_argument(
        "--wait",
        type=cli.seconds(),
        default=5.0,
        help="how long to wait for the controller, and then for it to apply the "
        "setpoint, s (default 5)",
    )
    add_zenoh_arguments(sp, identity="operator")
    sp.set_defaults(func=cmd_setpoint)

    from hil import router

    rt = sub.add_parser("router", help="a Zenoh router, for runs that span hosts",
                        description=router.DESCRIPTION)  # fmt: skip
    router.add_arguments(rt)
    rt.set_defaults(func=router.run_args)

    ls = sub.add_parser("scenarios", help="list the built-in scenarios")
    ls.set_defaults(func=cmd_scenarios)

    from recordings import play, recover, replay, report, view
    from recordings import recorder_cli as recorder

    rec = sub.add_parser("record", help="record a namespace into an MCAP file until Ctrl-C "
                         "(next to a hardware run; hil run starts one itself)",
                         description=recorder.DESCRIPTION)  # fmt: skip
    recorder.add_arguments(rec)
    rec.set_defaults(func=cmd_record)

    rp = sub.add_parser("replay", help="re-run the current controller over a recording and "
                        "compare its wrenches (regression check)",
                        description=replay.DESCRIPTION)  # fmt: skip
    replay.add_arguments(rp)
    rp.set_defaults(func=cmd_replay)

    pl = sub.add_parser("play", help="republish a recording onto Zenoh at its timing or faster",
                        description=play.DESCRIPTION)  # fmt: skip
    play.add_arguments(pl)
    pl.set_defaults(func=cmd_play)

    rpt = sub.add_parser("report", help="metrics and a PNG figure of a recording",
                         description=report.DESCRIPTION)  # fmt: skip
    report.add_arguments(rpt)
    rpt.set_defaults(func=cmd_report)

    vw = sub.add_parser("view", help="serve a running namespace live to the Foxglove app "
                        "(Foxglove WebSocket)", description=view.DESCRIPTION)  # fmt: skip
    view.add_arguments(vw)
    vw.set_defaults(func=cmd_view)

    rcv = sub.add_parser("recover", help="rewrite a killed recorder's file (no summary) as a "
                         "complete, indexed one", description=recover.DESCRIPTION)  # fmt: skip
    recover.add_arguments(rcv)
    rcv.set_defaults(func=cmd_recover)

    from hil import campaign_cli

    cp = sub.add_parser("campaign", help="many randomised runs of a scenario, on every core or a "
                        "Dask cluster: a table, a figure and the failed runs",
                        description=campaign_cli.DESCRIPTION)  # fmt: skip
    campaign_cli.add_arguments(cp)
    cp.set_defaults(func=campaign_cli.run_args)

    mg = sub.add_parser(
        "margin",
        help="the largest loop delay and the lowest state rate a "
        "scenario still settles with (bisection in process)",
    )
    from hil import margin

    margin.add_arguments(mg)
    mg.set_defaults(func=margin.run_args)

    s = sub.add_parser("sim", help="run a scenario in one process (no network)")
    s.add_argument(
        "scenario",
        type=cli.nonempty,
        help="built-in scenario name (e.g. pitch90) or path to a .toml",
    )
    s.add_argument("--duration", type=_DURATION, help="override the scenario's duration, s")
    s.set_defaults(func=cmd_sim)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hil`` console script."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")  # fmt: skip
    try:
        return int(args.func(args))
    except ConfigError as e:
        print(f"hil: configuration error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
