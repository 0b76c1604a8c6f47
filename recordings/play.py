"""``hil play FILE.mcap``: republish a recording onto Zenoh at its original timing, or faster.

Every message of a channel the recorder received (not ``/tf``, ``/tf_static`` or the liveliness
log, which it derived) is put on its Zenoh key, in log-time order, its bytes unchanged (a key of
unknown type: the payload its dp_hil_msgs/msg/RawSample wraps), spaced by the recorded log-time
deltas divided by ``--rate`` (``--rate inf``: as fast as possible): a lockstep recording, whose
log times are simulated time, plays at the run's own pace.
Publishers are reliable with congestion control BLOCK, so a slow subscriber slows the playback
instead of losing messages (a put waits up to 5 s for it, not the services' 50 ms).

Zenoh confirms no delivery, so two ends need care. Every key's publisher is declared before the
first put, and playback waits (``--wait-subscribers``, default 2 s) until each key has a
subscriber: a put made before a peer's subscriber declaration has arrived reaches nobody. After
the last put the session stays open (``--linger``) until the messages have left: closing at once
loses what a subscriber more than a moment behind has not read yet.

``--namespace`` moves the keys to another namespace (so a past run can be fed next to a live
one); ``--topics`` plays only some keys.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from recordings import metadata as meta
from recordings.channels import DERIVED, RAW_SAMPLE, ZENOH_KEY, decode_raw_sample, key_of_topic
from recordings.mcap_scan import ChannelInfo, McapContents, McapScanError, Sink, scan_mcap
from runtime import cli
from runtime.session import declare_publishers, linger, unmatched, wait_for_subscribers

__all__ = ["PlayStats", "add_arguments", "load_plan", "play", "run_args"]

log = logging.getLogger("play")

EXIT_UNUSABLE: Final = 2
PLAY_BLOCK_WAIT_US: Final = 5_000_000
"""How long a put may wait on a subscriber that is behind before Zenoh closes its link: Zenoh's
own default. The services' 50 ms (``runtime.session.BLOCK_WAIT_US``) keeps a hung recorder from
holding a control loop back; playback has no loop to protect, and a short wait would lose messages
to any subscriber that pauses for longer."""


@dataclass(frozen=True, slots=True)
class PlayStats:
    """What was played: messages per key, and how long it took (wall s)."""

    messages: dict[str, int]
    wall_s: float
    recorded_s: float

    @property
    def total(self) -> int:
        return sum(self.messages.values())


def _remap(key: str, source_ns: str | None, target_ns: str | None) -> str:
    if target_ns is None or source_ns is None or source_ns == target_ns:
        return key
    if key == source_ns or key.startswith(source_ns + "/"):
        return target_ns + key[len(source_ns) :]
    return key


def load_plan(
    path: str | Path,
    *,
    namespace: str | None = None,
    keys: Sequence[str] | None = None,
) -> tuple[McapContents, list[tuple[int, int, str, bytes]]]:
    """The messages to play as (log_time, index, key, data) in log-time order.

    ``namespace``: republish under this namespace instead of the recorded one; ``keys``: only
    these recorded keys (or topics).
    """
    plan: list[tuple[int, int, str, bytes]] = []
    wanted = {key_of_topic(k) for k in keys} if keys else None

    def route(channel: ChannelInfo, contents: McapContents) -> Sink | None:
        if channel.metadata.get(DERIVED) == "true":
            return None
        key = channel.metadata.get(ZENOH_KEY) or key_of_topic(channel.topic)
        if wanted is not None and key not in wanted:
            return None
        source_ns = contents.metadata.get(meta.RUN, {}).get("namespace")
        out_key = _remap(key, source_ns, namespace)

        if channel.schema is not None and channel.schema.name == RAW_SAMPLE.name:

            def unwrap(log_ns: int, _pub: int, data: bytes, index: int) -> None:
                try:
                    plan.append((log_ns, index, out_key, decode_raw_sample(data)[1]))
                except EncodingError as e:
                    log.warning("%s: message %d skipped: %s", channel.topic, index, e)

            return unwrap

        def sink(log_ns: int, _pub: int, data: bytes, index: int) -> None:
            plan.append((log_ns, index, out_key, data))

        return sink

    contents = scan_mcap(path, route)
    plan.sort()
    return contents, plan


def play(
    plan: Sequence[tuple[int, int, str, bytes]],
    session: Any,
    *,
    rate: float = 1.0,
    stop: threading.Event | None = None,
    pubs: dict[str, Any] | None = None,
) -> PlayStats:
    """Put each planned message on its key at ``t0 + (log - log0) / rate`` (monotonic clock).

    ``pubs`` are publishers from :func:`declare_publishers` (declared here when not given);
    either way they are undeclared at the end.
    """
    stop = stop or threading.Event()
    if pubs is None:
        pubs = declare_publishers(session, [key for _, _, key, _ in plan])
    counts: dict[str, int] = {}
    t_start = time.monotonic_ns()
    log0 = plan[0][0] if plan else 0
    try:
        for log_ns, _index, key, data in plan:
            if math.isfinite(rate):
                due = t_start + int((log_ns - log0) / rate)
                while True:  # the same coarse-then-fine wait as the services' clock
                    left = due - time.monotonic_ns()
                    if left <= 0 or stop.is_set():
                        break
                    if left > 300_000:
                        stop.wait((left - 200_000) / 1e9)
                    else:
                        time.sleep(0)
            if stop.is_set():
                break
            pubs[key].put(data)
            counts[key] = counts.get(key, 0) + 1
    finally:
        for p in pubs.values():
            p.undeclare()
    wall = (time.monotonic_ns() - t_start) / 1e9
    return PlayStats(counts, wall, (plan[-1][0] - log0) / 1e9 if plan else 0.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``hil play``."""
    from runtime.session import add_zenoh_arguments

    p.add_argument("recording", metavar="FILE.mcap", help="a recording made by the recorder")
    p.add_argument(
        "--rate",
        type=float,
        default=1.0,
        metavar="X",
        help="speed factor over the recorded timing: 1 original (default), 10 ten "
        "times faster, inf as fast as possible",
    )
    p.add_argument(
        "--namespace",
        "-n",
        type=cli.namespace,
        metavar="NS",
        help="republish under this namespace instead of the recorded one",
    )
    p.add_argument(
        "--topics",
        nargs="+",
        metavar="KEY",
        help="play only these recorded keys, e.g. hil/bluerov2/state",
    )
    p.add_argument(
        "--wait-for",
        choices=[r.value for r in Role],
        metavar="ROLE",
        help="wait for this liveliness token ({ns}/alive/ROLE) before playing, e.g. "
        "controller (one of: " + ", ".join(r.value for r in Role) + ")",
    )
    p.add_argument(
        "--wait-timeout",
        type=cli.seconds(),
        default=30.0,
        metavar="S",
        help="how long --wait-for waits (default 30 s)",
    )
    p.add_argument(
        "--wait-subscribers",
        type=float,
        default=2.0,
        metavar="S",
        help="before playing, wait up to S s until every played key has a subscriber, so a "
        "running tool gets the first messages too (default 2; 0 plays at once); keys still "
        "without one are named and played anyway",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=10.0,
        metavar="S",
        help="after the last message, stay connected up to S s until every subscriber has taken "
        "it all, so a slow one gets the end of the run too (default 10)",
    )
    add_zenoh_arguments(p)


