"""Replay's compiled runs against the per-message path: the same results, and the fallback taken
where the recording needs it."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dp_service.configs import load_controller_config
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.keys import Keys
from interfaces.messages import BridgeStatus, ControllerInput, Setpoint, VehicleState, Wrench
from physics.quaternion import quat_from_euler
from physics.scenario import SetpointStep, load_scenario
from physics.vehicle import load_vehicle
from plant_service.integrate import PeriodStepper
from recordings.mcap_scan import BulkSink, by_topic, scan_mcap
from recordings.metadata import RunFiles, build_metadata
from recordings.recorder import Recorder, RecorderConfig
from recordings.replay import AS_APPLIED, ReplayResult, format_result, replay
from recordings.replay_kernel import BY_STAMP, BY_STEPS, NO_INPUT, answer_run

from .test_replay import _synthetic_run

SECOND_SETPOINT_T = 0.5
RESTART_AT, IMPLAUSIBLE_AT, GARBAGE_AT, RESENT_AT = 100, 40, 60, 20


@pytest.fixture(scope="module")
def steered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1.5 s lockstep run answered as dp-service answers (``answer_payload``), recorded by the
    Recorder fed as Zenoh would: two scheduled setpoints, and on ``{ns}/controller/input`` an
    operator setpoint, a reset, bridge statuses (the vehicle disarmed from 0.2 s to 1.3 s, then
    driven again: a reset) and one that does not decode; a re-sent state, an implausible one,
    one that does not decode, and a restarted timeline (the stamps jump 20 s ahead) that the
    controller follows after three states, as a lockstep plant re-sends its state until answered.
    """
    tmp = tmp_path_factory.mktemp("compiled")
    base = load_scenario("pitch90")
    second = SetpointStep(t=SECOND_SETPOINT_T, eta_d=np.array([0.2, 0.1, 0.3, 1.0, 0, 0, 0]))
    sc = dataclasses.replace(base, duration=1.5, setpoints=(*base.setpoints, second))
    sc_file = tmp / "scenario.toml"
    sc_file.write_text(sc.to_toml())
    keys = Keys("compiled/run")
    out = tmp / "steered.mcap"
    rec = Recorder(RecorderConfig(output=out, keys=keys, metadata=build_metadata(
        RunFiles(scenario=str(sc_file)), namespace=keys.namespace)))  # fmt: skip
    rec.start()

    def feed(key: str, data: bytes) -> None:
        rec.on_sample(
            SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: data), kind=None)
        )

    loop = ControllerLoop(load_controller_config(sc.controller),
                          LoopSettings(rate_hz=sc.rate_hz, schedule=sc.setpoints))  # fmt: skip
    veh = load_vehicle(sc.vehicle)
    stepper = PeriodStepper(veh, sc.current, 1.0 / sc.rate_hz, h=sc.plant_step)
    sequence = 0

    def apply(kind: int, payload: bytes) -> None:
        nonlocal sequence
        loop.apply_input(kind, payload)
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
        feed(keys.controller_input, record.to_bytes())

    def answer(data: bytes) -> bytes | None:
        feed(keys.state, data)
        wrench = loop.answer_payload(data)
        if wrench is not None:
            feed(keys.wrench, wrench)
        return wrench

    sp = Setpoint(stamp_ns=0, eta_d=[0.5, 0.0, 0.2, *quat_from_euler(0.0, 0.5, 0.3)])
    x = [*sc.eta0, *sc.nu0]
    for k in range(sc.steps + 1):
        stamp = k * 10_000_000 + (20_000_000_000 if k >= RESTART_AT else 0)
        if k in (0, 20, 130):
            bs = BridgeStatus(stamp_ns=k * 10_000_000, link="up", output="active", armed=k != 20)
            apply(ControllerInput.BRIDGE_STATUS, bs.to_bytes())
        if k == 25:
            apply(ControllerInput.BRIDGE_STATUS, b"\x00\x01\x00\x00bad")
        if k == 70:
            apply(ControllerInput.SETPOINT, sp.to_bytes())
        if k == 90:
            apply(ControllerInput.RESET, b"")
        if k == IMPLAUSIBLE_AT:
            far = VehicleState(stamp_ns=stamp - 1, eta=[2e4, 0, 0, 1, 0, 0, 0], nu=np.zeros(6))
            assert answer(far.to_bytes()) is None
        if k == GARBAGE_AT:
            assert answer(b"\x00\x01\x00\x00not odometry") is None
        data = VehicleState(stamp_ns=stamp, eta=x[:7], nu=x[7:]).to_bytes()
        while (wrench := answer(data)) is None:  # lockstep: re-sent until answered
            pass
        if k == RESENT_AT:
            assert answer(data) == wrench
        tau = np.clip(Wrench.from_bytes(wrench).tau, veh.tau_min, veh.tau_max)
        x = stepper.advance(x, tau.tolist())
    rec.close()
    assert rec.error is None
    return out


