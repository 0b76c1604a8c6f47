"""--secure: the certificate script, the profile builder, and the policy enforced on real processes.

The integration tests start plant-service and dp-service with ``--secure`` on loopback TLS and
talk to them from this process with sessions of each identity. "Cannot" assertions are bounded by
the allowed path: the plant runs a fixed number of periods and exits, and by then an attacker has
had every one of them to get through.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from support import Alive, Inbox, Net

from dp_service.__main__ import main as dp_main
from interfaces.errors import ConfigError
from interfaces.keys import Keys, Role
from interfaces.messages import ControllerStatus, VehicleState, Wrench
from plant_service.__main__ import main as plant_main
from runtime.security import (
    IDENTITIES,
    POLICY,
    SecureSettings,
    access_control,
    check_cert_files,
)
from runtime.security import main as security_main
from runtime.session import (
    DEFAULT_LISTEN,
    DEFAULT_SECURE_LISTEN,
    SessionSettings,
    add_zenoh_arguments,
    free_tcp_port,
    settings_from_args,
    zenoh_config,
)

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "make-test-certs.sh"
LEAVES = (
    "controller",
    "plant",
    "bridge",
    "recorder",
    "operator",
    "router",
    "unauthorised",
    "intruder",
)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    subprocess.run([str(SCRIPT), str(d)], check=True, capture_output=True, text=True, timeout=60)
    return d


def _openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], check=False, capture_output=True, text=True,
                          timeout=30).stdout  # fmt: skip


def _parser(identity: str | None = "plant", namespace: bool = True) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    if namespace:
        p.add_argument("-n", "--namespace", default="hil/bluerov2")
    add_zenoh_arguments(p, identity=identity)
    return p


# --- the certificate script ----------------------------------------------------------------------
def _dir(certs: Path, name: str) -> Path:
    """Where the script puts the certificate of ``name``: the router's in its own folder."""
    return certs / "router" if name == "router" else certs


def test_script_makes_a_ca_and_one_certificate_per_identity(certs: Path) -> None:
    for name in LEAVES:
        d = _dir(certs, name)
        subject = _openssl("x509", "-in", str(d / f"{name}.pem"), "-noout", "-subject")
        assert subject.strip().endswith(f"CN = {'controller' if name == 'intruder' else name}")
        assert (d / f"{name}-key.pem").stat().st_mode & 0o777 == 0o600
        text = _openssl("x509", "-in", str(d / f"{name}.pem"), "-noout", "-text")
        assert "TLS Web Server Authentication, TLS Web Client Authentication" in text
        assert "DNS:localhost, IP Address:127.0.0.1" in text
    verify = _openssl("verify", "-CAfile", str(certs / "ca.pem"),
                      *(str(_dir(certs, n) / f"{n}.pem") for n in LEAVES))  # fmt: skip
    ok = {line.split(":")[0] for line in verify.splitlines() if line.endswith(": OK")}
    assert ok == {str(_dir(certs, n) / f"{n}.pem") for n in LEAVES if n != "intruder"}
    other = _openssl(
        "verify",
        "-CAfile",
        str(certs / "private" / "other-ca" / "ca.pem"),
        str(certs / "intruder.pem"),
    )
    assert other.strip() == f"{certs / 'intruder.pem'}: OK"


def test_the_services_folder_holds_neither_the_ca_key_nor_the_router_key(certs: Path) -> None:
    keys = {p.name for p in certs.glob("*-key.pem")}
    assert keys == {f"{n}-key.pem" for n in LEAVES if n != "router"}
    assert (certs / "private" / "ca-key.pem").stat().st_mode & 0o777 == 0o600
    # a service given DIR cannot present the router's certificate; the router's folder can
    with pytest.raises(ConfigError, match=r"identity 'router' .*router.pem does not exist"):
        check_cert_files(SecureSettings(str(certs), "router"))
    check_cert_files(SecureSettings(str(certs / "router"), "router"))
    for role in ("controller", "plant", "operator"):
        check_cert_files(SecureSettings(str(certs), role))


