"""Wall time of the in-process closed loop: 60 s of simulated time, controller at 100 Hz,
plant RK4 at a 1 ms internal step (the pitch90 scenario, lengthened to 60 s).

Target (issue 2): under 3 s. Usage: ``.venv/bin/python bench/bench_closed_loop.py [repeats]``.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys

from hil.sim import simulate
from physics.scenario import load_scenario


def main(argv: list[str]) -> int:
    repeats = int(argv[1]) if len(argv) > 1 else 3
    sc = dataclasses.replace(load_scenario("pitch90"), duration=60.0)
    walls = []
    for _ in range(repeats):
        res = simulate(sc)
        walls.append(res.wall_time_s)
    m = res.metrics()
    print(f"closed loop, 60 s simulated (6000 controller steps at 100 Hz, 60000 RK4 steps at "
          f"1 ms): median {statistics.median(walls):.2f} s wall (runs: "
          f"{', '.join(f'{w:.2f}' for w in walls)}); target < 3 s")  # fmt: skip
    print(
        f"  final errors {m.final_position_error_m * 100:.4f} cm, "
        f"{m.final_attitude_error_deg:.5f} deg"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
