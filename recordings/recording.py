"""A recording decoded into time series (for reports and tests), with the project's codecs.

Each series is in file order (the recorder's arrival order); log times are ns since the UTC
epoch, stamps ns in the run's own time base. A payload that does not decode is counted in
``undecodable`` and left out, as the services do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from interfaces.errors import EncodingError
from interfaces.keys import Keys
from interfaces.messages import ControllerStatus, Message, Setpoint, VehicleState, Wrench
from recordings import metadata as meta
from recordings.batch import decode_states
from recordings.channels import topic_of_key
from recordings.mcap_scan import ChannelInfo, McapContents, Sink, scan_mcap

__all__ = ["Recording", "StatusSeries", "load_recording"]

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class StatusSeries:
    """The controller status stream: (N,) stamps and log times, and per step: z1, z2 (N, 6),
    lyapunov_v, eta_e (N,), theta_hat (N, 12), tau_d_hat, tau_unsaturated (N, 6), saturated,
    adaptation_frozen (N, 6) bool, projected, singular, has_setpoint (N,) bool, rejected_total
    (N,); ``last`` is the final message (reject reasons and counts)."""

    log_ns: I64
    stamp_ns: I64
    z1: F64
    z2: F64
    lyapunov_v: F64
    eta_e: F64
    theta_hat: F64
    tau_d_hat: F64
    tau_unsaturated: F64
    saturated: npt.NDArray[np.bool_]
    adaptation_frozen: npt.NDArray[np.bool_]
    projected: npt.NDArray[np.bool_]
    singular: npt.NDArray[np.bool_]
    rejected_total: I64
    last: ControllerStatus | None

    @classmethod
    def of(cls, items: list[tuple[int, ControllerStatus]]) -> StatusSeries:
        def arr(name: str, width: int) -> F64:
            return np.array([getattr(s, name) for _, s in items], dtype=np.float64).reshape(
                -1, width
            )

        def flags(name: str, width: int) -> npt.NDArray[np.bool_]:
            return np.array([getattr(s, name) for _, s in items], dtype=bool).reshape(-1, width)

        return cls(
            log_ns=np.array([t for t, _ in items], dtype=np.int64),
            stamp_ns=np.array([s.stamp_ns for _, s in items], dtype=np.int64),
            z1=arr("z1", 6),
            z2=arr("z2", 6),
            lyapunov_v=arr("lyapunov_v", 1)[:, 0],
            eta_e=arr("eta_e", 1)[:, 0],
            theta_hat=arr("theta_hat", 12),
            tau_d_hat=arr("tau_d_hat", 6),
            tau_unsaturated=arr("tau_unsaturated", 6),
            saturated=flags("saturated", 6),
            adaptation_frozen=flags("adaptation_frozen", 6),
            projected=flags("projected", 1)[:, 0],
            singular=flags("singular", 1)[:, 0],
            rejected_total=np.array([s.rejected_total for _, s in items], dtype=np.int64),
            last=items[-1][1] if items else None,
        )


@dataclass(frozen=True, slots=True)
class Recording:
    """A recording as arrays.

    Attributes:
        path: the file.
        contents: channels, schemas, metadata, per-channel counts, completeness.
        keys: the recorded namespace's keys.
        state_log_ns, state_stamp_ns: (N,) of every state (re-sent ones included).
        eta: (N, 7) NED position m, body->NED quaternion [w, x, y, z]; nu: (N, 6) body m/s, rad/s.
        wrench_log_ns, wrench_stamp_ns, tau: the controller's wrenches, (M,), (M, 6) N, N m.
        applied_log_ns, applied_stamp_ns, tau_applied: what the plant applied (may be empty).
        truth_stamp_ns, eta_true, nu_true: the simulated plant's true state
            (``{ns}/plant/truth``; empty unless its sensors or link were not ideal: then ``eta``
            and ``nu`` are what was measured).
        setpoint_log_ns, eta_d: operator setpoints received, (S,), (S, 7).
        reset_log_ns: (R,) log times of estimate resets.
        status: the controller status stream.
        undecodable: per topic, payloads our codecs rejected.
    """

    path: Path
    contents: McapContents
    keys: Keys
    state_log_ns: I64
    state_stamp_ns: I64
    eta: F64
    nu: F64
    wrench_log_ns: I64
    wrench_stamp_ns: I64
    tau: F64
    applied_log_ns: I64
    applied_stamp_ns: I64
    tau_applied: F64
    truth_stamp_ns: I64
    eta_true: F64
    nu_true: F64
    setpoint_log_ns: I64
    eta_d: F64
    reset_log_ns: I64
    status: StatusSeries
    undecodable: dict[str, int] = field(default_factory=dict)

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """The MCAP metadata records by name."""
        return self.contents.metadata

    def count(self, key: str) -> int:
        """Messages recorded on a Zenoh key (or an MCAP topic)."""
        topic = topic_of_key(key)
        return sum(
            self.contents.counts.get(c.id, 0)
            for c in self.contents.channels.values()
            if c.topic == topic
        )


def load_recording(path: str | Path) -> Recording:
    """Read and decode a recording (a file whose recorder was killed reads up to its last chunk).

    Raises:
        recordings.mcap_scan.McapScanError: not an MCAP file; OSError: unreadable.
    """
    p = Path(path)
    raw: dict[str, list[tuple[int, bytes]]] = {
        k: [] for k in ("state", "wrench", "applied", "setpoint", "status", "reset", "truth")
    }
    found: dict[str, Keys] = {}

    def sink_for(kind: str, receive_in_publish: bool) -> Sink:
        """Keeps (receive time, data): the log time, or the publish time of a sim-time file."""
        items = raw[kind]

        def sink(log_ns: int, pub_ns: int, data: bytes, _index: int) -> None:
            items.append((pub_ns if receive_in_publish else log_ns, data))

        return sink

    def route(channel: ChannelInfo, contents: McapContents) -> Sink | None:
        if "keys" not in found:
            ns = contents.metadata.get(meta.RUN, {}).get("namespace")
            if ns:
                found["keys"] = Keys(ns)
            elif (channel.schema is not None and channel.schema.name == VehicleState.ros_type
                  and channel.topic.endswith("/state")):  # fmt: skip
                found["keys"] = Keys(channel.topic.strip("/").removesuffix("/state"))
            else:
                return None
        k = found["keys"]
        kinds = {
            k.state: "state",
            k.wrench: "wrench",
            k.applied_wrench: "applied",
            k.setpoint: "setpoint",
            k.controller_status: "status",
            k.reset: "reset",
            k.truth: "truth",
        }
        kind = {topic_of_key(key): v for key, v in kinds.items()}.get(channel.topic)
        if not kind:
            return None
        return sink_for(kind, meta.receive_times_in_publish_time(contents.metadata))

    contents = scan_mcap(p, route)
    keys = found.get("keys", Keys())
    bad: dict[str, int] = {}

    def decode(kind: str, cls: type[Message], key: str) -> list[tuple[int, object]]:
        out: list[tuple[int, object]] = []
        for log_ns, data in raw[kind]:
            try:
                out.append((log_ns, cls.from_bytes(data)))
            except EncodingError:
                bad[topic_of_key(key)] = bad.get(topic_of_key(key), 0) + 1
        return out

    states: list[tuple[int, object]] = []
    decoded = decode_states([data for _, data in raw["state"]])  # as from_bytes, faster
    for (log_ns, _), st in zip(raw["state"], decoded, strict=True):
        if isinstance(st, EncodingError):
            bad[topic_of_key(keys.state)] = bad.get(topic_of_key(keys.state), 0) + 1
        else:
            states.append((log_ns, st))
    wrenches = decode("wrench", Wrench, keys.wrench)
    applied = decode("applied", Wrench, keys.applied_wrench)
    setpoints = decode("setpoint", Setpoint, keys.setpoint)
    statuses = decode("status", ControllerStatus, keys.controller_status)
    truth = decode("truth", VehicleState, keys.truth)

    def times(items: list[tuple[int, object]]) -> I64:
        return np.array([t for t, _ in items], dtype=np.int64)

    def stamps(items: list[tuple[int, object]]) -> I64:
        return np.array([m.stamp_ns for _, m in items], dtype=np.int64)  # type: ignore[attr-defined]

    def rows(items: list[tuple[int, object]], name: str, width: int) -> F64:
        return np.array([getattr(m, name) for _, m in items], dtype=np.float64).reshape(-1, width)

    return Recording(
        path=p,
        contents=contents,
        keys=keys,
        state_log_ns=times(states),
        state_stamp_ns=stamps(states),
        eta=rows(states, "eta", 7),
        nu=rows(states, "nu", 6),
        wrench_log_ns=times(wrenches),
        wrench_stamp_ns=stamps(wrenches),
        tau=rows(wrenches, "tau", 6),
        applied_log_ns=times(applied),
        applied_stamp_ns=stamps(applied),
        tau_applied=rows(applied, "tau", 6),
        truth_stamp_ns=stamps(truth),
        eta_true=rows(truth, "eta", 7),
        nu_true=rows(truth, "nu", 6),
        setpoint_log_ns=times(setpoints),
        eta_d=rows(setpoints, "eta_d", 7),
        reset_log_ns=np.array([t for t, _ in raw["reset"]], dtype=np.int64),
        status=StatusSeries.of(statuses),  # type: ignore[arg-type]
        undecodable=bad,
    )
