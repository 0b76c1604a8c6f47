"""bridge.service: the Zenoh shell in process with a fake MAVLink link."""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from support import deadline

from ardusub_sim import firmware as fw
from bridge.config import BridgeConfig, config_from_dict
from bridge.link import mavutil_v2
from bridge.mappers import (
    ManualControlOut,
)
from bridge.service import BridgeService, status_key
from interfaces.keys import Keys, Role
from interfaces.messages import BridgeStatus, ThrusterCommand, Wrench
from runtime.session import SessionSettings, free_tcp_port, zenoh_config


@pytest.fixture(scope="module")
def cfg() -> BridgeConfig:
    return config_from_dict({})


# --- the shell: Zenoh in process, a fake MAVLink link ---------------------------------------------


class FakeLink:
    """A vehicle that answers heartbeats and commands; records what the bridge sends."""

    def __init__(self) -> None:
        self.mav = mavutil_v2().mavlink
        self._encoder = self.mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self._parser = self.mav.MAVLink(None)
        self.inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.actuators: list[tuple[Any, ...]] = []
        self.commands: list[int] = []
        self.sent = threading.Event()
        self.custom_mode = 19
        self.base_mode = 1
        self.params = fw.default_params(fw.Generation.V4_6) | {"JS_GAIN_DEFAULT": 1.0}

    def vehicle_message(self, msg: Any) -> Any:
        """``msg`` as it arrives from system 1, component 1 (packed and parsed)."""
        m = self._parser.parse_char(msg.pack(self._encoder))
        assert m is not None
        return m

    def heartbeat(self) -> None:
        self.inbox.put(
            self.vehicle_message(
                self.mav.MAVLink_heartbeat_message(12, 3, self.base_mode, self.custom_mode, 4, 3)
            )
        )
        self.inbox.put(
            self.vehicle_message(
                self.mav.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            )
        )

    def receive(self, timeout: float) -> list[Any]:
        try:
            out = [self.inbox.get(timeout=timeout)]
        except queue.Empty:
            return []
        while not self.inbox.empty():
            out.append(self.inbox.get())
        return out

    def send_heartbeat(self) -> None:
        self.heartbeat()  # every GCS heartbeat is answered: the link stays up

    def send_actuators(self, target: tuple[int, int], messages: Any) -> None:
        self.actuators.append(tuple(messages))
        self.sent.set()

    def send_command(self, target: tuple[int, int], command: int, params: Any,
                     confirmation: int) -> None:  # fmt: skip
        self.commands.append(command)
        self.inbox.put(
            self.vehicle_message(self.mav.MAVLink_command_ack_message(command, 0, 0, 0, 255, 190))
        )
        if command == 512:  # REQUEST_MESSAGE AUTOPILOT_VERSION
            self.inbox.put(
                self.vehicle_message(
                    self.mav.MAVLink_autopilot_version_message(
                        0,
                        fw.flight_sw_version(fw.Generation.V4_6),
                        0,
                        0,
                        0,
                        b"\0" * 8,
                        b"\0" * 8,
                        b"\0" * 8,
                        0,
                        0,
                        0,
                    )
                )
            )

    def send_param_request(self, target: tuple[int, int], name: str) -> None:
        if name in self.params:
            self.inbox.put(
                self.vehicle_message(
                    self.mav.MAVLink_param_value_message(
                        name.encode(), self.params[name], 9, len(self.params), 0
                    )
                )
            )

    def close(self) -> None:
        pass


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[Any, Any, Keys]]:
    import zenoh

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = Keys(f"test/t{uuid.uuid4().hex[:10]}")
    with zenoh.open(zenoh_config(SessionSettings(listen=(ep,)))) as a, \
            zenoh.open(zenoh_config(SessionSettings(connect=(ep,)))) as b:  # fmt: skip
        yield a, b, keys


def _until(q: queue.SimpleQueue[Any], pred: Any, timeout: float = 10.0) -> Any:
    """The first item of ``q`` satisfying ``pred``; queue.Empty after ``deadline(timeout)`` s in
    all."""
    end = time.monotonic() + deadline(timeout)
    while True:
        item = q.get(timeout=max(end - time.monotonic(), 0.001))
        if pred(item):
            return item


def test_service_rejects_bad_wrenches_counts_them_and_keeps_serving(
    cfg: BridgeConfig, zenoh_pair: tuple[Any, Any, Keys]
) -> None:
    ses_bridge, ses_test, keys = zenoh_pair
    link = FakeLink()
    bridge_cfg = dataclasses.replace(cfg, keys=keys, status_rate_hz=20.0)
    svc = BridgeService(bridge_cfg, ses_bridge, link=link)
    records: queue.SimpleQueue[ThrusterCommand] = queue.SimpleQueue()
    statuses: queue.SimpleQueue[BridgeStatus] = queue.SimpleQueue()
    subs = [ses_test.declare_subscriber(keys.thrusters, lambda s: records.put(
                ThrusterCommand.from_bytes(bytes(s.payload)))),
            ses_test.declare_subscriber(status_key(keys), lambda s: statuses.put(
                BridgeStatus.from_bytes(bytes(s.payload))))]  # fmt: skip
    token = ses_test.liveliness().declare_token(keys.alive(Role.CONTROLLER))
    stop = threading.Event()
    result: list[int] = []
    runner = threading.Thread(target=lambda: result.append(svc.run(stop)))
    link.heartbeat()
    runner.start()
    try:
        _until(statuses, lambda st_: st_.reason == "no_wrench")  # ready, controller seen
        assert link.commands == [512, 511, 511, 511]  # version, message intervals; no --arm
        good = Wrench(stamp_ns=5, tau=[12.0, 0, 0, 0, 0, 0]).to_bytes()
        bad_string = good.replace(b"base_link_frd", b"base_link_fr\xff")
        for n, bad in enumerate((b"\x00\x01\x00\x00", good[:-3], bad_string), start=1):
            ses_test.put(keys.wrench, bad)  # one at a time: the newest wrench wins
            _until(statuses, lambda st_, n=n: st_.rejected_total == n)
        ses_test.put(keys.wrench, good)
        rec = _until(records, lambda r: r.stamp_ns == 5)
        assert rec.tau_requested.tolist() == [12.0, 0, 0, 0, 0, 0] and not rec.dry_run
        expected = svc.mapper.command(np.array([12.0, 0, 0, 0, 0, 0]))
        assert expected.messages in link.actuators
        (mc,) = expected.messages  # 4.6: pitch and roll in MANUAL_CONTROL s, t
        assert isinstance(mc, ManualControlOut) and mc.extensions == 3
        st_ = _until(statuses, lambda st_: st_.output == "active")
        assert dict(zip(st_.reject_reasons, st_.reject_counts, strict=True)) == {
            "bad_string": 1,
            "truncated": 2,
        }
        assert runner.is_alive()
    finally:
        stop.set()
        runner.join(10)
        token.undeclare()
        for s in subs:
            s.undeclare()
    assert result == [0]
    assert link.actuators[-1] == svc.mapper.neutral().messages
    assert svc.preflight is not None and svc.preflight.ok
