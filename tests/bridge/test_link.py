"""bridge.link: the MAVLink transport (on loopback UDP)."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from ardusub_sim.vehicle import free_udp_port
from bridge.config import BridgeConfig, config_from_dict
from bridge.link import STALL_S, MavlinkLink, mavutil_v2
from runtime.clock import ManualClock


@pytest.fixture(scope="module")
def cfg() -> BridgeConfig:
    return config_from_dict({})


def test_the_link_drops_what_queued_while_the_process_stalled(cfg: BridgeConfig) -> None:
    port = free_udp_port()
    clock = ManualClock(10**12)
    link = MavlinkLink(dataclasses.replace(cfg.mavlink, connection=f"udpin:127.0.0.1:{port}"),
                       clock=clock)  # fmt: skip
    vehicle = mavutil_v2().mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    try:

        def send(n: int) -> None:
            for k in range(n):
                vehicle.mav.statustext_send(6, f"m{k}".encode())

        def take(expect: int) -> list[Any]:
            got: list[Any] = []
            for _ in range(50):  # datagrams on loopback: in a few receives at most
                got += link.receive(0.02)
                if len(got) >= expect:
                    break
            return got

        send(3)
        assert [m.text for m in take(3)] == ["m0", "m1", "m2"]
        send(5)  # on loopback, queued in the link's socket by the time sendto returns
        clock.advance(int((STALL_S + 0.1) * 1e9))  # the receive thread did not run meanwhile
        assert link.receive(0.02) == []
        assert (link.stalls, link.dropped_after_stall) == (1, 5)
        send(2)
        assert [m.text for m in take(2)] == ["m0", "m1"]  # afterwards, as before
        assert link.stalls == 1
    finally:
        vehicle.close()
        link.close()
