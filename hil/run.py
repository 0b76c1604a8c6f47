"""``hil run``: a scenario as separate OS processes over Zenoh, watched from here.

The launcher listens on one loopback port (the run's rendezvous); plant-service and dp-service
connect to it, and dp-service also to plant-service's own listener, so that their link is
redialled after a stall of either side. It waits for both liveliness tokens, shows progress
from the state stream, stops everything cleanly, and prints a summary. A process that dies makes
it stop the others and exit non-zero naming it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from hil.metrics import RunMetrics
from interfaces.errors import ConfigError, EncodingError
from interfaces.keys import DEFAULT_NAMESPACE, Keys, Role
from interfaces.messages import ControllerStatus, VehicleState
from physics.scenario import Scenario
from runtime.session import SessionSettings, free_tcp_port, zenoh_config

__all__ = ["RunFailed", "RunOptions", "RunResult", "run_scenario"]

log = logging.getLogger("hil")

EXIT_PROCESS_DIED = 3
EXIT_NOT_SETTLED = 1


class RunFailed(RuntimeError):  # noqa: N818 - public name (hil.run.__all__), renaming breaks callers
    """A service died or never came up; the message names it."""


@dataclass(frozen=True, slots=True)
class RunOptions:
    """How to launch a run.

    Attributes:
        port: loopback TCP port the launcher listens on (0: pick a free one).
        secure: a certificate folder (scripts/make-test-certs.sh): every link is mutual TLS
            and every process enforces the access-control policy; None: plain TCP.
        namespace: key-expression namespace of the run.
        log_dir: where each service's log goes (``<run_id>-<service>.log``).
        startup_timeout: how long to wait for both services to be live, s.
        progress: write a progress line to this stream (None: quiet).
        extra_args: extra command-line flags per process name ("plant", "controller", "recorder").
        recording: where the recorder writes the run's MCAP file: a folder (the file is then
            ``<run_id>.mcap`` in it) or a ``.mcap`` path; None: no recorder.
    """

    port: int = 0
    namespace: str = DEFAULT_NAMESPACE
    secure: str | None = None
    log_dir: Path = Path("recordings/logs")
    startup_timeout: float = 30.0
    progress: TextIO | None = None
    extra_args: dict[str, list[str]] = field(default_factory=dict)
    recording: Path | None = Path("recordings")


@dataclass(frozen=True, slots=True)
class RunResult:
    """What a run produced: the state stream as the launcher saw it, and each service's figures."""

    scenario: Scenario
    t: np.ndarray
    stamps_ns: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    eta_d: np.ndarray
    plant_summary: dict[str, Any]
    controller_status: ControllerStatus | None
    wall_time_s: float
    run_id: str
    logs: dict[str, Path]
    recording: Path | None = None
    recorder_error: str | None = None
    """Why the recording is missing or incomplete (the recorder failed during the run), or None."""
    truth_stamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    eta_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    """The plant's true state (``{ns}/plant/truth``), empty unless its sensors or link are not
    ideal: then ``eta`` is what the controller got."""

    def metrics(self) -> RunMetrics:
        """Errors and settling of the true state when the plant sent it (its sensors or link
        are not ideal), else of the states the controller got."""
        sc = self.scenario
        eta, t, eta_d = self.eta, self.t, self.eta_d
        if len(self.truth_stamps_ns):
            eta = self.eta_true
            t = (self.truth_stamps_ns - self.truth_stamps_ns[0]) / 1e9
            eta_d = np.array([sc.setpoint_at(float(tk)) for tk in t]).reshape(-1, 7)
        return RunMetrics.compute(t, eta, eta_d, t_from=sc.setpoints[-1].t,
                                  position_tol=sc.position_tol_m,
                                  attitude_tol_deg=sc.attitude_tol_deg)  # fmt: skip


