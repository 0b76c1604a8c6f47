"""The compiled pilot kernels (``bridge.pilot_kernel``) against the interpreted code they
replace, and the bounded least squares (``PilotInverse.nearest_inputs``) against the global
search (``pilot_inputs_for_thrusts``)."""

from __future__ import annotations

import numpy as np
import pytest

from bridge import pilot_kernel
from bridge.ardusub import Mixer, mix, motor_pwm
from bridge.config import BridgeConfig, config_from_dict
from bridge.pilot_inverse import PilotInverse, pilot_inputs_for_thrusts
from physics.allocation import Allocator, allocate
from physics.t200 import t200_curve

SIGMA = np.array([15.0, 15.0, 15.0, 0.8, 0.8, 0.8])


@pytest.fixture(scope="module")
def cfg() -> BridgeConfig:
    return config_from_dict({})


@pytest.mark.parametrize("voltage", [12.0, 16.0])
def test_the_compiled_inverse_gives_the_interpreted_forces_and_inputs(
    voltage: float, cfg: BridgeConfig
) -> None:
    B = cfg.vehicle.B_config
    curve = t200_curve(voltage)
    mixer = Mixer.vectored_6dof(B)
    inv = PilotInverse(curve, B, mixer=mixer)
    args = inv.kernel_arguments()
    assert args is not None
    alloc = Allocator.from_vehicle(cfg.vehicle, f_min=mixer.force_limits(curve)[0],
                                   f_max=mixer.force_limits(curve)[1])  # fmt: skip
    rng = np.random.default_rng(4)
    forces = [allocate(rng.normal(size=6) * SIGMA * s, alloc).forces
              for s in (0.05, 0.3, 1.0, 3.0) for _ in range(150)]  # fmt: skip
    forces += [np.where(rng.random(8) < 0.4, 0.0, rng.normal(0, 8.0, 8)) for _ in range(200)]
    counts = {pilot_kernel.EXACT: 0, pilot_kernel.NOT_EXACT: 0, pilot_kernel.LONG_WALK: 0}
    idle = 0
    for f in forces:
        fr, u = np.empty(8), np.empty(6)
        status = pilot_kernel.realize_inputs(np.array(f), *args, fr, u)
        counts[status] += 1
        if status == pilot_kernel.LONG_WALK:
            continue
        ref_f = inv.realizable_forces(f)
        np.testing.assert_allclose(fr, ref_f, rtol=0, atol=1e-12)
        ref_u = inv.exact_inputs(ref_f)
        assert (status == pilot_kernel.EXACT) == (ref_u is not None)
        if ref_u is not None:
            np.testing.assert_allclose(u, ref_u, rtol=0, atol=1e-12)
            idle += bool((np.abs(mixer.sense * fr) < 1e-9).any())
    assert counts[pilot_kernel.EXACT] >= 500 and counts[pilot_kernel.NOT_EXACT] >= 10
    assert idle >= 50  # motors at 0 N (the dead-band maps) were exercised


def test_the_bounded_least_squares_lands_about_where_the_global_search_does(
    cfg: BridgeConfig,
) -> None:
    B = cfg.vehicle.B_config
    curve = t200_curve(16.0)
    mixer = Mixer.vectored_6dof(B)
    inv = PilotInverse(curve, B, mixer=mixer)
    lo, hi = mixer.force_limits(curve)
    alloc = Allocator.from_vehicle(cfg.vehicle, f_min=lo, f_max=hi)
    rng = np.random.default_rng(8)
    costs = []
    for _ in range(60):
        f = inv.realizable_forces(allocate(rng.normal(size=6) * SIGMA * 6.0, alloc).forces)
        if inv.exact_inputs(f) is not None:
            continue
        u = inv.nearest_inputs(f)
        assert not u.flags.writeable and (np.abs(u) <= 1.0).all()
        out = mix(u, mixer)
        got = mixer.sense * curve.pwm_to_force(motor_pwm(out))
        ref = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
        neutral = mixer.sense * curve.pwm_to_force(motor_pwm(np.zeros(8)))
        c_new = float(np.sum((got - f) ** 2))
        assert c_new < float(np.sum((neutral - f) ** 2))
        costs.append((c_new, ref.residual_norm**2))
    assert len(costs) >= 20
    new, old = np.array(costs).T
    assert np.sqrt(new.mean()) <= 1.1 * np.sqrt(old.mean()) + 0.5  # N, root mean square


@pytest.mark.parametrize(("generation", "params"), [
    ("4.6", {"JS_GAIN_DEFAULT": 1.0}), ("4.6", {"JS_GAIN_DEFAULT": 0.5, "ACRO_YAW_P": 3.0}),
    ("4.1", {"JS_GAIN_DEFAULT": 0.7, "JS_THR_GAIN": 0.8})])  # fmt: skip
def test_the_one_call_manual_control_path_is_the_step_by_step_one(
    generation: str, params: dict[str, float], cfg: BridgeConfig
) -> None:
    """``manual_control_command`` (messages and record in one compiled call) gives the bits of
    the joystick kernels, the interpreted clamp and ``(channel - 1500) / 400``, then ``forward``;
    on the 4.6 transport (s, t) and the 4.1 one (MANUAL_CONTROL and an override), inputs
    beyond [-1, 1] included. It calls ``bridge.joystick``'s kernels from another file: numba's
    cache does not see their edits (``bridge/__pycache__`` must then be cleared), this does."""
    from ardusub_sim import firmware as fw
    from bridge.mappers import PilotMapper, make_mapper
    from bridge.vehicle_setup import assess

    gen = fw.Generation(generation)
    pre = assess(fw.flight_sw_version(gen), fw.default_params(gen) | params, cfg)
    assert pre.ok, pre.report()
    mapper = make_mapper(cfg.vehicle, cfg.output, pre.setup)
    assert isinstance(mapper, PilotMapper)
    rng = np.random.default_rng(9)
    inputs = [rng.uniform(-1.2, 1.2, 6) for _ in range(400)] + [np.zeros(6), np.ones(6)]
    for m in (mapper, mapper.with_gain(0.35)):
        for u in inputs:
            msgs, pwm, force, tau = m._manual_control_record(u)
            step_msgs, sent = m._manual_control([min(max(v, -1.0), 1.0) for v in u.tolist()])
            step_pwm, step_force, step_tau = m._forward(sent)
            assert msgs == step_msgs
            for a, b in ((pwm, step_pwm), (force, step_force), (tau, step_tau)):
                assert a.tobytes() == b.tobytes()
