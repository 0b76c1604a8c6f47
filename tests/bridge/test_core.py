"""bridge.core: the link and output state machine (time passed in, no I/O)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from bridge.config import BridgeConfig, config_from_dict
from bridge.core import BridgeCore, LinkState, OutputState, Reason, VehicleHeartbeat
from bridge.mappers import (
    PilotMapper,
    make_mapper,
)
from interfaces.messages import BridgeStatus, ThrusterCommand

MS = 1_000_000  # ns


@pytest.fixture(scope="module")
def cfg() -> BridgeConfig:
    return config_from_dict({})


@pytest.fixture(scope="module")
def pilot(cfg: BridgeConfig) -> PilotMapper:
    m = make_mapper(cfg.vehicle, cfg.output)
    assert isinstance(m, PilotMapper)
    return m


# --- the core -------------------------------------------------------------------------------------

HB = VehicleHeartbeat(system=1, component=1, mav_type=12, autopilot=3, base_mode=129,
                      custom_mode=19, system_status=4)  # fmt: skip


def _core(cfg: BridgeConfig, pilot: PilotMapper, *, dry_run: bool = False) -> BridgeCore:
    return BridgeCore(mapper=pilot, output=cfg.output, heartbeat_timeout=3.0, flight_mode=19,
                      dry_run=dry_run)  # fmt: skip


def _run(core: BridgeCore, t: int, t_end: int) -> list[tuple[int, Any]]:
    """Tick ``core`` at each of its deadlines from ``t`` up to ``t_end`` (ns): (time, step)."""
    out = []
    while (t := core.deadline(t)) <= t_end:
        out.append((t, core.tick(t)))
    return out


def _serving(cfg: BridgeConfig, pilot: PilotMapper, **kw: Any) -> BridgeCore:
    core = _core(cfg, pilot, **kw)
    core.on_heartbeat(HB, 0)
    core.set_ready(0)
    core.on_controller(True, 0)
    return core


def test_start_up_sequence(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _core(cfg, pilot)
    assert (core.output, core.reason) == (OutputState.STOPPED, Reason.NO_LINK)
    assert core.tick(0).send == ()  # nothing to a vehicle not heard yet
    s = core.on_heartbeat(HB, 10 * MS)
    assert (core.link, core.output, core.reason) == (LinkState.UP, OutputState.NEUTRAL,
                                                     Reason.STARTING)  # fmt: skip
    assert s.send == pilot.neutral().messages and s.status_changed
    assert s.publish is not None and s.publish.force.tolist() == [0.0] * 8
    assert not core.publishing_states
    core.set_ready(12 * MS)
    assert (core.reason, core.publishing_states) == (Reason.NO_CONTROLLER, True)
    core.on_controller(True, 13 * MS)
    assert core.reason is Reason.NO_WRENCH
    cmd = pilot.command(np.array([10.0, 0, 0, 0, 0, 0]))
    s = core.on_wrench(7, cmd, 14 * MS)
    assert core.output is OutputState.ACTIVE
    assert s.send == cmd.messages and s.status_changed
    assert isinstance(s.publish, ThrusterCommand)
    assert (s.publish.stamp_ns, s.publish.dry_run) == (7, False)
    assert s.publish.tau_requested.tolist() == [10.0, 0, 0, 0, 0, 0]
    assert core.commands_sent == 2  # neutral when the link came up, then this one


def test_the_stream_keeps_its_rate_with_or_without_wrenches(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = _serving(cfg, pilot)
    steps = _run(core, 0, 1000 * MS)  # 1 s without a wrench
    assert [t // MS for t, s in steps if s.send] == list(range(20, 1001, 20))
    assert all(s.send == pilot.neutral().messages for _, s in steps if s.send)
    # 50 Hz of neutral: the pilot-input failsafe stays quiet
    cmd = pilot.command(np.array([0.0, 0, 5.0, 0, 0, 0]))
    assert core.on_wrench(1, cmd, 1000 * MS).send == cmd.messages
    assert core.tick(1020 * MS).send == ()  # the next wrench is due now: not yet re-sent
    assert core.deadline(1020 * MS) == 1030 * MS
    s = core.tick(1030 * MS)
    assert s.send == cmd.messages and s.publish is None  # half a period late: re-sent, not
    assert core.tick(1040 * MS).send == ()  # re-recorded; then at the stream's rate again
    assert core.tick(1050 * MS).send == cmd.messages


def test_a_bunched_stream_goes_out_at_most_every_half_period_newest_first(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = _serving(cfg, pilot)
    cmds = [pilot.command(np.array([float(k + 1), 0, 0, 0, 0, 0])) for k in range(5)]
    first = core.on_wrench(1, cmds[0], 100 * MS)
    assert first.send == cmds[0].messages
    # four more within 4 ms (a starved process on the way let them queue): none goes out now
    held = [core.on_wrench(k + 1, cmds[k], (100 + k) * MS) for k in range(1, 5)]
    assert all(s.send == () and s.publish is None for s in held) and core.holding
    assert core.deadline(104 * MS) == 110 * MS  # half a period after the last send
    assert core.tick(109 * MS).send == ()
    s = core.tick(110 * MS)
    assert s.send == cmds[4].messages and core.commands_sent == 3  # neutral, first, newest
    assert s.publish is not None and (s.publish.stamp_ns, s.publish.tau_requested[0]) == (5, 5.0)
    assert not core.holding and core.tick(130 * MS).send == ()  # then as after a wrench:
    assert core.tick(140 * MS).send == cmds[4].messages  # re-sent half a period late
    # a held wrench is dropped, not sent, when the output leaves active first
    core.on_wrench(6, cmds[0], 112 * MS)
    assert core.holding
    gone = core.on_controller(False, 113 * MS)
    assert gone.send == pilot.neutral().messages and not core.holding
    assert all(step.send != cmds[0].messages for _, step in _run(core, 113 * MS, 300 * MS))


def test_wrench_timeout_gives_neutral_at_once(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(1, cmd, 100 * MS)
    resent = [(t, s) for t, s in _run(core, 100 * MS, 340 * MS) if s.send]
    # re-sent at 50 Hz from half a period after the next wrench was due
    assert [t // MS for t, s in resent] == list(range(130, 341, 20))
    assert all(s.send == cmd.messages for _, s in resent)
    assert core.deadline(345 * MS) == 350 * MS and core.tick(350 * MS).send == cmd.messages
    assert core.deadline(350 * MS) == 350 * MS + 1  # then the timeout, to the ns
    s = core.tick(350 * MS + 1)
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.WRENCH_TIMEOUT)
    assert s.send == pilot.neutral().messages and s.status_changed
    assert s.publish is not None and s.publish.pwm.tolist() == [1500.0] * 8
    s = core.on_wrench(2, cmd, 400 * MS)  # the controller is back
    assert core.output is OutputState.ACTIVE and s.send == cmd.messages


def test_controller_gone_gives_neutral_at_once_and_drops_its_wrench(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(1, cmd, 100 * MS)
    s = core.on_controller(False, 105 * MS)
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.CONTROLLER_GONE)
    assert s.send == pilot.neutral().messages and s.publish is not None
    s = core.on_wrench(2, cmd, 106 * MS)  # a straggler from the dead controller
    assert s.send == () and core.rejects.count("no_controller_token") == 1
    core.on_controller(True, 110 * MS)
    assert core.reason is Reason.NO_WRENCH  # the old wrench does not come back


def test_lost_heartbeat_stops_sending_until_the_link_is_back(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(1, cmd, 0)
    steps = _run(core, 0, 3000 * MS)  # re-sent, then neutral after the wrench timeout
    assert sum(bool(s.send) for _, s in steps) == 150
    assert core.deadline(3000 * MS) == 3000 * MS + 1  # the heartbeat timeout, to the ns
    s = core.tick(3000 * MS + 1)
    assert (core.link, core.output, core.reason) == (LinkState.LOST, OutputState.STOPPED,
                                                     Reason.LINK_LOST)  # fmt: skip
    assert s.send == () and s.status_changed and core.link_losses == 1
    assert core.tick(3100 * MS).send == () and core.on_wrench(2, cmd, 3100 * MS).send == ()
    assert not core.publishing_states
    s = core.on_heartbeat(HB, 5000 * MS)
    assert core.link is LinkState.UP
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.WRENCH_TIMEOUT)
    assert s.send == pilot.neutral().messages


def test_dry_run_decides_and_records_but_sends_nothing(cfg: BridgeConfig,
                                                       pilot: PilotMapper) -> None:  # fmt: skip
    core = _serving(cfg, pilot, dry_run=True)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    s = core.on_wrench(3, cmd, 10 * MS)
    assert s.send == () and s.publish is not None and s.publish.dry_run
    assert core.tick(40 * MS).send == ()
    assert core.commands_sent == 0 and core.output is OutputState.ACTIVE
    assert core.status(50 * MS).dry_run


def test_shutdown_sends_neutral_once_then_nothing(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    core.on_wrench(1, pilot.command(np.array([15.0, 0, 0, 0, 0, 0])), 0)
    s = core.shutdown(5 * MS)
    assert s.send == pilot.neutral().messages and s.publish is not None
    assert (core.output, core.reason) == (OutputState.STOPPED, Reason.SHUTDOWN)
    assert core.tick(100 * MS).send == ()
    assert not core.publishing_states


def test_leaving_the_flight_mode_gives_neutral_until_it_is_back(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = BridgeCore(mapper=pilot, output=cfg.output, heartbeat_timeout=3.0, flight_mode=19,
                      dry_run=False, require_mode=True)  # fmt: skip
    core.on_heartbeat(HB, 0)
    core.set_ready(0)
    core.on_controller(True, 0)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    assert core.on_wrench(1, cmd, 1 * MS).send == cmd.messages
    s = core.on_heartbeat(dataclasses.replace(HB, custom_mode=0), 2 * MS)  # someone: STABILIZE
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.WRONG_MODE)
    assert s.send == pilot.neutral().messages and not core.status(2 * MS).mode_ok
    assert core.on_wrench(2, cmd, 3 * MS).send == ()
    core.on_heartbeat(HB, 4 * MS)
    assert core.on_wrench(3, cmd, 5 * MS).send == cmd.messages


def test_a_wrench_older_than_the_last_is_dropped(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    a = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    b = pilot.command(np.array([-15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(20, a, 0)
    assert core.on_wrench(10, b, 10 * MS).send == ()
    assert core.rejects.count("stale_wrench") == 1
    assert core.on_wrench(20, b, 20 * MS).send == b.messages  # the same stamp again is fine


def test_a_wrench_for_an_old_state_is_dropped(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    """Wrenches that waited (a stopped bridge, a full buffer) must not drive the vehicle."""
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.note_state(1000 * MS, 0)  # stamps: the autopilot's clock; times: ours
    assert core.on_wrench(1000 * MS, cmd, 3 * MS).send == cmd.messages  # answers the newest
    core.note_state(2000 * MS, 1000 * MS)
    # 1 s behind the newest state (more than the 0.25 s wrench timeout): dropped
    assert core.on_wrench(1020 * MS, cmd, 1001 * MS).send == ()
    assert core.on_wrench(1760 * MS, cmd, 1002 * MS).send == cmd.messages  # 0.24 s behind: kept
    # no state went out for longer than the timeout (this process was stopped): a wrench for
    # the last one (or an older) is for an old state, whatever its own stamp says
    assert core.on_wrench(2000 * MS, cmd, 1251 * MS).send == ()
    assert core.rejects.count("wrench_for_old_state") == 2
    core.note_state(2300 * MS, 1300 * MS)
    assert core.on_wrench(2300 * MS, cmd, 1302 * MS).send == cmd.messages
    assert core.rejects.count("stale_wrench") == 0


def test_status_reports_link_vehicle_and_counters(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    core.on_wrench(1, pilot.command(np.array([1.0, 0, 0, 0, 0, 0])), 10 * MS)
    core.rejects.add("truncated")
    core.note_state(123, 200 * MS)
    st_ = core.status(260 * MS)
    assert (st_.link, st_.output, st_.reason) == ("up", "active", "")
    assert (st_.vehicle_system, st_.armed, st_.custom_mode, st_.mode_ok) == (1, True, 19, True)
    assert (st_.heartbeat_age, st_.wrench_age) == (0.26, 0.25)
    assert (st_.states_published, st_.rejected_total, st_.reject_reasons) == (1, 1, ("truncated",))
    assert BridgeStatus.from_bytes(st_.to_bytes()) == st_
