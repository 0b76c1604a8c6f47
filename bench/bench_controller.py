"""Time the public ``dp_service.controller.step`` per call, inputs validated as a user calls it.

Prints the median and p90 time per call over N calls (default 20,000) for the shipped BlueROV2
Heavy config (saturation and freeze on), the bare law (no guards), every guard, and the Wu 2018
vehicle (non-diagonal M: the numpy product path), each after a warm-up.
Target: <= 20 us median on the project's 2-core machine. Usage:
``.venv/bin/python bench/bench_controller.py [N]``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from dp_service.config import DEFAULT_CONFIG_PATH
from dp_service.controller import ControllerConfig, Estimates, step, step_values
from physics.quaternion import quat_from_euler


def _inputs(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """n random (eta, nu, eta_d) float64 arrays: poses within 5 m, attitudes within +-1 rad."""
    out = []
    for _ in range(n):
        eta = np.concatenate([rng.uniform(-5, 5, 3), quat_from_euler(*rng.uniform(-1, 1, 3))])
        eta_d = np.concatenate([rng.uniform(-5, 5, 3), quat_from_euler(*rng.uniform(-1, 1, 3))])
        nu = rng.uniform(-0.5, 0.5, 6)
        out.append((eta, nu, eta_d))
    return out


def bench(config: ControllerConfig, n: int, label: str) -> float:
    """Run n timed calls, feeding the estimates back; print and return the median in us."""
    rng = np.random.default_rng(1)
    inputs = _inputs(rng, n)
    est = Estimates.zero()
    dt = 0.01
    for eta, nu, eta_d in inputs[:2000]:  # warm-up
        step(config, est, eta, nu, eta_d, dt)
    times = np.empty(n)
    clock = time.perf_counter_ns
    for i, (eta, nu, eta_d) in enumerate(inputs):
        t0 = clock()
        _, est, _ = step(config, est, eta, nu, eta_d, dt)
        times[i] = clock() - t0
    times /= 1e3
    med, p90, p99 = np.percentile(times, [50, 90, 99])
    print(f"{label:<44s} median {med:6.2f} us  p90 {p90:6.2f} us  p99 {p99:6.2f} us  (N={n})")
    return float(med)


def bench_values(config: ControllerConfig, n: int, label: str) -> float:
    """As ``bench`` through ``step_values`` (checked floats in and out, no validation)."""
    rng = np.random.default_rng(1)
    inputs = [(eta.tolist(), nu.tolist(), eta_d.tolist()) for eta, nu, eta_d in _inputs(rng, n)]
    th, td = [0.0] * 12, [0.0] * 6
    for eta, nu, eta_d in inputs[:2000]:  # warm-up
        step_values(config, th, td, eta, nu, eta_d, 0.01)
    times = np.empty(n)
    clock = time.perf_counter_ns
    for i, (eta, nu, eta_d) in enumerate(inputs):
        t0 = clock()
        _, th, td, _ = step_values(config, th, td, eta, nu, eta_d, 0.01)
        times[i] = clock() - t0
    times /= 1e3
    med, p90, p99 = np.percentile(times, [50, 90, 99])
    print(f"{label:<44s} median {med:6.2f} us  p90 {p90:6.2f} us  p99 {p99:6.2f} us  (N={n})")
    return float(med)


def main(argv: list[str]) -> int:
    """Print the per-call figures for the shipped config and for the bare law."""
    n = int(argv[1]) if len(argv) > 1 else 20_000
    shipped = ControllerConfig.from_toml(DEFAULT_CONFIG_PATH)
    bare = ControllerConfig(M=shipped.M, K1=shipped.K1, K2=shipped.K2,
                            gamma_theta=shipped.gamma_theta, gamma_d=shipped.gamma_d)  # fmt: skip
    guards = ControllerConfig(M=shipped.M, K1=shipped.K1, K2=shipped.K2,
                              gamma_theta=shipped.gamma_theta, gamma_d=shipped.gamma_d,
                              tau_min=shipped.tau_min, tau_max=shipped.tau_max,
                              freeze_on_saturation=True, theta_min=0.0, tau_d_max=40.0)  # fmt: skip
    wu = ControllerConfig.from_toml(DEFAULT_CONFIG_PATH, vehicle="bluerov2_heavy_wu2018")
    print(
        f"dp_service.controller.step (validating; the law compiled by numba), "
        f"numpy {np.__version__}, Python {sys.version.split()[0]}"
    )
    bench(shipped, n, "shipped bluerov2_heavy.toml (sat + freeze)")
    bench(bare, n, "bare law (no guards)")
    bench(guards, n, "all guards (sat + freeze + projection)")
    bench(wu, n, "shipped gains, wu2018 vehicle (non-diagonal M)")
    bench_values(shipped, n, "step_values, shipped (services' path)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
