"""Time the bridge's pure core: allocation (both paths), the ArduSub mixer and its inverse.

Each figure is the median over R batches of the mean time per call in a batch of N calls (the
machine is shared; medians resist other load). Cases: the pseudo-inverse fast path, constrained
requests (feasible edge, unreachable surge with yaw, everything too large), the mixer, the
inverse from thrusts to pilot inputs, the null-space shift, and the whole chain the bridge runs
per wrench (allocate -> realizable_forces -> pilot_inputs_for_thrusts -> rc_override).

Run: .venv/bin/python bench/bench_allocation.py [--calls N] [--repeats R]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, no install

from bridge.ardusub import Mixer, mix
from bridge.joystick import rc_override_from_inputs
from bridge.pilot_inverse import pilot_inputs_for_thrusts, realizable_forces
from physics.allocation import Allocator, allocate
from physics.t200 import t200_curve
from physics.vehicle import load_vehicle


def per_call_us(fn: Callable[[], object], calls: int, repeats: int) -> float:
    """Median over ``repeats`` batches of the mean wall time of one call, us."""
    fn()  # warm up
    batches = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        batches.append((time.perf_counter() - t0) / calls)
    return statistics.median(batches) * 1e6


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200, help="calls per batch (default 200)")
    parser.add_argument("--repeats", type=int, default=7, help="batches (default 7)")
    args = parser.parse_args(argv)
    n, r = args.calls, args.repeats

    vehicle = load_vehicle("bluerov2_heavy")
    curve = t200_curve(16.0)
    mixer = Mixer.vectored_6dof(vehicle.B_config)
    f_min, f_max = mixer.force_limits(curve)
    t0 = time.perf_counter()
    alloc = Allocator.from_vehicle(vehicle, f_min=f_min, f_max=f_max)
    build_us = (time.perf_counter() - t0) * 1e6
    print(f"Allocator construction (once per geometry): {build_us:.0f} us")

    cases = {
        "fast path, B+ tau within limits [40, -20, 30, 2, -1, 3]": [40, -20, 30, 2, -1, 3],
        "constrained, feasible: surge 129 N": [129, 0, 0, 0, 0, 0],
        "constrained, surge 500 N + yaw 2 N m": [500, 0, 0, 0, 0, 2],
        "constrained, all axes too large [300,300,300,30,30,30]": [300, 300, 300, 30, 30, 30],
    }
    print("allocate(tau, alloc), per call:")
    for name, tau in cases.items():
        t = np.array(tau, dtype=np.float64)
        res = allocate(t, alloc)
        us = per_call_us(lambda t=t: allocate(t, alloc), n, r)
        print(f"  {name:58s} {us:8.1f} us  (constrained={res.constrained}, "
              f"|tau_error|={np.linalg.norm(res.tau_error):.3g})")  # fmt: skip

    rng = np.random.default_rng(0)
    taus = [rng.uniform(-1, 1, 6) * [60, 60, 80, 15, 8, 15] for _ in range(50)]
    constrained = sum(allocate(t, alloc).constrained for t in taus)
    it = iter(range(10**9))
    us = per_call_us(lambda: allocate(taus[next(it) % 50], alloc), n, r)
    print(f"  {'50 random wrenches (' + str(constrained) + ' constrained), mean':58s} {us:8.1f} us")

    u = np.array([0.2, -0.1, 0.3, 0.4, 0.5, -0.6])
    print(f"mix(inputs): {per_call_us(lambda: mix(u, mixer), n, r):.1f} us")

    forces = [allocate(t, alloc).forces for t in taus]
    shifted = [realizable_forces(f, curve, vehicle.B_config, mixer=mixer) for f in forces]
    arbitrary = [rng.uniform(-55, 55, 8) for _ in range(50)]
    m = max(n // 10, 10)
    for label, fs in (("realizable (shifted) thrusts", shifted), ("arbitrary thrusts", arbitrary)):
        it = iter(range(10**9))

        def inverse(fs: list[np.ndarray] = fs, it: Iterator[int] = it) -> object:
            return pilot_inputs_for_thrusts(fs[next(it) % 50], curve, mixer=mixer)

        us = per_call_us(inverse, m, r)
        print(f"pilot_inputs_for_thrusts, {label:28s}: {us:8.1f} us")
    it = iter(range(10**9))
    us = per_call_us(lambda: realizable_forces(forces[next(it) % 50], curve, vehicle.B_config,
                                               mixer=mixer), n, r)  # fmt: skip
    print(f"realizable_forces (null-space shift): {us:.1f} us")

    def chain(tau: np.ndarray) -> tuple[int, ...]:
        a = allocate(tau, alloc)
        f = realizable_forces(a.forces, curve, vehicle.B_config, mixer=mixer)
        return rc_override_from_inputs(pilot_inputs_for_thrusts(f, curve, mixer=mixer).inputs)

    it = iter(range(10**9))
    us = per_call_us(lambda: chain(taus[next(it) % 50]), m, r)
    print(f"whole chain tau -> RC override PWM (50 random wrenches): {us:.1f} us")
    for scale in (1.0, 2.5):
        errs, sat = [], 0
        for t in taus:
            a = allocate(scale * t, alloc)
            f = realizable_forces(a.forces, curve, vehicle.B_config, mixer=mixer)
            sol = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
            sat += bool(a.saturated.any())
            errs.append(float(np.linalg.norm(vehicle.B_config @ sol.forces - a.tau_achieved)))
        print(
            f"  wrenches x{scale}: {sat}/50 saturate; |wrench through mixer - allocated|: "
            f"median {statistics.median(errs):.2g}, max {max(errs):.2g} (N, N m)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