class _Child:
    def __init__(self, name: str, cmd: list[str], log_path: Path) -> None:
        self.name = name
        self.log_path = log_path
        self._log = log_path.open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=env)  # fmt: skip

    def tail(self, n: int = 15) -> str:
        self._log.flush()
        lines = self.log_path.read_text(errors="replace").splitlines()
        return "\n".join("    " + s for s in lines[-n:])

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``timeout``; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(2)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("%s did not stop within %.0f s: killing it", self.name, timeout)
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return int(self.proc.returncode)


class _Watcher:
    """The launcher's own subscriptions: liveliness, the state stream, the controller status."""

    def __init__(self, session: Any, keys: Keys, n_expected: int) -> None:
        import zenoh

        self.alive: set[str] = set()
        self.alive_changed = threading.Condition()
        self.stamps = np.zeros(n_expected + 16, dtype=np.int64)
        self.states = np.zeros((n_expected + 16, 13))
        self.n = 0
        self.status: ControllerStatus | None = None
        self.truth: dict[int, np.ndarray] = {}  # stamp -> the plant's true state, when it sends it
        self._lock = threading.Lock()
        self._subs = [
            session.liveliness().declare_subscriber(keys.alive_any, self._on_alive, history=True),
            session.declare_subscriber(keys.state, self._on_state),
            session.declare_subscriber(
                keys.controller_status,
                self._on_status,
            ),
            session.declare_subscriber(keys.truth, self._on_truth),
        ]
        self._zenoh = zenoh

    def _on_alive(self, sample: Any) -> None:
        role = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.alive_changed:
            if sample.kind == self._zenoh.SampleKind.PUT:
                self.alive.add(role)
            else:
                self.alive.discard(role)
            self.alive_changed.notify_all()

    def _on_state(self, sample: Any) -> None:
        try:
            st = VehicleState.from_bytes(bytes(sample.payload))
        except EncodingError:
            return
        with self._lock:
            if self.n and st.stamp_ns == self.stamps[self.n - 1]:
                return  # a lockstep re-send
            if self.n == len(self.stamps):
                self.stamps = np.concatenate([self.stamps, np.zeros_like(self.stamps)])
                self.states = np.concatenate([self.states, np.zeros_like(self.states)])
            self.stamps[self.n] = st.stamp_ns
            self.states[self.n, :7] = st.eta
            self.states[self.n, 7:] = st.nu
            self.n += 1

    def _on_truth(self, sample: Any) -> None:
        try:
            st = VehicleState.from_bytes(bytes(sample.payload))
        except EncodingError:
            return
        with self._lock:
            self.truth[st.stamp_ns] = np.concatenate([st.eta, st.nu])

    def _on_status(self, sample: Any) -> None:
        try:
            self.status = ControllerStatus.from_bytes(bytes(sample.payload))
        except EncodingError:
            return

    def wait_alive(self, roles: set[str], timeout: float, check: Callable[[], None]) -> None:
        deadline = time.monotonic() + timeout
        with self.alive_changed:
            while not roles <= self.alive:
                check()
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = ", ".join(sorted(roles - self.alive))
                    msg = f"no liveliness token from {missing} within {timeout:.0f} s"
                    raise RunFailed(msg)
                self.alive_changed.wait(min(left, 0.2))

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            return self.stamps[: self.n].copy(), self.states[: self.n].copy()


def _service_cmd(module: str, scenario: Scenario, keys: Keys, port: int, extra: list[str],
                 secure: str | None = None) -> list[str]:  # fmt: skip
    return [sys.executable, "-m", module, "--scenario", scenario.path or scenario.name,
            "--namespace", keys.namespace, "--connect", _endpoint(port, secure),
            *_secure_flags(secure), *extra]  # fmt: skip


def _endpoint(port: int, secure: str | None) -> str:
    return f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"


def _secure_flags(secure: str | None) -> list[str]:
    return ["--secure", secure] if secure else []


