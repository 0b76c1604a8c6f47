"""The recorder process: every sample as published, read back by independent readers; SIGKILL,
SIGINT/SIGTERM, and files it cannot write."""

from __future__ import annotations

import os
import queue
import re
import resource
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import Alive, Net

from interfaces.messages import ControllerStatus, Setpoint, ThrusterCommand, VehicleState, Wrench
from physics.quaternion import quat_from_euler
from recordings.channels import QOS_RELIABLE, QOS_TRANSIENT_LOCAL, RAW_SAMPLE, TYPE_HASHES
from recordings.recorder import RecorderConfig, default_output

pytestmark = pytest.mark.integration

NS_PER_S = 1_000_000_000


class Recorder:
    """``python -m recordings.recorder`` with its output read line by line (events, no sleeps)."""

    def __init__(self, args: list[str], preexec: Callable[[], None] | None = None) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "recordings.recorder", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            stdin=subprocess.DEVNULL,
            env=env,
            preexec_fn=preexec,
        )
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.log: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.log.append(line)
            self.lines.put(line)

    def wait_line(self, pred: Callable[[str], bool], timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                msg = f"no such recorder line within {timeout} s; log:\n{''.join(self.log)}"
                raise TimeoutError(msg)
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if pred(line):
                return line

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


@pytest.fixture
def recorders() -> Iterator[Callable[..., Recorder]]:
    started: list[Recorder] = []

    def start(*args: str, preexec: Callable[[], None] | None = None) -> Recorder:
        r = Recorder(list(args), preexec)
        started.append(r)
        return r

    yield start
    for r in started:
        r.close()


def _pub(session: Any, key: str) -> Any:
    import zenoh

    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def _state(k: int) -> VehicleState:
    q = quat_from_euler(0.01 * k, -0.02 * k, 0.03 * k)
    return VehicleState(
        stamp_ns=k * 10_000_000 + 7,
        eta=[0.1 * k, -0.2 * k, 1.5, *q],
        nu=[0.01 * k, 0.02, -0.03, 0.1, -0.2, 0.3 * k],
    )


def _ns_of(stamp: Any) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def test_each_sample_is_stored_as_received_and_decodes_independently(
    tmp_path: Path,
    net: Net,
    session: Any,
    alive: Alive,
    recorders: Callable[..., Recorder],
    read_mcap: Any,
    read_node: Any,
    read_rosbags: Any,
) -> None:
    out = tmp_path / "run.mcap"
    rec = recorders("-o", str(out), *net.service_args(), "--scenario", "pitch90")
    alive.wait("recorder")
    keys = net.keys
    states = [_state(k) for k in range(20)]
    wrenches = [
        Wrench(stamp_ns=s.stamp_ns, tau=np.arange(6.0) * (k + 1) - 3.5)
        for k, s in enumerate(states)
    ]
    sp = Setpoint(stamp_ns=123_456_789_012, eta_d=[1.0, 2.0, 3.0, *quat_from_euler(0, 0.5, 1.0)])
    status = ControllerStatus(
        stamp_ns=states[3].stamp_ns,
        z1=np.arange(6.0),
        z2=-np.arange(6.0),
        lyapunov_v=1.25,
        eta_e=0.75,
        theta_hat=np.linspace(0, 1, 12),
        tau_d_hat=np.ones(6) * 0.5,
        tau_unsaturated=np.arange(6.0) * 10,
        saturated=(True, False, False, True, False, False),
        projected=True,
        adaptation_frozen=(False,) * 5 + (True,),
        singular=False,
        compute_time_ns=17_000,
        steps=4,
        rejected_total=3,
        reject_reasons=("bad_header", "truncated"),
        reject_counts=(1, 2),
        has_setpoint=True,
    )
    thr = ThrusterCommand(
        stamp_ns=5,
        force=np.arange(8.0) - 4,
        pwm=np.full(8, 1500.0) + np.arange(8),
        tau_requested=np.ones(6),
        tau_achieved=np.ones(6) * 0.9,
        saturated=(False,) * 7 + (True,),
        dry_run=True,
    )
    raw = b"\x01\x02not cdr\xff"
    p_state, p_wrench = _pub(session, keys.state), _pub(session, keys.wrench)
    t_before = time.time_ns()
    for st, w in zip(states, wrenches, strict=True):
        p_state.put(st.to_bytes())
        p_wrench.put(w.to_bytes())
    _pub(session, keys.setpoint).put(sp.to_bytes())
    _pub(session, keys.controller_status).put(status.to_bytes())
    _pub(session, keys.thrusters).put(thr.to_bytes())
    _pub(session, f"{keys.namespace}/custom/blob").put(raw)
    session.put(keys.reset, b"")
    rec.wait_line(lambda s: "recording /" + keys.namespace + "/controller/reset" in s)
    t_after = time.time_ns()
    rec.proc.send_signal(signal.SIGINT)
    assert rec.proc.wait(30) == 0, "".join(rec.log)

    d = read_mcap(out)
    assert d.complete
    ns = "/" + keys.namespace
    # one channel per key, ros2msg schemas with the full text, cdr; raw for unknown keys
    for key, cls in (
        (keys.state, VehicleState),
        (keys.wrench, Wrench),
        (keys.setpoint, Setpoint),
        (keys.controller_status, ControllerStatus),
        (keys.thrusters, ThrusterCommand),
    ):
        ch = d.channels["/" + key]
        assert ch.message_encoding == "cdr" and ch.metadata == {
            "zenoh_key": key,
            "offered_qos_profiles": QOS_RELIABLE,
            "topic_type_hash": TYPE_HASHES[cls.ros_type],
        }
        sc = d.schemas[cls.ros_type]
        assert (sc.encoding, sc.data.decode()) == ("ros2msg", cls.schema_text)
    # a key of unknown type: its payload wrapped in a RawSample, with the key
    assert d.channels[ns + "/custom/blob"].message_encoding == "cdr"
    assert d.schemas["dp_hil_msgs/msg/RawSample"].data.decode() == RAW_SAMPLE.schema_text
    blob = d.on(ns + "/custom/blob")[0][2]
    assert (blob.key, bytes(blob.payload)) == (f"{keys.namespace}/custom/blob", raw)
    assert len(d.on(ns + "/controller/reset")) == 1

    # rosbags opens the file as it is: every channel typed, every message read (conftest)
    rb = read_rosbags(out)
    assert set(rb.types) == set(d.channels) and len(rb.messages) == len(d.messages)
    assert rb.types[ns + "/alive"] == "dp_hil_msgs/msg/LivelinessEvent"
    ((_, rb_blob),) = rb.on(ns + "/custom/blob")
    assert (rb_blob.key, bytes(rb_blob.payload)) == (f"{keys.namespace}/custom/blob", raw)
    assert rb.qos["/tf_static"][0].durability.name == "TRANSIENT_LOCAL"
    assert {q[0].durability.name for t, q in rb.qos.items() if t != "/tf_static"} == {"VOLATILE"}

    got = d.on(ns + "/state")
    assert len(got) == 20
    for st, (log_t, pub_t, m) in zip(states, got, strict=True):
        assert t_before <= log_t <= t_after  # receive time, wall clock ns
        assert pub_t == st.stamp_ns == _ns_of(m.header.stamp)
        assert (m.header.frame_id, m.child_frame_id) == ("ned", "base_link_frd")
        p, o = m.pose.pose.position, m.pose.pose.orientation
        assert [p.x, p.y, p.z, o.w, o.x, o.y, o.z] == st.eta.tolist()
        tw = m.twist.twist
        assert [
            tw.linear.x,
            tw.linear.y,
            tw.linear.z,
            tw.angular.x,
            tw.angular.y,
            tw.angular.z,
        ] == st.nu.tolist()
    for w, (_, pub_t, m) in zip(wrenches, d.on(ns + "/wrench"), strict=True):
        assert pub_t == w.stamp_ns and m.header.frame_id == "base_link_frd"
        f, t = m.wrench.force, m.wrench.torque
        assert [f.x, f.y, f.z, t.x, t.y, t.z] == w.tau.tolist()
    ((_, pub_t, m),) = d.on(ns + "/setpoint")
    assert pub_t == sp.stamp_ns
    p, o = m.pose.position, m.pose.orientation
    assert [p.x, p.y, p.z, o.w, o.x, o.y, o.z] == sp.eta_d.tolist()
    ((_, _, m),) = d.on(ns + "/controller/status")
    assert list(m.z1) == status.z1.tolist() and list(m.theta_hat) == status.theta_hat.tolist()
    assert (m.lyapunov_v, m.eta_e, m.steps, m.rejected_total) == (1.25, 0.75, 4, 3)
    assert list(m.saturated) == list(status.saturated) and m.projected and m.has_setpoint
    assert list(m.reject_reasons) == ["bad_header", "truncated"] and list(m.reject_counts) == [1, 2]
    ((_, _, m),) = d.on(ns + "/thrusters")
    assert list(m.force) == thr.force.tolist() and list(m.pwm) == thr.pwm.tolist()
    assert list(m.saturated) == list(thr.saturated) and m.dry_run
    # /tf mirrors each state, and the setpoint frame when the setpoint changes (the scenario's
    # step at the first state, then the operator's); /tf_static once
    tf_all = d.on("/tf")
    tf = [x for x in tf_all if x[2].transforms[0].child_frame_id == "base_link_frd"]
    sp_tf = [x[2].transforms[0] for x in tf_all if x[2].transforms[0].child_frame_id == "setpoint"]
    assert len(tf) == 20 and len(sp_tf) == 2 and len(tf_all) == 22
    assert len(d.on("/tf_static")) == 1
    for st, (_, pub_t, m) in zip(states, tf, strict=True):
        (t,) = m.transforms
        assert pub_t == st.stamp_ns == _ns_of(t.header.stamp)
        assert (t.header.frame_id, t.child_frame_id) == ("ned", "base_link_frd")
        r = t.transform.rotation
        tr = t.transform.translation
        assert [tr.x, tr.y, tr.z] == st.eta[:3].tolist()
        assert [r.w, r.x, r.y, r.z] == st.eta[3:].tolist()
    from physics.scenario import load_scenario

    sched = load_scenario("pitch90").setpoints[0].eta_d
    ((_, pub_t, m),) = d.on(ns + "/setpoint/scheduled")
    assert pub_t == states[0].stamp_ns and d.channels[ns + "/setpoint/scheduled"].metadata == {
        "derived": "true",
        "offered_qos_profiles": QOS_RELIABLE,
        "topic_type_hash": TYPE_HASHES["geometry_msgs/msg/PoseStamped"],
    }
    o = m.pose.orientation
    assert [m.pose.position.x, m.pose.position.y, m.pose.position.z, o.w, o.x, o.y, o.z] == (
        sched.tolist()
    )
    r = sp_tf[1].transform.rotation
    assert [sp_tf[1].transform.translation.x, r.w, r.x, r.y, r.z] == [
        sp.eta_d[0],
        *sp.eta_d[3:].tolist(),
    ]
    frames = [(t.header.frame_id, t.child_frame_id) for t in d.on("/tf_static")[0][2].transforms]
    assert frames == [("map", "ned"), ("base_link_frd", "base_link")]
    events = [(m.key, m.alive, _ns_of(m.header.stamp) == lt) for lt, _, m in d.on(ns + "/alive")]
    assert (f"{keys.namespace}/alive/recorder", True, True) in events
    assert d.channels[ns + "/alive"].metadata == {
        "derived": "true",
        "offered_qos_profiles": QOS_RELIABLE,
        "topic_type_hash": TYPE_HASHES["dp_hil_msgs/msg/LivelinessEvent"],
    }
    assert d.channels["/tf_static"].metadata["offered_qos_profiles"] == QOS_TRANSIENT_LOCAL
    # metadata: enough to re-run
    assert set(d.metadata) == {
        "run",
        "scenario",
        "plant_vehicle",
        "controller_config",
        "controller_vehicle",
        "rosbag2",
    }
    assert d.metadata["rosbag2"] == {"ROS_DISTRO": "jazzy"}
    run = d.metadata["run"]
    assert (run["namespace"], run["mode"], run["rate_hz"], run["scenario_name"]) == (
        keys.namespace,
        "lockstep",
        "100.0",
        "pitch90",
    )
    assert run["git_commit"] == "unknown" or len(run["git_commit"]) == 40
    assert run["package_version"] == "0.1.0"
    from dp_service.configs import controller_config_path
    from physics.scenario import scenario_path

    assert d.metadata["scenario"]["text"] == scenario_path("pitch90").read_text()
    cc = d.metadata["controller_config"]
    assert cc["text"] == controller_config_path("bluerov2_heavy").read_text()

    # the summary written on SIGINT counts what is there
    from mcap.reader import make_reader

    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {
        summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
    }
    assert counts[ns + "/state"] == counts[ns + "/wrench"] == 20 and counts["/tf"] == 22

    # and the TypeScript reference reader agrees, field for field
    lines = read_node(out)
    assert lines[-1] == {"type": "end", "complete": True}
    node_states = [x for x in lines if x.get("topic") == ns + "/state"]
    assert len(node_states) == 20
    for st, (log_t, _, _), x in zip(states, got, node_states, strict=True):
        assert int(x["logTime"]) == log_t and int(x["publishTime"]) == st.stamp_ns
        pose = x["data"]["pose"]["pose"]
        assert [pose["position"][a] for a in "xyz"] == st.eta[:3].tolist()
        assert [pose["orientation"][a] for a in "wxyz"] == st.eta[3:].tolist()
    node_status = next(x for x in lines if x.get("topic") == ns + "/controller/status")["data"]
    assert node_status["theta_hat"] == status.theta_hat.tolist()
    assert node_status["reject_reasons"] == ["bad_header", "truncated"]
    node_tf = [x["data"]["transforms"][0] for x in lines if x.get("topic") == "/tf"]
    node_body = [t for t in node_tf if t["child_frame_id"] == "base_link_frd"]
    assert [t["transform"]["translation"]["x"] for t in node_body] == [s.eta[0] for s in states]
    node_meta = {x["name"]: x["metadata"] for x in lines if x["type"] == "metadata"}
    assert node_meta == d.metadata


def test_sigkill_keeps_everything_flushed_and_the_file_readable(
    tmp_path: Path,
    net: Net,
    session: Any,
    alive: Alive,
    recorders: Callable[..., Recorder],
    read_mcap: Any,
    read_node: Any,
) -> None:
    out = tmp_path / "killed.mcap"
    rec = recorders("-o", str(out), *net.service_args(), "--flush-interval", "0.2", "-v")
    alive.wait("recorder")
    pub = _pub(session, net.keys.state)
    first = [_state(k) for k in range(300)]
    for st in first:
        pub.put(st.to_bytes())
    # each state is also one /tf (and /tf_static once): wait until a flush has them all
    rec.wait_line(lambda s: "flushed:" in s and int(s.split("flushed: ")[1].split()[0]) >= 601)
    for k in range(300, 400):
        pub.put(_state(k).to_bytes())
    rec.proc.send_signal(signal.SIGKILL)
    assert rec.proc.wait(10) == -signal.SIGKILL

    d = read_mcap(out)  # mcap's own stream reader, up to where the file stops
    assert not d.complete
    topic = "/" + net.keys.state
    stamps = [pub_t for _, pub_t, _ in d.on(topic)]
    assert 300 <= len(stamps) <= 400
    assert stamps == [_state(k).stamp_ns for k in range(len(stamps))]  # a prefix, no holes
    assert d.metadata["run"]["namespace"] == net.keys.namespace
    from mcap.reader import make_reader

    with out.open("rb") as f:  # the seeking reader: a footer without summary, then a linear read
        reader = make_reader(f)
        assert reader.get_summary() is None
        seeking = [m.publish_time for _, c, m in reader.iter_messages() if c.topic == topic]
    assert seeking == stamps
    from recordings.mcap_scan import scan_mcap

    c = scan_mcap(out)
    assert not c.complete
    assert sum(
        n for cid, n in c.counts.items() if c.channels[cid].topic == "/" + net.keys.state
    ) == len(stamps)
    lines = read_node(out)
    assert lines[-1] == {"type": "end", "complete": False}
    assert len([x for x in lines if x.get("topic") == "/" + net.keys.state]) == len(stamps)


def test_sigterm_finishes_the_file(
    tmp_path: Path,
    net: Net,
    session: Any,
    alive: Alive,
    recorders: Callable[..., Recorder],
    read_mcap: Any,
    read_node: Any,
) -> None:
    out = tmp_path / "term.mcap"
    rec = recorders("-o", str(out), *net.service_args(), "--compression", "lz4")
    alive.wait("recorder")
    pub = _pub(session, net.keys.wrench)
    for k in range(50):
        pub.put(Wrench(stamp_ns=k, tau=np.full(6, float(k))).to_bytes())
    rec.wait_line(lambda s: "recording /" in s and "/wrench" in s)
    rec.proc.send_signal(signal.SIGTERM)
    assert rec.proc.wait(30) == 0
    alive.wait("recorder", present=False)
    d = read_mcap(out)
    assert d.complete
    assert [pub_t for _, pub_t, _ in d.on("/" + net.keys.wrench)] == list(range(50))


def test_unwritable_outputs_are_clear_errors(
    tmp_path: Path, net: Net, recorders: Callable[..., Recorder]
) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    rec = recorders("-o", str(blocker / "sub" / "x.mcap"), *net.service_args())
    assert rec.proc.wait(30) == 2
    text = "".join(rec.log)
    assert f"recorder: cannot write the recording {blocker / 'sub' / 'x.mcap'}" in text
    assert "Not a directory" in text or "File exists" in text
    full = recorders("-o", "/dev/full", *net.service_args())
    assert full.proc.wait(30) == 2
    assert "cannot write the recording /dev/full: No space left on device" in "".join(full.log)
    bad_scenario = recorders(
        "-o", str(tmp_path / "y.mcap"), "--scenario", str(tmp_path / "none.toml")
    )
    assert bad_scenario.proc.wait(30) == 2
    assert (
        f"recorder: scenario {tmp_path / 'none.toml'}: cannot be read for the recording's "
        "metadata: No such file or directory"
    ) in "".join(bad_scenario.log)


def test_a_disk_that_fills_up_mid_run_ends_the_recorder_with_an_error(
    tmp_path: Path,
    net: Net,
    session: Any,
    alive: Alive,
    recorders: Callable[..., Recorder],
    read_mcap: Any,
    read_node: Any,
) -> None:
    limit = 256 * 1024  # RLIMIT_FSIZE: writes past it fail with EFBIG, as on a full disk

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "full.mcap"
    rec = recorders(
        "-o", str(out), *net.service_args(), "--chunk-size", "16384", "--compression", "none",
        preexec=small_files,
    )  # fmt: skip
    alive.wait("recorder")
    pub = _pub(session, net.keys.state)
    k = 0
    while rec.proc.poll() is None and k < 20_000:  # uncompressed, 20k states are ~7 MB
        pub.put(_state(k).to_bytes())
        k += 1
    assert rec.proc.wait(30) == 1
    text = "".join(rec.log)
    assert f"recorder: FAILED: writing the recording {out} failed: File too large" in text
    said = re.search(r"; (\d+) messages were written, (\d+) received ones were not; the file "
                     r"is readable up to them \(`hil recover ", text)  # fmt: skip
    assert said is not None, text
    written = int(said.group(1))
    assert int(said.group(2)) > 0  # the chunk that did not fit
    assert out.stat().st_size <= limit
    alive.wait("recorder", present=False)
    d = read_mcap(out)  # what was written before is still readable
    assert not d.complete and len(d.on("/" + net.keys.state)) > 10
    assert len(d.messages) == written  # every message it counted, none more
    stamps = [pt for _, pt, _ in d.on("/" + net.keys.state)]
    assert stamps == [_state(j).stamp_ns for j in range(len(stamps))]
    from mcap.reader import make_reader

    with out.open("rb") as f:  # the seeking reader in its default, log-time order
        assert sum(1 for _ in make_reader(f).iter_messages()) == written
    lines = read_node(out)
    assert lines[-1] == {"type": "end", "complete": False}
    assert len([x for x in lines if x["type"] == "message"]) == written


def test_config_checks_and_default_names(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="compression: expected one of zstd, lz4, none, got 'gz'"):
        RecorderConfig(output=tmp_path / "x.mcap", compression="gz")
    with pytest.raises(ValueError, match=r"flush_interval: expected 0 < s <= 10, got 0.0"):
        RecorderConfig(output=tmp_path / "x.mcap", flush_interval=0.0)
    assert RecorderConfig(output=tmp_path / "x.mcap").flush_interval <= 1.0  # SIGKILL loses <= 1 s
    p = default_output(tmp_path, "pitch90")
    assert p.parent == tmp_path and p.name.endswith("-pitch90.mcap") and len(p.stem) == 23


class _Sample:
    """What the recorder reads of a Zenoh sample (no timestamp: it is stamped on arrival)."""

    timestamp = None

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr, self._data, self.kind = key, data, "put"

    @property
    def payload(self) -> Any:
        return self

    def to_bytes(self) -> bytes:
        return self._data


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_the_file_is_indexed_and_checksummed_as_the_mcap_spec_says(
    tmp_path: Path, compression: str
) -> None:
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message, MessageIndex
    from mcap.stream_reader import StreamReader

    from interfaces.keys import Keys
    from recordings.recorder import Recorder

    keys = Keys("idx/test")
    out = tmp_path / f"{compression}.mcap"
    # small chunks: the 600 states, 600 wrenches and their /tf span many of them
    cfg = RecorderConfig(output=out, keys=keys, chunk_size=4096, compression=compression,
                         metadata={"run": {"a": "1"}})  # fmt: skip
    rec = Recorder(cfg)
    rec.start()
    for k in range(600):
        rec.on_sample(_Sample(keys.state, _state(k).to_bytes()))
        rec.on_sample(_Sample(keys.wrench, Wrench(stamp_ns=k, tau=np.full(6, 1.0 * k)).to_bytes()))
    rec.close()
    assert rec.error is None

    with out.open("rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)  # chunk CRCs checked
    streamed = [(m.channel_id, m.log_time, m.publish_time, m.data) for m in records
                if isinstance(m, Message)]  # fmt: skip
    assert len(streamed) == 600 * 3 + 1  # state, wrench, /tf; and /tf_static once
    with out.open("rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 10 and {c.compression for c in chunks} == {
        "" if compression == "none" else compression
    }
    with out.open("rb") as f:
        reader = make_reader(f)  # the seeking reader: summary, chunk indexes, message indexes
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        st = summary.statistics
        assert (st.message_count, st.chunk_count, st.channel_count, st.metadata_count) == (
            len(streamed),
            len(chunks),
            4,
            2,
        )  # fmt: skip (run, rosbag2)
        assert st.message_start_time == min(m[1] for m in streamed)
        assert st.message_end_time == max(m[1] for m in streamed)
        topics = {summary.channels[c].topic: n for c, n in st.channel_message_counts.items()}
        assert topics == {"/idx/test/state": 600, "/idx/test/wrench": 600, "/tf": 600,
                          "/tf_static": 1}  # fmt: skip
        indexed = [(c.id, m.log_time, m.publish_time, m.data)
                   for _, c, m in reader.iter_messages(log_time_order=False)]  # fmt: skip
        assert indexed == streamed
        assert [dict(m.metadata) for m in reader.iter_metadata()] == [
            {"a": "1"}, {"ROS_DISTRO": "jazzy"}]  # fmt: skip
        # each message index points at the messages of its channel in the chunk
        data = out.read_bytes()
        n_indexed = 0
        for ci in summary.chunk_indexes:
            assert data[ci.chunk_start_offset] == 0x06
            for cid, off in ci.message_index_offsets.items():
                assert data[off] == 0x07
                length = int.from_bytes(data[off + 1 : off + 9], "little")
                mi = MessageIndex.read(_Stream(data[off + 9 : off + 9 + length]))
                assert mi.channel_id == cid
                n_indexed += len(mi.records)
        assert n_indexed == len(streamed)


class _Stream:
    """mcap's ReadDataStream over bytes (for reading one record body)."""

    def __new__(cls, data: bytes) -> Any:
        import io

        from mcap.data_stream import ReadDataStream

        return ReadDataStream(io.BytesIO(data))


def _thread_nices(pid: int) -> list[int]:
    """The nice value of each thread of ``pid`` (field 19 of /proc/PID/task/TID/stat)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        stat = (task / "stat").read_text()
        out.append(int(stat.rsplit(")", 1)[1].split()[16]))
    return out


@pytest.mark.parametrize(("flags", "lowest"), [((), 0), (("--receive-nice", "5"), 5)])
def test_the_recorder_runs_nicer_than_the_loop_and_its_writer_nicer_still(
    tmp_path: Path, net: Net, session: Any, alive: Alive, recorders: Callable[..., Recorder],
    flags: tuple[str, ...], lowest: int,
) -> None:  # fmt: skip
    base = os.getpriority(os.PRIO_PROCESS, 0)  # the recorder starts at the test's own nice
    rec = recorders("-o", str(tmp_path / "nice.mcap"), *net.service_args(), *flags)
    alive.wait("recorder")
    _pub(session, net.keys.wrench).put(Wrench(stamp_ns=1, tau=np.zeros(6)).to_bytes())
    rec.wait_line(lambda s: "recording /" in s and "/wrench" in s)  # the writer thread is running
    nices = _thread_nices(rec.proc.pid)
    assert min(nices) == min(base + lowest, 19)  # every thread, Zenoh's receive thread included
    assert max(nices) == min(base + 10, 19)  # the writer thread: --nice 10 in all, not on top
    rec.proc.send_signal(signal.SIGINT)
    assert rec.proc.wait(30) == 0


def test_hil_run_makes_only_a_lockstep_run_s_recorder_nicer() -> None:
    import dataclasses

    from hil.run import recorder_priority_flags
    from physics.scenario import Mode, load_scenario

    sc = load_scenario("pitch90")
    lockstep = dataclasses.replace(sc, mode=Mode.LOCKSTEP)
    realtime = dataclasses.replace(sc, mode=Mode.REALTIME)
    assert recorder_priority_flags(lockstep) == ["--receive-nice", "5"]
    assert recorder_priority_flags(realtime) == []  # realtime: it must read at once
