"""The simulated ArduSub vehicle's process and MAVLink behaviour (heartbeat, mode, arming, sysid
filter, parameters, AUTOPILOT_VERSION, outputs, failsafe), and its agreement with the bridge's
own model where both should agree."""

from __future__ import annotations

import json
import queue
import select
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import deadline, within

from ardusub_sim import firmware as fw
from ardusub_sim.vehicle import (
    ArduSubSim,
    SimConfig,
    SimMonitor,
    free_udp_port,
    motor_sense,
    thruster_wrench,
)
from bridge.config import config_from_dict
from bridge.link import mavutil_v2
from bridge.mappers import ManualControlOut, PilotMapper, RcOverrideOut, make_mapper
from physics.t200 import t200_curve
from physics.vehicle import load_vehicle

NEW = fw.FEATURES[fw.Generation.V4_6]


def _pwm(channels: list[int], gen: fw.Generation = fw.Generation.V4_6,
         directions: tuple[float, ...] = (1.0,) * 8) -> list[int]:  # fmt: skip
    f = fw.FEATURES[gen]
    inputs = fw.manual_mode_inputs(channels, fw.default_params(gen), f)
    return [fw.motor_pwm(o, 1100, 1900, f) for o in fw.vectored_6dof(inputs, directions)]


def test_thruster_sense_is_opposite_to_the_vehicle_files_direction_on_all_eight() -> None:
    assert motor_sense(load_vehicle("bluerov2_heavy").B_config) == (-1.0,) * 8


def test_each_pilot_input_pushes_its_own_axis() -> None:
    v = load_vehicle("bluerov2_heavy")
    sense = motor_sense(v.B_config)
    curve = t200_curve(16.0)
    # channel (1-based) raised to 1700 -> the wrench axis it must drive, and the sign
    for channel, axis, sign in [(1, 4, 1), (2, 3, 1), (3, 2, -1), (4, 5, 1), (5, 0, 1), (6, 1, 1)]:
        ch = [1500] * 6
        ch[channel - 1] = 1700
        tau = thruster_wrench(_pwm(ch), curve, sense, (1.0,) * 8, v.B_config)
        assert np.sign(tau[axis]) == sign, (channel, tau)
        scale = np.array([1.0, 1.0, 1.0, 10.0, 10.0, 10.0])  # N m weigh like 0.1 m lever
        assert np.argmax(np.abs(tau) * scale) == axis, (channel, tau)
    assert thruster_wrench(_pwm([1500] * 6), curve, sense, (1.0,) * 8,
                           v.B_config).tolist() == [0.0] * 6  # fmt: skip


