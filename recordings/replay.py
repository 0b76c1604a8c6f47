"""Replay regression: re-run today's controller over a recorded run and compare its wrenches.

``hil replay FILE.mcap`` rebuilds the controller exactly as dp-service built it for that run,
from the file's metadata (:mod:`recordings.metadata`): the ControllerConfig from the recorded
config text and the recorded text of the vehicle it names, and the LoopSettings as
``dp_service/__main__.py`` builds them (rate: the controller's recorded rate, schedule: the
recorded scenario's setpoints). It then drives the very object dp-service wraps,
:class:`dp_service.loop.ControllerLoop`, with the recorded states in log-time order, offline and
without Zenoh, and compares each wrench it answers with the recorded wrench of the same stamp.
Setpoints, resets and bridge statuses (a bridge that drives the vehicle again resets the
estimates) are applied at the very steps dp-service applied them, from what it published on
``{ns}/controller/input``; a recording without that channel places them by log time.

The file is read in bulk (``mcap_scan`` with BulkSinks, states decoded as arrays by
``recordings.batch``), and the usual steps between two events, new states of the current
timeline with no input or scheduled setpoint due, are answered in one compiled call per run
(``recordings.replay_kernel.answer_run``: the same law and order of operations as
``ControllerLoop.answer``, bit for bit); the inputs, and every state the loop itself must judge
(the first, one a scheduled setpoint applies at, one rejected, a new timeline's), go through
``ControllerLoop`` as dp-service's do.

A difference counts as exceeding the tolerance ``rel`` on axis i at step k when
``|tau_replay - tau_rec| > rel * max(|tau_rec|, floor_i)``, where ``floor_i`` is 0.1 % of that
axis' largest recorded magnitude (at least 1e-6 N or N m), so an axis that crosses zero is not
judged against a vanishing value. Today's controller on its own recording agrees bit for bit.

``--config OTHER.toml`` answers "what would these gains have commanded on that run?": the
states are the recorded ones (the plant does not react to the new wrenches), so the differences
are the point; they are printed, and the exit code still follows the tolerance.
"""

from __future__ import annotations

import argparse
import gc
import itertools
import math
import sys
import tempfile
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt

from dp_service.controller import ControllerConfig
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.errors import ConfigError, EncodingError
from interfaces.keys import Keys
from interfaces.messages import BridgeStatus, ControllerInput, Setpoint, VehicleState
from physics.scenario import Scenario
from physics.vehicle import VehicleParams
from recordings import metadata as meta
from recordings import replay_kernel
from recordings.batch import StateArrays, decode_state_arrays, decode_wrench_taus
from recordings.channels import topic_of_key
from recordings.mcap_scan import BulkSink, ChannelInfo, McapContents, McapScanError, scan_mcap
from recordings.replay_kernel import BY_STAMP, BY_STEPS, NO_INPUT, answer_run
from runtime.cli import number

__all__ = [
    "AXES",
    "DEFAULT_TOLERANCE",
    "EXIT_DIFFERENT",
    "EXIT_UNUSABLE",
    "ReplayError",
    "ReplayResult",
    "ReplaySetup",
    "add_arguments",
    "format_result",
    "main",
    "recorded_setup",
    "replay",
    "run_args",
]

AXES: Final = ("X", "Y", "Z", "K", "M", "N")
_UNITS: Final = ("N", "N", "N", "N m", "N m", "N m")
DEFAULT_TOLERANCE: Final = 1e-9
EXIT_DIFFERENT: Final = 1
EXIT_UNUSABLE: Final = 2
_FLOOR_FRACTION: Final = 1e-3
_FLOOR_MIN: Final = 1e-6

_STATE, _SETPOINT, _RESET, _BRIDGE, _INPUT = 0, 1, 2, 3, 4


class ReplayError(ValueError):
    """The recording cannot be replayed (unreadable, no states, or no config to rebuild)."""