def _same(a: ReplayResult, b: ReplayResult) -> None:
    assert np.array_equal(a.stamps_ns, b.stamps_ns)
    assert np.array_equal(a.tau_replay, b.tau_replay)
    assert np.array_equal(a.tau_recorded, b.tau_recorded)
    fields = ("states", "rejected", "setpoints", "resets", "unmatched", "inputs", "inputs_late",
              "inputs_unapplied", "inputs_lost")  # fmt: skip
    assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]


def test_every_kind_of_event_replays_the_same_compiled_and_bit_for_bit(steered: Path) -> None:
    fast, slow = replay(steered), replay(steered, compiled=False)
    _same(fast, slow)
    assert fast.ok, format_result(fast)
    assert np.array_equal(fast.tau_replay, fast.tau_recorded)  # max relative difference 0.0
    assert (fast.inputs, fast.setpoints, fast.resets) == (AS_APPLIED, 1, 2)
    # the restart's first two states, the implausible one, the garbage, the bad bridge status
    assert fast.rejected == 5
    assert fast.states == 151 + 1 + 1 + 1 + 2  # the run, re-sent, implausible, garbage, restart
    assert len(fast.stamps_ns) == 151 and fast.unmatched == 0
    # through ControllerLoop.answer: the first state, the one the second scheduled setpoint
    # applies at, the implausible one, and the restarted timeline's three; everything else in
    # compiled runs: one from the first state on, a new one after each of the 5 inputs that
    # follow a state, and after each of the 4 places the loop (or the decoder) took over
    assert fast.interpreted == 6
    assert fast.compiled_runs == 1 + 5 + 4
    assert (slow.compiled_runs, slow.interpreted) == (0, fast.states - 1)  # all but the garbage


@pytest.mark.parametrize("bridge", [False, True])
def test_inputs_by_receive_time_replay_the_same_compiled(tmp_path: Path, bridge: bool) -> None:
    path = _synthetic_run(tmp_path, record_reset=True, bridge=bridge)
    fast, slow = replay(path), replay(path, compiled=False)
    _same(fast, slow)
    assert fast.ok and fast.inputs != AS_APPLIED
    assert fast.interpreted == 1 and fast.compiled_runs >= 3 + (3 if bridge else 0)


def test_the_reference_recordings_replay_the_same_compiled(reference_files: list[Path]) -> None:
    for path in reference_files:
        fast, slow = replay(path), replay(path, compiled=False)
        _same(fast, slow)
        assert fast.ok and np.array_equal(fast.tau_replay, fast.tau_recorded)
        # the first state and each scheduled setpoint after t = 0 go through the loop
        assert fast.interpreted == len(fast.setup.settings.schedule)
        assert fast.compiled_runs == fast.interpreted


