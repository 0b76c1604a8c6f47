"""The recorder's command line: ``python -m recordings.recorder`` and ``hil record``.

Flags to :class:`recordings.recorder.RecorderConfig`, the Zenoh session, the process priority,
and the run until a signal (:func:`run`); the recording itself is :class:`Recorder`.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

from interfaces.errors import ConfigError
from interfaces.keys import DEFAULT_NAMESPACE, Keys
from physics.scenario import SetpointStep
from recordings.metadata import RecordingSetupError, RunFiles, build_metadata
from recordings.priority import lower_priority
from recordings.recorder import (
    COMPRESSIONS,
    EXIT_SETUP_FAILED,
    EXIT_WRITE_FAILED,
    LOCKSTEP_RECEIVE_NICE,
    ZENOH_RUNTIME,
    Recorder,
    RecorderConfig,
    default_output,
)
from runtime import cli

__all__ = ["DESCRIPTION", "add_arguments", "build_parser", "config_from_args", "main", "run",
           "run_args"]  # fmt: skip

log = logging.getLogger("recorder")

DESCRIPTION: Final = (
    "Record every sample under a Zenoh namespace into one MCAP file: the CDR bytes as received, "
    "one channel per key with its ros2msg schema, plus /tf and /tf_static so Foxglove draws the "
    "vehicle z-up. Runs until SIGINT or SIGTERM, then finishes the file (summary and footer); a "
    "SIGKILL loses at most --flush-interval. `hil run` starts one for every run; next to a "
    "hardware run start it yourself, with the files the services were started with, so that "
    "`hil replay` can re-run the controller from the file's metadata."
)


def _label(text: str) -> str:
    if "/" in text or "\x00" in text:
        msg = f"expected a file-name suffix without '/', got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return text


def _nice(text: str) -> int:
    return cli.integer(0, 19, what="a niceness increment")(text)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The recorder's flags (``python -m recordings.recorder`` and ``hil record``)."""
    from runtime.session import add_zenoh_arguments

    p.add_argument(
        "-o",
        "--output",
        type=cli.nonempty,
        metavar="FILE.mcap",
        help="file to write (default: DIR/YYYYmmdd-HHMMSS[-LABEL].mcap)",
    )
    p.add_argument(
        "--dir",
        type=cli.nonempty,
        default="recordings",
        help="folder for the default file name (default: recordings)",
    )
    p.add_argument(
        "--label",
        type=_label,
        default="",
        help="suffix of the default file name, e.g. the scenario name",
    )
    p.add_argument(
        "-n",
        "--namespace",
        type=cli.namespace,
        default=DEFAULT_NAMESPACE,
        help=f"namespace to record: everything under NS/** (default {DEFAULT_NAMESPACE})",
    )
    g = p.add_argument_group("what the run was (stored as MCAP metadata, for hil replay)")
    g.add_argument(
        "--scenario",
        type=cli.nonempty,
        help="scenario name or .toml the services were started with",
    )
    g.add_argument(
        "--plant-vehicle",
        type=cli.nonempty,
        help="the plant's vehicle, name or .toml (default: the scenario's)",
    )
    g.add_argument(
        "--controller-config",
        type=cli.nonempty,
        help="dp-service --config, name or .toml (default: the scenario's)",
    )
    g.add_argument(
        "--controller-vehicle",
        type=cli.nonempty,
        help="the controller's vehicle .toml (default: the one its config names)",
    )
    g.add_argument("--mode", choices=("lockstep", "realtime"), help="default: the scenario's")
    g.add_argument("--rate", type=cli.rate_hz, help="state rate, Hz (default: the scenario's)")
    g.add_argument(
        "--controller-rate", type=cli.rate_hz, help="dp-service --rate, Hz (default: --rate)"
    )
    g.add_argument(
        "--meta",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra run metadata, e.g. --meta operator=alice (repeatable)",
    )
    w = p.add_argument_group("writing")
    w.add_argument(
        "--compression",
        choices=COMPRESSIONS,
        default="zstd",
        help="chunk compression (default zstd)",
    )
    w.add_argument(
        "--flush-interval",
        type=cli.seconds(hi=10.0),
        default=0.5,
        metavar="S",
        help="flush the file at least this often: the most a SIGKILL loses (default 0.5 s)",
    )
    w.add_argument(
        "--chunk-size",
        type=cli.integer(1024, 1 << 30, what="a size in bytes"),
        default=1 << 20,
        metavar="BYTES",
        help="chunk size (default 1 MiB)",
    )
    w.add_argument(
        "--drain-timeout",
        type=cli.seconds(positive=False),
        default=1.0,
        metavar="S",
        help="on SIGINT/SIGTERM, wait at most this long for the namespace's other processes "
        "to go away, so their last samples arrive (default 1 s)",
    )
    w.add_argument("--no-tf", action="store_true", help="do not write /tf and /tf_static")
    w.add_argument(
        "--sim-time",
        action="store_true",
        help="log times are the simulated time (header stamps), publish times the receive time, "
        "and each state's stamp goes on /clock: tools play a lockstep run at its own pace "
        "(`hil run` sets it for lockstep runs)",
    )
    w.add_argument(
        "--nice",
        type=_nice,
        default=10,
        metavar="N",
        help="run the writer thread (encoding, compression, disk) N steps nicer than normal "
        "(default 10; at least --receive-nice), so that on a busy machine the control loop's "
        "processes get the CPU first; it catches up from its queue (0: no change)",
    )
    w.add_argument(
        "--receive-nice",
        type=_nice,
        default=0,
        metavar="N",
        help="run the whole recorder, Zenoh's receive thread included, N steps nicer (default 0; "
        f"`hil run` uses {LOCKSTEP_RECEIVE_NICE} for a lockstep run): when both CPUs are busy a "
        "lockstep loop then gets them first (on 2 cores a 1 kHz lockstep loop keeps about 93 %% "
        "of its rate with the recorder instead of about 87 %%), and the log times, stamped on "
        "arrival, may be some 100-200 us later at p99. Not for realtime runs: a recorder slow to "
        "read after it (re)joins holds the publishers back, and periods come late",
    )
    add_zenoh_arguments(p, identity="recorder")