def test_a_reversed_motor_with_a_reversed_propeller_pushes_the_same_way_on_the_other_curve_side(
) -> None:  # fmt: skip
    v = load_vehicle("bluerov2_heavy")
    sense, curve = motor_sense(v.B_config), t200_curve(16.0)
    ch = [1500, 1500, 1500, 1500, 1900, 1500]  # full forward
    dirs = (1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    pwm_std, pwm_rev = _pwm(ch), _pwm(ch, directions=dirs)
    assert (pwm_std[1], pwm_rev[1]) == (1100, 1900)
    f_std = sense[1] * curve.pwm_to_force(float(pwm_std[1]))
    f_rev = sense[1] * -1.0 * curve.pwm_to_force(float(pwm_rev[1]))
    # the same direction along e_2, from the reverse (4.069 kgf) and forward (5.245 kgf) sides
    assert f_std == pytest.approx(4.069 * 9.80665) and f_rev == pytest.approx(5.245 * 9.80665)


@pytest.mark.parametrize("tau", [[10.0, -5.0, 8.0, 0.3, 1.32, -0.4], [0.0, 0.0, -20.0, 0, 0, 0]])
def test_the_sim_makes_of_a_bridge_command_the_wrench_the_bridge_recorded(
    tau: list[float],
) -> None:
    cfg = config_from_dict({})
    mapper = make_mapper(cfg.vehicle, cfg.output)
    assert isinstance(mapper, PilotMapper)
    cmd = mapper.command(np.array(tau))
    mc, rc = cmd.messages
    assert isinstance(mc, ManualControlOut) and isinstance(rc, RcOverrideOut)
    ch = list(fw.manual_control_channels(mc.x, mc.y, mc.z, mc.r, gain=1.0, thr_gain=1.0,
                                         features=NEW))  # fmt: skip
    ch[0:2] = rc.channels[0:2]  # the override arrives right after and replaces the trims
    pwm = _pwm(ch)
    assert pwm == cmd.pwm.tolist()
    B = cfg.vehicle.B_config
    tau_sim = thruster_wrench(pwm, t200_curve(16.0), motor_sense(B), (1.0,) * 8, B)
    np.testing.assert_allclose(tau_sim, cmd.tau_achieved, atol=1e-12)
    np.testing.assert_allclose(tau_sim, tau, atol=0.3)


def _from(mav: Any, msg: Any, sysid: int) -> Any:
    """``msg`` as a receiver parses it when sent by ``sysid`` (component 190)."""
    encoder = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return mav.MAVLink(None).parse_char(msg.pack(encoder))


def test_passthrough_outputs_follow_their_rc_channel_armed_or_not() -> None:
    # SRV_Channel::output_ch: k_rcin1..16 write the channel's radio_in, with no arming gate
    # outputs 1..8 pass RC channels 7..14 through
    params = {f"SERVO{i}_FUNCTION": float(fw.SERVO_RCIN1 + 6 + i - 1) for i in range(1, 9)}
    sim = ArduSubSim(
        SimConfig(
            connection=f"udpout:127.0.0.1:{free_udp_port()}",
            vehicle=load_vehicle("bluerov2_heavy"),
            params=params,
        )
    )
    mav = mavutil_v2().mavlink
    try:
        channels = (65535,) * 6 + tuple(range(1600, 1680, 10)) + (65535,) * 4
        sim.handle(_from(mav, mav.MAVLink_rc_channels_override_message(1, 1, *channels), 255), 0)
        sim.step(1)
        assert not sim.armed
        assert sim._pwm == list(range(1600, 1680, 10))  # disarmed, and running
        other = (65535,) * 6 + (1900,) * 8 + (65535,) * 4
        sim.handle(_from(mav, mav.MAVLink_rc_channels_override_message(1, 1, *other), 42), 2)
        sim.step(3)
        assert sim._pwm == list(range(1600, 1680, 10))  # not the GCS system id: ignored
        assert sim.counts.ignored_inputs == 1
    finally:
        sim.close()


def test_without_a_receiver_an_expired_override_keeps_its_value() -> None:
    params = {"SERVO1_FUNCTION": float(fw.SERVO_RCIN1 + 7), "FS_PILOT_INPUT": 0.0}
    sim = ArduSubSim(
        SimConfig(
            connection=f"udpout:127.0.0.1:{free_udp_port()}",
            vehicle=load_vehicle("bluerov2_heavy"),
            params=params,
        )
    )
    mav = mavutil_v2().mavlink
    try:
        channels = (65535,) * 7 + (1800,) + (65535,) * 10
        sim.handle(_from(mav, mav.MAVLink_rc_channels_override_message(1, 1, *channels), 255), 0)
        sim.step(10)
        sim.step(60 * 10**9)  # a minute later, RC_OVERRIDE_TIME 3 s long gone
        assert sim._pwm[0] == 1800
    finally:
        sim.close()


# --- the process --------------------------------------------------------------------------------


class Gcs:
    """A bare pymavlink GCS on a udpin port, for talking to the sim in tests.

    A thread reads the socket all along (so nothing is lost to a full receive buffer) and
    queues each message; ``wait`` takes them in order.
    """

    def __init__(self, port: int) -> None:
        self.conn = mavutil_v2().mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.mav = self.conn.mav
        self._lock = threading.Lock()
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.conn.fd], [], [], 0.1)
            if not ready:
                continue
            with self._lock:
                while (m := self.conn.recv_msg()) is not None:
                    self._q.put(m)

    def wait(self, pred: Callable[[Any], bool], timeout: float = 15.0) -> Any:
        end = time.monotonic() + deadline(timeout)
        while (left := end - time.monotonic()) > 0:
            try:
                m = self._q.get(timeout=left)
            except queue.Empty:
                break
            if pred(m):
                return m
        msg = "no matching MAVLink message"
        raise TimeoutError(msg)

    def ack(self, command: int) -> int:
        m = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        return int(m.result)

    def heartbeat(self, pred: Callable[[Any], bool] = lambda m: True) -> Any:
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and pred(m))

    def command(self, command: int, *params: float) -> None:
        p = [*params] + [0.0] * (7 - len(params))
        self.send(lambda: self.mav.command_long_send(1, 1, command, 0, *p))

    def override(self, channels: dict[int, int], *, sysid: int = 255) -> None:
        ch = [65535] * 18
        for c, v in channels.items():
            ch[c - 1] = v

        def send() -> None:
            self.mav.srcSystem = sysid
            self.mav.rc_channels_override_send(1, 1, *ch)
            self.mav.srcSystem = 255

        self.send(send)

    def send(self, fn: Callable[[], None]) -> None:
        with self._lock:
            fn()

    def close(self) -> None:
        self._stop.set()
        self._reader.join(5)
        self.conn.close()