def test_script_moves_an_older_folder_to_the_private_layout(tmp_path: Path) -> None:
    _script(tmp_path)
    before = (tmp_path / "private" / "ca-key.pem").read_bytes()
    # the layout of the script's older version: every key in DIR itself
    (tmp_path / "private" / "ca-key.pem").rename(tmp_path / "ca-key.pem")
    for f in ("router.pem", "router-key.pem"):
        (tmp_path / "router" / f).rename(tmp_path / f)
    out = _script(tmp_path)
    assert f"moved {tmp_path}/ca-key.pem to {tmp_path}/private/ca-key.pem" in out
    assert "made  " not in out  # every certificate still verifies: kept
    assert (tmp_path / "private" / "ca-key.pem").read_bytes() == before
    assert not list(tmp_path.glob("ca-key.pem")) and not list(tmp_path.glob("router*.pem"))


def _script(d: Path) -> str:
    return subprocess.run([str(SCRIPT), str(d)], check=True, capture_output=True, text=True,
                          timeout=60).stdout  # fmt: skip


def test_script_is_idempotent_and_remakes_what_is_missing(tmp_path: Path) -> None:
    first = _script(tmp_path)
    assert first.count("made  ") == 10  # 2 CAs, 8 leaves
    before = {p.name: p.read_bytes() for p in tmp_path.glob("*.pem")}
    second = _script(tmp_path)
    assert second.count("kept  ") == 10 and "made  " not in second
    assert {p.name: p.read_bytes() for p in tmp_path.glob("*.pem")} == before
    (tmp_path / "plant-key.pem").unlink()
    third = _script(tmp_path)
    assert [s for s in third.splitlines() if s.startswith("made")] == [
        f"made  {tmp_path}/plant.pem (CN=plant, issuer ca.pem) and its key {tmp_path}/plant-key.pem"
    ]
    assert (tmp_path / "controller.pem").read_bytes() == before["controller.pem"]
    # another host name for a two-machine setup: every leaf is remade with it, the CAs are kept
    fourth = subprocess.run([str(SCRIPT), str(tmp_path), "--san", "IP:10.1.2.3"], check=True,
                            capture_output=True, text=True, timeout=60).stdout  # fmt: skip
    assert (fourth.count("kept  "), fourth.count("made  ")) == (2, 8)
    assert (tmp_path / "ca.pem").read_bytes() == before["ca.pem"]
    sans = _openssl("x509", "-in", str(tmp_path / "plant.pem"), "-noout", "-ext", "subjectAltName")
    assert sans.split("\n")[1].strip() == (
        "DNS:localhost, IP Address:127.0.0.1, IP Address:0:0:0:0:0:0:0:1, IP Address:10.1.2.3"
    )


# --- flags and the profile -----------------------------------------------------------------------
def test_default_endpoints_are_loopback_with_and_without_secure(certs: Path) -> None:
    plain = settings_from_args(_parser().parse_args([]))
    assert plain.listen == (DEFAULT_LISTEN,) == ("tcp/127.0.0.1:0",) and plain.secure is None
    secure = settings_from_args(_parser().parse_args(["--secure", str(certs)]))
    assert secure.listen == (DEFAULT_SECURE_LISTEN,) == ("tls/127.0.0.1:0",)
    assert secure.secure == SecureSettings(str(certs), "plant", "hil/bluerov2")