DESCRIPTION: Final = (
    "Republish a recording onto Zenoh at its original timing (log-time deltas), or --rate times "
    "faster, so a live tool, the bridge or a controller can be fed a past run. Plays every "
    "received key (not the recorder's own /tf, /tf_static and liveliness log), bytes unchanged."
)


def _wait_token(session: Any, key: str, timeout: float) -> bool:
    got = threading.Event()
    sub = session.liveliness().declare_subscriber(key, lambda s: got.set(), history=True)
    try:
        return got.wait(timeout)
    finally:
        sub.undeclare()


def run_args(args: argparse.Namespace) -> int:
    """``hil play`` with parsed flags."""
    from interfaces.errors import ConfigError
    from runtime.cli import stop_on_signals
    from runtime.session import open_session, settings_from_args, zenoh_config

    if not args.rate > 0:
        print(
            f"hil play: --rate: expected a speed factor > 0 (or inf), got {args.rate}",
            file=sys.stderr,
        )
        return EXIT_UNUSABLE
    for flag in ("wait_subscribers", "linger"):
        if not 0 <= getattr(args, flag) < math.inf:
            print(
                f"hil play: --{flag.replace('_', '-')}: expected seconds >= 0, got "
                f"{getattr(args, flag)}",
                file=sys.stderr,
            )
            return EXIT_UNUSABLE
    try:
        if args.namespace:
            Keys(args.namespace)
        contents, plan = load_plan(args.recording, namespace=args.namespace, keys=args.topics)
        settings = settings_from_args(args)
        if settings.block_wait_us is not None:  # None: a --zenoh-config file decides
            settings = dataclasses.replace(settings, block_wait_us=PLAY_BLOCK_WAIT_US)
        conf: Any = zenoh_config(settings)
    except McapScanError as e:
        print(f"hil play: {args.recording}: cannot be read: {e}", file=sys.stderr)
        return EXIT_UNUSABLE
    except (OSError, ValueError) as e:
        print(f"hil play: {e}", file=sys.stderr)
        return EXIT_UNUSABLE
    if not plan:
        print(f"hil play: {args.recording}: nothing to play", file=sys.stderr)
        return EXIT_UNUSABLE
    stop = stop_on_signals()
    ns = args.namespace or contents.metadata.get(meta.RUN, {}).get("namespace")
    try:
        session = open_session(conf, until=stop)
    except ConfigError as e:
        print(f"hil play: {e}", file=sys.stderr)
        return EXIT_UNUSABLE
    if session is None:  # stopped while waiting for a router
        return 0
    with session:
        if args.wait_for:
            if not ns:
                print(
                    "hil play: --wait-for needs --namespace (the file names none)", file=sys.stderr
                )
                return EXIT_UNUSABLE
            token = Keys(ns).alive(args.wait_for)
            if not _wait_token(session, token, args.wait_timeout):
                print(f"hil play: no {token} within {args.wait_timeout:g} s", file=sys.stderr)
                return 1
        pubs = declare_publishers(session, [key for _, _, key, _ in plan])
        if args.wait_subscribers > 0 and (missing := unmatched(pubs)):
            print(
                f"waiting up to {args.wait_subscribers:g} s for a subscriber of "
                + ", ".join(missing),
                flush=True,
            )
        alone = wait_for_subscribers(pubs, args.wait_subscribers, stop)
        if alone and not stop.is_set():
            print(
                f"hil play: no subscriber within {args.wait_subscribers:g} s for "
                + ", ".join(alone)
                + "; playing anyway",
                file=sys.stderr,
                flush=True,
            )
        span = (plan[-1][0] - plan[0][0]) / 1e9
        print(
            f"playing {len(plan)} messages ({span:.2f} s recorded) from {args.recording} at "
            f"rate {args.rate:g}" + (f" into {args.namespace}" if args.namespace else ""),
            flush=True,
        )
        stats = play(plan, session, rate=args.rate, stop=stop, pubs=pubs)
        if args.linger > 0 and not linger(args.linger, stop=stop) and not stop.is_set():
            print(
                f"hil play: after {args.linger:g} s some messages had still not left: a "
                "subscriber that far behind may miss the end of the run",
                file=sys.stderr,
                flush=True,
            )
    print(
        f"played {stats.total} messages in {stats.wall_s:.2f} s: "
        + ", ".join(f"{k} {n}" for k, n in sorted(stats.messages.items())),
        flush=True,
    )
    return 130 if stop.is_set() else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m recordings.play FILE.mcap``."""
    from runtime.cli import setup_logging

    p = cli.ArgumentParser(prog="python -m recordings.play", description=DESCRIPTION)
    add_arguments(p)
    args = p.parse_args(argv)
    setup_logging("play", False)
    return run_args(args)


if __name__ == "__main__":
    sys.exit(main())
