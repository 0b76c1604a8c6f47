"""Hosts as Linux network namespaces, and the processes, observer and lossy proxy that run on them.

``Hosts(("topside", "vehicle"))`` makes one namespace per host plus a "hub" namespace (where the
router runs) and links each host to the hub with a veth pair on its own private /24:
hub 10.N.i.1, host 10.N.i.2. The hosts cannot reach each other except through the hub's processes
(the hub does not forward IP), so everything they say goes through the router. Nothing is created
in the root namespace: each veth is made directly inside its two namespaces.

Names carry the creating process id and a random tag (``dph-<pid>-<tag>-<host>``), so parallel
runs never collide; ``Hosts`` deletes its namespaces on exit even when the test failed, and
deletes leftovers of runs whose process no longer exists (an aborted pytest). Every process
started here gets ``PR_SET_PDEATHSIG`` (through ``setpriv``) so it dies with the test process.

Run as a script this module is one of two helper processes (started inside a namespace):
- ``observe``: a Zenoh client that prints each state, applied wrench and commanded wrench of a
  vehicle namespace as one line (``S|A|W stamp_ns rx_ns values...``);
- ``proxy``: a TCP proxy that delays, jitters and stalls ("loses") chunks and can drop its
  connections, standing in for netem where the kernel has no ``sch_netem``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import queue
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from support import deadline

PREFIX = "dph"
_NAME = re.compile(rf"^{PREFIX}-(\d+)-[0-9a-f]+-[a-z0-9]+$")


# --- namespaces ----------------------------------------------------------------------------------
def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_namespaces() -> list[str]:
    """Delete this module's namespaces whose creating process is gone; returns their names."""
    if shutil.which("ip") is None:
        return []
    out = _ip("netns", "list", check=False).stdout
    gone = []
    for line in out.splitlines():
        name = line.split(" ", 1)[0]
        m = _NAME.match(name)
        if m and not _pid_alive(int(m.group(1))):
            _ip("netns", "del", name, check=False)
            gone.append(name)
    return gone


