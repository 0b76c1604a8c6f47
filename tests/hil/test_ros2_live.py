"""Live on rmw_zenoh: a subscriber written here from rmw_zenoh's docs/design.md alone (the key
layout, the attachment, the graph tokens), not from interfaces.ros2, receives a lockstep run of
plant-service and dp-service started with ``--ros2``; the key and name rules also agree with a
second implementation (pamoja-ros2)."""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import xxhash
from support import Net, Service

from interfaces.messages import VehicleState
from interfaces.ros2 import TYPE_HASHES, dds_type_name, mangle, topic_key
from physics.scenario import scenario_path

pytestmark = pytest.mark.integration

DOMAIN = 7
STEPS = 150
PERIOD_NS = 10_000_000
ODOMETRY = "nav_msgs::msg::dds_::Odometry_"
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
WRENCH = "geometry_msgs::msg::dds_::WrenchStamped_"
WRENCH_HASH = "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"
# design.md: int64 sequence number, int64 source timestamp (ns since the epoch), both
# little-endian, one byte of GID length (16), the 16-byte GID
ATTACHMENT = struct.Struct("<qqB16s")


class _States:
    """What a ROS 2 subscription on rmw_zenoh takes: a sample with a valid attachment."""

    def __init__(self) -> None:
        self.got: list[tuple[int, int, bytes, bytes]] = []
        self.no_attachment = 0
        self.done = threading.Event()

    def __call__(self, sample: Any) -> None:
        att = sample.attachment
        if att is None or len(att.to_bytes()) != ATTACHMENT.size:
            self.no_attachment += 1  # rmw_zenoh cannot take it
            return
        seq, ts, n, gid = ATTACHMENT.unpack(att.to_bytes())
        assert n == 16
        self.got.append((seq, ts, gid, sample.payload.to_bytes()))
        if len(self.got) >= STEPS + 1:
            self.done.set()


def _parse_token(key: str) -> dict[str, str]:
    """design.md's token layout, field by field."""
    parts = key.split("/")
    assert parts[0] == "@ros2_lv", key
    names = ["domain", "zid", "node_id", "entity_id", "kind", "enclave", "namespace", "node"]
    if parts[5] != "NN":
        names += ["topic", "type", "hash", "qos"]
    assert len(parts) == len(names) + 1, key
    return dict(zip(names, parts[1:], strict=True))