def _own_inet_sockets() -> set[tuple[str, str, str]]:
    """(protocol, local address:port hex, state) of this process's listening TCP and bound UDP
    sockets, from /proc (state 0A is LISTEN; UDP sockets are all 07)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    found = set()
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/self/net/{proto}") as f:
            next(f)
            for line in f:
                cols = line.split()
                if cols[9] in inodes and (proto.startswith("udp") or cols[3] == "0A"):
                    found.add((proto, cols[1], cols[3]))
    return found


@pytest.mark.parametrize("secure", [False, True], ids=["plain", "secure"])
def test_a_default_session_listens_on_loopback_only(certs: Path, secure: bool) -> None:
    import zenoh

    args = _parser().parse_args(["--secure", str(certs)] if secure else [])
    before = _own_inet_sockets()
    with zenoh.open(zenoh_config(settings_from_args(args))):
        opened = _own_inet_sockets() - before
    # exactly one TCP listener, on 127.0.0.1 (0100007F), and no UDP socket at all
    assert len(opened) == 1
    ((proto, local, state),) = opened
    assert (proto, local.split(":")[0], state) == ("tcp", "0100007F", "0A")


def test_a_connect_only_session_does_not_listen_anywhere() -> None:
    import zenoh

    before = _own_inet_sockets()
    # Zenoh's own peer default would be tcp/[::]:0 (every interface)
    with zenoh.open(zenoh_config(SessionSettings(connect=(f"tcp/127.0.0.1:{free_tcp_port()}",),
                                                 listen=()))):  # fmt: skip
        assert _own_inet_sockets() - before == set()


def test_identity_flag_overrides_the_role(certs: Path) -> None:
    s = settings_from_args(_parser().parse_args(["--secure", str(certs), "--identity", "bridge",
                                                 "-n", "lab/rov2"]))  # fmt: skip
    assert s.secure == SecureSettings(str(certs), "bridge", "lab/rov2")
    assert s.secure.cert_path == certs / "bridge.pem"
    assert s.secure.key_path == certs / "bridge-key.pem"
    assert s.secure.ca_path == certs / "ca.pem"
    # a program without a namespace flag enforces the policy on every namespace
    s2 = settings_from_args(_parser(namespace=False).parse_args(["--secure", str(certs)]))
    assert s2.secure is not None and s2.secure.namespace is None


def test_secure_needs_an_identity(certs: Path) -> None:
    with pytest.raises(ConfigError, match=r"--secure .*: name the certificate this process "
                       r"presents with --identity NAME \(one of controller, plant, bridge, "
                       r"recorder, operator, router\)"):  # fmt: skip
        settings_from_args(_parser(identity=None).parse_args(["--secure", str(certs)]))


@pytest.mark.parametrize("flag", ["--connect", "--listen"])
def test_secure_refuses_tcp_endpoints(certs: Path, flag: str) -> None:
    args = _parser().parse_args(["--secure", str(certs), flag, "tcp/127.0.0.1:7447"])
    with pytest.raises(ConfigError) as info:
        settings_from_args(args)
    assert str(info.value) == (
        f"{flag} endpoint 'tcp/127.0.0.1:7447': with --secure only TLS endpoints are allowed "
        "(tls/HOST:PORT, e.g. tls/127.0.0.1:7447)"
    )


def test_secure_refuses_tcp_endpoints_from_a_config_file(certs: Path, tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ connect: { endpoints: ["tcp/10.0.0.2:7447"] } }')
    s = SessionSettings(listen=(DEFAULT_SECURE_LISTEN,), config_file=str(f),
                        secure=SecureSettings(str(certs), "operator"))  # fmt: skip
    with pytest.raises(ConfigError, match=r"^connect endpoint 'tcp/10.0.0.2:7447': with --secure"):
        zenoh_config(s)


@pytest.mark.parametrize("name", ["ca.pem", "controller.pem", "controller-key.pem"])
def test_a_missing_certificate_file_is_named(certs: Path, tmp_path: Path, name: str) -> None:
    for n in ("ca.pem", "controller.pem", "controller-key.pem"):
        if n != name:
            (tmp_path / n).write_bytes((certs / n).read_bytes())
    with pytest.raises(ConfigError) as info:
        check_cert_files(SecureSettings(str(tmp_path), "controller"))
    assert str(info.value).startswith(f"--secure {tmp_path}: ")
    assert (
        f"{tmp_path / name} does not exist (make test certificates with: "
        f"scripts/make-test-certs.sh {tmp_path})" in str(info.value)
    )


def test_an_unusable_certificate_file_is_named(certs: Path, tmp_path: Path) -> None:
    (tmp_path / "ca.pem").write_bytes((certs / "ca.pem").read_bytes())
    (tmp_path / "plant.pem").mkdir()
    with pytest.raises(ConfigError) as info:
        check_cert_files(SecureSettings(str(tmp_path), "plant"))
    assert str(info.value) == (
        f"--secure {tmp_path}: certificate of identity 'plant' "
        f"{tmp_path}/plant.pem is not a file (make test certificates with: "
        f"scripts/make-test-certs.sh {tmp_path})"
    )
    (tmp_path / "plant.pem").rmdir()
    (tmp_path / "plant.pem").write_bytes((certs / "plant.pem").read_bytes())
    (tmp_path / "plant-key.pem").write_text("not a key\n")
    with pytest.raises(ConfigError) as info2:
        check_cert_files(SecureSettings(str(tmp_path), "plant"))
    assert str(info2.value) == (
        f"--secure {tmp_path}: private key of identity 'plant' "
        f"{tmp_path}/plant-key.pem holds no PEM 'PRIVATE KEY' block"
    )


def test_services_refuse_to_start_naming_the_missing_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert dp_main(["--secure", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith(
        f"dp-service: --secure {tmp_path}: CA certificate {tmp_path}/ca.pem does not exist"
    )
    assert plant_main(["--secure", str(tmp_path), "--connect", "tcp/127.0.0.1:7447"]) == 2
    assert capsys.readouterr().err == (
        "plant-service: --connect endpoint 'tcp/127.0.0.1:7447': with --secure only TLS "
        "endpoints are allowed (tls/HOST:PORT, e.g. tls/127.0.0.1:7447)\n"
    )


def test_bad_identity_and_namespace_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"--identity: expected a certificate name of "
                       r"\[A-Za-z0-9_-\] such as controller, .*, got '../ca'"):  # fmt: skip
        SecureSettings("/tmp", "../ca")
    with pytest.raises(ConfigError, match=r"namespace: .* got 'a/\*'"):
        SecureSettings("/tmp", "plant", "a/*")


def test_zenoh_config_holds_the_profile(certs: Path) -> None:
    secure = SecureSettings(str(certs), "controller", "v/v1")
    conf: Any = zenoh_config(SessionSettings(listen=("tls/127.0.0.1:0",), secure=secure))
    get = lambda key: json.loads(conf.get_json(key))  # noqa: E731
    assert get("transport/link/protocols") == ["tls"]
    tls = get("transport/link/tls")
    assert {k: tls[k] for k in ("root_ca_certificate", "connect_certificate", "listen_certificate",
                                "connect_private_key", "listen_private_key", "enable_mtls",
                                "verify_name_on_connect")} == {
        "root_ca_certificate": str(certs / "ca.pem"),
        "connect_certificate": str(certs / "controller.pem"),
        "listen_certificate": str(certs / "controller.pem"),
        "connect_private_key": str(certs / "controller-key.pem"),
        "listen_private_key": str(certs / "controller-key.pem"),
        "enable_mtls": True, "verify_name_on_connect": True,
    }  # fmt: skip
    acl = get("access_control")
    assert (acl["enabled"], acl["default_permission"]) == (True, "deny")
    ours = access_control("v/v1")
    fields = ("id", "permission", "flows", "messages", "key_exprs")
    assert [tuple(r[f] for f in fields) for r in acl["rules"]] == [
        tuple(r[f] for f in fields) for r in ours["rules"]
    ]
    assert [(x["id"], x["cert_common_names"]) for x in acl["subjects"]] == [
        (x["id"], x["cert_common_names"]) for x in ours["subjects"]
    ]
    assert [(x["rules"], x["subjects"]) for x in acl["policies"]] == [
        (x["rules"], x["subjects"]) for x in ours["policies"]
    ]
    assert get("transport/link/tx/lease") == 1000


def _who_may(acl: dict[str, Any], message: str, key: str) -> set[str]:
    """Identities an ingress allow rule lets send ``message`` on ``key`` (Zenoh's rule: the rule's
    key expression must include the message's)."""
    from zenoh import KeyExpr

    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: set(s["cert_common_names"]) for s in acl["subjects"]}
    who: set[str] = set()
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = rules[rid]
            if (
                r["flows"] == ["ingress"]
                and message in r["messages"]
                and any(KeyExpr(k).includes(KeyExpr(key)) for k in r["key_exprs"])
            ):
                for sid in pol["subjects"]:
                    who |= subjects[sid]
    return who