def netns_unavailable() -> str | None:
    """Why namespaces and veth pairs cannot be made here (None: they can), found by trying."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    tag = f"{PREFIX}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    a, b = f"{tag}-proba", f"{tag}-probb"
    made: list[str] = []
    try:
        for ns in (a, b):
            r = _ip("netns", "add", ns, check=False)
            if r.returncode != 0:
                who = "" if os.geteuid() == 0 else f" (not root: euid {os.geteuid()})"
                return f"cannot create a network namespace{who}: {r.stderr.strip()}"
            made.append(ns)
        r = _ip("link", "add", "p0", "netns", a, "type", "veth", "peer", "name", "p1", "netns", b,
                check=False)  # fmt: skip
        if r.returncode != 0:
            return f"cannot create a veth pair between namespaces: {r.stderr.strip()}"
        r = _ip("netns", "exec", a, "true", check=False)
        if r.returncode != 0:
            return f"cannot run a process in a network namespace: {r.stderr.strip()}"
    except (OSError, subprocess.SubprocessError) as e:
        return f"cannot run `ip`: {e}"
    finally:
        for ns in made:
            _ip("netns", "del", ns, check=False)
    return None


def netem_unavailable(ns: str, dev: str) -> str | None:
    """Why ``tc qdisc ... netem`` does not work on ``dev`` in ``ns`` (None: it does), by trying."""
    if shutil.which("tc") is None:
        return "the `tc` command (iproute2) is not installed"
    r = _ip("netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", "1ms",
            check=False)  # fmt: skip
    if r.returncode != 0:
        return f"tc netem: {r.stderr.strip() or r.returncode}"
    _ip("netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root", check=False)
    return None


@dataclass(frozen=True)
class Host:
    """One host of a ``Hosts`` set: its namespace and its link to the hub.

    Attributes:
        role: e.g. "topside".
        netns: the namespace's name.
        dev: the veth end inside the host; ``hub_dev`` is its peer inside the hub.
        addr: the host's IPv4 address on that link; ``hub_addr`` the hub's.
    """

    role: str
    netns: str
    dev: str
    hub_dev: str
    addr: str
    hub_addr: str


class Hosts:
    """Namespaces for ``roles`` around a hub namespace; a context manager that always cleans up.

    Raises:
        RuntimeError: naming the failing ``ip`` command (what it made so far is deleted).
    """

    def __init__(self, roles: Sequence[str]) -> None:
        remove_stale_namespaces()
        self.tag = f"{PREFIX}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self.hub = f"{self.tag}-hub"
        self.hosts: dict[str, Host] = {}
        self._made: list[str] = []
        net = random.Random().randrange(64, 250)
        try:
            self._add_ns(self.hub)
            for i, role in enumerate(roles, start=1):
                h = Host(role=role, netns=f"{self.tag}-{role}", dev="to-hub",
                         hub_dev=f"to-{role}"[:15], addr=f"10.{net}.{i}.2",
                         hub_addr=f"10.{net}.{i}.1")  # fmt: skip
                self._add_ns(h.netns)
                self._run("link", "add", h.dev, "netns", h.netns, "type", "veth", "peer", "name",
                          h.hub_dev, "netns", self.hub)  # fmt: skip
                self._run("-n", h.netns, "addr", "add", f"{h.addr}/24", "dev", h.dev)
                self._run("-n", self.hub, "addr", "add", f"{h.hub_addr}/24", "dev", h.hub_dev)
                self._run("-n", h.netns, "link", "set", h.dev, "up")
                self._run("-n", self.hub, "link", "set", h.hub_dev, "up")
                self.hosts[role] = h
        except BaseException:
            self.close()
            raise

    def _add_ns(self, name: str) -> None:
        self._run("netns", "add", name)
        self._made.append(name)
        self._run("-n", name, "link", "set", "lo", "up")

    def _run(self, *args: str) -> None:
        r = _ip(*args, check=False)
        if r.returncode != 0:
            msg = f"`ip {' '.join(args)}` failed: {r.stderr.strip()}"
            raise RuntimeError(msg)

    def __getitem__(self, role: str) -> Host:
        return self.hosts[role]

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_link(self, role: str, *, up: bool) -> None:
        """Take ``role``'s link to the hub down or up (the host's end, as pulling its cable)."""
        h = self.hosts[role]
        self._run("-n", h.netns, "link", "set", h.dev, "up" if up else "down")

    def netem(self, role: str, spec: Sequence[str]) -> None:
        """Put ``tc netem SPEC`` on both ends of ``role``'s link (each direction delayed), or
        replace it; an empty ``spec`` removes it."""
        h = self.hosts[role]
        for ns, dev in ((h.netns, h.dev), (self.hub, h.hub_dev)):
            if spec:
                self._run("netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev, "root",
                          "netem", *spec)  # fmt: skip
            else:
                _ip("netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root", check=False)

    def close(self) -> None:
        """Delete every namespace made (their veth pairs go with them)."""
        while self._made:
            _ip("netns", "del", self._made.pop(), check=False)


# --- processes -----------------------------------------------------------------------------------
def ns_argv(netns: str | None, argv: Sequence[str]) -> list[str]:
    """``argv`` run inside ``netns`` (None: here), dying with this process (PR_SET_PDEATHSIG)."""
    cmd = list(argv)
    if shutil.which("setpriv"):
        cmd = ["setpriv", "--pdeathsig", "KILL", *cmd]
    return ["ip", "netns", "exec", netns, *cmd] if netns else cmd


class Proc:
    """A process whose merged output is read line by line: kept, logged to a file, and handed
    to ``on_line``; ``wait_line`` blocks until a line matches (an event, not a sleep)."""

    def __init__(self, argv: Sequence[str], log_path: Path, *, netns: str | None = None,
                 on_line: Callable[[str], None] | None = None) -> None:  # fmt: skip
        self.argv = ns_argv(netns, argv)
        self.log_path = log_path
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._on_line = on_line
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=env, text=True,
                                     bufsize=1)  # fmt: skip
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        with self.log_path.open("w") as log:
            for line in self.proc.stdout:
                if self._on_line is not None and line[:2] in ("S ", "A ", "W "):
                    self._on_line(line)
                    continue
                log.write(line)
                log.flush()
                with self._cond:
                    self.lines.append(line.rstrip("\n"))
                    self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_line(self, pattern: str, timeout: float = 20.0) -> str:
        """The first output line matching regex ``pattern``; TimeoutError (with the output) after
        ``timeout`` s or if the process ended without one."""
        rx = re.compile(pattern)
        timeout = deadline(timeout)
        end = time.monotonic() + timeout
        with self._cond:
            i = 0
            while True:
                for line in self.lines[i:]:
                    if rx.search(line):
                        return line
                i = len(self.lines)
                left = end - time.monotonic()
                ended = self.proc.poll() is not None and not self._reader.is_alive()
                if left <= 0 or ended:
                    tail = "\n".join(self.lines[-20:])
                    why = "ended" if ended else f"gave none within {timeout} s"
                    msg = f"{self.argv[-1]!r}: no line matching {pattern!r}; it {why}:\n{tail}"
                    raise TimeoutError(msg)
                self._cond.wait(min(left, 0.5))

    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then wait (SIGKILL after ``timeout`` s); returns the exit code."""
        self.signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(10)
        self._reader.join(5)
        return code

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self._reader.join(5)


