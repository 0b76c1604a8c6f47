"""The recorder: every sample of a namespace into one MCAP file, as received.

``python -m recordings.recorder`` (or ``hil record``) subscribes to ``{ns}/**``, declares the
liveliness token ``{ns}/alive/recorder`` once subscribed, and writes each sample's CDR bytes to a
channel of its key (topic, schema and encodings: :mod:`recordings.channels`). For each state it
also writes the body's frame transform on ``/tf`` (and ``/tf_static`` once), so Foxglove draws
the vehicle in a z-up scene (:mod:`recordings.tf`), and the setpoint in force as the
``setpoint`` frame: the scenario's steps (``--scenario``) also as PoseStamped on
``/{ns}/setpoint/scheduled``, operator setpoints as they arrive. Liveliness tokens appearing and
going away are logged on ``/{ns}/alive`` (dp_hil_msgs/msg/LivelinessEvent). Every channel is CDR
with a ros2msg schema, rosbag2's QoS and type hash (:mod:`recordings.channels`).

Times. The receive time is the Zenoh timestamp the recorder's session (timestamping on) gives each
sample on arrival, before any Python runs (a sample already stamped upstream, by a router, keeps
that stamp), ns since the UTC epoch. By default log_time is the receive time and publish_time the
payload's header.stamp (for keys without a header: the receive time). With ``sim_time``
(``--sim-time``; ``hil run`` sets it for lockstep runs) the two swap: log_time is the simulated
time (the header.stamp; for messages without one the newest state's stamp), so tools play the run
at its own pace, publish_time keeps the receive time, and each state's stamp also goes on
``/clock`` (rosgraph_msgs/msg/Clock) for ``use_sim_time``. The ``run`` metadata record says which
(``log_time_clock``, ``publish_time_clock``).

Nothing is dropped on the way in: Zenoh queues the samples in a large channel, without taking
Python's GIL (and on one Zenoh thread: :data:`ZENOH_RUNTIME`), and one writer thread takes them
every 20 ms and packs the records into the chunk in progress
(:class:`recordings.mcap_writer.McapWriter`) (the publishers send reliably with congestion
control BLOCK, so a full channel would hold them back, never lose a sample). Every
``flush_interval`` (0.5 s) the chunk in progress is closed and written behind the others. The
file always ends at a record boundary with a footer: after a SIGKILL, or a write that fails
(full disk, file size limit: the write is undone), it holds every chunk written before, which
any MCAP reader reads (mcap's ``make_reader(f).iter_messages()`` too), and ``hil recover``
rewrites it with the summary and index. SIGINT/SIGTERM first let the
other processes of the namespace go away (their last samples in flight arrive), for at most
``drain_timeout``, then finish the file (summary and footer) and exit 0. A write that fails
(full disk) ends the recorder with exit code 1 and a message naming the file.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from interfaces.messages import Setpoint, VehicleState
from physics.scenario import SetpointStep, due_steps
from recordings import metadata as meta
from recordings.channels import (
    CDR,
    CLOCK,
    DERIVED,
    LIVELINESS_EVENT,
    QOS_RELIABLE,
    QOS_TRANSIENT_LOCAL,
    ROS2MSG,
    ROS_DISTRO,
    ROSBAG2_RECORD,
    ZENOH_KEY,
    ChannelSpec,
    TypeSpec,
    channel_spec,
    encode_clock,
    encode_liveliness_event,
    encode_raw_sample,
    message_types,
    ros_metadata,
    stamp_ns_of,
    topic_of_key,
)
from recordings.mcap_writer import McapWriter
from recordings.metadata import RecordingSetupError
from recordings.priority import renice
from recordings.tf import (
    SETPOINT_FRAME,
    TF_MESSAGE_SCHEMA,
    TF_MESSAGE_TYPE,
    Transform,
    encode_tf_message,
    static_transforms,
    tf_from_odometry,
)

__all__ = [
    "EXIT_WRITE_FAILED",
    "ZENOH_RUNTIME",
    "Recorder",
    "RecorderConfig",
    "RecorderStats",
    "default_output",
    "open_output",
]

log = logging.getLogger("recorder")

EXIT_WRITE_FAILED: Final = 1
EXIT_SETUP_FAILED: Final = 2
TF_TOPIC: Final = "/tf"
TF_STATIC_TOPIC: Final = "/tf_static"
CLOCK_TOPIC: Final = "/clock"
COMPRESSIONS: Final = ("zstd", "lz4", "none")

_BATCH_INTERVAL_S: Final = 0.02
"""The writer thread wakes this often and writes whatever arrived."""
_FIFO_CAPACITY: Final = 1 << 20
"""Samples Zenoh may hold for the writer thread (about 20 minutes of a 1 kHz loop's traffic)."""
LOCKSTEP_RECEIVE_NICE: Final = 5
"""How much nicer ``hil run`` starts the recorder of a lockstep run (``--receive-nice``). Only
there: in realtime a recorder that is slow to read after it (re)joins holds the publishers' BLOCK
puts back, and the fault tests measured late periods going from 0-1 to 0-6 per minute."""
ZENOH_RUNTIME: Final = "(rx: (handover: app), net: (handover: app))"
"""The recorder's Zenoh runtimes (``ZENOH_RUNTIME``, unless set already): the receive and network
tasks on the one application thread instead of three threads handing each sample over; that
halves the CPU Zenoh spends per received sample (measured 20 -> 8 us), CPU the lockstep loop
needs on a small machine. The recorder only receives, so one thread is plenty."""


def _item(sample: Any) -> tuple[int, str, bytes, Any]:
    """(log time ns, key, payload, kind) of a sample.

    The log time is the sample's Zenoh timestamp, which the recorder's session (timestamping
    on) gives every sample when it arrives, so it is the receive time, taken by Zenoh before
    any Python runs. A sample stamped upstream (a router with timestamping on) keeps that
    stamp; one without (a session without timestamping) gets ``time.time_ns()`` now.
    """
    ts = getattr(sample, "timestamp", None)
    # NTP64 (uhlc) counts from the UNIX epoch
    log_ns = time.time_ns() if ts is None else ts.get_time_as_ntp64().as_nanos()
    return log_ns, str(sample.key_expr), sample.payload.to_bytes(), sample.kind


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    """How to record.

    Attributes:
        output: the .mcap file to write (its folder must exist or be creatable).
        keys: the namespace to record (everything under ``{ns}/**``).
        metadata: MCAP metadata records, name -> string map
            (:func:`recordings.metadata.build_metadata`).
        flush_interval: close and flush the chunk in progress at least this often, s; bounds the
            loss on SIGKILL.
        chunk_size: close a chunk once it holds this many bytes (uncompressed).
        compression: chunk compression: zstd, lz4 or none.
        drain_timeout: on SIGINT/SIGTERM, wait at most this long for the other live processes of
            the namespace to go away before finishing the file, s.
        tf: write /tf and /tf_static derived from the states (and the setpoint frame).
        writer_nice: lower the writer thread's priority by this much (Linux: per thread); the
            receive threads, which stamp the log times, keep theirs.
        schedule: the scenario's setpoint steps, mirrored on ``/{ns}/setpoint/scheduled`` as
            the controller applies them (for Foxglove; the scenario itself is in the metadata).
        sim_time: log times are the simulated time, publish times the receive time, and
            ``/clock`` is written (for a lockstep run); False: log time = receive time.
    """

    output: Path
    keys: Keys = field(default_factory=Keys)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    flush_interval: float = 0.5
    chunk_size: int = 1 << 20
    compression: str = "zstd"
    drain_timeout: float = 1.0
    tf: bool = True
    schedule: tuple[SetpointStep, ...] = ()
    writer_nice: int = 0
    sim_time: bool = False

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            msg = (
                f"compression: expected one of {', '.join(COMPRESSIONS)}, got {self.compression!r}"
            )
            raise ValueError(msg)
        if not 0.0 < self.flush_interval <= 10.0:
            msg = f"flush_interval: expected 0 < s <= 10, got {self.flush_interval}"
            raise ValueError(msg)
        if self.chunk_size < 1024:
            msg = f"chunk_size: expected >= 1024 bytes, got {self.chunk_size}"
            raise ValueError(msg)
        if self.drain_timeout < 0.0:
            msg = f"drain_timeout: expected >= 0 s, got {self.drain_timeout}"
            raise ValueError(msg)


@dataclass(slots=True)
class RecorderStats:
    """What was written: messages per key or topic that are in the file (a chunk's once it is
    written), samples that could not be turned into a TF, etc."""

    messages: dict[str, int] = field(default_factory=dict)
    deletes: int = 0
    tf_skipped: int = 0
    flushes: int = 0

    @property
    def total(self) -> int:
        return sum(self.messages.values())


def default_output(folder: Path, label: str = "") -> Path:
    """A timestamped file name in ``folder``: ``YYYYmmdd-HHMMSS[-label].mcap``."""
    stem = time.strftime("%Y%m%d-%H%M%S") + (f"-{label}" if label else "")
    return folder / f"{stem}.mcap"


def open_output(path: Path) -> IO[bytes]:
    """Open ``path`` for writing, creating its folder; RecordingSetupError saying why not."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return path.open("wb", buffering=0)  # McapWriter writes with os.pwrite
    except OSError as e:
        msg = f"cannot write the recording {path}: {e.strerror or e} ({type(e).__name__})"
        raise RecordingSetupError(msg) from None


class Recorder:
    """Writes samples handed to :meth:`on_sample` into the MCAP file, from its own thread.

    ``start()`` writes the header and metadata (raising RecordingSetupError if the file cannot
    be written); ``attach(session)`` subscribes and declares the liveliness token; ``close()``
    finishes the file. The Zenoh-facing methods only append to a queue.
    """

    def __init__(self, config: RecorderConfig) -> None:
        self.cfg = config
        self.stats = RecorderStats()
        self.error: str | None = None
        self.failed = threading.Event()
        self._queue: deque[Any] = deque()  # append and popleft are atomic: no lock needed
        self._stop = threading.Event()
        self._types = message_types(config.keys)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._tf_channel = 0
        self._sim_ns = 0  # the newest state's stamp: the simulated clock, for sim_time
        self._tf_static_written = False
        self._pending: list[SetpointStep] = list(config.schedule)
        self._t0_ns: int | None = None
        self._alive: set[str] = set()
        self._alive_cond = threading.Condition()
        self._own_token = config.keys.alive(Role.RECORDER)
        self._subs: list[Any] = []
        self._token: Any = None
        self._delete: Any = object()  # zenoh.SampleKind.DELETE once attached
        self._fifo: Any = None
        self._thread: threading.Thread | None = None
        self._stream = open_output(config.output)
        self._writer = McapWriter(
            self._stream, chunk_size=config.chunk_size, compression=config.compression
        )
        self._names: dict[int, str] = {}  # channel id -> the key or topic of stats.messages
        self._seq: dict[str, int] = {}  # messages handed to the writer per key or topic
        self._finished = False

    # --- set-up ------------------------------------------------------------------------------
    def start(self) -> None:
        """Write the MCAP header and the metadata records, flushed; start the writer thread."""
        try:
            self._writer.start(profile="ros2", library="dp-hil recorder")
            for name, record in self._metadata().items():
                self._writer.add_metadata(name, record)
            self._writer.flush()
        except OSError as e:
            self._close_stream()
            msg = f"cannot write the recording {self.cfg.output}: {e.strerror or e}"
            raise RecordingSetupError(msg) from None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def _metadata(self) -> dict[str, dict[str, str]]:
        """The configured records, with rosbag2's and the run record's clocks."""
        records = {name: dict(r) for name, r in self.cfg.metadata.items()}
        if self.cfg.sim_time:  # the default, receive time, is what build_metadata says
            run = records.setdefault(meta.RUN, {})
            run["log_time_clock"] = meta.LOG_TIME_SIM
            run["publish_time_clock"] = meta.PUBLISH_TIME_RECEIVE
        records[ROSBAG2_RECORD] = {"ROS_DISTRO": ROS_DISTRO}
        return records

    def attach(self, session: Any) -> None:
        """Subscribe to everything of the namespace, then declare ``{ns}/alive/recorder``."""
        import zenoh

        self._delete = zenoh.SampleKind.DELETE
        keys = self.cfg.keys
        # A channel, not a Python callback: Zenoh queues each sample without taking the GIL,
        # and the writer thread takes them in batches. That halves the CPU the recorder costs
        # per sample (a callback into Python is most of it). The channel is large enough never to
        # fill; if it did, it would hold the publishers back (congestion control BLOCK), never
        # drop.
        self._fifo = session.declare_subscriber(
            keys.all, zenoh.handlers.FifoChannel(_FIFO_CAPACITY)
        )
        self._subs = [
            self._fifo,
            session.liveliness().declare_subscriber(
                keys.alive_any, self.on_liveliness, history=True
            ),
        ]
        self._token = session.liveliness().declare_token(self._own_token)

    # --- Zenoh callbacks (Zenoh's threads): never block ----------------------------------------
    def on_sample(self, sample: Any) -> None:
        """Queue a sample as if received now (samples not from the attached session, e.g. tests)."""
        self._queue.append(_item(sample))

    def on_liveliness(self, sample: Any) -> None:
        """A token of ``{ns}/alive/*`` appeared or went away: log it, and track who is alive."""
        import zenoh

        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._alive_cond:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            self._alive_cond.notify_all()
        self._queue.append((time.time_ns(), None, key, alive))

    # --- stopping ------------------------------------------------------------------------------
    def wait_others_gone(self, timeout: float) -> bool:
        """Block until no token but our own is alive, or ``timeout`` s; True if they all left."""
        deadline = time.monotonic() + timeout
        with self._alive_cond:
            while self._alive - {self._own_token}:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._alive_cond.wait(left)
        return True

    def detach(self) -> None:
        """Stop receiving (undeclare the token and the subscribers)."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        for s in self._subs:
            s.undeclare()
        self._subs = []

    def close(self) -> None:
        """Write everything received or queued, then the summary and footer; idempotent.

        Call it before :meth:`detach`, so the samples still in Zenoh's channel are written.
        """
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if self._finished:
            return
        self._finished = True
        if self.error is None:
            try:
                self._writer.finish()
            except OSError as e:
                self._sync_stats()
                self._fail(
                    f"cannot finish the recording {self.cfg.output}: {e.strerror or e}; "
                    f"{self._held()}"
                )
            self._sync_stats()
        self._close_stream()

    def _close_stream(self) -> None:
        try:
            self._stream.close()
        except OSError as e:
            if self.error is None:
                self._fail(f"cannot close the recording {self.cfg.output}: {e.strerror or e}")

    def _fail(self, msg: str) -> None:
        self.error = msg
        log.error("%s", msg)
        self.failed.set()

    # --- the writer thread ---------------------------------------------------------------------
    def _run(self) -> None:
        if self.cfg.writer_nice:
            renice(threading.get_native_id(), self.cfg.writer_nice, "the writer thread")
        q = self._queue
        interval = self.cfg.flush_interval
        next_flush = time.monotonic() + interval
        try:
            while True:
                # Woken by a timer, not per sample: one wake-up per batch keeps the recorder off
                # the CPUs the lockstep loop runs on.
                stopping = self._stop.wait(_BATCH_INTERVAL_S)
                fifo = self._fifo
                if fifo is not None:
                    while (sample := fifo.try_recv()) is not None:
                        self._write(_item(sample))
                while q:
                    self._write(q.popleft())
                if stopping:
                    return
                if time.monotonic() >= next_flush:
                    self._writer.flush()
                    self._sync_stats()
                    self.stats.flushes += 1
                    log.debug("flushed: %d messages in all", self.stats.total)
                    next_flush = time.monotonic() + interval
        except Exception as e:  # an OSError (full disk) above all; never die silently
            self._finished = True  # the file cannot take a summary any more
            self._sync_stats()
            why = getattr(e, "strerror", None) or e
            self._fail(
                f"writing the recording {self.cfg.output} failed: {why} "
                f"({type(e).__name__}); {self._held()}"
            )

    def _sync_stats(self) -> None:
        """stats.messages from what the writer has put in the file."""
        self.stats.messages = {self._names[c]: n for c, n in self._writer.counts.items()}

    def _held(self) -> str:
        """What the file holds after a failed write (stats synced)."""
        lost = sum(self._seq.values()) - self.stats.total
        damaged = self._writer.damaged
        return f"{self.stats.total} messages were written, {lost} received ones were not; " + (
            f"the file may be unreadable: {damaged}"
            if damaged
            else f"the file is readable up to them (`hil recover {self.cfg.output}` adds the "
            "summary and index)"
        )

    def _schema(self, name: str, encoding: str, text: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=text.encode())
            self._schemas[name] = sid
        return sid

    def _channel(self, spec: ChannelSpec) -> int:
        sid = self._schema(spec.schema_name, spec.schema_encoding, spec.schema_text)
        cid = self._writer.register_channel(
            topic=spec.topic,
            message_encoding=spec.message_encoding,
            schema_id=sid,
            metadata={ZENOH_KEY: spec.key, **ros_metadata(type_hash=spec.type_hash)},
        )
        self._channels[spec.key] = cid
        self._names[cid] = spec.key
        return cid

    def _derived_channel(self, topic: str, t: TypeSpec, qos: str = QOS_RELIABLE) -> int:
        sid = self._schema(t.name, ROS2MSG, t.schema_text)
        cid = self._writer.register_channel(
            topic=topic,
            message_encoding=CDR,
            schema_id=sid,
            metadata={DERIVED: "true", **ros_metadata(qos, t.type_hash)},
        )
        self._channels[topic] = cid
        self._names[cid] = topic
        return cid

    def _times(self, recv_ns: int, stamp_ns: int) -> tuple[int, int]:
        """(log_time, publish_time) of a message received at ``recv_ns`` stamped ``stamp_ns``."""
        return (stamp_ns, recv_ns) if self.cfg.sim_time else (recv_ns, stamp_ns)

    def _count(self, topic: str) -> None:
        self._seq[topic] = self._seq.get(topic, 0) + 1

    def _write(self, item: tuple[int, str | None, Any, Any]) -> None:
        recv_ns, key, data, kind = item
        if key is None:  # a liveliness event: data is the token key, kind the alive flag
            self._write_liveliness(recv_ns, data, kind)
            return
        if kind == self._delete:
            self.stats.deletes += 1
            return
        cid = self._channels.get(key)
        if cid is None:
            spec = channel_spec(key, self._types)
            cid = self._channel(spec)
            log.info("recording %s as %s", spec.topic, spec.schema_name or spec.message_encoding)
        clock = self._sim_ns if self.cfg.sim_time else recv_ns
        if key in self._types:
            stamp = stamp_ns_of(data, clock)
        else:
            stamp = clock
            data = encode_raw_sample(key, data)
        is_state = key == self.cfg.keys.state
        if is_state and self.cfg.sim_time and stamp > self._sim_ns:
            self._sim_ns = stamp
        log_ns, pub = self._times(recv_ns, stamp)
        self._writer.add_message(
            channel_id=cid,
            log_time=log_ns,
            data=data,
            publish_time=pub,
            sequence=self._seq.get(key, 0),
        )
        self._count(key)
        if is_state and self.cfg.sim_time:
            self._write_clock(recv_ns, stamp)
        if self.cfg.tf and is_state:
            self._write_tf(recv_ns, data)
            self._scheduled_setpoint(recv_ns, stamp)
        elif self.cfg.tf and key == self.cfg.keys.setpoint:
            self._operator_setpoint(recv_ns, data)

    def _write_clock(self, recv_ns: int, stamp_ns: int) -> None:
        cid = self._channels.get(CLOCK_TOPIC)
        if cid is None:
            cid = self._derived_channel(CLOCK_TOPIC, CLOCK)
        log_ns, pub = self._times(recv_ns, stamp_ns)
        self._writer.add_message(
            channel_id=cid,
            log_time=log_ns,
            data=encode_clock(stamp_ns),
            publish_time=pub,
            sequence=self._seq.get(CLOCK_TOPIC, 0),
        )
        self._count(CLOCK_TOPIC)

    def _scheduled_setpoint(self, recv_ns: int, stamp_ns: int) -> None:
        """The scenario's setpoint steps as the controller applies them (ControllerLoop's rule:
        from t after the first state's stamp, until an operator setpoint cancels the rest), on
        ``/{ns}/setpoint/scheduled`` and as the ``setpoint`` frame: what Foxglove shows."""
        if not self._pending:
            return
        if self._t0_ns is None:
            self._t0_ns = stamp_ns
        t_rel = (stamp_ns - self._t0_ns) / 1e9
        due = due_steps(self._pending, t_rel)
        if not due:
            return
        eta_d = due[-1].eta_d
        sp = Setpoint(stamp_ns=stamp_ns, eta_d=eta_d)
        topic = topic_of_key(self.cfg.keys.setpoint) + "/scheduled"
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._derived_channel(topic, TypeSpec(Setpoint.ros_type, Setpoint.schema_text))
        log_ns, pub = self._times(recv_ns, stamp_ns)
        self._writer.add_message(
            channel_id=cid, log_time=log_ns, data=sp.to_bytes(), publish_time=pub
        )
        self._count(topic)
        self._setpoint_tf(recv_ns, sp)

    def _operator_setpoint(self, recv_ns: int, data: bytes) -> None:
        try:
            sp = Setpoint.from_bytes(data)
        except EncodingError:
            return
        self._pending = []  # it cancels what is left of the schedule, as in the controller
        self._setpoint_tf(recv_ns, sp)

    def _setpoint_tf(self, recv_ns: int, sp: Setpoint) -> None:
        if not self._tf_channel:
            return  # no state yet: the tree has no root to hang it on
        x, y, z, qw, qx, qy, qz = sp.eta_d.tolist()
        t = Transform(sp.stamp_ns, sp.frame_id, SETPOINT_FRAME, (x, y, z), (qx, qy, qz, qw))
        log_ns, pub = self._times(recv_ns, sp.stamp_ns)
        self._writer.add_message(
            channel_id=self._tf_channel,
            log_time=log_ns,
            data=encode_tf_message((t,)),
            publish_time=pub,
            sequence=self._seq.get(TF_TOPIC, 0),
        )
        self._count(TF_TOPIC)

    def _write_tf(self, recv_ns: int, data: bytes) -> None:
        tf = tf_from_odometry(data)
        if tf is None:
            self.stats.tf_skipped += 1
            return
        stamp_ns, payload = tf
        if not self._tf_static_written:
            try:
                st = VehicleState.from_bytes(data)
            except EncodingError:
                self.stats.tf_skipped += 1
                return
            self._tf_static_written = True
            tf_type = TypeSpec(TF_MESSAGE_TYPE, TF_MESSAGE_SCHEMA)
            cid = self._derived_channel(TF_STATIC_TOPIC, tf_type, QOS_TRANSIENT_LOCAL)
            static = encode_tf_message(
                static_transforms(
                    st.stamp_ns, world_frame=st.frame_id, body_frame=st.child_frame_id
                )
            )
            log_ns, pub = self._times(recv_ns, st.stamp_ns)
            self._writer.add_message(channel_id=cid, log_time=log_ns, data=static, publish_time=pub)
            self._count(TF_STATIC_TOPIC)
            self._tf_channel = self._derived_channel(TF_TOPIC, tf_type)
        log_ns, pub = self._times(recv_ns, stamp_ns)
        self._writer.add_message(
            channel_id=self._tf_channel,
            log_time=log_ns,
            data=payload,
            publish_time=pub,
            sequence=self._seq.get(TF_TOPIC, 0),
        )
        self._count(TF_TOPIC)

    def _write_liveliness(self, recv_ns: int, token: str, alive: bool) -> None:
        topic = topic_of_key(f"{self.cfg.keys.namespace}/alive")
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._derived_channel(topic, LIVELINESS_EVENT)
        log_ns, pub = self._times(recv_ns, self._sim_ns if self.cfg.sim_time else recv_ns)
        payload = encode_liveliness_event(log_ns, token, alive)
        self._writer.add_message(channel_id=cid, log_time=log_ns, data=payload, publish_time=pub)
        self._count(topic)


if __name__ == "__main__":
    from recordings.recorder_cli import main

    sys.exit(main())