@pytest.mark.integration
def test_sim_process_speaks_ardusub(spawn: Any, monitor: SimMonitor, tmp_path: Path) -> None:
    port = free_udp_port()
    gcs = Gcs(port)
    summary = tmp_path / "sim.json"
    sim = spawn("ardusub_sim", "--connection", f"udpout:127.0.0.1:{port}", "--initial-mode",
                "0", "--monitor", monitor.address, "--summary", str(summary))  # fmt: skip
    try:
        hb = gcs.heartbeat()
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot) == (1, 1, 12, 3)
        assert (hb.custom_mode, hb.base_mode & 128, hb.base_mode & 1) == (0, 0, 1)
        gcs.send(lambda: gcs.mav.heartbeat_send(6, 8, 0, 0, 4))
        # parameters, version and gain, as a GCS reads them before arming
        gcs.send(lambda: gcs.mav.param_request_read_send(1, 1, b"RC3_TRIM", -1))
        pv = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "RC3_TRIM")
        assert pv.param_value == 1500
        gcs.command(512, 148)
        assert gcs.ack(512) == 0
        av = gcs.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION")
        assert av.flight_sw_version == fw.flight_sw_version(fw.Generation.V4_6)
        gain = gcs.wait(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "PilotGain")
        assert gain.value == 1.0
        # flight mode: COMMAND_LONG and the SET_MODE message; an unknown mode is refused
        gcs.command(176, 1, 42)
        assert gcs.ack(176) == 2  # DENIED
        gcs.command(176, 1, 19)
        assert gcs.ack(176) == 0
        assert monitor.wait(lambda e: e["event"] == "mode")["custom_mode"] == 19
        gcs.send(lambda: gcs.mav.set_mode_send(1, 1, 2))
        assert gcs.ack(11) == 0  # ArduPilot acks SET_MODE with its message id
        gcs.command(176, 1, 19)
        assert gcs.ack(176) == 0
        assert gcs.heartbeat(lambda m: m.custom_mode == 19).custom_mode == 19
        # message rates
        gcs.command(511, 31, 10_000)  # ATTITUDE_QUATERNION at 100 Hz
        assert gcs.ack(511) == 0
        gcs.command(511, 9999, 10_000)
        assert gcs.ack(511) == 3  # UNSUPPORTED
        t0 = gcs.wait(lambda m: m.get_type() == "ATTITUDE_QUATERNION").time_boot_ms
        n = 0
        is_att: Callable[[Any], bool] = lambda m: m.get_type() == "ATTITUDE_QUATERNION"  # noqa: E731
        while gcs.wait(is_att).time_boot_ms < t0 + 500:
            n += 1
        assert 35 <= n <= 52  # 100 Hz over 0.5 s of the sim's clock (50 Hz: 25; late steps skip)
        lp = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED")
        assert (lp.x, lp.y) == (0.0, 0.0)
        # arm; pilot input from another system id is ignored; from SYSID_MYGCS it drives the motors
        gcs.override({5: 1500})
        gcs.command(400, 1)
        assert gcs.ack(400) == 0
        assert monitor.wait(lambda e: e["event"] == "armed")["reason"] == "command"
        assert gcs.heartbeat(lambda m: m.base_mode & 128).base_mode & 128
        gcs.override({5: 1700}, sysid=42)
        assert monitor.wait(lambda e: e["event"] == "ignored")["sysid"] == 42
        gcs.override({5: 1700})
        t_in = time.monotonic_ns()
        out = monitor.wait(lambda e: e["event"] == "outputs" and not e["neutral"])
        assert out["pwm"] == _pwm([1500, 1500, 1500, 1500, 1700, 1500])
        servo = gcs.wait(lambda m: m.get_type() == "SERVO_OUTPUT_RAW" and m.servo1_raw != 1500)
        assert [getattr(servo, f"servo{i}_raw") for i in range(1, 9)] == out["pwm"]
        # no more input: the pilot-input failsafe disarms after 3 s
        fs = monitor.wait(lambda e: e["event"] == "failsafe", timeout=10)
        delay = (fs["t_ns"] - t_in) / 1e9
        print(f"pilot-input failsafe {delay:.3f} s after the last input (FS_PILOT_TIMEOUT 3)")
        assert delay >= 3.0, f"failsafe {delay:.3f} s after the last input"
        within("failsafe after the last input", delay, 3.0, 0.1, "s")
        assert monitor.wait(lambda e: e["event"] == "disarmed")["reason"] == "failsafe"
        neutral = next(e for e in monitor.events if e["event"] == "outputs" and e["neutral"])
        assert neutral["t_ns"] == fs["t_ns"]  # in the failsafe's step, before the disarm
        text = gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and "manual" in m.text)
        assert text.text == "Lost manual control" and text.severity == 2
    finally:
        sim.signal(signal.SIGTERM)
        assert sim.wait(20) == 0, sim.log()
        gcs.close()
    fig = json.loads(summary.read_text())
    assert fig["gcs_heartbeats"] == 1 and fig["gcs_types"] == [6]
    assert fig["ignored_inputs"] == 1 and fig["actuator_messages"] == 2
    assert fig["failsafes"] == 1 and fig["armed"] is False and fig["mode"] == 19
    assert fig["commands"] == {"176": 3, "511": 2, "400": 1, "512": 1}