def _run(stamps: list[int], *, eta: np.ndarray | None = None, valid: list[bool] | None = None,
         schedule_t: float = math.inf, mode: int = NO_INPUT, in_stamp: int = 0,
         in_steps: int = 0) -> tuple[int, int, np.ndarray]:  # fmt: skip
    """answer_run from a loop that answered a state stamped 0: (next index, steps, fresh)."""
    cfg = load_controller_config("bluerov2_heavy")
    loop = ControllerLoop(cfg, LoopSettings(rate_hz=100.0))
    loop.answer(0, [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], [0.0] * 6)
    start = loop.run_start()
    assert start is not None
    S, last, t0, gap, dt_min, dt_max, _ = start
    n = len(stamps)
    e = np.tile([0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (n, 1)) if eta is None else eta
    ok = np.ones(n, dtype=bool) if valid is None else np.array(valid)
    tau, fresh = np.zeros((n, 6)), np.zeros(n, dtype=bool)
    j, _S, _last, steps, *_ = answer_run(*cfg._kernel, S, np.array(stamps, dtype=np.int64), e,
                                         np.zeros((n, 6)), ok, 0, n, last, t0, loop.steps, gap,
                                         dt_min, dt_max, schedule_t, mode, in_stamp, in_steps,
                                         tau, fresh)  # fmt: skip
    return j, steps, fresh


def test_a_compiled_run_stops_where_the_loop_itself_must_answer() -> None:
    ms = 10_000_000
    assert _run([ms, 2 * ms, 3 * ms])[0] == 3
    j, steps, fresh = _run([ms, ms, 2 * ms])  # a re-sent state: no step, no wrench
    assert (j, steps, fresh.tolist()) == (3, 3, [True, False, True])
    assert _run([ms, 2 * ms, ms])[0] == 2  # a step back
    assert _run([ms, 2 * ms, 2 * ms + 2_000_000_000])[0] == 2  # beyond the gap bound
    assert _run([ms, 2 * ms, 3 * ms], valid=[True, False, True])[0] == 1  # did not decode
    far = np.tile([0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (3, 1))
    far[2, 0] = 2e4
    assert _run([ms, 2 * ms, 3 * ms], eta=far)[0] == 2  # implausible
    assert _run([ms, 2 * ms, 3 * ms], schedule_t=0.02)[0] == 1  # the setpoint due at 20 ms
    # after the state a recorded input follows (or, by stamp, a later one), before the next
    assert _run([ms, 2 * ms, 3 * ms], mode=BY_STAMP, in_stamp=2 * ms)[0] == 2
    assert _run([ms, 3 * ms, 4 * ms], mode=BY_STAMP, in_stamp=2 * ms)[0] == 2
    assert _run([ms, 2 * ms, 3 * ms], mode=BY_STEPS, in_stamp=-1, in_steps=2)[0] == 2


def test_bulk_sinks_get_what_per_message_sinks_get(reference_files: list[Path]) -> None:
    path = reference_files[0]
    contents = scan_mcap(path)
    topics = [ch.topic for ch in contents.channels.values()]
    single: dict[str, list[tuple[int, int, bytes, int]]] = {t: [] for t in topics}
    bulk: dict[str, list[tuple[int, int, bytes, int]]] = {t: [] for t in topics}

    def per_message(t: str):  # type: ignore[no-untyped-def]
        return lambda log, pub, data, i: single[t].append((log, pub, data, i))

    def many(t: str) -> BulkSink:
        return BulkSink(lambda log, pub, data, i: bulk[t].extend(
            zip(log.tolist(), pub.tolist(), data, i.tolist(), strict=True)))  # fmt: skip

    scan_mcap(path, by_topic({t: per_message(t) for t in topics}))
    counted = scan_mcap(path, by_topic({t: many(t) for t in topics}))
    assert counted.counts == contents.counts
    assert single == bulk and sum(map(len, bulk.values())) == sum(contents.counts.values())
