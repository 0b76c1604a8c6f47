"""dp-service's compiled answer (``ControllerLoop.answer_payload``) is ``answer`` bit for bit.

The usual state goes through ``kernel.answer_odometry`` in one call; everything else through
``unpack_state`` and ``answer``. A run of payloads with every kind of irregularity (re-sent,
late, far-off and restarted stamps, gaps that need evidence, schedule steps, setpoints and
resets in between, other layouts, near-unit and bad quaternions, implausible states, hostile
bytes) must give the same wrench bytes, rejections, estimates and status bytes either way;
and ``answer`` itself is the pure law (``controller.step_values``) with dt from stamps.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from fuzz import hostile

from dp_service import kernel
from dp_service.configs import load_controller_config
from dp_service.controller import ControllerConfig, Estimates, step_values
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.errors import EncodingError
from interfaces.messages import (
    ControllerStatus,
    Setpoint,
    VehicleState,
    pack_state,
    pack_status,
    pack_wrench,
    unpack_state,
)
from physics.quaternion import quat_from_euler
from physics.scenario import SetpointStep
from physics.vehicle import load_vehicle

T = 1_000_000  # 1 kHz, ns


def _pose(rng: random.Random) -> list[float]:
    q = quat_from_euler(rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)).tolist()
    return [rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0, 5), *q]


def _payloads(rng: random.Random, n: int) -> list[tuple[str, object]]:
    """(what, payload or action): a 1 kHz run with irregularities in it."""
    out: list[tuple[str, object]] = []
    stamp = 7 * T
    bad = hostile("state", n // 10, seed=rng.randrange(1000))
    last: bytes | None = None
    for _ in range(n):
        eta, nu = _pose(rng), [rng.uniform(-0.5, 0.5) for _ in range(6)]
        r = rng.random()
        if last is not None and r < 0.03:
            out.append(("state", last))  # re-sent
            continue
        if r < 0.05:
            out.append(("hostile", next(bad)[0]))
            continue
        if r < 0.06:
            out.append(("setpoint", Setpoint(stamp_ns=stamp, eta_d=_pose(rng))))
            continue
        if r < 0.065:
            out.append(("reset", None))
            continue
        stamp += rng.choice([T, T, T, T - 3000, T + 5000, 3 * T, 200, 15 * T])
        if r < 0.0675:
            stamp += 150 * T  # a gap beyond max_gap_periods: followed after resync_after states
        s = stamp
        if r < 0.08:
            s = stamp - 5 * T  # late: not increasing
        elif r < 0.085:
            s = stamp + 20 * 10**9  # a jump past max_stamp_jump_s
        if r < 0.09:
            # another layout
            payload = VehicleState(stamp_ns=s, eta=eta, nu=nu, frame_id="map").to_bytes()
        elif r < 0.10:
            # near unit (normalised) or far (refused)
            c = 1.0 + rng.choice([2e-15, 3e-4, -6e-4, 5e-3])
            e = [*eta[:3], *(v * c for v in eta[3:])]
            payload = _raw_state(s, e, nu)
        elif r < 0.105:
            payload = pack_state(s, [2e4, 0.0, 0.0, *eta[3:]], nu)  # implausible
        else:
            payload = pack_state(s, eta, nu)
        out.append(("state", payload))
        last = payload
    return out


def _raw_state(stamp: int, eta: list[float], nu: list[float]) -> bytes:
    """An Odometry payload with this quaternion exactly as given (not normalised first)."""
    from interfaces.messages import _ODOMETRY_CODEC, BODY_FRAME, WORLD_FRAME

    x, y, z, w, qx, qy, qz = eta
    values = [x, y, z, qx, qy, qz, w, *([0.0] * 36), *nu, *([0.0] * 36)]
    frames = (WORLD_FRAME.encode() + b"\0", BODY_FRAME.encode() + b"\0")
    return _ODOMETRY_CODEC.encode(stamp, frames, values)


def _reference_answer(loop: ControllerLoop, data: bytes) -> bytes | None:
    try:
        stamp, eta, nu = unpack_state(data)
    except EncodingError as e:
        loop.rejects.add(e.reason)
        return None
    tau = loop.answer(stamp, eta, nu)
    return None if tau is None else pack_wrench(stamp, tau)


def _config(guards: str) -> ControllerConfig:
    if guards == "shipped":
        return load_controller_config("bluerov2_heavy")
    kw: dict[str, object] = {"M": load_vehicle("bluerov2_heavy").M, "K1": 2.0,
                             "K2": [60.0, 60.0, 60.0, 6.0, 6.0, 6.0],
                             "gamma_theta": 0.2, "gamma_d": 20.0}  # fmt: skip
    if guards == "all":
        kw.update(tau_min=-30.0, tau_max=30.0, freeze_on_saturation=True, theta_min=0.0,
                  theta_max=150.0, tau_d_max=10.0)  # fmt: skip
    return ControllerConfig(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("config", ["shipped", "bare", "all"])
@pytest.mark.parametrize("seed", [1, 2])
def test_the_compiled_answer_is_the_general_one_bit_for_bit(
    config: str, seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = random.Random(seed)
    sched = (SetpointStep(0.05, np.array(_pose(rng))), SetpointStep(0.3, np.array(_pose(rng))))
    settings = LoopSettings(rate_hz=1000.0, schedule=sched)
    cfg = _config(config)
    fast, ref = ControllerLoop(cfg, settings), ControllerLoop(cfg, settings)
    compiled = [0]
    real = kernel.answer_odometry

    def counted(*args: object) -> tuple[np.ndarray, np.ndarray]:
        S, payload = real(*args)
        compiled[0] += payload.size > 0  # answered by the compiled path, not declined
        return S, payload

    monkeypatch.setattr(kernel, "answer_odometry", counted)
    answered = 0
    for what, item in _payloads(rng, 2000):
        if what == "setpoint":
            assert fast.on_setpoint(item) == ref.on_setpoint(item)  # type: ignore[arg-type]
            continue
        if what == "reset":
            fast.reset()
            ref.reset()
            continue
        a = fast.answer_payload(item)  # type: ignore[arg-type]
        b = _reference_answer(ref, item)  # type: ignore[arg-type]
        assert a == b, what
        assert (fast.steps, fast.fresh, fast.last_stamp) == (ref.steps, ref.fresh, ref.last_stamp)
        assert fast.rejects.as_lists() == ref.rejects.as_lists()
        np.testing.assert_array_equal(fast.estimates.theta_hat, ref.estimates.theta_hat)
        np.testing.assert_array_equal(fast.estimates.tau_d_hat, ref.estimates.tau_d_hat)
        if a is not None and fast.fresh:
            answered += 1
            assert fast.last_dt == ref.last_dt
            status = ref.status(ref.last_stamp, ref.diagnostics(), 1234).to_bytes()  # type: ignore[arg-type]
            assert fast.status_payload(1234) == status
    assert answered > 1500
    assert compiled[0] > 0.8 * answered  # the usual state was answered by the compiled path


def test_answer_is_the_pure_law_with_dt_from_stamps() -> None:
    rng = random.Random(5)
    cfg = load_controller_config("bluerov2_heavy")
    eta_d = _pose(rng)
    loop = ControllerLoop(cfg, LoopSettings(rate_hz=1000.0), eta_d=np.array(eta_d))
    th, td = [0.0] * 12, [0.0] * 6
    stamp, last = 3 * T, None
    for _ in range(500):
        stamp += rng.choice([T, T - 2000, T + 7000, 2 * T])
        eta, nu = _pose(rng), [rng.uniform(-0.5, 0.5) for _ in range(6)]
        dt = 1e-3 if last is None else min(max((stamp - last) / 1e9, 0.2e-3), 5e-3)
        tau_ref, th, td, _ = step_values(cfg, th, td, eta, nu, eta_d, dt)
        assert loop.answer_payload(pack_state(stamp, eta, nu)) == pack_wrench(stamp, tau_ref)
        last = stamp
    np.testing.assert_array_equal(loop.estimates.theta_hat, th)


def test_pack_status_is_the_message_s_bytes_and_refuses_what_the_message_refuses() -> None:
    rng = random.Random(9)
    for _ in range(200):
        f = [rng.uniform(-1e3, 1e3) for _ in range(38)]
        flags = [rng.random() < 0.5 for _ in range(14)]
        counts = (rng.randrange(10**9), rng.randrange(10**6), rng.randrange(100))
        reasons, rc = ("bad_quaternion", "truncated")[: rng.randrange(3)], (3, 4)
        rc = rc[: len(reasons)]
        msg = ControllerStatus(
            stamp_ns=rng.randrange(10**15), z1=f[0:6], z2=f[6:12], lyapunov_v=f[12], eta_e=f[13],
            theta_hat=f[14:26], tau_d_hat=f[26:32], tau_unsaturated=f[32:38],
            saturated=tuple(flags[0:6]), projected=flags[6], adaptation_frozen=tuple(flags[7:13]),
            singular=flags[13], compute_time_ns=counts[0], steps=counts[1],
            rejected_total=counts[2], reject_reasons=reasons,
            reject_counts=rc, has_setpoint=flags[0],
        )  # fmt: skip
        assert pack_status(msg.stamp_ns, f, flags, counts, reasons, rc, flags[0]) == msg.to_bytes()
    f[20] = math.nan
    with pytest.raises(ValueError, match="theta_hat"):
        pack_status(0, f, flags, (0, 0, 0), (), (), False)


def test_status_payload_needs_a_step_and_reflects_a_reset() -> None:
    loop = ControllerLoop(load_controller_config("bluerov2_heavy"), LoopSettings(rate_hz=1000.0))
    with pytest.raises(RuntimeError, match="no step yet"):
        loop.status_payload(0)
    eta = [0.3, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    loop.answer_payload(pack_state(0, eta, [0.0] * 6))
    loop.answer_payload(pack_state(T, [0.5, 0.0, 1.0, *eta[3:]], [0.2, 0, 0, 0, 0, 0]))
    assert np.any(loop.estimates.tau_d_hat != 0.0)
    loop.reset()
    status = ControllerStatus.from_bytes(loop.status_payload(0))
    assert status.steps == 2 and not np.any(status.tau_d_hat) and not np.any(status.theta_hat)
    assert loop.estimates == Estimates.zero() or not np.any(loop.estimates.theta_hat)