def build_parser(prog: str = "python -m recordings.recorder") -> argparse.ArgumentParser:
    """The recorder's argument parser."""
    p = cli.ArgumentParser(prog=prog, description=DESCRIPTION)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging (a line per flush)")
    add_arguments(p)
    return p


def config_from_args(args: argparse.Namespace) -> RecorderConfig:
    """RecorderConfig from the flags; RecordingSetupError or ValueError on bad files or values."""
    extra = {}
    for kv in args.meta:
        k, sep, v = kv.partition("=")
        if not sep or not k:
            msg = f"--meta: expected KEY=VALUE, got {kv!r}"
            raise ValueError(msg)
        extra[k] = v
    keys = Keys(args.namespace)
    files = RunFiles(
        scenario=args.scenario,
        plant_vehicle=args.plant_vehicle,
        controller_config=args.controller_config,
        controller_vehicle=args.controller_vehicle,
    )
    meta = build_metadata(
        files,
        namespace=keys.namespace,
        mode=args.mode,
        rate_hz=args.rate,
        controller_rate_hz=args.controller_rate,
        extra=extra,
    )
    output = Path(args.output) if args.output else default_output(Path(args.dir), args.label)
    schedule: tuple[SetpointStep, ...] = ()
    if args.scenario:
        from physics.scenario import load_scenario

        schedule = load_scenario(args.scenario).setpoints
    return RecorderConfig(
        output=output,
        keys=keys,
        metadata=meta,
        flush_interval=args.flush_interval,
        chunk_size=args.chunk_size,
        compression=args.compression,
        drain_timeout=args.drain_timeout,
        tf=not args.no_tf,
        schedule=schedule,
        writer_nice=max(0, args.nice - max(0, args.receive_nice)),  # on top of the process's
        sim_time=args.sim_time,
    )


def run(config: RecorderConfig, conf: Any, stop: threading.Event) -> int:
    """Record until ``stop`` is set or a write fails; returns the exit code.

    Raises:
        RecordingSetupError: the output cannot be created or written at start.
    """
    from runtime.session import open_session

    rec = Recorder(config)
    rec.start()
    try:
        session = open_session(conf, until=stop)
    except ConfigError as e:  # nothing recorded
        rec.close()
        raise RecordingSetupError(str(e)) from None
    if session is None:  # stopped while waiting for a router
        rec.close()
        return 0
    with session:
        rec.attach(session)
        log.info("recording %s into %s", config.keys.all, config.output)
        while not stop.wait(0.1):
            if rec.failed.is_set():
                break
        if not rec.failed.is_set() and not rec.wait_others_gone(config.drain_timeout):
            log.info("stopping with peers still alive after %.1f s", config.drain_timeout)
        rec.close()
        rec.detach()
    if rec.error is not None:
        print(f"recorder: FAILED: {rec.error}", file=sys.stderr, flush=True)
        return EXIT_WRITE_FAILED
    counts = ", ".join(f"{t} {n}" for t, n in sorted(rec.stats.messages.items()))
    log.info("finished %s: %d messages (%s)", config.output, rec.stats.total, counts or "none")
    return 0


def run_args(args: argparse.Namespace) -> int:
    """Record as the parsed flags say (logging already set up); set-up errors exit 2."""
    from runtime.cli import stop_on_signals
    from runtime.session import settings_from_args, zenoh_config

    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)  # read when Zenoh starts its runtimes
    try:
        cfg = config_from_args(args)
        conf: Any = zenoh_config(settings_from_args(args))
        # Zenoh then stamps each sample on arrival: the log time (see _item).
        conf.insert_json5("timestamping/enabled", "true")
        if args.receive_nice > 0:
            lower_priority(args.receive_nice)  # before the session: its threads inherit it
        return run(cfg, conf, stop_on_signals())
    except (RecordingSetupError, ConfigError, ValueError, FileNotFoundError) as e:
        print(f"recorder: {e}", file=sys.stderr, flush=True)
        return EXIT_SETUP_FAILED


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m recordings.recorder``."""
    from runtime.cli import setup_logging

    args = build_parser().parse_args(argv)
    setup_logging("recorder", args.verbose)
    return run_args(args)