@dataclass
class Procs:
    """The processes of one test, stopped (SIGKILL if still running) in reverse order at exit."""

    log_dir: Path
    started: list[Proc] = field(default_factory=list)

    def start(self, name: str, argv: Sequence[str], *, netns: str | None = None,
              on_line: Callable[[str], None] | None = None) -> Proc:  # fmt: skip
        p = Proc(argv, self.log_dir / f"{len(self.started):02d}-{name}.log", netns=netns,
                 on_line=on_line)  # fmt: skip
        self.started.append(p)
        return p

    def module(self, name: str, module: str, *args: str, netns: str | None = None) -> Proc:
        """``python -m module args`` (this interpreter) inside ``netns``."""
        return self.start(name, [sys.executable, "-m", module, *args], netns=netns)

    def close(self) -> None:
        for p in reversed(self.started):
            p.close()


@contextlib.contextmanager
def procs(log_dir: Path) -> Iterator[Procs]:
    ps = Procs(log_dir)
    try:
        yield ps
    finally:
        ps.close()


# --- the observer --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Seen:
    """One line of the observer: a state, an applied wrench or a commanded wrench.

    Attributes:
        kind: "S" ({ns}/state), "A" ({ns}/plant/applied_wrench) or "W" ({ns}/wrench).
        stamp_ns: the message's stamp (the state's, for all three).
        rx_ns: when the observer received it, monotonic ns (one clock for all namespaces).
        values: eta (7,) [x, y, z, qw, qx, qy, qz] (NED m, body->NED quaternion) for "S", else
            tau (6,) (body frame, N and N m).
    """

    kind: str
    stamp_ns: int
    rx_ns: int
    values: tuple[float, ...]


class Observed:
    """The observer's lines, parsed, in one queue per kind (``on_line`` of its ``Proc``)."""

    def __init__(self) -> None:
        self.q: dict[str, queue.SimpleQueue[Seen]] = {k: queue.SimpleQueue() for k in "SAW"}
        self.seen: dict[str, list[Seen]] = {k: [] for k in "SAW"}
        self._lock = threading.Lock()

    def __call__(self, line: str) -> None:
        parts = line.split()
        s = Seen(parts[0], int(parts[1]), int(parts[2]), tuple(float(v) for v in parts[3:]))
        with self._lock:
            self.seen[s.kind].append(s)
        self.q[s.kind].put(s)

    def wait_for(self, kind: str, pred: Callable[[Seen], bool], timeout: float = 20.0) -> Seen:
        """The next ``kind`` line for which ``pred`` holds; TimeoutError after
        ``deadline(timeout)`` s."""
        timeout = deadline(timeout)
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                msg = f"no {kind} line matching within {timeout} s"
                raise TimeoutError(msg)
            try:
                s = self.q[kind].get(timeout=left)
            except queue.Empty:
                continue
            if pred(s):
                return s