@dataclass(frozen=True, slots=True)
class ReplaySetup:
    """What the controller is rebuilt from: config, loop settings, and where they came from."""

    controller: ControllerConfig
    settings: LoopSettings
    source: str
    namespace: str


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """The comparison, step by step and per axis.

    Attributes:
        path: the recording.
        setup: what the controller was rebuilt from.
        stamps_ns: (M,) stamps of the compared wrenches (states answered by the replay that have a
            recorded wrench), in replay order.
        t: (M,) s since the first state's stamp.
        tau_replay, tau_recorded: (M, 6) body wrench [X, Y, Z, K, M, N], N and N m.
        states: state messages replayed (re-sent ones included); rejected: of those, rejected by
            the loop or its decoder; setpoints, resets: operator inputs replayed.
        unmatched: states answered for which the file holds no wrench (e.g. the last one).
        tolerance: the relative tolerance judged against.
        complete: the file was finished properly (False: recorder killed; replayed what is there).
        inputs: how the setpoints, resets and bridge statuses were placed among the states: at
            the steps dp-service applied them (``{ns}/controller/input``), or, in a recording
            without that channel, by the recorder's receive times (which can differ by a step).
        inputs_late: inputs applied later than dp-service did, because the state they followed
            is not in the file; inputs_unapplied: inputs whose state never came; inputs_lost:
            gaps in the inputs' sequence numbers (the recorder missed them).
        compiled_runs: runs of usual steps answered in one compiled call
            (``replay_kernel.answer_run``);
            interpreted: states handed to ``ControllerLoop.answer`` instead (the first, those
            a scheduled setpoint applies at, rejected ones, a new timeline's).
    """

    path: Path
    setup: ReplaySetup
    stamps_ns: npt.NDArray[np.int64]
    t: npt.NDArray[np.float64]
    tau_replay: npt.NDArray[np.float64]
    tau_recorded: npt.NDArray[np.float64]
    states: int
    rejected: int
    setpoints: int
    resets: int
    unmatched: int
    tolerance: float
    complete: bool
    inputs: str = "as applied"
    inputs_late: int = 0
    inputs_unapplied: int = 0
    inputs_lost: int = 0
    compiled_runs: int = 0
    interpreted: int = 0

    @property
    def diff(self) -> npt.NDArray[np.float64]:
        """(M, 6) tau_replay - tau_recorded."""
        return self.tau_replay - self.tau_recorded

    @property
    def max_abs(self) -> npt.NDArray[np.float64]:
        """(6,) largest |difference| per axis, N or N m (0 when nothing was compared)."""
        d = np.abs(self.diff)
        return d.max(axis=0) if len(d) else np.zeros(6)

    @property
    def rms(self) -> npt.NDArray[np.float64]:
        """(6,) RMS difference per axis, N or N m."""
        d = self.diff
        return np.sqrt((d * d).mean(axis=0)) if len(d) else np.zeros(6)

    @property
    def relative(self) -> npt.NDArray[np.float64]:
        """(M, 6) |difference| / max(|tau_recorded|, floor of the axis) (module docstring)."""
        rec = np.abs(self.tau_recorded)
        peak = rec.max(axis=0) if len(rec) else np.zeros(6)
        floor = np.maximum(_FLOOR_FRACTION * peak, _FLOOR_MIN)
        return np.abs(self.diff) / np.maximum(rec, floor)

    @property
    def max_relative(self) -> npt.NDArray[np.float64]:
        """(6,) largest relative difference per axis."""
        r = self.relative
        return r.max(axis=0) if len(r) else np.zeros(6)

    @property
    def first_exceeded(self) -> tuple[int, int] | None:
        """(step index, axis) of the first difference above the tolerance, or None."""
        over = self.relative > self.tolerance
        rows = np.nonzero(over.any(axis=1))[0]
        if not len(rows):
            return None
        k = int(rows[0])
        return k, int(np.argmax(over[k]))

    @property
    def ok(self) -> bool:
        """True when wrenches were compared and none differs by more than the tolerance."""
        return len(self.stamps_ns) > 0 and self.first_exceeded is None


