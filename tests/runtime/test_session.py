"""The shared Zenoh flags: defaults keep a run private; a config file is respected unless a flag
says otherwise."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from runtime.session import (
    DEFAULT_LEASE_MS,
    SOCKET_BUFFER_BYTES,
    add_zenoh_arguments,
    settings_from_args,
    zenoh_config,
)


def _conf(*argv: str) -> Any:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    return zenoh_config(settings_from_args(p.parse_args(list(argv))))


def _get(conf: Any, key: str) -> Any:
    return json.loads(conf.get_json(key))


def test_defaults_are_peer_loopback_no_multicast_1s_lease() -> None:
    c = _conf()
    assert _get(c, "mode") == "peer"
    assert _get(c, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(c, "scouting/multicast/enabled") is False
    assert _get(c, "transport/link/tx/lease") == DEFAULT_LEASE_MS
    assert _get(c, "transport/shared_memory/enabled") is False  # see zenoh_config
    for link in ("tcp", "tls"):
        assert _get(c, f"transport/link/{link}/so_sndbuf") == SOCKET_BUFFER_BYTES
        assert _get(c, f"transport/link/{link}/so_rcvbuf") == SOCKET_BUFFER_BYTES


def test_a_config_file_is_respected_where_no_flag_is_given(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/10.0.0.9:7447"] },'
                 ' scouting: { multicast: { enabled: true } },'
                 ' transport: { link: { tx: { lease: 3000 } } } }')  # fmt: skip
    c = _conf("--zenoh-config", str(f))
    assert _get(c, "mode") == "client"
    assert _get(c, "connect/endpoints") == ["tcp/10.0.0.9:7447"]
    assert _get(c, "scouting/multicast/enabled") is True
    assert _get(c, "transport/link/tx/lease") == 3000
    assert _get(c, "transport/shared_memory/enabled") is True  # Zenoh's default: the file's say
    assert _get(c, "transport/link/tcp/so_sndbuf") is None
    # ...and a flag still overrides it
    c = _conf("--zenoh-config", str(f), "--zenoh-mode", "peer", "--lease-ms", "500",
              "--connect", "tcp/127.0.0.1:7000")  # fmt: skip
    assert _get(c, "mode") == "peer"
    assert _get(c, "transport/link/tx/lease") == 500
    assert _get(c, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