def test_a_ros2_node_on_rmw_zenoh_receives_every_state_in_order(
    net: Net, session: Any, spawn: Callable[..., Service], tmp_path: Path
) -> None:
    """dp-service takes the domain from its scenario's ``[ros2]`` table; plant-service from
    ``--ros2 DOMAIN``, over a table that names another: both must end up in DOMAIN."""
    ns = net.keys.namespace
    states = _States()
    key = f"{DOMAIN}/{ns}/state/{ODOMETRY}/{ODOMETRY_HASH}"
    sub = session.declare_subscriber(key, states)
    tokens: dict[str, bool] = {}
    lv = session.liveliness().declare_subscriber(
        "@ros2_lv/**", lambda s: tokens.__setitem__(str(s.key_expr), True), history=True
    )
    t0 = time.time_ns()
    scenarios = {}
    for name, domain in (("dp", DOMAIN), ("plant", DOMAIN + 1)):
        scenarios[name] = tmp_path / f"{name}.toml"
        scenarios[name].write_text(
            f"{scenario_path('pitch90').read_text()}\n[ros2]\ndomain_id = {domain}\n"
        )
    spawn("dp_service", *net.service_args(), "--scenario", str(scenarios["dp"]),
          "--status-rate", "0")  # fmt: skip
    plant = spawn("plant_service", *net.service_args(), "--scenario", str(scenarios["plant"]),
                  "--ros2", str(DOMAIN), "--mode", "lockstep", "--steps", str(STEPS),
                  "--summary", str(tmp_path / "plant.json"))  # fmt: skip
    assert plant.wait(120) == 0, plant.log()
    assert states.done.wait(30), f"{len(states.got)} states on {key}"
    graph = [_parse_token(k) for k in tokens]
    fig = json.loads((tmp_path / "plant.json").read_text())
    sub.undeclare()
    lv.undeclare()

    assert states.no_attachment == 0
    # each service took its peer's mirrored samples for what they are: one wrench per state,
    # none from a second source
    assert (fig["wrenches"], fig["stale_wrenches"], fig["wrench_sources"]["refused"]) == (
        STEPS, 0, 0), fig  # fmt: skip
    seqs = [s for s, _, _, _ in states.got]
    assert seqs == list(range(1, len(seqs) + 1))  # in order, none lost, from 1
    stamps = [VehicleState.from_bytes(p).stamp_ns for _, _, _, p in states.got]
    assert sorted(set(stamps)) == [k * PERIOD_NS for k in range(STEPS + 1)]
    assert stamps == sorted(stamps)
    source_ts = [ts for _, ts, _, _ in states.got]
    assert source_ts == sorted(source_ts) and t0 <= source_ts[0] <= time.time_ns()
    assert len({g for _, _, g, _ in states.got}) == 1  # one publisher
    mangled_ns = "%" + ns.replace("/", "%")
    qos = "::,10:,:,:,,"  # reliable, volatile, keep last 10
    # whose GID is rmw_zenoh's (liveliness_utils.cpp, Entity::Entity): XXH3-128 of its token,
    # low 64 bits then high 64 bits, little-endian
    tail = f"/plant_service/{mangled_ns}%state/{ODOMETRY}/{ODOMETRY_HASH}/{qos}"
    (state_token,) = [k for k in tokens if "/MP/" in k and k.endswith(tail)]
    low_high = xxhash.xxh3_128_intdigest(state_token.encode()).to_bytes(16, "little")
    assert states.got[0][2] == low_high

    # the graph: two nodes in the namespace, their publishers and subscriptions with type,
    # hash and QoS
    assert {(t["kind"], t["node"]) for t in graph if t["kind"] == "NN"} == {
        ("NN", "plant_service"), ("NN", "dp_service")}  # fmt: skip
    for t in graph:
        assert (t["domain"], t["enclave"], t["namespace"]) == (str(DOMAIN), "%", mangled_ns)
        assert int(t["zid"], 16) > 0 and int(t["node_id"]) >= 0 and int(t["entity_id"]) >= 0
    ends = {(t["kind"], t["node"], t["topic"], t["type"], t["hash"], t["qos"])
            for t in graph if t["kind"] != "NN"}  # fmt: skip
    for want in (
        ("MP", "plant_service", f"{mangled_ns}%state", ODOMETRY, ODOMETRY_HASH, qos),
        ("MS", "dp_service", f"{mangled_ns}%state", ODOMETRY, ODOMETRY_HASH, qos),
        ("MP", "dp_service", f"{mangled_ns}%wrench", WRENCH, WRENCH_HASH, qos),
        ("MS", "plant_service", f"{mangled_ns}%wrench", WRENCH, WRENCH_HASH, qos),
    ):
        assert want in ends, sorted(ends)


@pytest.mark.parametrize("ns", ["hil/bluerov2", "a/b_c/d1"])
@pytest.mark.parametrize("ros_type", sorted(TYPE_HASHES))
def test_keys_agree_with_pamoja_ros2(ns: str, ros_type: str) -> None:
    ros2 = pytest.importorskip("pamoja.ros2")
    key = f"{ns}/state"
    assert topic_key(DOMAIN, key, ros_type, TYPE_HASHES[ros_type]) == ros2.entity_key(
        DOMAIN, "/" + key, ros_type, TYPE_HASHES[ros_type]
    )
    assert dds_type_name(ros_type) == ros2.dds_type_name(ros_type)
    assert mangle("/" + key) == ros2.percent_mangle("/" + key)
