"""Readers independent of our own codecs, for checking what the recorder wrote.

Fixtures:

- ``read_mcap(path)``: mcap's StreamReader (which reads a file without summary or footer up to
  where it was cut off) with mcap-ros2-support's CDR decoder; ``complete``: a DataEnd record
  was read (a killed recorder's file ends with a footer but no DataEnd).
- ``read_rosbags(path)``: rosbags (the pure-Python rosbag2 library) opens the file as it is and
  deserialises every message with the typestore it builds from the file's schemas; each message
  must also decode with the project's codec to the same bytes, and ``rosbags-convert`` must turn
  the file into a rosbag2 bag.
- ``read_node(path)``: the @mcap/core TypeScript reader (with @foxglove/rosmsg2-serialization)
  through ``read_mcap.cjs``; skipped, with the reason, where Node.js or the packages
  (``make test`` installs them into .venv/node when npm exists) are missing.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
REFERENCE = REPO / "recordings" / "reference"
NODE_MODULES = REPO / ".venv" / "node" / "node_modules"


@dataclass
class Decoded:
    """What an independent reader found: messages (topic, log_time, publish_time, decoded),
    channels by topic, schemas by name, metadata by name, and whether the file was finished."""

    messages: list[tuple[str, int, int, Any]] = field(default_factory=list)
    channels: dict[str, Any] = field(default_factory=dict)
    schemas: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False

    def on(self, topic: str) -> list[tuple[int, int, Any]]:
        return [(lt, pt, m) for t, lt, pt, m in self.messages if t == topic]


def _read_mcap(path: Path) -> Decoded:
    """Read ``path`` with mcap's stream reader and decode CDR with mcap_ros2 (cut-off tolerant)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, DataEnd, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    out = Decoded()
    factory = DecoderFactory()
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    decoders: dict[int, Callable[[bytes], Any]] = {}
    with path.open("rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                    out.schemas[rec.name] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    out.channels[rec.topic] = rec
                elif isinstance(rec, Metadata):
                    out.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, DataEnd):
                    out.complete = True
                elif isinstance(rec, Message):
                    ch = channels[rec.channel_id]
                    if ch.message_encoding == "cdr":
                        dec = decoders.get(ch.schema_id)
                        if dec is None:
                            dec = factory.decoder_for("cdr", schemas[ch.schema_id])
                            assert dec is not None
                            decoders[ch.schema_id] = dec
                        value: Any = dec(rec.data)
                    elif ch.message_encoding == "json":
                        value = json.loads(rec.data)
                    else:
                        value = bytes(rec.data)
                    out.messages.append((ch.topic, rec.log_time, rec.publish_time, value))
        except (EndOfFile, ValueError, EOFError):  # a record cut off by a killed writer
            assert not out.complete
    return out


def node_reader_missing() -> str | None:
    """Why the Node.js check cannot run here, or None."""
    if shutil.which("node") is None:
        return "Node.js is not installed: the @mcap/core reader check needs `node`"
    if not (NODE_MODULES / "@mcap" / "core").is_dir():
        return (
            f"@mcap/core is not installed in {NODE_MODULES} "
            "(`make test` installs it when npm is available)"
        )
    return None


def _read_node(path: Path) -> list[dict[str, Any]]:
    """The JSON lines of ``read_mcap.cjs`` for ``path`` (@mcap/core + rosmsg2-serialization)."""
    reason = node_reader_missing()
    if reason is not None:
        pytest.skip(reason)
    env = dict(os.environ, NODE_PATH=str(NODE_MODULES))
    script = Path(__file__).with_name("read_mcap.cjs")
    res = subprocess.run(
        ["node", str(script), str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    return [json.loads(line) for line in res.stdout.splitlines() if line.strip()]


@pytest.fixture
def read_mcap() -> Callable[[Path], Decoded]:
    """read_mcap(path): mcap's stream reader + mcap_ros2's decoder (tolerates a cut-off file)."""
    return _read_mcap


@pytest.fixture
def read_node() -> Callable[[Path], list[dict[str, Any]]]:
    """read_node(path): the JSON lines of the @mcap/core reader (skips where Node.js is absent)."""
    return _read_node


@pytest.fixture
def reference_files() -> list[Path]:
    files = sorted(REFERENCE.glob("*.mcap"))
    assert [p.stem for p in files] == ["current", "pitch90", "schedule"]
    return files


@dataclass
class RosbagsRead:
    """What rosbags found: (topic, log_time, message) in file order, types and QoS by topic, and
    the metadata.yaml rosbags-convert wrote."""

    messages: list[tuple[str, int, Any]]
    types: dict[str, str]
    qos: dict[str, list[Any]]
    converted: dict[str, Any]

    def on(self, topic: str) -> list[tuple[int, Any]]:
        return [(t, m) for top, t, m in self.messages if top == topic]


def _read_rosbags(path: Path, tmp: Path) -> RosbagsRead:
    from rosbags.highlevel import AnyReader
    from ruamel.yaml import YAML

    from interfaces.messages import MESSAGE_TYPES

    ours = {cls.ros_type: cls for cls in MESSAGE_TYPES}
    out = RosbagsRead([], {}, {}, {})
    with AnyReader([path]) as reader:
        for c in reader.connections:
            out.types[c.topic] = c.msgtype
            out.qos[c.topic] = list(c.ext.offered_qos_profiles)
        for conn, log_time, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            # rosbags' reading holds every byte: it writes the same message back
            assert reader.typestore.serialize_cdr(msg, conn.msgtype) == raw, conn.topic
            cls = ours.get(conn.msgtype)
            if cls is not None:  # and the project reads the same bytes
                assert cls.from_bytes(raw).to_bytes() == raw, conn.topic
            out.messages.append((conn.topic, log_time, msg))
    dst = tmp / f"{path.stem}-rosbag2"
    res = subprocess.run(
        ["rosbags-convert", "--src", str(path), "--dst", str(dst), "--dst-storage", "sqlite3"],
        capture_output=True, text=True, timeout=120, check=False,
        env=dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}"),
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    out.converted = YAML(typ="safe").load((dst / "metadata.yaml").read_text())
    info = out.converted["rosbag2_bagfile_information"]
    assert info["message_count"] == len(out.messages)
    return out


@pytest.fixture
def read_rosbags(tmp_path: Path) -> Callable[[Path], RosbagsRead]:
    """read_rosbags(path): rosbags' Reader and rosbags-convert on the file as it is."""
    return lambda path: _read_rosbags(path, tmp_path)
