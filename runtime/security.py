"""The secure Zenoh profile (``--secure DIR``): mutual TLS and access control by certificate name.

Every process presents its own certificate ``DIR/<identity>.pem`` (key ``DIR/<identity>-key.pem``)
signed by the run's CA ``DIR/ca.pem`` and accepts only peers whose certificate that CA signed, so a
peer without one cannot connect at all. Zenoh's access control then matches each peer by its
certificate's common name (CN = identity) and, on what this process *receives* (ingress), allows
only what :data:`POLICY` grants that identity; everything else is denied. What a process sends
(egress) is allowed to every identity of :data:`POLICY` and to nobody else.

| identity | may put on {ns}/ | may subscribe to {ns}/ | also |
|---|---|---|---|
| controller | wrench, controller/status, c./input | state, setpoint, c./reset, bridge/status | |
| plant | state, plant/** | wrench | |
| bridge | state, thrusters, bridge/** | wrench | |
| recorder | nothing | ** | |
| operator (hil CLI) | setpoint, controller/reset | ** | reset queries |
| router (zenohd) | everything, only through a router | ** | it forwards others' messages |

(c./ is controller/.) The controller also declares the reset queryable and replies to it.

Each identity may declare its own liveliness tokens ``{ns}/alive/<identity>`` and
``{ns}/alive/<identity>/<zid>`` (:mod:`runtime.sources`; the operator none) and watch and
query ``{ns}/alive/*`` and ``{ns}/alive/*/*``. Key expressions in the rules are Zenoh's: a
rule covers a message only if the rule's key expression *includes* the message's (a subscription to
``{ns}/**`` needs a rule on ``{ns}/**``; one on ``{ns}/state`` does not cover it).

Access control sees the certificate of the *link*: through a router every message carries the
router's name, so a router must run this same profile (it then checks each sender on its
ingress) and is trusted by its peers. A peer cannot tell a message the router forwards from one
it made up, so the ``router`` identity gets its rights only where a router is the way in: in
``client`` and ``router`` mode. In ``peer`` mode (``hil run --secure``, peers on one host) it
has none: a process with the router's certificate can connect, but nothing it sends is taken,
not even a subscription. Inside the namespace, the services also follow one source of
``{ns}/state`` and ``{ns}/wrench`` by its Zenoh source id (:mod:`runtime.sources`), which a
router forwards unchanged.

What a denial leaves: Zenoh (1.10) drops a denied message silently on the receiving side; the
sender is not told, no callback or counter sees it, and its log names no denied message. The
only trace is at trace level (:data:`ACL_LOG`, e.g. ``RUST_LOG=error,`` followed by it): when a
link first uses a key, the receiver logs which messages that peer may and may not send on it
("... CertCommonName(operator) ... is unauthorized to Put"), once per key and link, not per
message. So denials cannot be counted; the counts a service keeps are of what access control let
through and the service refused (``foreign_state_source``, ``foreign_wrench_source``).

Make test certificates with ``scripts/make-test-certs.sh DIR``: it keeps the CA's key in
``DIR/private/`` and the router's certificate and key in ``DIR/router/`` (give that folder to
the router: ``--secure DIR/router``), so ``--secure DIR`` gives a service neither.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from interfaces.errors import ConfigError
from interfaces.keys import DEFAULT_NAMESPACE, Keys

__all__ = [
    "ACL_LOG",
    "ALL_MESSAGES",
    "IDENTITIES",
    "POLICY",
    "ROUTED_ONLY",
    "Grant",
    "SecureSettings",
    "access_control",
    "check_cert_files",
    "check_tls_endpoints",
    "main",
    "profile_document",
    "secure_profile",
    "tls_config",
]

ALL_MESSAGES: Final = (
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
)  # fmt: skip
"""Every message type Zenoh 1.x access control filters."""


@dataclass(frozen=True, slots=True)
class Grant:
    """Messages an identity may send, on key expressions relative to the namespace.

    Attributes:
        messages: Zenoh access-control message types, e.g. ``("put",)``.
        keys: key expressions after ``{ns}/``, e.g. ``("wrench",)``; ``"**"`` is everything.
    """

    messages: tuple[str, ...]
    keys: tuple[str, ...]


_WATCH_ALIVE: Final = Grant(
    ("declare_liveliness_subscriber", "liveliness_query"), ("alive/*", "alive/*/*")
)


def _token(role: str) -> Grant:
    return Grant(("liveliness_token",), (f"alive/{role}", f"alive/{role}/*"))


POLICY: Final[Mapping[str, tuple[Grant, ...]]] = {
    "controller": (
        Grant(("put",), ("wrench", "controller/status", "controller/input")),
        Grant(("declare_subscriber",), ("state", "setpoint", "controller/reset", "bridge/status")),
        Grant(("declare_queryable", "reply"), ("controller/reset",)),
        _token("controller"),
        _WATCH_ALIVE,
    ),
    "plant": (
        Grant(("put",), ("state", "plant/**")),
        Grant(("declare_subscriber",), ("wrench",)),
        _token("plant"),
        _WATCH_ALIVE,
    ),
    "bridge": (
        Grant(("put",), ("state", "thrusters", "bridge/**")),
        Grant(("declare_subscriber",), ("wrench",)),
        _token("bridge"),
        _WATCH_ALIVE,
    ),
    "recorder": (
        Grant(("declare_subscriber",), ("**",)),
        _token("recorder"),
        _WATCH_ALIVE,
    ),
    "operator": (
        Grant(("put",), ("setpoint", "controller/reset")),
        Grant(("query",), ("controller/reset",)),
        Grant(("declare_subscriber",), ("**",)),
        _WATCH_ALIVE,
    ),
    # A Zenoh router forwards what others sent, under its own certificate: access control is per
    # link, so the router enforces this policy on what it receives and its peers trust it; only
    # where a router is the way in (access_control(via_router=True)).
    "router": (Grant(ALL_MESSAGES, ("**",)),),
}
"""What each identity (its certificate's CN) may send to a process, by namespace-relative key."""

ROUTED_ONLY: Final = frozenset({"router"})
"""Identities of :data:`POLICY` whose grants apply only in client or router mode."""

ACL_LOG: Final = "zenoh::net::routing::interceptor::access_control=trace"
"""The Zenoh log filter under which a receiver says, per link and key, what access control lets
that peer send (for ``RUST_LOG``; off by default: some 20 lines per key and link)."""

IDENTITIES: Final = tuple(POLICY)
"""The identities the policy knows: controller, plant, bridge, recorder, operator, router."""

_NAME: Final = re.compile(r"[A-Za-z0-9_-]+")


@dataclass(frozen=True, slots=True)
class SecureSettings:
    """Where one process's certificates are and which policy it enforces.

    Attributes:
        cert_dir: folder holding ``ca.pem`` and ``<identity>.pem`` + ``<identity>-key.pem``.
        identity: the certificate this process presents (its CN is what peers' policies see).
        namespace: the namespace the policy's keys are under; None: any namespace (``**/...``).

    Raises:
        ConfigError: if ``identity`` is not a plain file-name stem or ``namespace`` is invalid.
    """

    cert_dir: str
    identity: str
    namespace: str | None = DEFAULT_NAMESPACE

    def __post_init__(self) -> None:
        if not isinstance(self.identity, str) or _NAME.fullmatch(self.identity) is None:
            msg = (f"--identity: expected a certificate name of [A-Za-z0-9_-] such as "
                   f"{', '.join(IDENTITIES)}, got {self.identity!r}")  # fmt: skip
            raise ConfigError(msg)
        if self.namespace is not None:
            try:
                Keys(self.namespace)
            except ValueError as e:
                raise ConfigError(str(e)) from None

    @property
    def ca_path(self) -> Path:
        """The CA certificate every peer's certificate must be signed by."""
        return Path(self.cert_dir) / "ca.pem"

    @property
    def cert_path(self) -> Path:
        """This process's certificate (PEM)."""
        return Path(self.cert_dir) / f"{self.identity}.pem"

    @property
    def key_path(self) -> Path:
        """This process's private key (PEM, PKCS#8)."""
        return Path(self.cert_dir) / f"{self.identity}-key.pem"


def check_cert_files(settings: SecureSettings) -> None:
    """Check that the CA, the certificate and the key exist, can be read and hold PEM data.

    Raises:
        ConfigError: naming the file and what is wrong with it (and how to make test ones).
    """
    hint = f"(make test certificates with: scripts/make-test-certs.sh {settings.cert_dir})"
    for what, path, marker in (
        ("CA certificate", settings.ca_path, "-----BEGIN CERTIFICATE-----"),
        (f"certificate of identity {settings.identity!r}", settings.cert_path,
         "-----BEGIN CERTIFICATE-----"),
        (f"private key of identity {settings.identity!r}", settings.key_path, "PRIVATE KEY-----"),
    ):  # fmt: skip
        if not path.is_file():
            problem = "is not a file" if path.exists() else "does not exist"
            msg = f"--secure {settings.cert_dir}: {what} {path} {problem} {hint}"
            raise ConfigError(msg)
        try:
            text = path.read_text(errors="replace")
        except OSError as e:
            msg = f"--secure {settings.cert_dir}: {what} {path} cannot be read: {e.strerror}"
            raise ConfigError(msg) from None
        if marker not in text:
            msg = (
                f"--secure {settings.cert_dir}: {what} {path} holds no PEM "
                f"'{marker.strip('-')}' block"
            )
            raise ConfigError(msg)


def check_tls_endpoints(endpoints: Sequence[str], what: str) -> None:
    """Raise ConfigError unless every endpoint is ``tls/...`` (``what``: "connect" or "listen")."""
    for e in endpoints:
        if not isinstance(e, str) or not e.startswith("tls/"):
            shown = e.split("/", 1)[-1] if isinstance(e, str) else "HOST:PORT"
            msg = (f"{what} endpoint {e!r}: with --secure only TLS endpoints are allowed "
                   f"(tls/HOST:PORT, e.g. tls/{shown})")  # fmt: skip
            raise ConfigError(msg)


def tls_config(settings: SecureSettings) -> dict[str, Any]:
    """The ``transport/link/tls`` section: mutual TLS, the same certificate for both roles.

    A Zenoh peer both listens and connects, so its one certificate serves as TLS server and client;
    the name a peer dials (e.g. 127.0.0.1) must be in the listener's subjectAltName.
    """
    cert, key = str(settings.cert_path), str(settings.key_path)
    return {
        "root_ca_certificate": str(settings.ca_path),
        "listen_certificate": cert, "listen_private_key": key,
        "connect_certificate": cert, "connect_private_key": key,
        "enable_mtls": True, "verify_name_on_connect": True, "close_link_on_expiration": True,
    }  # fmt: skip


def access_control(namespace: str | None = DEFAULT_NAMESPACE, *,
                   via_router: bool = False) -> dict[str, Any]:  # fmt: skip
    """The ``access_control`` section enforcing :data:`POLICY` under ``namespace``.

    Ingress rules per identity (matched by certificate CN), one egress rule allowing everything to
    the identities of the policy, default deny (so a peer whose CN is not in the policy gets
    nothing and can send nothing). ``via_router`` (client or router mode): the identities of
    :data:`ROUTED_ONLY` get their grants; otherwise they are like an unknown name.
    """
    prefix = "**" if namespace is None else Keys(namespace).namespace
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    known = [i for i in IDENTITIES if via_router or i not in ROUTED_ONLY]
    subjects = [{"id": ident, "cert_common_names": [ident]} for ident in known]
    for ident, grants in POLICY.items():
        if ident not in known:
            continue
        ids = []
        for i, g in enumerate(grants):
            rid = f"{ident}-in-{i}"
            ids.append(rid)
            rules.append(
                {
                    "id": rid,
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": list(g.messages),
                    "key_exprs": [_join(prefix, k) for k in g.keys],
                }
            )
        policies.append({"id": f"{ident}-in", "rules": ids, "subjects": [ident]})
    rules.append({"id": "egress-to-known", "permission": "allow", "flows": ["egress"],
                  "messages": list(ALL_MESSAGES), "key_exprs": ["**"]})  # fmt: skip
    policies.append({"id": "egress", "rules": ["egress-to-known"], "subjects": known})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}  # fmt: skip