def observer_argv(connect: str, namespace: str) -> list[str]:
    """The observer process's command line (a Zenoh client connected to ``connect``)."""
    return [sys.executable, str(Path(__file__).resolve()), "observe", "--connect", connect,
            "--namespace", namespace]  # fmt: skip


def _observe(args: argparse.Namespace) -> int:
    import zenoh

    from interfaces.errors import EncodingError
    from interfaces.keys import Keys
    from interfaces.messages import VehicleState, Wrench
    from runtime.cli import stop_on_signals
    from runtime.session import SessionSettings, zenoh_config

    keys = Keys(args.namespace)
    out = sys.stdout
    lock = threading.Lock()

    def say(line: str) -> None:
        with lock:  # Zenoh calls back on several threads: one whole line at a time
            out.write(line + "\n")
            out.flush()

    def emit(kind: str, stamp: int, values: Sequence[float]) -> None:
        say(f"{kind} {stamp} {time.monotonic_ns()} " + " ".join(f"{v:.9g}" for v in values))

    def on_state(sample: Any) -> None:
        try:
            st = VehicleState.from_bytes(bytes(sample.payload))
        except EncodingError as e:
            say(f"rejected on {sample.key_expr} (subscribed to {keys.state}): {e}")
            return
        emit("S", st.stamp_ns, st.eta.tolist())

    def on_wrench(kind: str, key: str) -> Callable[[Any], None]:
        def callback(sample: Any) -> None:
            try:
                w = Wrench.from_bytes(bytes(sample.payload))
            except EncodingError as e:
                say(f"rejected on {sample.key_expr} (subscribed to {key}): {e}")
                return
            emit(kind, w.stamp_ns, w.tau.tolist())

        return callback

    stop = stop_on_signals()
    settings = SessionSettings(mode="client", listen=(), connect=(args.connect,))
    conf: Any = zenoh_config(settings)
    with zenoh.open(conf) as session:
        subs: list[Any] = [
            session.declare_subscriber(keys.state, on_state),
            session.declare_subscriber(keys.applied_wrench, on_wrench("A", keys.applied_wrench)),
            session.declare_subscriber(keys.wrench, on_wrench("W", keys.wrench)),
        ]
        say(f"observer ready on {keys.namespace}")
        stop.wait()
        for s in subs:
            s.undeclare()
    return 0


# --- the proxy -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Impairment:
    """What the proxy does to each direction of each connection (like netem on both link ends).

    Attributes:
        delay_ms: added one-way delay, ms.
        jitter_ms: the delay varies uniformly within +-jitter_ms (order is kept: a TCP stream).
        loss: fraction of chunks "lost": such a chunk arrives ``stall_ms`` late and holds up the
            ones behind it, which is what a lost segment does to a TCP stream (retransmission).
        stall_ms: retransmission delay of a lost chunk, ms.
        cut_every_s: drop every connection this often (0: never), and refuse new ones for
            ``cut_ms``: a link that goes away briefly.
        cut_ms: how long the proxy refuses connections after a cut, ms.
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    stall_ms: float = 200.0
    cut_every_s: float = 0.0
    cut_ms: float = 0.0

    def args(self) -> list[str]:
        return ["--delay-ms", str(self.delay_ms), "--jitter-ms", str(self.jitter_ms),
                "--loss", str(self.loss), "--stall-ms", str(self.stall_ms),
                "--cut-every-s", str(self.cut_every_s), "--cut-ms", str(self.cut_ms)]  # fmt: skip

    def netem(self) -> list[str]:
        """The same as a netem spec (per direction; cuts have no netem equivalent)."""
        spec = ["delay", f"{self.delay_ms:g}ms"]
        if self.jitter_ms:
            spec += [f"{self.jitter_ms:g}ms"]
        if self.loss:
            spec += ["loss", f"{self.loss * 100:g}%"]
        return spec


def proxy_argv(listen: str, target: str, imp: Impairment, seed: int) -> list[str]:
    """The proxy process's command line; ``listen`` and ``target`` are HOST:PORT."""
    return [sys.executable, str(Path(__file__).resolve()), "proxy", "--listen", listen,
            "--target", target, "--seed", str(seed), *imp.args()]  # fmt: skip


