"""plant-service's compiled lockstep period is the general path bit for bit.

``kernel.lockstep_period`` (wrench bytes in, next state bytes out) must clip, integrate and
encode exactly as the service's general path does (``unpack_wrench``, ``min(max(t, lo), hi)``,
``PeriodStepper.advance``, ``pack_state``), and decline, changing nothing, whatever that path
would treat differently: another stamp, another layout, a non-finite value.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from interfaces.messages import Wrench, pack_state, pack_wrench, unpack_wrench
from physics.vehicle import load_vehicle
from plant_service import kernel
from plant_service.integrate import PeriodStepper


@pytest.mark.parametrize(("vehicle", "rate_hz", "h"), [
    ("bluerov2_heavy", 1000.0, 1e-3),
    ("bluerov2_heavy", 100.0, 1e-3),
    ("bluerov2_heavy_wu2018", 50.0, 3e-3),
])  # fmt: skip
def test_lockstep_period_is_clip_advance_and_pack_state(
    vehicle: str, rate_hz: float, h: float
) -> None:
    veh = load_vehicle(vehicle)
    current = np.array([0.2, -0.1, 0.05])
    period_ns = round(1e9 / rate_hz)
    stepper = PeriodStepper(veh, current, period_ns / 1e9, h=h)
    L, K = stepper.lockstep_constants(veh.tau_min, veh.tau_max)
    lo, hi = veh.tau_min.tolist(), veh.tau_max.tolist()
    rng = np.random.default_rng(3)
    clipped = 0
    for _ in range(400):
        q = rng.normal(size=4)
        x = [*rng.normal(size=3), *(q / np.linalg.norm(q)), *(rng.normal(size=6) * 0.5)]
        command = tuple((rng.normal(size=6) * rng.choice([5.0, 200.0])).tolist())
        stamp = int(rng.integers(0, 10**12))
        s = np.array(x)
        before = s.copy()
        r, payload = kernel.lockstep_period(
            pack_wrench(stamp, command), s, L, K, stamp, stamp + period_ns
        )
        np.testing.assert_array_equal(s, before)  # pure: the state passed in is not changed
        applied = tuple(map(min, map(max, command, lo), hi))
        x_next = stepper.advance(x, applied)
        assert payload.tobytes() == pack_state(stamp + period_ns, x_next[:7], x_next[7:])
        assert r[:13].tolist() == x_next and tuple(r[13:19].tolist()) == applied
        assert bool(r[kernel.R_CLIPPED]) == (applied != command)
        clipped += applied != command
    assert 50 < clipped < 350  # both branches exercised


def test_lockstep_period_declines_what_the_general_path_must_take() -> None:
    veh = load_vehicle("bluerov2_heavy")
    stepper = PeriodStepper(veh, np.zeros(3), 1e-3, h=1e-3)
    L, K = stepper.lockstep_constants(veh.tau_min, veh.tau_max)
    s = np.array([0, 0, 1.0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0])
    good = pack_wrench(5_000_000, [1.0] * 6)
    assert kernel.lockstep_period(good, s, L, K, 5_000_000, 6_000_000)[1].size > 0
    for data, stamp in [
        (good, 4_000_000),  # answers another state (a re-sent one's second answer)
        (Wrench(stamp_ns=5_000_000, tau=[1.0] * 6, frame_id="base_link").to_bytes(), 5_000_000),
        (good[:-1], 5_000_000),  # truncated
        (good[:36] + np.array([math.nan] * 6).tobytes(), 5_000_000),  # non-finite
    ]:
        assert kernel.lockstep_period(data, s, L, K, stamp, stamp + 1_000_000)[1].size == 0
    with pytest.raises(Exception):  # noqa: B017 - the general path names it
        unpack_wrench(good[:-1])
    big = s.copy()
    big[7] = 1e308  # the state blows up: pack_state would go through VehicleState and raise
    assert kernel.lockstep_period(good, big, L, K, 5_000_000, 6_000_000)[1].size == 0