def test_policy_who_may_do_what() -> None:
    k = Keys("lab/rov_1")
    ns = k.namespace
    acl = access_control(ns)
    may = lambda message, key: _who_may(acl, message, key) - {"router"}  # noqa: E731
    assert may("put", k.wrench) == {"controller"}
    assert may("put", k.state) == {"plant", "bridge"}
    assert may("put", k.setpoint) == {"operator"}
    assert may("put", k.reset) == {"operator"}
    assert may("query", k.reset) == {"operator"}
    assert may("put", k.controller_status) == {"controller"}
    assert may("put", k.thrusters) == {"bridge"}
    assert may("put", k.applied_wrench) == {"plant"}
    assert may("put", k.truth) == {"plant"}
    assert {"recorder", "operator"} <= may("declare_subscriber", k.truth)
    assert may("put", f"{ns}/bridge/status") == {"bridge"}
    assert may("declare_queryable", k.reset) == {"controller"}
    assert may("reply", k.reset) == {"controller"}
    assert may("declare_subscriber", k.all) == {"recorder", "operator"}
    assert may("declare_subscriber", k.wrench) == {"plant", "bridge", "recorder", "operator"}
    assert may("declare_subscriber", k.state) == {"controller", "recorder", "operator"}
    assert may("declare_subscriber", k.bridge_status) == {"controller", "recorder", "operator"}
    assert may("declare_subscriber", "lab/**") == set()  # not outside the namespace
    assert may("declare_liveliness_subscriber", k.alive_any) == set(IDENTITIES) - {"router"}
    assert may("declare_liveliness_subscriber", k.alive_sources) == set(IDENTITIES) - {"router"}
    assert may("liveliness_query", k.alive(Role.CONTROLLER)) == set(IDENTITIES) - {"router"}
    for role in Role:
        assert may("liveliness_token", k.alive(role)) == {role.value}
        assert may("liveliness_token", k.alive_source(role, "0a1b")) == {role.value}
    for message in ("put", "delete", "declare_subscriber", "query", "liveliness_token"):
        assert may(message, "other/ns/wrench") == set()
    assert may("delete", k.wrench) == set()
    # peer mode (no router on the way): the router's identity may send nothing at all
    assert _who_may(acl, "put", k.wrench) == {"controller"}
    assert _who_may(acl, "put", k.state) == {"plant", "bridge"}
    assert not any("router" in str(r) for r in acl["subjects"] + acl["policies"])
    # client or router mode: the router (it forwards) may send anything in the namespace only
    routed = access_control(ns, via_router=True)
    assert _who_may(routed, "put", k.wrench) == {"controller", "router"}
    assert _who_may(routed, "put", k.state) == {"plant", "bridge", "router"}
    assert _who_may(routed, "put", "other/ns/wrench") == set()
    # egress: everything, but only to the identities of the policy; nothing else is allowed
    for a, known in ((acl, set(IDENTITIES) - {"router"}), (routed, set(IDENTITIES))):
        egress = [r for r in a["rules"] if r["flows"] == ["egress"]]
        assert [(r["key_exprs"], r["permission"]) for r in egress] == [(["**"], "allow")]
        assert {r["permission"] for r in a["rules"]} == {"allow"}
        assert {s["id"] for s in a["subjects"]} == known
        assert "unauthorised" not in set().union(*(s["cert_common_names"] for s in a["subjects"]))
    assert set(IDENTITIES) == set(POLICY)