async def _proxy(args: argparse.Namespace) -> int:
    imp = Impairment(args.delay_ms, args.jitter_ms, args.loss, args.stall_ms, args.cut_every_s,
                     args.cut_ms)  # fmt: skip
    rng = random.Random(args.seed)
    loop = asyncio.get_running_loop()
    stats = {"connections": 0, "refused": 0, "cuts": 0, "chunks": 0, "bytes": 0, "stalls": 0}
    open_writers: set[asyncio.StreamWriter] = set()
    refuse_until = 0.0
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    async def pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        q: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def send() -> None:
            while True:
                due, data = await q.get()
                if not data:
                    return
                wait = due - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                writer.write(data)
                await writer.drain()

        sender = asyncio.create_task(send())
        last_due = 0.0
        try:
            while data := await reader.read(65536):
                delay_ms = imp.delay_ms + rng.uniform(-imp.jitter_ms, imp.jitter_ms)
                due = loop.time() + delay_ms / 1e3
                if rng.random() < imp.loss:
                    due += imp.stall_ms / 1e3
                    stats["stalls"] += 1
                last_due = due = max(due, last_due)
                stats["chunks"] += 1
                stats["bytes"] += len(data)
                q.put_nowait((due, data))
            q.put_nowait((0.0, b""))
            await sender
        except (ConnectionError, OSError):
            pass
        finally:
            sender.cancel()
            writer.close()

    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if loop.time() < refuse_until:
            stats["refused"] += 1
            writer.transport.abort()
            return
        host, port = args.target.rsplit(":", 1)
        try:
            up_reader, up_writer = await asyncio.open_connection(host, int(port))
        except OSError:
            writer.transport.abort()
            return
        stats["connections"] += 1
        pair = (writer, up_writer)
        open_writers.update(pair)
        try:
            await asyncio.gather(pump(reader, up_writer), pump(up_reader, writer))
        except asyncio.CancelledError:  # the proxy is stopping
            pass
        finally:
            open_writers.difference_update(pair)
            for w in pair:
                w.transport.abort()

    async def cutter() -> None:
        nonlocal refuse_until
        while imp.cut_every_s > 0:
            await asyncio.sleep(imp.cut_every_s)
            stats["cuts"] += 1
            refuse_until = loop.time() + imp.cut_ms / 1e3
            for w in list(open_writers):
                w.transport.abort()

    host, port = args.listen.rsplit(":", 1)
    server = await asyncio.start_server(on_client, host, int(port))
    cut_task = asyncio.create_task(cutter())
    print(f"proxy ready on {args.listen} -> {args.target}: {imp}", flush=True)
    async with server:
        await stop.wait()
        cut_task.cancel()
        for w in list(open_writers):
            w.transport.abort()
    print(f"proxy stats {json.dumps(stats)}", flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the project, if not installed
    p = argparse.ArgumentParser(prog="netns_support")
    sub = p.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("observe")
    o.add_argument("--connect", required=True)
    o.add_argument("--namespace", required=True)
    x = sub.add_parser("proxy")
    x.add_argument("--listen", required=True, metavar="HOST:PORT")
    x.add_argument("--target", required=True, metavar="HOST:PORT")
    x.add_argument("--seed", type=int, default=0)
    for name, default in (("delay-ms", 0.0), ("jitter-ms", 0.0), ("loss", 0.0), ("stall-ms", 200.0),
                          ("cut-every-s", 0.0), ("cut-ms", 0.0)):  # fmt: skip
        x.add_argument(f"--{name}", type=float, default=default)
    args = p.parse_args(argv)
    if args.cmd == "observe":
        return _observe(args)
    return asyncio.run(_proxy(args))


if __name__ == "__main__":
    sys.exit(main())
