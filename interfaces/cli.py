"""What every service's ``main`` shares: signal handling and logging set-up."""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType

__all__ = ["setup_logging", "stop_on_signals"]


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