def _join(prefix: str, key: str) -> str:
    """``prefix/key`` in canonical form (``**/**`` is not a valid key expression: ``**`` is)."""
    return "**" if prefix == key == "**" else f"{prefix}/{key}"


def secure_profile(settings: SecureSettings, mode: str = "peer") -> dict[str, Any]:
    """The Zenoh config fragment of ``--secure``: TLS links only, mutual TLS, access control
    (the router identity trusted only in ``client`` and ``router`` mode).

    Keys are Zenoh config paths (for ``Config.insert_json5``); see :func:`profile_document` for
    the same as one nested JSON5 document.
    """
    return {
        "transport/link/protocols": ["tls"],
        "transport/link/tls": tls_config(settings),
        "access_control": access_control(settings.namespace,
                                         via_router=mode in ("client", "router")),
    }  # fmt: skip


def profile_document(
    settings: SecureSettings,
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "peer",
) -> dict[str, Any]:
    """A whole Zenoh config (e.g. for a ``zenohd`` router) holding :func:`secure_profile`."""
    doc: dict[str, Any] = {"mode": mode, "scouting": {"multicast": {"enabled": False}},
                           "listen": {"endpoints": list(listen)},
                           "connect": {"endpoints": list(connect)}}  # fmt: skip
    for path, value in secure_profile(settings, mode).items():
        node = doc
        *parents, leaf = path.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m runtime.security DIR --identity NAME``: print the profile as JSON5."""
    p = argparse.ArgumentParser(
        prog="python -m runtime.security",
        description="Print the secure Zenoh config (mutual TLS + access control) of one identity, "
        "e.g. for a zenohd router: zenohd -c FILE.json5.",
    )
    p.add_argument("cert_dir", metavar="DIR", help="folder made by scripts/make-test-certs.sh")
    p.add_argument(
        "--identity", required=True, help=f"certificate to present ({', '.join(IDENTITIES)})"
    )
    p.add_argument(
        "-n",
        "--namespace",
        default=DEFAULT_NAMESPACE,
        help=f"namespace of the policy (default {DEFAULT_NAMESPACE}; '*' for any)",
    )
    p.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--mode", choices=("peer", "client", "router"), default="peer")
    args = p.parse_args(argv)
    try:
        s = SecureSettings(args.cert_dir, args.identity,
                           None if args.namespace == "*" else args.namespace)  # fmt: skip
        check_cert_files(s)
        check_tls_endpoints(args.listen, "listen")
        check_tls_endpoints(args.connect, "connect")
    except ConfigError as e:
        print(f"runtime.security: {e}", file=sys.stderr)
        return 2
    doc = profile_document(s, listen=args.listen, connect=args.connect, mode=args.mode)
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
