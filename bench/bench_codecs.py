"""Time encode (``to_bytes``), decode (``from_bytes``) and construction of every message type.

Each figure is the median over R batches of the mean time per call in a batch of N calls (the
machine is shared; medians resist other load, batches hide the timer's own cost). For scale it
also times mcap_ros2's dynamic serializer and decoder on the same payloads. Target: state and
wrench encode and decode a few us each.

Run: .venv/bin/python bench/bench_codecs.py [--calls N] [--repeats R]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, no install

from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from interfaces.messages import (
    ControllerStatus,
    Message,
    Setpoint,
    ThrusterCommand,
    VehicleState,
    Wrench,
    pack_state,
    pack_wrench,
    unpack_state,
    unpack_wrench,
)

STAMP = 1_700_000_000_123_456_789
Q = [math.cos(0.3), 0.0, 0.0, math.sin(0.3)]


CASES: dict[type[Message], dict[str, Any]] = {
    VehicleState: {"stamp_ns": STAMP, "eta": np.array([1.0, -2.0, 3.5, *Q]), "nu": np.arange(6.0)},
    Wrench: {"stamp_ns": STAMP, "tau": np.array([10.0, -20.0, 30.0, 1.0, -2.0, 3.0])},
    Setpoint: {"stamp_ns": STAMP, "eta_d": np.array([4.0, 5.0, 6.0, *Q])},
    ControllerStatus: {
        "stamp_ns": STAMP,
        "z1": np.arange(6.0),
        "z2": -np.arange(6.0),
        "lyapunov_v": 12.5,
        "eta_e": 0.995,
        "theta_hat": np.linspace(0, 11, 12),
        "tau_d_hat": np.full(6, 0.5),
        "tau_unsaturated": np.arange(6.0),
        "saturated": (True, False, False, False, False, True),
        "adaptation_frozen": (False,) * 6,
        "compute_time_ns": 12_345,
        "steps": 42,
        "rejected_total": 3,
        "reject_reasons": ("non_finite", "truncated"),
        "reject_counts": (1, 2),
        "has_setpoint": True,
    },
    ThrusterCommand: {
        "stamp_ns": STAMP,
        "force": np.linspace(-40, 40, 8),
        "pwm": np.linspace(1100, 1900, 8),
        "tau_requested": np.arange(6.0),
        "tau_achieved": np.arange(6.0),
        "saturated": (False,) * 8,
    },
}
"""Constructor arguments per type, as a service passes them (float64 arrays, tuples of bool)."""


def median_us(fn: Callable[[], object], calls: int, repeats: int) -> float:
    """Median over ``repeats`` batches of the mean per-call time in us of ``calls`` calls."""
    for _ in range(min(calls, 2000)):  # warm-up
        fn()
    means = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            fn()
        means.append((time.perf_counter_ns() - t0) / calls / 1e3)
    return statistics.median(means)


def _as_dict(ros: Any) -> Any:
    """mcap_ros2's decoded object as the nested dicts its serializer takes."""
    if hasattr(ros, "__slots__"):
        return {name: _as_dict(getattr(ros, name)) for name in ros.__slots__}
    return ros


def main(argv: Sequence[str] | None = None) -> int:
    """Print one line per message type; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20_000, help="calls per batch")
    parser.add_argument("--repeats", type=int, default=15, help="batches (median taken)")
    args = parser.parse_args(argv)
    n, r = args.calls, args.repeats
    print(f"codec timings, us per call: median of {r} batches x {n} calls")
    print(
        f"{'message':<34s}{'bytes':>6s}{'encode':>9s}{'decode':>9s}{'construct':>11s}"
        f"{'mcap enc':>10s}{'mcap dec':>10s}"
    )
    for cls, kwargs in CASES.items():
        msg = cls(**kwargs)
        data = msg.to_bytes()
        ros_encode = serialize_dynamic(cls.ros_type, cls.schema_text)[cls.ros_type]
        ros_decode = generate_dynamic(cls.ros_type, cls.schema_text)[cls.ros_type]
        ros_dict = _as_dict(ros_decode(data))
        assert ros_encode(ros_dict) == data and cls.from_bytes(data) == msg
        enc = median_us(msg.to_bytes, n, r)
        dec = median_us(lambda cls=cls, data=data: cls.from_bytes(data), n, r)
        ctor = median_us(lambda cls=cls, kw=kwargs: cls(**kw), n, r)
        m = max(1, n // 20)  # the reference is ~50x slower
        ref_enc = median_us(lambda f=ros_encode, d=ros_dict: f(d), m, r)
        ref_dec = median_us(lambda f=ros_decode, d=data: f(d), m, r)
        name = f"{cls.__name__} ({cls.ros_type.split('/')[-1]})"
        print(
            f"{name:<34s}{len(data):>6d}{enc:>9.2f}{dec:>9.2f}{ctor:>11.2f}"
            f"{ref_enc:>10.1f}{ref_dec:>10.1f}"
        )
    eta, nu = CASES[VehicleState]["eta"].tolist(), CASES[VehicleState]["nu"].tolist()
    tau = CASES[Wrench]["tau"].tolist()
    state, wrench = pack_state(STAMP, eta, nu), pack_wrench(STAMP, tau)
    print("services' hot path (plain floats, no message object; same bytes, same checks):")
    print(f"  pack_state {median_us(lambda: pack_state(STAMP, eta, nu), n, r):.2f}, unpack_state "
          f"{median_us(lambda: unpack_state(state), n, r):.2f}, pack_wrench "
          f"{median_us(lambda: pack_wrench(STAMP, tau), n, r):.2f}, unpack_wrench "
          f"{median_us(lambda: unpack_wrench(wrench), n, r):.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