def _port_free(port: int) -> bool:
    """Whether nothing listens on 127.0.0.1:``port`` (connections of an earlier run that are
    still in TIME_WAIT do not count: Zenoh's listener reuses the address too)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def warm_kernels() -> float:
    """Compile, or load from their on-disk cache, the numba kernels of the controller, the
    plant and the bridge's pilot mapping; returns the seconds it took (a few after an install
    or a change, then well under 1)."""
    from bridge import pilot_kernel
    from dp_service import kernel as controller_kernel
    from plant_service import kernel as plant_kernel

    t0 = time.perf_counter()
    controller_kernel.warm()
    plant_kernel.warm()
    pilot_kernel.warm()
    return time.perf_counter() - t0


def run_scenario(scenario: Scenario, options: RunOptions | None = None) -> RunResult:
    """Launch, run and stop one scenario.

    Raises:
        RunFailed: naming a service that died or never came up.
        ConfigError: ``options.port`` is in use (0 picks a free one), or a certificate file of
            ``options.secure`` is missing or bad.
    """
    import zenoh

    opts = options or RunOptions()
    keys = Keys(opts.namespace)
    secure = None
    if opts.secure:
        from runtime.security import SecureSettings, check_cert_files

        secure = SecureSettings(opts.secure, "operator", keys.namespace)
        check_cert_files(secure)
    if opts.port == 0:
        port = free_tcp_port()
        if opts.progress is not None:
            print(f"  listening on {_endpoint(port, opts.secure)} (--port 0: a free port)",
                  file=opts.progress, flush=True)  # fmt: skip
    elif not _port_free(opts.port):
        msg = (f"--port {opts.port}: in use on 127.0.0.1 (another run or Zenoh router?); "
               "stop it, give another port, or --port 0 for any free one")  # fmt: skip
        raise ConfigError(msg)
    else:
        port = opts.port
    # Once here rather than in each service at once (they would each compile the same code).
    took = warm_kernels()
    if took > 2.0:
        log.info("compiled the numba kernels in %.1f s (once after an install or a change)", took)
    run_id = time.strftime("%Y%m%d-%H%M%S") + f"-{scenario.name}"
    opts.log_dir.mkdir(parents=True, exist_ok=True)
    summary_path = opts.log_dir / f"{run_id}-plant-summary.json"
    # The services read the effective scenario (overrides included) from one file; it also
    # documents the run next to its logs.
    scenario_file = opts.log_dir / f"{run_id}-scenario.toml"
    scenario_file.write_text(scenario.to_toml())
    scenario = dataclasses.replace(scenario, path=str(scenario_file))
    settings = SessionSettings(listen=(_endpoint(port, opts.secure),), secure=secure)
    children: list[_Child] = []
    recording = _recording_path(opts.recording, run_id)
    recorder: _Child | None = None
    recorder_error: str | None = None
    t_wall = time.monotonic()
    try:
        session = zenoh.open(zenoh_config(settings))
    except zenoh.ZError as e:  # taken since the check above
        msg = f"--port {port}: cannot listen on {settings.listen[0]}: {e}"
        raise ConfigError(msg) from None
    with session:
        # it grows as states arrive: memory follows the run, not what the scenario announces
        watcher = _Watcher(session, keys, min(scenario.steps + 1, 1 << 16))

        def check() -> None:
            for c in children:
                code = c.proc.poll()
                if code is not None:
                    msg = (
                        f"{c.name} exited with code {code} before the run ended; "
                        f"its log ({c.log_path}):\n{c.tail()}"
                    )
                    raise RunFailed(msg)

        try:
            to_recorder: list[str] = []
            if recording is not None:
                # Started and live first, so it holds state 0; the services connect to it
                # directly, and a session that connects waits for the subscriptions of its peer.
                recorder, to_recorder = _start_recorder(recording, scenario, keys, port, run_id,
                                                        watcher, opts)  # fmt: skip
            # dp-service also dials the plant's own listener: Zenoh redials a configured
            # endpoint after a stall of either side, a link that gossip found it does not.
            plant_endpoint = _endpoint(free_tcp_port(), opts.secure)
            ctrl = _Child("dp-service", _service_cmd("dp_service", scenario, keys, port,
                          ["--connect", plant_endpoint, *to_recorder,
                           *opts.extra_args.get("controller", [])], opts.secure),
                          opts.log_dir / f"{run_id}-dp-service.log")  # fmt: skip
            children.append(ctrl)
            plant = _Child("plant-service", _service_cmd("plant_service", scenario, keys, port,
                           ["--listen", plant_endpoint, "--summary", str(summary_path),
                            *to_recorder, *opts.extra_args.get("plant", [])], opts.secure),
                           opts.log_dir / f"{run_id}-plant-service.log")  # fmt: skip
            children.append(plant)
            watcher.wait_alive(
                {Role.CONTROLLER.value, Role.PLANT.value}, opts.startup_timeout, check
            )
            log.info("both services live on %s (rendezvous tcp/127.0.0.1:%d)", keys.namespace, port)
            _follow(scenario, watcher, plant, ctrl, opts.progress)
            code = plant.proc.wait()
            if code != 0:
                msg = (
                    f"plant-service exited with code {code}; "
                    f"its log ({plant.log_path}):\n{plant.tail()}"
                )
                raise RunFailed(msg)
            if ctrl.proc.poll() is not None:
                check()
        finally:
            codes = {c.name: c.stop() for c in children}
            if recorder is not None:  # last: it finishes the file once the others have gone
                recorder_error = _stop_recorder(recorder)
        bad = {n: c for n, c in codes.items() if c not in (0, -2)}
        if bad:
            msg = ", ".join(f"{n} exited with code {c}" for n, c in bad.items())
            raise RunFailed(msg)
        stamps, states = watcher.snapshot()
        status = watcher.status
        truth_stamps = np.array(sorted(watcher.truth), dtype=np.int64)
        eta_true = np.array([watcher.truth[k][:7] for k in truth_stamps]).reshape(-1, 7)
    wall = time.monotonic() - t_wall
    plant_summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    t0 = stamps[0] if len(stamps) else 0
    t = (stamps - t0) / 1e9
    eta_d = np.array([scenario.setpoint_at(float(tk)) for tk in t]).reshape(-1, 7)
    return RunResult(
        scenario=scenario, t=t, stamps_ns=stamps, eta=states[:, :7], nu=states[:, 7:],
        eta_d=eta_d, plant_summary=plant_summary, controller_status=status,
        wall_time_s=wall, run_id=run_id,
        logs={c.name: c.log_path for c in [*children, *([recorder] if recorder else [])]},
        recording=recording, recorder_error=recorder_error, truth_stamps_ns=truth_stamps,
        eta_true=eta_true,
    )  # fmt: skip


def _recording_path(where: Path | None, run_id: str) -> Path | None:
    if where is None:
        return None
    return where if where.suffix == ".mcap" else where / f"{run_id}.mcap"


def recorder_priority_flags(scenario: Scenario) -> list[str]:
    """The recorder runs nicer than the loop in lockstep, where the loop waits for nothing but
    the CPU; in realtime at normal priority, so that it reads at once and never holds the
    publishers back (see ``recordings.recorder.LOCKSTEP_RECEIVE_NICE``)."""
    from physics.scenario import Mode
    from recordings.recorder import LOCKSTEP_RECEIVE_NICE

    if scenario.mode is Mode.LOCKSTEP:
        return ["--receive-nice", str(LOCKSTEP_RECEIVE_NICE)]
    return []


def recorder_time_flags(scenario: Scenario) -> list[str]:
    """A lockstep run is recorded on its simulated time (log times, /clock); a realtime run on
    the receive time (see ``recordings.recorder``)."""
    from physics.scenario import Mode

    return ["--sim-time"] if scenario.mode is Mode.LOCKSTEP else []


def recorder_command(
    output: Path,
    *,
    namespace: str,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    scenario: str | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """Command line that starts a recorder process (what ``hil run`` launches)."""
    cmd = [sys.executable, "-m", "recordings.recorder", "-o", str(output), "-n", namespace]
    for e in connect:
        cmd += ["--connect", e]
    for e in listen:
        cmd += ["--listen", e]
    if scenario:
        cmd += ["--scenario", scenario]
    return [*cmd, *extra]


def _start_recorder(recording: Path, scenario: Scenario, keys: Keys, port: int, run_id: str,
                    watcher: _Watcher, opts: RunOptions) -> tuple[_Child, list[str]]:  # fmt: skip
    """Start the recorder, wait for its token; the flags that connect a service to it."""
    rec_port = free_tcp_port()
    cmd = recorder_command(
        recording, namespace=keys.namespace, connect=[_endpoint(port, opts.secure)],
        listen=[_endpoint(rec_port, opts.secure)], scenario=scenario.path or scenario.name,
        extra=[*recorder_priority_flags(scenario), *recorder_time_flags(scenario),
               *_secure_flags(opts.secure),
               *opts.extra_args.get("recorder", [])])  # fmt: skip
    rec = _Child("recorder", cmd, opts.log_dir / f"{run_id}-recorder.log")

    def check() -> None:
        code = rec.proc.poll()
        if code is not None:
            msg = (f"recorder exited with code {code} at start; its log ({rec.log_path}):\n"
                   f"{rec.tail()}")  # fmt: skip
            rec.stop()
            raise RunFailed(msg)

    try:
        watcher.wait_alive({Role.RECORDER.value}, opts.startup_timeout, check)
    except RunFailed:
        rec.stop()
        raise
    return rec, ["--connect", _endpoint(rec_port, opts.secure)]


def _stop_recorder(rec: _Child) -> str | None:
    """SIGINT the recorder (it finishes the file); None, or what went wrong with the recording."""
    code = rec.stop(timeout=30.0)
    if code == 0:
        return None
    lines = rec.log_path.read_text(errors="replace").splitlines()[-15:]
    tail = "\n".join("    " + s for s in lines)
    return f"recorder exited with code {code}; its log ({rec.log_path}):\n{tail}"


def _follow(scenario: Scenario, watcher: _Watcher, plant: _Child, ctrl: _Child,
            out: TextIO | None) -> None:  # fmt: skip
    """Wait for the plant to finish, showing progress, and fail fast if the controller dies."""
    tty = out is not None and out.isatty()
    last_print = 0.0
    t_start = time.monotonic()
    while plant.proc.poll() is None:
        if ctrl.proc.poll() is not None:
            plant.stop()
            msg = (f"dp-service exited with code {ctrl.proc.returncode} during the run; "
                   f"its log ({ctrl.log_path}):\n{ctrl.tail()}")  # fmt: skip
            raise RunFailed(msg)
        with contextlib.suppress(subprocess.TimeoutExpired):
            plant.proc.wait(0.1)
        now = time.monotonic()
        if out is not None and now - last_print >= (0.5 if tty else 5.0):
            last_print = now
            with watcher._lock:
                n = watcher.n
                st = watcher.states[n - 1].copy() if n else None
                stamp0 = watcher.stamps[0] if n else 0
                stamp = watcher.stamps[n - 1] if n else 0
            if st is None:
                continue
            t_sim = (stamp - stamp0) / 1e9
            eta_d = scenario.setpoint_at(t_sim)
            e_p = float(np.linalg.norm(st[:3] - eta_d[:3]))
            e_q = float(np.degrees(2 * np.arccos(min(1.0, abs(float(st[3:7] @ eta_d[3:]))))))
            line = (f"  [{t_sim:6.1f}/{scenario.duration:g} s] position error {e_p:7.3f} m, "
                    f"attitude error {e_q:6.2f} deg, {n} states, "
                    f"{n / (now - t_start):6.0f} states/s")  # fmt: skip
            out.write(("\r" + line) if tty else (line + "\n"))
            out.flush()
    if tty and out is not None:
        out.write("\n")
