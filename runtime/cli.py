"""What every command's ``main`` shares: signal handling, logging set-up, and the argument checks.

The checks are argparse ``type=`` functions: with :class:`ArgumentParser` a bad value makes the
command exit with code 2 and one line, ``PROG: error: argument --FLAG: expected ..., got ...``,
before anything starts. Limits
that need more than one flag, or a file, are checked after parsing and raise ConfigError, which
each ``main`` turns into the same exit code 2 and a one-line message.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import signal
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Final, NoReturn

from interfaces.errors import ConfigError
from interfaces.validation import MAX_RATE_HZ, MAX_WAIT_S

__all__ = [
    "ArgumentParser",
    "endpoint",
    "integer",
    "lease_ms",
    "namespace",
    "nonempty",
    "number",
    "port",
    "rate_hz",
    "seconds",
    "setup_logging",
    "stop_on_signals",
    "writable_dir",
    "writable_file",
]


def setup_logging(name: str, verbose: bool) -> None:
    """Log to stderr with the process name, so interleaved service logs stay readable."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format=f"%(asctime)s {name} %(levelname)s: %(message)s",
    )


def stop_on_signals() -> threading.Event:
    """An Event that SIGINT and SIGTERM set (the loop then ends and the session closes)."""
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        logging.getLogger(__name__).info("received %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with a usage error on one line, ``PROG: error: MESSAGE (see PROG
    --help)``, instead of the whole usage first; exit code 2 as argparse's."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# --- argparse type= functions ------------------------------------------------------------------

ArgType = Callable[[str], float]


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        msg = f"expected a number, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def number(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
           what: str = "number") -> ArgType:  # fmt: skip
    """A finite float in [lo, hi] (``lo_open``: > lo); NaN and inf never pass. ``what`` names
    the kind of number in the message."""
    lo_s = f"{'>' if lo_open else '>='} {lo:g}" if lo > -math.inf else ""
    hi_s = f"<= {hi:g}" if hi < math.inf else ""
    bounds = " and ".join(s for s in (lo_s, hi_s) if s)
    expected = f"a finite {what}{' ' + bounds if bounds else ''}"

    def parse(text: str) -> float:
        v = _float(text)
        if not math.isfinite(v) or v < lo or (lo_open and v == lo) or v > hi:
            msg = f"expected {expected}, got {text!r}"
            raise argparse.ArgumentTypeError(msg)
        return v

    return parse


def seconds(*, positive: bool = True, hi: float = MAX_WAIT_S) -> ArgType:
    """A duration or timeout in s: finite, > 0 (``positive``) or >= 0, at most ``hi``."""
    return number(0.0, hi, lo_open=positive, what="number of seconds")


def rate_hz(text: str) -> float:
    """A state or control rate, Hz: 0 < rate <= MAX_RATE_HZ."""
    return number(0.0, MAX_RATE_HZ, lo_open=True, what="rate in Hz")(text)


def integer(lo: int, hi: int | None = None, *, what: str = "an integer") -> Callable[[str], int]:
    """An int in [lo, hi] (None: no upper bound)."""
    expected = f"{what} in [{lo}, {hi}]" if hi is not None else f"{what} >= {lo}"

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < lo or (hi is not None and v > hi):
            msg = f"expected {expected}, got {text!r}"
            raise argparse.ArgumentTypeError(msg)
        return v

    return parse


def port(text: str) -> int:
    """A TCP/UDP port, 0..65535 (0: any free one, where the command says so)."""
    return integer(0, 65535, what="a port")(text)


def lease_ms(text: str) -> int:
    """A Zenoh transport lease, ms: 100 ms to 1 h (Zenoh sends keep-alives every lease / 4;
    much below 100 ms a busy machine drops healthy links)."""
    return integer(100, 3_600_000, what="a lease in ms")(text)


def namespace(text: str) -> str:
    """A key-expression namespace such as ``hil/bluerov2`` (see interfaces.keys)."""
    from interfaces.keys import Keys

    try:
        Keys(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("namespace: ")) from None
    return text


def nonempty(text: str) -> str:
    """Any string but the empty one (a name or a path)."""
    if not text.strip() or "\x00" in text:
        msg = f"expected a name or a path, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return text


_ENDPOINT: Final = re.compile(r"([a-z][a-z0-9-]*)/([^?#]+)([?#].*)?")
_IP_PROTOCOLS: Final = frozenset({"tcp", "udp", "tls", "quic", "ws"})


def endpoint(text: str) -> str:
    """A Zenoh endpoint ``PROTOCOL/ADDRESS[?METADATA][#CONFIG]``; for tcp, udp, tls, quic and ws
    the address is ``HOST:PORT`` with a port in 0..65535."""
    m = _ENDPOINT.fullmatch(text)
    problem = None if m else "not of the form PROTOCOL/ADDRESS"
    if m and m.group(1) in _IP_PROTOCOLS:
        host, sep, p = m.group(2).rpartition(":")
        if not sep or not host or not p.isdigit() or int(p) > 65535:
            problem = "the address must be HOST:PORT with a port in 0..65535"
    if problem is not None:
        msg = f"expected an endpoint such as tcp/127.0.0.1:7447, got {text!r}: {problem}"
        raise argparse.ArgumentTypeError(msg)
    return text


# --- paths a command writes (checked at start, so a run never fails at its end) ---------------


def writable_dir(path: str | Path, flag: str) -> Path:
    """Create ``path`` (and its parents) if missing; ConfigError naming ``flag`` unless it is a
    directory this process can write into."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        msg = f"{flag} {p}: expected a directory, got a file"
        raise ConfigError(msg) from None
    except OSError as e:
        msg = f"{flag} {p}: cannot create the directory: {e.strerror or e}"
        raise ConfigError(msg) from None
    if not p.is_dir():
        msg = f"{flag} {p}: expected a directory, got a file"
        raise ConfigError(msg)
    try:  # a file made and removed: permissions alone tell nothing to root or on a read-only mount
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as e:
        msg = f"{flag} {p}: cannot write into the directory: {e.strerror or e}"
        raise ConfigError(msg) from None
    return p


def writable_file(path: str | Path, flag: str) -> Path:
    """ConfigError naming ``flag`` unless ``path`` can be written: not a directory, and its
    folder exists (created if missing) and is writable. Nothing is written to it."""
    p = Path(path)
    if p.is_dir():
        msg = f"{flag} {p}: expected a file, got a directory"
        raise ConfigError(msg)
    writable_dir(p.parent, f"{flag} {p}: folder")
    if p.exists() and not os.access(p, os.W_OK):
        msg = f"{flag} {p}: the file is not writable"
        raise ConfigError(msg)
    return p