def test_the_router_identity_is_trusted_in_client_and_router_mode_only(certs: Path) -> None:
    for mode, trusted in (("peer", False), ("client", True), ("router", True)):
        conf = zenoh_config(SessionSettings(
            mode=mode, listen=() if mode == "client" else ("tls/127.0.0.1:0",),
            connect=("tls/127.0.0.1:7447",) if mode == "client" else (),
            secure=SecureSettings(str(certs), "plant", "lab/rov_1")))  # fmt: skip
        acl = json.loads(conf.get_json("access_control"))
        assert ("router" in _who_may(acl, "put", "lab/rov_1/wrench")) is trusted, mode


def test_policy_for_any_namespace() -> None:
    acl = access_control(None, via_router=True)
    assert _who_may(acl, "put", "a/b/wrench") == {"controller", "router"}
    assert _who_may(acl, "put", "a/b/state") == {"plant", "bridge", "router"}
    assert _who_may(acl, "declare_subscriber", "**") == {"recorder", "operator", "router"}
    assert _who_may(access_control(None), "put", "a/b/state") == {"plant", "bridge"}


def test_profile_printer_writes_a_config_zenoh_accepts(
    certs: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import zenoh

    assert security_main([str(certs / "router"), "--identity", "router", "-l",
                          "tls/127.0.0.1:7447", "--mode", "router"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    doc = json.loads(text)
    assert doc["mode"] == "router" and doc["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert doc["access_control"] == access_control("hil/bluerov2", via_router=True)
    conf = zenoh.Config.from_json5(text)
    cert = json.loads(conf.get_json("transport/link/tls/listen_certificate"))
    assert cert == str(certs / "router" / "router.pem")
    assert security_main([str(certs), "--identity", "nobody"]) == 2
    assert f"{certs}/nobody.pem does not exist" in capsys.readouterr().err


# --- real processes ------------------------------------------------------------------------------
class Seen(Alive):
    """Alive that also remembers every role it ever saw (``ever``), gone or not."""

    def __init__(self) -> None:
        super().__init__()
        self.ever: set[str] = set()

    def __call__(self, sample: Any) -> None:
        super().__call__(sample)
        with self.cond:
            self.ever.add(str(sample.key_expr).rsplit("/", 1)[-1])


class Peer:
    """A session of this test process with one identity; counts states and liveliness it sees."""

    def __init__(self, settings: SessionSettings, keys: Keys) -> None:
        import zenoh

        self.session = zenoh.open(zenoh_config(settings))
        self.alive = Seen()
        self.states = Inbox(VehicleState.from_bytes)
        self._decls = [
            self.session.liveliness().declare_subscriber(keys.alive_any, self.alive, history=True),
            self.session.declare_subscriber(keys.state, self.states),
        ]

    def peers(self) -> set[str]:
        return {str(z) for z in self.session.info.peers_zid()}

    def close(self) -> None:
        for d in self._decls:
            d.undeclare()
        self.session.close()


def secure_peer(certs: Path, identity: str, keys: Keys, *, listen: tuple[str, ...] = (),
                connect: tuple[str, ...] = ()) -> Peer:  # fmt: skip
    secure = SecureSettings(str(_dir(certs, identity)), identity, keys.namespace)
    return Peer(SessionSettings(listen=listen, connect=connect, secure=secure), keys)


@pytest.fixture
def operator(certs: Path, net: Net) -> Iterator[Peer]:
    """The test's rendezvous: an operator-identity session listening on tls/127.0.0.1:PORT."""
    p = secure_peer(certs, "operator", net.keys, listen=(f"tls/127.0.0.1:{net.port}",))
    yield p
    p.close()


def service_args(certs: Path, net: Net, *extra: str) -> list[str]:
    return ["--namespace", net.keys.namespace, "--connect", f"tls/127.0.0.1:{net.port}",
            "--secure", str(certs), *extra]  # fmt: skip


@pytest.mark.integration
def test_allowed_path_over_mutual_tls(
    certs: Path, net: Net, spawn: Any, operator: Peer, tmp_path: Path
) -> None:
    keys = net.keys
    s = operator.session
    wrenches = Inbox(Wrench.from_bytes)
    status = Inbox(ControllerStatus.from_bytes)
    everything: dict[str, int] = {}
    lock = threading.Lock()

    def count(sample: Any) -> None:
        with lock:
            everything[str(sample.key_expr)] = everything.get(str(sample.key_expr), 0) + 1

    subs = [s.declare_subscriber(keys.wrench, wrenches),
            s.declare_subscriber(keys.controller_status, status),
            s.declare_subscriber(keys.all, count)]  # fmt: skip
    ctrl = spawn("dp_service", *service_args(certs, net))
    operator.alive.wait("controller")
    # The operator may not put states: the controller must neither answer nor even count these.
    rogue = {10**15 + i for i in range(20)}
    for stamp in sorted(rogue):
        st = VehicleState(stamp_ns=stamp, eta=[0, 0, 0, 1, 0, 0, 0], nu=[0] * 6)
        s.put(keys.state, st.to_bytes())
    summary = tmp_path / "plant.json"
    plant = spawn("plant_service", *service_args(certs, net, "--mode", "lockstep", "--steps", "300",
                                                  "--summary", str(summary)))  # fmt: skip
    assert plant.wait(60) == 0, plant.log()
    fig = json.loads(summary.read_text())
    # 300 steps answered; the answer to the last state (301) may come before the summary is out
    assert (fig["steps"], fig["stale_wrenches"], fig["rejected_total"]) == (301, 0, 0)
    assert fig["wrenches"] in (300, 301)
    # what the operator saw: every state of the plant (and its own 20) and each one's answer
    stamps = []
    while not wrenches.q.empty():
        stamps.append(wrenches.q.get()[1].stamp_ns)
    assert not rogue & set(stamps)
    assert stamps[:300] == [k * 10_000_000 for k in range(300)]
    last = None
    while not status.q.empty():
        last = status.q.get()[1]
    assert last is not None and last.steps >= 300 and last.rejected_total == 0
    assert everything[keys.state] == 301 + 20
    # the operator may reset the controller's estimates (a query the controller answers)
    replies = [r for r in s.get(keys.reset, timeout=10.0) if r.ok is not None]
    assert [bytes(r.ok.payload) for r in replies] == [b"reset"]
    for sub in subs:
        sub.undeclare()
    ctrl.signal(2)
    assert ctrl.wait(30) == 0
    log = ctrl.log()
    assert "secure: mutual TLS as 'controller'" in log
    assert "reset requested (query on" in log  # applied at the next state: there is none
    assert "stopping after 301 steps, 0 rejected inputs" in log


@pytest.mark.integration
def test_a_peer_with_a_certificate_from_another_ca_cannot_connect(
    certs: Path, net: Net, spawn: Any, operator: Peer, tmp_path: Path
) -> None:
    keys = net.keys
    plant_port = free_tcp_port()
    plant = spawn("plant_service", *service_args(
        certs, net, "--listen", f"tls/127.0.0.1:{plant_port}", "--mode", "realtime", "--no-wait",
        "--steps", "150"))  # fmt: skip
    operator.alive.wait("plant")
    # CN=controller, signed by another CA; it trusts the real CA, so only the services refuse it
    intruder = secure_peer(
        certs,
        "intruder",
        keys,
        connect=(f"tls/127.0.0.1:{net.port}", f"tls/127.0.0.1:{plant_port}"),
    )
    try:
        assert intruder.peers() == set()  # neither the rendezvous nor the plant took it
        assert plant.wait(60) == 0, plant.log()
        assert operator.states.count == 151
        assert (intruder.states.count, intruder.alive.ever, intruder.peers()) == (0, set(), set())
    finally:
        intruder.close()
    assert "invalid peer certificate: UnknownIssuer" in plant.log()


@pytest.mark.integration
def test_a_plain_tcp_peer_cannot_connect_to_a_tls_listener(
    net: Net, spawn: Any, operator: Peer, certs: Path
) -> None:
    keys = net.keys
    plant_port = free_tcp_port()
    plant = spawn("plant_service", *service_args(
        certs, net, "--listen", f"tls/127.0.0.1:{plant_port}", "--mode", "realtime", "--no-wait",
        "--steps", "150"))  # fmt: skip
    operator.alive.wait("plant")
    to = (f"tcp/127.0.0.1:{net.port}", f"tcp/127.0.0.1:{plant_port}")
    plain = Peer(SessionSettings(connect=to, listen=()), keys)
    try:
        assert plain.peers() == set()
        assert plant.wait(60) == 0, plant.log()
        assert operator.states.count == 151
        assert (plain.states.count, plain.alive.ever, plain.peers()) == (0, set(), set())
    finally:
        plain.close()
    assert "received corrupt message of type InvalidContentType" in plant.log()


@pytest.mark.integration
@pytest.mark.parametrize("identity", ["controller", "operator", "unauthorised", "router"])
def test_only_the_controller_identity_moves_the_vehicle(
    certs: Path, net: Net, spawn: Any, operator: Peer, tmp_path: Path, identity: str
) -> None:
    """An attacker that knows every state's stamp (the operator relays them) answers each state
    with a 60 N surge wrench. The plant applies it only when the attacker is the controller
    identity (the check that this harness would see an attack get through). The router's
    certificate (from its own folder) gets nothing in a peer-mode run: no router is on the way."""
    keys = net.keys
    applied = Inbox(Wrench.from_bytes)
    sub = operator.session.declare_subscriber(keys.applied_wrench, applied)
    plant_port = free_tcp_port()
    summary = tmp_path / "plant.json"
    plant = spawn("plant_service", *service_args(
        certs, net, "--listen", f"tls/127.0.0.1:{plant_port}", "--mode", "realtime", "--no-wait",
        "--steps", "150", "--summary", str(summary)))  # fmt: skip
    operator.alive.wait("plant")
    (plant_zid,) = operator.peers()
    attacker = secure_peer(certs, identity, keys, connect=(f"tls/127.0.0.1:{plant_port}",))
    pub = attacker.session.declare_publisher(keys.wrench)
    push = (60.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    sent = [0]

    def answer(sample: Any) -> None:
        stamp = VehicleState.from_bytes(bytes(sample.payload)).stamp_ns
        pub.put(Wrench(stamp_ns=stamp, tau=push).to_bytes())
        sent[0] += 1

    relay = operator.session.declare_subscriber(keys.state, answer)
    try:
        assert plant_zid in attacker.peers()  # TLS is fine: the certificate is the right CA's
        assert plant.wait(60) == 0, plant.log()
    finally:
        relay.undeclare()
        pub.undeclare()
        attacker.close()
        sub.undeclare()
    fig = json.loads(summary.read_text())
    taus = []
    while not applied.q.empty():
        taus.append(tuple(applied.q.get()[1].tau.tolist()))
    assert fig["steps"] == 151 and len(taus) == 150
    assert sent[0] >= 75  # the attacker joins while the plant runs: it answers the rest
    if identity == "controller":
        # most of what it sent moved the vehicle: on a loaded machine the relay (state to this
        # process, then the attacker's put) can be slow enough that the last ones arrive after
        # the plant's last step; a refused identity gets none through (below)
        assert fig["wrenches"] >= sent[0] // 2
        assert taus.count(push) >= sent[0] // 2
    else:
        # nothing reached the plant at all: not even a stale or rejected wrench
        assert (fig["wrenches"], fig["stale_wrenches"], fig["rejected_total"]) == (0, 0, 0)
        assert set(taus) == {(0.0,) * 6}
        assert fig["zero_thrust_periods"] == 150
    # what the attacker itself could see: the operator may watch, an unknown name gets nothing
    if identity in ("unauthorised", "router"):
        assert (attacker.states.count, attacker.alive.ever) == (0, set())
    else:
        # (its own subscription reaches the plant over its own new link: later than the relay's)
        assert attacker.states.count >= sent[0] // 2 and "plant" in attacker.alive.ever
