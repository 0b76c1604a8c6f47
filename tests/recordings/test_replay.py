"""Replay regression: the committed reference recordings, changed gains, setpoints and resets."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dp_service.configs import controller_config_path, load_controller_config
from dp_service.loop import ControllerLoop, LoopSettings
from hil.__main__ import main as hil_main
from interfaces.keys import Keys
from interfaces.messages import BridgeStatus, ControllerInput, Setpoint, VehicleState
from physics.quaternion import quat_from_euler
from physics.scenario import load_scenario
from physics.vehicle import load_vehicle
from plant_service.integrate import integrate
from recordings.metadata import CONTROLLER_CONFIG, RunFiles, build_metadata
from recordings.recorder import Recorder, RecorderConfig
from recordings.replay import AS_APPLIED, ReplayError, format_result, replay


def test_every_reference_recording_replays_within_1e_9(reference_files: list[Path]) -> None:
    for path in reference_files:
        r = replay(path, tolerance=1e-9)
        assert r.ok, format_result(r)
        assert r.complete and r.rejected == 0 and r.unmatched == 0
        assert len(r.stamps_ns) == r.states > 2000
        assert float(r.max_relative.max()) <= 1e-9
        # the same code on the same bytes: bit for bit
        assert np.array_equal(r.tau_replay, r.tau_recorded)
        assert np.all(np.diff(r.stamps_ns) == 10_000_000)


def _changed_gains(tmp_path: Path, old: str, new: str) -> Path:
    text = controller_config_path("bluerov2_heavy").read_text()
    assert old in text
    p = tmp_path / "new_gains.toml"
    p.write_text(text.replace(old, new))
    return p


def test_a_replay_with_changed_gains_fails_and_says_where(
    tmp_path: Path, reference_files: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    path = next(p for p in reference_files if p.stem == "pitch90")
    cfg = _changed_gains(tmp_path, "K1 = 2.0", "K1 = 2.5")
    r = replay(path, config_override=cfg)
    assert not r.ok
    k, axis = r.first_exceeded  # type: ignore[misc]
    assert k == 0 and r.t[k] == 0.0  # the first wrench already differs (K1 acts on z1 at once)
    assert r.relative[k, axis] > 1e-9
    assert float(r.max_abs.max()) > 1.0  # N or N m: a real difference, not rounding
    assert r.setup.source == f"override {cfg}"
    assert hil_main(["replay", str(path), "--config", str(cfg)]) == 1
    out = capsys.readouterr().out
    assert "DIFFERENT: first above 1e-09 relative at t = 0.000 s" in out
    # what the new gains would have commanded is printed per axis; a loose tolerance accepts it
    assert hil_main(["replay", str(path), "--config", str(cfg), "--tolerance", "1e3"]) == 0
    assert hil_main(["replay", str(path)]) == 0
    assert "OK: every wrench within 1e-09 relative" in capsys.readouterr().out


def test_a_cut_off_recording_replays_what_it_holds(
    tmp_path: Path, reference_files: list[Path]
) -> None:
    whole = next(p for p in reference_files if p.stem == "schedule").read_bytes()
    part = tmp_path / "killed.mcap"
    part.write_bytes(whole[: len(whole) // 2])
    r = replay(part)
    assert not r.complete and r.ok
    assert 1000 < len(r.stamps_ns) < 4801
    assert "not finished" in format_result(r)


def _synthetic_run(tmp_path: Path, *, record_reset: bool, bridge: bool = False,
                   applied: bool = False, drop_state: int | None = None) -> Path:  # fmt: skip
    """A closed loop driven here, through ControllerLoop as dp-service does, with an operator
    setpoint at step 30, a re-sent state at step 40 and an estimate reset at step 60, recorded
    by the Recorder class fed as Zenoh would feed it. With ``bridge``: bridge statuses too, the
    vehicle disarmed from step 70 to 80 (a reset when it is driven again) and one bad status.

    With ``applied``: the inputs are also recorded as dp-service publishes them
    (ControllerInput), each received 5 steps after it applied, while the raw setpoint and reset
    reach the recorder 3 steps early. ``drop_state``: the recorder misses that state."""
    sc = dataclasses.replace(load_scenario("pitch90"), duration=1.0)
    sc_file = tmp_path / "scenario.toml"
    sc_file.write_text(sc.to_toml())
    keys = Keys("synthetic/run")
    out = tmp_path / f"synthetic-{record_reset}-{bridge}.mcap"
    meta = build_metadata(RunFiles(scenario=str(sc_file)), namespace=keys.namespace)
    rec = Recorder(RecorderConfig(output=out, keys=keys, metadata=meta))
    rec.start()

    def feed(key: str, data: bytes) -> None:
        rec.on_sample(
            SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: data), kind=None)
        )

    loop = ControllerLoop(
        load_controller_config(sc.controller),
        LoopSettings(rate_hz=sc.rate_hz, schedule=sc.setpoints),
    )
    veh = load_vehicle(sc.vehicle)
    x = np.concatenate([sc.eta0, sc.nu0])
    sp = Setpoint(stamp_ns=0, eta_d=[0.5, 0.0, 0.2, *quat_from_euler(0.0, 0.5, 0.3)])
    late: dict[int, bytes] = {}
    sequence = 0

    def published(kind: int, payload: bytes, k: int) -> None:
        nonlocal sequence
        last = loop.last_stamp
        record = ControllerInput(
            stamp_ns=last or 0,
            after_state=last is not None,
            steps=loop.steps,
            sequence=sequence,
            kind=kind,
            payload=payload,
        )
        sequence += 1
        late[k + 5] = record.to_bytes()

    for k in range(sc.steps + 1):
        if applied and k in (27, 57):
            feed(keys.setpoint if k == 27 else keys.reset, sp.to_bytes() if k == 27 else b"")
        if k in late:
            feed(keys.controller_input, late.pop(k))
        if k == 30:
            if not applied:
                feed(keys.setpoint, sp.to_bytes())
            else:
                published(ControllerInput.SETPOINT, sp.to_bytes(), k)
            loop.on_setpoint(sp)
        if k == 60:
            if record_reset and not applied:
                feed(keys.reset, b"")
            elif applied:
                published(ControllerInput.RESET, b"", k)
            loop.reset()
        if bridge and k in (0, 70, 80):
            bs = BridgeStatus(stamp_ns=k * 100_000_000, link="up", output="active", armed=k != 70)
            feed(keys.bridge_status, bs.to_bytes())
            loop.on_bridge_status(bs)
        if bridge and k == 75:
            feed(keys.bridge_status, b"\x00\x01\x00\x00bad")
        st = VehicleState(stamp_ns=k * 10_000_000, eta=x[:7], nu=x[7:])
        for _ in range(2 if k == 40 else 1):
            if k != drop_state:
                feed(keys.state, st.to_bytes())
            out_k = loop.on_state(st)
            assert out_k is not None
            feed(keys.wrench, out_k.wrench.to_bytes())
        tau = np.clip(out_k.wrench.tau, veh.tau_min, veh.tau_max)
        x = integrate(x, tau, veh, sc.current, 0.01, h=sc.plant_step)
    rec.close()
    assert rec.error is None
    return out


def test_setpoints_resets_and_resent_states_replay_in_log_time_order(tmp_path: Path) -> None:
    r = replay(_synthetic_run(tmp_path, record_reset=True))
    assert r.ok, format_result(r)
    assert (r.states, r.setpoints, r.resets, r.rejected, r.unmatched) == (102, 1, 1, 0, 0)
    assert len(r.stamps_ns) == 101  # the re-sent state is answered, not stepped, again
    assert np.array_equal(r.tau_replay, r.tau_recorded)
    assert r.setup.namespace == "synthetic/run"


def test_a_bridge_that_drives_the_vehicle_again_resets_the_replay_too(tmp_path: Path) -> None:
    r = replay(_synthetic_run(tmp_path, record_reset=True, bridge=True))
    assert r.ok, format_result(r)
    assert (r.resets, r.rejected) == (2, 1)  # the operator's, the bridge's; the bad status
    assert np.array_equal(r.tau_replay, r.tau_recorded)


def test_inputs_apply_where_dp_service_applied_them_whatever_the_receive_order(
    tmp_path: Path,
) -> None:
    r = replay(_synthetic_run(tmp_path, record_reset=True, applied=True))
    assert r.ok, format_result(r)
    assert (r.inputs, r.setpoints, r.resets) == (AS_APPLIED, 1, 1)
    assert (r.inputs_late, r.inputs_unapplied, r.inputs_lost) == (0, 0, 0)
    assert np.array_equal(r.tau_replay, r.tau_recorded)


@pytest.mark.parametrize("missing", [29, 59])  # before any record matched, and after
def test_an_input_after_a_state_the_file_lacks_is_applied_late_and_said(
    tmp_path: Path, missing: int
) -> None:
    r = replay(_synthetic_run(tmp_path, record_reset=True, applied=True, drop_state=missing))
    assert (r.inputs_late, r.inputs_unapplied) == (1, 0)
    assert not r.ok  # the input took effect a step later than it did live
    assert "1 followed a state the file lacks (applied late)" in format_result(r)


def test_a_reset_missing_from_the_file_shows_from_that_step_on(tmp_path: Path) -> None:
    r = replay(_synthetic_run(tmp_path, record_reset=False))
    assert not r.ok and r.resets == 0
    k, _ = r.first_exceeded  # type: ignore[misc]
    assert k == 60  # identical up to the reset the file does not know of
    assert np.array_equal(r.tau_replay[:60], r.tau_recorded[:60])


def test_recordings_that_cannot_be_replayed(tmp_path: Path, reference_files: list[Path]) -> None:
    from mcap.writer import Writer

    bare = tmp_path / "bare.mcap"
    with bare.open("wb") as f:  # states but no metadata: the controller cannot be rebuilt
        w = Writer(f)
        w.start()
        sid = w.register_schema(VehicleState.ros_type, "ros2msg", VehicleState.schema_text.encode())
        cid = w.register_channel("/x/state", "cdr", sid)
        st = VehicleState(stamp_ns=0, eta=[0, 0, 0, 1, 0, 0, 0], nu=np.zeros(6))
        w.add_message(cid, log_time=1, data=st.to_bytes(), publish_time=0)
        w.add_metadata("run", {"namespace": "x", "controller_rate_hz": "100.0"})
        w.finish()
    with pytest.raises(ReplayError, match=CONTROLLER_CONFIG + r".*pass --config"):
        replay(bare)
    cfg = controller_config_path("bluerov2_heavy")
    r = replay(bare, config_override=cfg)
    assert r.states == 1 and r.unmatched == 1 and not r.ok  # no recorded wrench to compare with
    assert "nothing to compare" in format_result(r)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    with pytest.raises(ReplayError, match=r"cannot be read: .*not an MCAP file"):
        replay(junk)
    with pytest.raises(ReplayError, match="tolerance: expected a relative tolerance >= 0"):
        replay(reference_files[0], tolerance=-1.0)
    assert hil_main(["replay", str(junk)]) == 2
