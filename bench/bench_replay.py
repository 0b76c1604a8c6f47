"""Replay's time per state against the compiled law's own time per call, in the same run.

Makes a 1-hour recording at 50 Hz (180,000 states): the lockstep loop in one process, through
the services' own hot paths (dp-service's ``ControllerLoop.answer_payload``, plant-service's
``kernel.lockstep_period``) and the Recorder fed each sample as Zenoh would, with what a steered
HIL run brings: a bridge status every second (as ``mavlink-bridge`` publishes them) with the
vehicle disarmed for 3 s once, an operator setpoint every 10 minutes and one reset, each
recorded on ``{ns}/controller/input`` as dp-service publishes it. The file goes to a temporary
folder (``--keep FILE.mcap`` writes it there, and reuses it on the next run if it replays
bit for bit).

Then, in alternating rounds: ``dp_service.kernel.law`` called in a tight loop on the recorded
states (the anchor: the law's time per call, the call included), and ``recordings.replay.replay``
on the file end to end (read, decode, set-up, the controller, the comparison), per state. Both
are timed in this process's CPU time (the medians' ratio is the figure; wall time, which a busy
neighbour on a shared machine moves by more than any change here, is printed beside it). Target:
replay per state at most 3x the law per call. The per-message Python path
(``replay(compiled=False)``) is timed once beside it, for comparison.

The last line is JSON for ``bench/run_all.py``.
Usage: ``.venv/bin/python bench/bench_replay.py [--rounds N] [--minutes M] [--keep FILE.mcap]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from dp_service import kernel
from dp_service.configs import load_controller_config
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.keys import Keys
from interfaces.messages import BridgeStatus, ControllerInput, Setpoint
from physics.quaternion import quat_from_euler
from physics.scenario import load_scenario
from physics.vehicle import load_vehicle
from plant_service import kernel as plant_kernel
from plant_service.integrate import MAX_STEP, PeriodStepper
from recordings.batch import decode_state_arrays
from recordings.metadata import RunFiles, build_metadata
from recordings.recorder import Recorder, RecorderConfig
from recordings.replay import format_result, replay
from runtime.wirekernel import odometry_bytes

TARGET = 3.0
RATE_HZ = 50.0


def make_recording(out: Path, minutes: float) -> int:
    """The steered lockstep run of the module docstring, ``minutes`` long; returns its states."""
    sc = dataclasses.replace(load_scenario("current"), duration=minutes * 60.0, rate_hz=RATE_HZ,
                             plant_step=MAX_STEP)  # fmt: skip
    folder = out.parent
    sc_file = folder / f"{out.stem}-scenario.toml"
    sc_file.write_text(sc.to_toml())
    keys = Keys("bench/replay")
    meta = build_metadata(RunFiles(scenario=str(sc_file)), namespace=keys.namespace,
                          mode="lockstep")  # fmt: skip
    rec = Recorder(RecorderConfig(output=out, keys=keys, metadata=meta, sim_time=True,
                                  schedule=sc.setpoints))  # fmt: skip
    rec.start()

    def feed(key: str, data: bytes) -> None:
        rec.on_sample(
            SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: data), kind=None)
        )

    loop = ControllerLoop(load_controller_config(sc.controller),
                          LoopSettings(rate_hz=sc.rate_hz, schedule=sc.setpoints))  # fmt: skip
    veh = load_vehicle(sc.vehicle)
    period = round(1e9 / sc.rate_hz)
    stepper = PeriodStepper(veh, sc.current, period / 1e9, h=sc.plant_step)
    L, K = stepper.lockstep_constants(veh.tau_min, veh.tau_max)
    x = np.concatenate([sc.eta0, sc.nu0])
    data = odometry_bytes(0, x).tobytes()
    per_second = round(sc.rate_hz)
    setpoint_every = 600 * per_second
    inputs = 0

    def apply(kind: int, payload: bytes) -> None:
        nonlocal inputs
        loop.apply_input(kind, payload)
        last = loop.last_stamp
        record = ControllerInput(
            stamp_ns=last or 0,
            after_state=last is not None,
            steps=loop.steps,
            sequence=inputs,
            kind=kind,
            payload=payload,
        )
        inputs += 1
        feed(keys.controller_input, record.to_bytes())

    n = sc.steps + 1
    for k in range(n):
        stamp = k * period
        feed(keys.state, data)
        if k % per_second == 0:  # the bridge's status, disarmed from 1000 s to 1003 s
            bs = BridgeStatus(stamp_ns=stamp, link="up", output="active",
                              armed=not 1000 * per_second <= k < 1003 * per_second)  # fmt: skip
            feed(keys.bridge_status, bs.to_bytes())
            apply(ControllerInput.BRIDGE_STATUS, bs.to_bytes())
        if k and k % setpoint_every == 0:
            j = k // setpoint_every
            q = quat_from_euler(0.0, 0.1 * j, 0.4 * j)
            sp = Setpoint(stamp_ns=stamp, eta_d=[0.3 * j, -0.2 * j, 0.5 + 0.1 * j, *q])
            feed(keys.setpoint, sp.to_bytes())
            apply(ControllerInput.SETPOINT, sp.to_bytes())
        if k == n // 2:
            feed(keys.reset, b"")
            apply(ControllerInput.RESET, b"")
        wrench = loop.answer_payload(data)
        if wrench is None:
            msg = f"the controller rejected state {k}: {loop.last_rejection}"
            raise RuntimeError(msg)
        feed(keys.wrench, wrench)
        if loop.fresh and loop.steps % 2 == 0:
            feed(keys.controller_status, loop.status_payload(0))
        r, payload = plant_kernel.lockstep_period(wrench, x, L, K, stamp, stamp + period)
        if not payload.size:
            msg = f"the plant's lockstep path refused the wrench of step {k}"
            raise RuntimeError(msg)
        x, data = r, payload.tobytes()
    rec.close()
    if rec.error is not None:
        msg = f"the recorder failed: {rec.error}"
        raise RuntimeError(msg)
    return n


def _law_per_call_us(path: Path, calls: int) -> tuple[float, float]:
    """``kernel.law`` in a tight loop on the recording's first ``calls`` states: (CPU, wall) us
    per call."""
    from recordings.mcap_scan import by_topic, scan_mcap
    from recordings.replay import recorded_setup

    payloads: list[bytes] = []
    topic = "/" + Keys("bench/replay").state
    contents = scan_mcap(path, by_topic({topic: lambda _l, _p, d, _i: payloads.append(d)}))
    cfg = recorded_setup(contents).controller
    P, off = cfg._kernel
    arrays = decode_state_arrays(payloads[:calls])
    eta_d = np.array([0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])
    X = [np.concatenate([np.zeros(18), e, v, eta_d]) for e, v in zip(arrays.eta, arrays.nu,
                                                                     strict=True)]  # fmt: skip
    law = kernel.law
    h = 1.0 / RATE_HZ
    t0, c0 = time.perf_counter(), time.process_time()
    for x in X:
        law(P, off, x, h)
    return ((time.process_time() - c0) / len(X) * 1e6, (time.perf_counter() - t0) / len(X) * 1e6)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5)")
    ap.add_argument("--minutes", type=float, default=60.0, help="recording length (default 60)")
    ap.add_argument("--keep", type=Path, help="make the recording here, or reuse it")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="dp-hil-bench-replay-") as tmp:
        path = args.keep or Path(tmp) / "steered-1h.mcap"
        reuse = path.exists()
        if reuse and not replay(path).ok:
            reuse = False
        if not reuse:
            t0 = time.perf_counter()
            states = make_recording(path, args.minutes)
            print(
                f"made {path}: {states} states at {RATE_HZ:g} Hz ({states / RATE_HZ / 60:.0f} "
                f"min) in {time.perf_counter() - t0:.1f} s, {path.stat().st_size / 1e6:.1f} MB"
            )
        res = replay(path)  # warm-up (imports, compiled code), and the check
        print(format_result(res))
        if not (res.ok and np.array_equal(res.tau_replay, res.tau_recorded)):
            print("replay differs from the recording: no figures")
            return 1
        law_us: list[float] = []
        replay_us: list[float] = []
        law_wall: list[float] = []
        replay_wall: list[float] = []
        for _ in range(args.rounds):
            cpu, wall = _law_per_call_us(path, 50_000)
            law_us.append(cpu)
            law_wall.append(wall)
            t0, c0 = time.perf_counter(), time.process_time()
            r = replay(path)
            replay_us.append((time.process_time() - c0) / r.states * 1e6)
            replay_wall.append((time.perf_counter() - t0) / r.states * 1e6)
        c0 = time.process_time()
        slow = replay(path, compiled=False)
        python_us = (time.process_time() - c0) / slow.states * 1e6
        same = (np.array_equal(slow.tau_replay, res.tau_replay)
                and np.array_equal(slow.stamps_ns, res.stamps_ns))  # fmt: skip
    law_med, replay_med = statistics.median(law_us), statistics.median(replay_us)
    ratio = replay_med / law_med
    print("CPU time of this process (wall time, which the neighbours' load moves, in brackets)")
    print(
        f"compiled law per call (tight loop): {law_med:.2f} us (rounds "
        f"{', '.join(f'{v:.2f}' for v in law_us)}) [{statistics.median(law_wall):.2f} us]"
    )
    print(
        f"replay per state, end to end:       {replay_med:.2f} us (rounds "
        f"{', '.join(f'{v:.2f}' for v in replay_us)}) [{statistics.median(replay_wall):.2f} "
        f"us, ratio {statistics.median(replay_wall) / statistics.median(law_wall):.2f}]; "
        f"{res.states} states, "
        f"{res.compiled_runs} compiled runs, {res.interpreted} states through "
        "ControllerLoop.answer"
    )
    print(
        f"per-message Python path:            {python_us:.2f} us per state "
        f"({python_us / law_med:.1f}x the law; same wrenches: {same})"
    )
    verdict = "pass" if ratio <= TARGET else "FAIL"
    print(f"replay / law = {ratio:.2f} (target <= {TARGET:g}): {verdict}")
    row = {"figure": "replay time per state", "anchor": "compiled law per call",
           "value": round(replay_med, 3), "ratio": round(ratio, 3), "target": TARGET,
           "pass": bool(ratio <= TARGET and same)}  # fmt: skip
    print(json.dumps({"rows": [row]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
