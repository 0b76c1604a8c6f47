"""The preflight (bridge.vehicle_setup) against simulated vehicles that have each hazard of issue
12, and the pilot mapping it builds checked through ardusub_sim's independent firmware model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ardusub_sim import firmware as fw
from ardusub_sim.vehicle import motor_sense, thruster_wrench
from bridge.config import BridgeConfig, OutputMode, PilotTransport, config_from_dict
from bridge.core import BridgeCore, Reason
from bridge.core import VehicleHeartbeat as Hb
from bridge.mappers import ManualControlOut, PilotMapper, RcOverrideOut
from bridge.vehicle_setup import Preflight, assess
from physics.t200 import t200_curve

G = fw.Generation
MIXED = (1.0, -1.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0)


def _cfg(**output: object) -> BridgeConfig:
    return config_from_dict({"output": output} if output else {})


def _pre(gen: G, cfg: BridgeConfig | None = None, **params: float) -> Preflight:
    p = fw.default_params(gen) | params
    return assess(fw.flight_sw_version(gen), p, cfg or _cfg())


def _refused(pre: Preflight) -> dict[str, str]:
    return {f.parameter: f.need for f in pre.findings if f.fatal}


@pytest.mark.parametrize("gen", list(G))
def test_a_vehicle_set_up_as_its_firmware_wants_is_accepted(gen: G) -> None:
    pre = _pre(gen)
    assert pre.ok, pre.report()
    assert pre.setup is not None and pre.setup.generation == gen.value
    assert pre.setup.manual_control_st is (gen is G.V4_6)
    assert pre.setup.gain == 0.5  # JS_GAIN_DEFAULT out of the box


def test_throttle_trim_of_the_other_generation_is_refused() -> None:
    # hazard 1: RC3_TRIM 1500 on firmware <= 4.5 is full down at the bridge's neutral
    assert "needs 1100" in _refused(_pre(G.V4_1, RC3_TRIM=1500))["RC3_TRIM"]
    assert "needs 1500" in _refused(_pre(G.V4_6, RC3_TRIM=1100))["RC3_TRIM"]
    assert "RC5_MAX" in _refused(_pre(G.V4_6, RC5_MAX=2000))


def test_no_version_or_a_missing_parameter_is_refused() -> None:
    pre = assess(None, fw.default_params(G.V4_6), _cfg())
    assert not pre.ok and "AUTOPILOT_VERSION" in _refused(pre)
    p = fw.default_params(G.V4_6)
    del p["MOT_3_DIRECTION"]
    assert (
        "not read" in _refused(assess(fw.flight_sw_version(G.V4_6), p, _cfg()))["MOT_3_DIRECTION"]
    )


def test_gcs_system_id_under_either_name() -> None:
    assert "SYSID_MYGCS" in _refused(_pre(G.V4_1, SYSID_MYGCS=254))
    assert "MAV_GCS_SYSID" in _refused(_pre(G.V4_6, MAV_GCS_SYSID=254))


def test_rc_override_transport_is_refused_where_the_failsafe_would_fire() -> None:
    # hazard 5: on 4.0 RC_CHANNELS_OVERRIDE does not refresh the pilot-input timer
    cfg = _cfg(pilot={"transport": "rc_override"})
    assert "FS_PILOT_INPUT" in _refused(_pre(G.V4_0, cfg))
    assert _pre(G.V4_1, cfg).ok


def test_failsafe_off_is_refused() -> None:
    assert "FS_PILOT_INPUT" in _refused(_pre(G.V4_6, FS_PILOT_INPUT=0))
    assert _pre(G.V4_6, FS_PILOT_INPUT=1).ok


def test_thrusters_mode_that_a_dead_bridge_leaves_running_is_refused() -> None:
    # hazard 6: passthrough is not gated by arming, the failsafe neutralises channels 1..6 only
    cfg = _cfg(mode="thrusters")
    assert cfg.output.mode is OutputMode.THRUSTERS
    params = {f"SERVO{i}_FUNCTION": float(fw.SERVO_RCIN1 + i - 1) for i in range(1, 9)}
    refused = _refused(_pre(G.V4_6, cfg, **params))
    assert set(refused) == {"thruster 7 (RC channel 7)", "thruster 8 (RC channel 8)"}
    assert "leaves this thruster running" in refused["thruster 7 (RC channel 7)"]
    # and pilot mode refuses an RCIN output on a pilot channel
    assert "SERVO9_FUNCTION" in _refused(_pre(G.V4_6, SERVO9_FUNCTION=float(fw.SERVO_RCIN1 + 4)))


@pytest.mark.parametrize("param", ["MOT_THST_EXPO", "MOT_SLEW_UP_TIME", "MOT_SPIN_MIN"])
def test_thrust_linearisation_or_slew_is_refused(param: str) -> None:
    # hazard 7
    assert param in _refused(_pre(G.V4_6, **{param: 0.2}))


def test_other_frame_or_pwm_range_is_refused() -> None:
    assert "FRAME_CONFIG" in _refused(_pre(G.V4_6, FRAME_CONFIG=1))
    assert "MOT_PWM_MAX" in _refused(_pre(G.V4_1, MOT_PWM_MAX=1950))


def _sim_wrench(
    cmd_messages: tuple[object, ...],
    gen: G,
    params: dict[str, float],
    gain: float,
    directions: tuple[float, ...],
    B: np.ndarray,
) -> np.ndarray:
    """What ardusub_sim's firmware makes of the bridge's messages, as body wrench."""
    f = fw.FEATURES[gen]
    ch = [1500] * 6
    for m in cmd_messages:  # in order, as the vehicle handles them
        if isinstance(m, ManualControlOut):
            ch = list(
                fw.manual_control_channels(
                    m.x,
                    m.y,
                    m.z,
                    m.r,
                    gain=gain,
                    thr_gain=params["JS_THR_GAIN"],
                    features=f,
                    s=m.s,
                    t=m.t,
                    extensions=m.extensions,
                )
            )
        elif isinstance(m, RcOverrideOut):
            for c in range(6):
                if m.channels[c] != 65535:
                    ch[c] = m.channels[c]
    inputs = fw.manual_mode_inputs(ch, params, f)
    pwm = [fw.motor_pwm(o, 1100, 1900, f) for o in fw.vectored_6dof(inputs, directions)]
    return thruster_wrench(pwm, t200_curve(16.0), motor_sense(B), directions, B)


@pytest.mark.parametrize(("gen", "transport"), [(G.V4_0, "manual_control"),
                                                (G.V4_1, "rc_override"),
                                                (G.V4_6, "manual_control")])  # fmt: skip
def test_mixed_directions_gain_and_yaw_scale_realise_the_wrench_through_the_firmware(
    gen: G, transport: str
) -> None:
    # hazards 2 and 3: directions inside the mixer; the gain scales x, y, z, r (not s, t)
    cfg = _cfg(pilot={"transport": transport})
    params = fw.default_params(gen) | {f"MOT_{i}_DIRECTION": d for i, d in enumerate(MIXED, 1)}
    params |= {"JS_GAIN_DEFAULT": 1.0, "ACRO_YAW_P": 3.0}
    pre = assess(fw.flight_sw_version(gen), params, cfg)
    assert pre.ok and pre.setup is not None, pre.report()
    mapper = PilotMapper(cfg.vehicle, cfg.output, pre.setup)
    B = cfg.vehicle.B_config
    rng = np.random.default_rng(12)
    for _ in range(20):
        tau = np.concatenate([rng.uniform(-30, 30, 3), rng.uniform(-2, 2, 3)])
        cmd = mapper.command(tau)
        got = _sim_wrench(cmd.messages, gen, params, 1.0, MIXED, B)
        np.testing.assert_allclose(got, cmd.tau_achieved, atol=1e-9)  # the bridge's own record
        assert np.linalg.norm(got[:3] - tau[:3]) <= 0.05 * np.linalg.norm(tau[:3]), (tau, got)
    # the vehicle's gain drops to 0.5 (PilotGain): the mapper follows, the wrench stays
    half = mapper.with_gain(0.5)
    tau = np.array([10.0, -8.0, 6.0, 0.5, -0.4, 0.3])
    got = _sim_wrench(half.command(tau).messages, gen, params, 0.5, MIXED, B)
    assert np.linalg.norm(got[:3] - tau[:3]) <= 0.05 * np.linalg.norm(tau[:3])
    # the stale gain would not (RC overrides carry no gain)
    stale = _sim_wrench(mapper.command(tau).messages, gen, params, 0.5, MIXED, B)
    error = np.linalg.norm(stale[:3] - tau[:3]) / np.linalg.norm(tau[:3])
    assert error > 0.2 if transport == "manual_control" else error <= 0.05


def test_pitch_and_roll_travel_in_s_and_t_on_46_and_in_an_override_before() -> None:
    # hazard 4: no override after MANUAL_CONTROL where the firmware takes s, t
    tau = np.array([0.0, 0.0, 0.0, 1.0, 1.3, 0.0])
    for gen, n in ((G.V4_6, 1), (G.V4_1, 2)):
        cfg = _cfg()
        pre = _pre(gen, cfg, JS_GAIN_DEFAULT=1.0)
        assert pre.setup is not None
        msgs = PilotMapper(cfg.vehicle, cfg.output, pre.setup).command(tau).messages
        assert len(msgs) == n and isinstance(msgs[0], ManualControlOut)
        assert (msgs[0].extensions == 3) is (gen is G.V4_6)


def test_no_position_keeps_the_output_neutral_and_says_why() -> None:
    # hazard 8
    cfg = _cfg()
    cfg = dataclasses.replace(
        cfg,
        output=dataclasses.replace(
            cfg.output,
            pilot=dataclasses.replace(cfg.output.pilot, transport=PilotTransport.MANUAL_CONTROL),
        ),
    )
    mapper = PilotMapper(cfg.vehicle, cfg.output)
    core = BridgeCore(mapper=mapper, output=cfg.output, heartbeat_timeout=3.0, flight_mode=19,
                      dry_run=False, require_position=True)  # fmt: skip
    ms = 1_000_000
    core.on_heartbeat(Hb(1, 1, 12, 3, 129, 19, 4), 0)
    core.on_controller(True, 1 * ms)
    core.set_ready(2 * ms)
    core.on_wrench(3 * ms, mapper.command(np.array([5.0, 0, 0, 0, 0, 0])), 3 * ms)
    assert (core.output.value, core.reason) == ("neutral", Reason.NO_POSITION)
    assert core.status(4 * ms).reason == "no_position"
    core.on_position(5 * ms)
    core.on_wrench(6 * ms, mapper.command(np.array([5.0, 0, 0, 0, 0, 0])), 6 * ms)
    assert core.output.value == "active"
    core.tick(1100 * ms)  # no fix for more than 1 s
    assert core.reason is Reason.NO_POSITION