def _float(record: dict[str, str], key: str) -> float | None:
    try:
        v = float(record[key])
    except (KeyError, ValueError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def recorded_setup(
    contents: McapContents, *, config_override: str | Path | None = None
) -> ReplaySetup:
    """The ControllerConfig and LoopSettings dp-service ran with, from the recording's metadata.

    Raises:
        ReplayError: the metadata lacks what is needed (names it), or a recorded file is invalid.
    """
    md = contents.metadata
    run = md.get(meta.RUN, {})
    scenario = None
    if meta.SCENARIO in md:
        rec = md[meta.SCENARIO]
        try:
            scenario = Scenario.from_dict(tomllib.loads(rec["text"]), path=rec["path"])
        except (ConfigError, tomllib.TOMLDecodeError, KeyError) as e:
            msg = f"the recorded scenario ({rec.get('path', '?')}) cannot be rebuilt: {e}"
            raise ReplayError(msg) from None
    rate = _float(run, "controller_rate_hz") or (scenario.rate_hz if scenario else None)
    if rate is None:
        msg = "the recording names no controller rate and no scenario (run metadata)"
        raise ReplayError(msg)
    settings = LoopSettings(rate_hz=rate, schedule=scenario.setpoints if scenario else ())
    namespace = run.get("namespace") or _namespace_from_topics(contents)
    try:
        if config_override is not None:
            cfg = ControllerConfig.from_toml(config_override)
            return ReplaySetup(cfg, settings, f"override {config_override}", namespace)
        if meta.CONTROLLER_CONFIG not in md:
            msg = (
                "the recording holds no controller_config metadata (record with --scenario "
                "or --controller-config), so pass --config FILE.toml"
            )
            raise ReplayError(msg)
        cc = md[meta.CONTROLLER_CONFIG]
        vehicle = None
        if meta.CONTROLLER_VEHICLE in md:
            cv = md[meta.CONTROLLER_VEHICLE]
            vehicle = VehicleParams.from_dict(tomllib.loads(cv["text"]), path=cv["path"])
        with tempfile.TemporaryDirectory(prefix="dp-hil-replay-") as d:
            p = Path(d) / (Path(cc["path"]).name or "controller.toml")
            p.write_text(cc["text"])
            cfg = ControllerConfig.from_toml(p, vehicle=vehicle)
    except (ConfigError, tomllib.TOMLDecodeError) as e:
        msg = f"the controller cannot be rebuilt: {e}"
        raise ReplayError(msg) from None
    return ReplaySetup(cfg, settings, f"recorded {cc['path']}", namespace)


def _namespace_from_topics(contents: McapContents) -> str:
    for ch in contents.channels.values():
        if ch.schema is not None and ch.schema.name == VehicleState.ros_type:
            return ch.topic.strip("/").removesuffix("/state")
    msg = "the recording has no run metadata and no nav_msgs/msg/Odometry channel"
    raise ReplayError(msg)


@dataclass(slots=True)
class _Events:
    """A channel's messages as the scan hands them over: receive times (ns), indices in the
    file, payloads, in file order."""

    times: list[npt.NDArray[np.uint64]]
    indices: list[npt.NDArray[np.int64]]
    payloads: list[bytes]

    def arrays(self) -> tuple[npt.NDArray[np.uint64], npt.NDArray[np.int64]]:
        if not self.times:
            return np.zeros(0, dtype=np.uint64), np.zeros(0, dtype=np.int64)
        return np.concatenate(self.times), np.concatenate(self.indices)


def _scan(path: Path) -> tuple[McapContents, dict[int, _Events], list[bytes]]:
    """One pass: the state, setpoint, reset, bridge status and controller input messages, by
    kind, and the recorded wrenches."""
    events = {kind: _Events([], [], []) for kind in (_STATE, _SETPOINT, _RESET, _BRIDGE, _INPUT)}
    wrenches: list[bytes] = []

    receive_in_publish = False  # set from the metadata, which precedes every channel

    def event_sink(kind: int) -> BulkSink:
        """Events ordered by receive time: the log time, or the publish time of a sim-time file."""
        ev = events[kind]

        def extend(log_ns: npt.NDArray[np.uint64], pub_ns: npt.NDArray[np.uint64],
                   data: list[bytes], index: npt.NDArray[np.int64]) -> None:  # fmt: skip
            ev.times.append(pub_ns if receive_in_publish else log_ns)
            ev.indices.append(index)
            ev.payloads.extend(data)

        return BulkSink(extend)

    def wrench_extend(_log: object, _pub: object, data: list[bytes], _index: object) -> None:
        wrenches.extend(data)

    def route(channel: ChannelInfo, contents: McapContents) -> BulkSink | None:
        nonlocal receive_in_publish
        receive_in_publish = meta.receive_times_in_publish_time(contents.metadata)
        ns = contents.metadata.get(meta.RUN, {}).get("namespace")
        keys = Keys(ns) if ns else None
        if keys is None:  # a recording without run metadata: go by type and topic name
            if channel.schema is not None and channel.schema.name == VehicleState.ros_type:
                keys = Keys(channel.topic.strip("/").removesuffix("/state"))
            else:
                return None
        return {
            topic_of_key(keys.state): event_sink(_STATE),
            topic_of_key(keys.setpoint): event_sink(_SETPOINT),
            topic_of_key(keys.reset): event_sink(_RESET),
            topic_of_key(keys.bridge_status): event_sink(_BRIDGE),
            topic_of_key(keys.controller_input): event_sink(_INPUT),
            topic_of_key(keys.wrench): BulkSink(wrench_extend),
        }.get(channel.topic)

    try:
        contents = scan_mcap(path, route)
    except (McapScanError, ValueError, OSError) as e:  # ValueError: a namespace in the metadata
        msg = f"{path}: cannot be read: {e}"
        raise ReplayError(msg) from None
    return contents, events, wrenches


def _ordered(events: dict[int, _Events], kinds: tuple[int, ...]) -> tuple[
        npt.NDArray[np.int8], list[bytes]]:  # fmt: skip
    """The messages of ``kinds`` in receive-time order (file order among equal times): their
    kinds and payloads."""
    times, indices, kind_of = [], [], []
    payloads: list[bytes] = []
    for kind in kinds:
        t, i = events[kind].arrays()
        times.append(t)
        indices.append(i)
        kind_of.append(np.full(len(t), kind, dtype=np.int8))
        payloads.extend(events[kind].payloads)
    t, i, k = np.concatenate(times), np.concatenate(indices), np.concatenate(kind_of)
    order = np.lexsort((i, t))
    if np.array_equal(order, np.arange(len(order))):
        return k, payloads
    return k[order], [payloads[j] for j in order.tolist()]


AS_APPLIED: Final = "as applied"
BY_RECEIVE_TIME: Final = "by receive time"


class _AppliedInputs:
    """The inputs dp-service published as it applied them, replayed at the same steps.

    dp-service applies inputs just before answering a state, and each record names the last new
    state answered then (its stamp, and the step count). Replay applies a record before the
    first state it hands the loop once the loop's last answered stamp is that stamp; the step
    count, offset by where the recording starts, keeps a stamp that repeats on a restarted
    timeline from matching early, and tells when the state a record follows is missing from the
    file (before any record matched, a later stamp tells): the record is then applied at once,
    and counted late.
    """

    __slots__ = ("_offset", "_records", "late", "lost", "next", "resets", "setpoints")

    def __init__(self, records: list[ControllerInput]) -> None:
        self._records = records
        self._offset: int | None = None  # live steps - replay steps, once a record matched
        self.next = 0
        self.late = self.setpoints = self.resets = self.lost = 0
        for a, b in itertools.pairwise(records):
            if b.sequence > a.sequence + 1:  # a restart of dp-service begins again at 0
                self.lost += b.sequence - a.sequence - 1

    @property
    def unapplied(self) -> int:
        return len(self._records) - self.next

    def due(self, loop: ControllerLoop) -> bool:
        """True when the next record applies before the state the loop is handed next."""
        return self._when(loop) is not None

    def _when(self, loop: ControllerLoop) -> str | None:
        """ "on time" or "late" when the next record applies now, else None."""
        if self.next >= len(self._records):
            return None
        rec = self._records[self.next]
        if not rec.after_state:
            return "on time"
        last = loop.last_stamp
        if last == rec.stamp_ns:
            offset = rec.steps - loop.steps if self._offset is None else self._offset
            if rec.steps - loop.steps == offset:
                self._offset = offset
                return "on time"
        if self._offset is not None:
            overdue = loop.steps + self._offset > rec.steps
        else:  # no record matched yet: a later stamp on the timeline says it was passed
            overdue = last is not None and last > rec.stamp_ns
        return "late" if overdue else None

    def pending(self) -> tuple[int, int, int]:
        """The next record for ``replay_kernel.answer_run``: (mode, stamp ns, steps), where it
        may come due (``NO_INPUT`` when none is left). Called after ``apply_due``, so the next
        record, if any, follows a state."""
        if self.next >= len(self._records):
            return NO_INPUT, 0, 0
        rec = self._records[self.next]
        if self._offset is None:
            return BY_STAMP, rec.stamp_ns, 0
        return BY_STEPS, rec.stamp_ns, rec.steps - self._offset

    def apply_due(self, loop: ControllerLoop) -> None:
        while (when := self._when(loop)) is not None:
            rec = self._records[self.next]
            self.next += 1
            self.late += when == "late"
            why = loop.apply_input(rec.kind, rec.payload)
            if rec.kind == ControllerInput.SETPOINT:
                self.setpoints += 1
            elif rec.kind == ControllerInput.RESET or why is not None:
                self.resets += 1  # an operator's reset, or a bridge's that reset the estimates


_BLOCK: Final = 4096
"""States (and wrenches) decoded at a time: the arrays of a block stay in the CPU's caches
(twice as fast as decoding an hour's states at once)."""


def _decode_states(payloads: list[bytes]) -> StateArrays:
    """``decode_state_arrays`` of the payloads, block by block."""
    if len(payloads) <= _BLOCK:
        return decode_state_arrays(payloads)
    parts = [decode_state_arrays(payloads[i : i + _BLOCK]) for i in range(0, len(payloads), _BLOCK)]
    frames = {(part.frame_id, part.child_frame_id) for part in parts if part.frame_id}
    if len(frames) > 1:  # blocks on different layouts: one call says which rows are common
        return decode_state_arrays(payloads)
    slow = {i * _BLOCK + k: st for i, part in enumerate(parts) for k, st in part.slow.items()}
    stamps, eta, nu, valid = (np.concatenate([getattr(part, name) for part in parts])
                              for name in ("stamp_ns", "eta", "nu", "valid"))  # fmt: skip
    for a in (stamps, eta, nu, valid):
        a.flags.writeable = False
    frame_id, child_frame_id = frames.pop() if frames else ("", "")
    return StateArrays(stamps, eta, nu, valid, slow, frame_id, child_frame_id)


def _applied_inputs(payloads: list[bytes], loop: ControllerLoop) -> _AppliedInputs:
    records: list[ControllerInput] = []
    for data in payloads:
        try:
            records.append(ControllerInput.from_bytes(data))
        except EncodingError as err:
            loop.rejects.add(err.reason)
    return _AppliedInputs(records)


def _blocks(kinds: npt.NDArray[np.int8], payloads: list[bytes]) -> Iterator[
        tuple[int, bytes, int, int]]:  # fmt: skip
    """The events in order as (kind, data, first, stop): each run of consecutive states as one
    ``_STATE`` block of state indices [first, stop), every other event on its own."""
    others = np.nonzero(kinds != _STATE)[0]
    states_before = others - np.arange(len(others))
    first = 0
    for at, n in zip(others.tolist(), states_before.tolist(), strict=True):
        if n > first:
            yield _STATE, b"", first, n
        first = n
        yield int(kinds[at]), payloads[at], n, n
    n_states = len(kinds) - len(others)
    if n_states > first:
        yield _STATE, b"", first, n_states


def _answer_states(loop: ControllerLoop, arrays: StateArrays, first: int, stop: int,
                   applied: _AppliedInputs | None, tau: npt.NDArray[np.float64],
                   fresh: npt.NDArray[np.bool_], compiled: bool) -> tuple[int, int]:  # fmt: skip
    """States ``first`` .. ``stop - 1`` answered as dp-service answered them, each after the
    recorded inputs due before it: runs of usual steps in one compiled call
    (``replay_kernel.answer_run``; not when ``compiled`` is False), every other state by
    ``loop.answer``. Row i of ``tau`` and ``fresh`` get state i's wrench when it was a new state
    answered. Returns (compiled calls, states handed to ``loop.answer``)."""
    P, off = loop.controller._kernel
    runs = interpreted = 0
    stamps, eta, nu, valid = arrays.stamp_ns, arrays.eta, arrays.nu, arrays.valid
    i = first
    while i < stop:
        if applied is not None and applied.due(loop):
            applied.apply_due(loop)
        start = loop.run_start() if compiled else None
        if start is not None:
            S, last, t0, gap, dt_min, dt_max, t_next = start
            mode, in_stamp, in_steps = (NO_INPUT, 0, 0) if applied is None else applied.pending()
            j, S, last, steps, dt, t_rel, was_fresh = answer_run(
                P, off, S, stamps, eta, nu, valid, i, stop, last, t0, loop.steps, gap, dt_min,
                dt_max, t_next, mode, in_stamp, in_steps, tau, fresh)  # fmt: skip
            if j > i:
                runs += 1
                loop.took_run(S, last, steps, dt, t_rel, was_fresh)
                i = j
                continue
        if not valid[i]:
            err = arrays.slow[i]
            assert isinstance(err, EncodingError)
            loop.rejects.add(err.reason)  # as dp-service counts a payload it cannot decode
        else:
            interpreted += 1
            out = loop.answer(int(stamps[i]), eta[i].tolist(), nu[i].tolist())
            if out is not None and loop.fresh:
                tau[i] = out
                fresh[i] = True
        i += 1
    return runs, interpreted


def replay(
    path: str | Path,
    *,
    config_override: str | Path | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    compiled: bool = True,
) -> ReplayResult:
    """Re-run the controller over the recording at ``path`` and compare the wrenches.

    ``compiled=False`` hands every state to ``ControllerLoop.answer`` (the same results, slower:
    what the compiled runs are checked against).

    Raises:
        ReplayError: the file cannot be read, holds no states, or the controller cannot be
            rebuilt (the message says which and what to do).
    """
    p = Path(path)
    if not tolerance >= 0.0:
        msg = f"tolerance: expected a relative tolerance >= 0, got {tolerance}"
        raise ReplayError(msg)
    contents, events, wrenches = _scan(p)
    setup = recorded_setup(contents, config_override=config_override)
    w_parts = [decode_wrench_taus(wrenches[i : i + _BLOCK])
               for i in range(0, max(len(wrenches), 1), _BLOCK)]  # fmt: skip
    w_stamps = np.concatenate([part[0] for part in w_parts])
    w_taus = np.concatenate([part[1] for part in w_parts])
    loop = ControllerLoop(setup.controller, setup.settings)
    replay_kernel.warm()
    input_topic = topic_of_key(Keys(setup.namespace).controller_input)
    applied = None
    if any(ch.topic == input_topic for ch in contents.channels.values()):
        applied = _applied_inputs(_ordered(events, (_INPUT,))[1], loop)
        kinds, payloads = _ordered(events, (_STATE,))
    else:
        kinds, payloads = _ordered(events, (_STATE, _SETPOINT, _RESET, _BRIDGE))
    arrays = _decode_states([d for d, k in zip(payloads, kinds.tolist(), strict=True)
                             if k == _STATE] if applied is None else payloads)  # fmt: skip
    n = len(arrays.stamp_ns)
    tau_out = np.zeros((n, 6))
    fresh = np.zeros(n, dtype=np.bool_)
    n_setpoints = n_resets = runs = interpreted = 0
    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop makes no reference cycles; collections would only cost time
    try:
        for kind, data, first, stop in _blocks(kinds, payloads):
            if kind == _STATE:
                r, k = _answer_states(loop, arrays, first, stop, applied, tau_out, fresh, compiled)
                runs, interpreted = runs + r, interpreted + k
            elif kind == _SETPOINT:
                n_setpoints += 1
                try:
                    loop.on_setpoint(Setpoint.from_bytes(data))
                except EncodingError as e:
                    loop.rejects.add(e.reason)
            elif kind == _BRIDGE:
                try:
                    if loop.on_bridge_status(BridgeStatus.from_bytes(data)) is not None:
                        n_resets += 1
                except EncodingError as e:
                    loop.rejects.add(e.reason)
            else:
                n_resets += 1
                loop.reset()
    finally:
        if gc_was_enabled:
            gc.enable()
    n_states = n
    if n_states == 0:
        msg = f"{p}: holds no states on {topic_of_key(Keys(setup.namespace).state)}"
        raise ReplayError(msg)
    if applied is not None:
        n_setpoints, n_resets = applied.setpoints, applied.resets
    answered = np.nonzero(fresh)[0]
    stamps_arr = arrays.stamp_ns[answered]
    # the first recorded wrench of each stamp (np.unique's index is each value's first)
    w_unique, w_first = np.unique(w_stamps, return_index=True)
    at = np.minimum(np.searchsorted(w_unique, stamps_arr), max(len(w_unique) - 1, 0))
    matched = w_unique[at] == stamps_arr if len(w_unique) else np.zeros(len(at), dtype=bool)
    unmatched = int(len(matched) - matched.sum())
    stamps_arr = np.ascontiguousarray(stamps_arr[matched])
    tau_replay = tau_out[answered[matched]]
    tau_rec = w_taus[w_first[at[matched]]].reshape(-1, 6)
    t0 = stamps_arr[0] if len(stamps_arr) else 0
    return ReplayResult(
        path=p,
        setup=setup,
        stamps_ns=stamps_arr,
        t=(stamps_arr - t0) / 1e9,
        tau_replay=tau_replay,
        tau_recorded=tau_rec,
        states=n_states,
        rejected=loop.rejects.total,
        setpoints=n_setpoints,
        resets=n_resets,
        unmatched=unmatched,
        tolerance=tolerance,
        complete=contents.complete,
        inputs=BY_RECEIVE_TIME if applied is None else AS_APPLIED,
        inputs_late=0 if applied is None else applied.late,
        inputs_unapplied=0 if applied is None else applied.unapplied,
        inputs_lost=0 if applied is None else applied.lost,
        compiled_runs=runs,
        interpreted=interpreted,
    )


def format_result(r: ReplayResult) -> str:
    """The human summary: counts, a per-axis table, and the verdict."""
    lines = [
        f"replay of {r.path}",
        f"  controller: {r.setup.source}; rate {r.setup.settings.rate_hz:g} Hz, "
        f"{len(r.setup.settings.schedule)} scheduled setpoints",
        f"  {r.states} states replayed ({r.rejected} rejected), {r.setpoints} setpoints, "
        f"{r.resets} resets; {len(r.stamps_ns)} wrenches compared, {r.unmatched} answered "
        "states without a recorded wrench",
    ]
    if not r.complete:
        lines.append("  note: the file was not finished (recorder killed?); replayed what it holds")
    if r.inputs == BY_RECEIVE_TIME and (r.setpoints or r.resets):
        lines.append(
            "  note: the file has no controller/input channel (recorded before dp-service "
            "published it): inputs placed by receive time, which can differ by a step"
        )
    if r.inputs_late or r.inputs_unapplied or r.inputs_lost:
        lines.append(
            f"  note: of the inputs dp-service applied, {r.inputs_lost} are missing from "
            f"the file, {r.inputs_late} followed a state the file lacks (applied late) "
            f"and {r.inputs_unapplied} came after the last state replayed"
        )
    lines.append("  axis        max |diff|      RMS diff   max relative")
    for i, (ax, unit) in enumerate(zip(AXES, _UNITS, strict=True)):
        lines.append(
            f"  {ax} ({unit:3s})  {r.max_abs[i]:12.4e}  {r.rms[i]:12.4e}  {r.max_relative[i]:12.4e}"
        )
    first = r.first_exceeded
    if not len(r.stamps_ns):
        lines.append("  FAILED: no recorded wrench matches a replayed state: nothing to compare")
    elif first is None:
        lines.append(f"  OK: every wrench within {r.tolerance:g} relative")
    else:
        k, i = first
        lines.append(
            f"  DIFFERENT: first above {r.tolerance:g} relative at t = {r.t[k]:.3f} s "
            f"(stamp {int(r.stamps_ns[k])} ns, step {k}), axis {AXES[i]}: replayed "
            f"{r.tau_replay[k, i]:.9g} vs recorded {r.tau_recorded[k, i]:.9g} {_UNITS[i]}; "
            f"{int((r.relative > r.tolerance).any(axis=1).sum())} of {len(r.stamps_ns)} "
            "steps exceed it"
        )
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``hil replay``."""
    p.add_argument("recording", metavar="FILE.mcap", help="a recording made by the recorder")
    p.add_argument(
        "--tolerance",
        type=number(0.0, what="relative difference"),
        default=DEFAULT_TOLERANCE,
        metavar="REL",
        help="largest relative wrench difference accepted, per axis and step: "
        "|diff| <= REL * max(|recorded|, 0.1%% of the axis' peak) "
        f"(default {DEFAULT_TOLERANCE:g})",
    )
    p.add_argument(
        "--config",
        metavar="OVERRIDE.toml",
        help="replay with this controller config instead of the recorded one: what "
        "would these gains have commanded on that run? (the states stay the recorded "
        "ones)",
    )


DESCRIPTION: Final = (
    "Re-run the current controller offline (no Zenoh) over a recording's states (log-time order), "
    "with its setpoints, resets and bridge statuses at the steps dp-service applied them, rebuilt "
    "from the recorded config, vehicle and "
    "scenario, and compare every wrench with the recorded one of the same stamp. Prints per-axis "
    "max and RMS differences and the first time they exceed the tolerance. Exit code 0: within "
    "tolerance; 1: different (or nothing to compare); 2: the file cannot be replayed."
)


def run_args(args: argparse.Namespace) -> int:
    """``hil replay`` with parsed flags."""
    import logging

    # ControllerLoop logs each setpoint it applies: in a replay that is the recording's story
    # again, not news.
    logging.getLogger("dp-service").setLevel(logging.WARNING)
    try:
        res = replay(args.recording, config_override=args.config, tolerance=args.tolerance)
    except ReplayError as e:
        print(f"hil replay: {e}", file=sys.stderr)
        return EXIT_UNUSABLE
    print(format_result(res))
    return 0 if res.ok else EXIT_DIFFERENT


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m recordings.replay FILE.mcap``."""
    p = argparse.ArgumentParser(prog="python -m recordings.replay", description=DESCRIPTION)
    add_arguments(p)
    return run_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
