"""Benchmark the plant core: one 13-state RK4 step, the derivative, and 60 s of simulated time.

Run: .venv/bin/python bench/bench_plant.py [--calls N] [--repeats R]
Prints medians (the machine is shared; medians resist other load). Target: RK4 step <= 40 us.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, no install

from physics.quaternion import quat_from_euler
from physics.vehicle import load_vehicle
from plant_service import kernel
from plant_service.integrate import PeriodStepper, integrate, rk4_step
from plant_service.model import derivative, plant_model, state_vector

TARGET_STEP_US = 40.0


def per_call_us(fn: Callable[[], object], calls: int) -> tuple[float, float]:
    """(median, 90th percentile) of single-call wall times in us over ``calls`` timed calls."""
    clock = time.perf_counter_ns
    for _ in range(min(calls, 2000)):  # warm caches and the allocator
        fn()
    times = []
    for _ in range(calls):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    times.sort()
    return times[len(times) // 2] / 1e3, times[int(0.9 * len(times))] / 1e3


def batch_mean_us(fn: Callable[[], object], calls: int, batches: int = 20) -> float:
    """Median over ``batches`` of the mean per-call time in us (no per-call timer overhead)."""
    n = max(1, calls // batches)
    means = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        means.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(means)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=50_000, help="timed calls a figure, >= 20000")
    parser.add_argument("--repeats", type=int, default=3, help="runs of the 60 s integration")
    args = parser.parse_args(argv)
    calls = max(20_000, args.calls)

    params = load_vehicle("bluerov2_heavy")
    model = plant_model(params)
    x = state_vector([1, 2, 3], quat_from_euler(0.3, -0.2, 1.0), [0.4, -0.2, 0.3, 1.0, -0.7, 0.5])
    tau = np.array([20.0, -10.0, 5.0, 0.5, -0.3, 0.2])
    current = np.array([0.3, 0.2, 0.0])
    s, t, c = x.tolist(), tuple(tau.tolist()), tuple(current.tolist())
    f = model.derivative_unchecked
    h = 1e-3

    print(f"plant core benchmark: {params.name}, h = {h * 1e3:g} ms, {calls} timed calls each")
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}")
    kernel.warm()
    stepper = PeriodStepper(params, current, h, h=h)  # one RK4 step per call, floats in and out
    step_med, step_p90 = per_call_us(lambda: stepper.advance(s, t), calls)
    step_batch = batch_mean_us(lambda: stepper.advance(s, t), calls)
    verdict = "meets" if step_med <= TARGET_STEP_US else "MISSES"
    print(f"  RK4 step, service path (PeriodStepper.advance, compiled): median {step_med:6.1f} us, "
          f"p90 {step_p90:6.1f} us, batch-mean median {step_batch:6.1f} us "
          f"-> {verdict} the {TARGET_STEP_US:g} us target")  # fmt: skip
    med, p90 = per_call_us(lambda: f(s, t, c), calls)
    print(f"  derivative, unchecked (floats, compiled):   median {med:6.1f} us, p90 {p90:6.1f} us")
    med, p90 = per_call_us(lambda: derivative(x, tau, params, current), calls)
    print(f"  derivative, public (validating, arrays):    median {med:6.1f} us, p90 {p90:6.1f} us")
    generic_calls = max(20_000, calls // 2)
    med, p90 = per_call_us(
        lambda: rk4_step(lambda xx, uu: derivative(xx, uu, params, current), x, tau, h),
        generic_calls,
    )
    print(f"  RK4 step, generic rk4_step + public derivative: median {med:6.1f} us, "
          f"p90 {p90:6.1f} us")  # fmt: skip
    med, p90 = per_call_us(lambda: integrate(x, tau, params, current, 0.01), 20_000)
    print(f"  integrate 10 ms (10 steps, one 100 Hz plant period): median {med:6.1f} us, "
          f"p90 {p90:6.1f} us")  # fmt: skip

    walls = []
    for _ in range(max(1, args.repeats)):
        t0 = time.perf_counter()
        end = integrate(x, tau, params, current, 60.0)
        walls.append(time.perf_counter() - t0)
    assert math.isfinite(float(end.sum()))
    wall = statistics.median(walls)
    runs = ", ".join(f"{w:.2f}" for w in walls)
    print(f"  integrate 60 s simulated at h = 1 ms, constant tau (60000 steps): median "
          f"{wall:.2f} s wall ({60.0 / wall:.0f}x real time; runs: {runs} s)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
