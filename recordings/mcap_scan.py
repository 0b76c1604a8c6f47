"""A fast, forgiving MCAP reader: one pass over the data section, messages as raw bytes.

Written for replay speed and for files whose writer died: it walks the records in file order,
decompresses each chunk (zstd, lz4 or none) and stops cleanly at the first record that is cut
off, so a file without its summary and footer (a recorder killed with SIGKILL) still gives every
complete chunk. It never reads the summary section. mcap's own reader stays the independent
check in the tests.

Record layouts are those of the MCAP specification (https://mcap.dev/spec): opcode (uint8),
length (uint64), body; little-endian; strings as uint32 length + UTF-8; maps as a uint32 byte
length + key/value strings.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

__all__ = [
    "MAGIC",
    "ChannelInfo",
    "McapContents",
    "McapScanError",
    "Route",
    "SchemaInfo",
    "Sink",
    "by_topic",
    "scan_mcap",
    "topics_with_schema",
]

MAGIC: Final = b"\x89MCAP0\r\n"

_HEADER_OP: Final = 0x01
_FOOTER_OP: Final = 0x02
_SCHEMA_OP: Final = 0x03
_CHANNEL_OP: Final = 0x04
_MESSAGE_OP: Final = 0x05
_CHUNK_OP: Final = 0x06
_METADATA_OP: Final = 0x0C
_DATA_END_OP: Final = 0x0F

_REC: Final = struct.Struct("<BQ")
_U16: Final = struct.Struct("<H")
_U32: Final = struct.Struct("<I")
_MSG: Final = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_CHUNK: Final = struct.Struct("<QQQI")  # start, end, uncompressed_size, uncompressed_crc
_U64: Final = struct.Struct("<Q")


class McapScanError(ValueError):
    """Not an MCAP file, or a record that contradicts the specification (names the offset)."""


@dataclass(frozen=True, slots=True)
class SchemaInfo:
    """A Schema record: ``name`` (e.g. ``nav_msgs/msg/Odometry``), ``encoding``, ``data``."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """A Channel record; ``schema`` is None for schema id 0."""

    id: int
    topic: str
    message_encoding: str
    schema: SchemaInfo | None
    metadata: dict[str, str]


Sink = Callable[[int, int, bytes, int], None]
"""Called per message of a wanted channel: (log_time ns, publish_time ns, data, index in file)."""


@dataclass(slots=True)
class McapContents:
    """What :func:`scan_mcap` found.

    Attributes:
        library: the Header's library string.
        schemas, channels: by id.
        metadata: Metadata records by name (a later record of the same name wins).
        counts: messages per channel id, over every channel (wanted or not).
        complete: the data section ended properly (DataEnd or Footer reached).
        problem: why reading stopped early ("" when complete), e.g. a record cut off at byte N.
    """

    library: str = ""
    schemas: dict[int, SchemaInfo] = field(default_factory=dict)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    complete: bool = False
    problem: str = ""

    def channel_by_topic(self, topic: str) -> ChannelInfo | None:
        """The first channel on ``topic``, if any."""
        for ch in self.channels.values():
            if ch.topic == topic:
                return ch
        return None


def _string(buf: bytes | memoryview, off: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    return bytes(buf[off : off + n]).decode("utf-8"), off + n


def _map(buf: bytes | memoryview, off: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    end = off + n
    out: dict[str, str] = {}
    while off < end:
        k, off = _string(buf, off)
        v, off = _string(buf, off)
        out[k] = v
    return out, end


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        out: bytes = lz4.frame.decompress(data)
        return out
    msg = f"chunk compression {compression!r}: expected 'zstd', 'lz4' or none"
    raise McapScanError(msg)


Route = Callable[[ChannelInfo, "McapContents"], Sink | None]
"""Called once per channel when its record is met (metadata read so far is in the contents):
the sink for that channel's messages, or None to only count them."""


def by_topic(sinks: dict[str, Sink]) -> Route:
    """A route that sends each topic of ``sinks`` to its sink."""
    return lambda channel, _contents: sinks.get(channel.topic)


def scan_mcap(path: str | Path, route: Route | None = None) -> McapContents:
    """Walk ``path`` once, handing each message of a routed channel to its sink, in file order.

    Args:
        path: the .mcap file.
        route: picks a sink per channel (see :data:`Route`, :func:`by_topic`); messages of
            other channels are only counted. None: read schemas, channels, metadata and counts.

    Raises:
        McapScanError: not an MCAP file (bad magic) or a malformed record.
        OSError: the file cannot be read.
    """
    buf = Path(path).read_bytes()
    if buf[:8] != MAGIC:
        msg = f"{path}: not an MCAP file (expected magic {MAGIC!r}, got {buf[:8]!r})"
        raise McapScanError(msg)
    out = McapContents()
    state = _ScanState(out, route)
    end = state.records(buf, 8, len(buf), top=True)
    if not out.complete and not out.problem:
        out.problem = f"file ends at byte {end} without a DataEnd record (writer did not finish)"
    return out


class _ScanState:
    __slots__ = ("index", "out", "route", "wanted")

    def __init__(self, out: McapContents, route: Route | None) -> None:
        self.out = out
        self.route = route
        self.wanted: dict[int, Sink] = {}
        self.index = 0

    def records(self, buf: bytes, off: int, end: int, *, top: bool) -> int:
        out = self.out
        counts = out.counts
        wanted = self.wanted
        rec_unpack = _REC.unpack_from
        msg_unpack = _MSG.unpack_from
        while off + 9 <= end:
            op, length = rec_unpack(buf, off)
            body = off + 9
            nxt = body + length
            if nxt > end:
                if top:
                    out.problem = (
                        f"record (opcode 0x{op:02x}) at byte {off} is cut off: "
                        f"needs {length} bytes, {end - body} left"
                    )
                    return off
                msg = f"record (opcode 0x{op:02x}) at byte {off} runs past the end of its chunk"
                raise McapScanError(msg)
            if op == _MESSAGE_OP:
                cid, _seq, log_time, pub_time = msg_unpack(buf, body)
                counts[cid] = counts.get(cid, 0) + 1
                sink = wanted.get(cid)
                if sink is not None:
                    sink(log_time, pub_time, buf[body + 22 : nxt], self.index)
                self.index += 1
            elif op == _CHUNK_OP:
                _start, _end, size, _crc = _CHUNK.unpack_from(buf, body)
                compression, p = _string(buf, body + 28)
                (n,) = _U64.unpack_from(buf, p)
                p += 8
                if p + n > nxt:
                    msg = f"chunk at byte {off}: records length {n} exceeds the record"
                    raise McapScanError(msg)
                try:
                    data = _decompress(compression, buf[p : p + n], size)
                except McapScanError:
                    raise
                except Exception as e:  # zstd/lz4 raise their own error types
                    if top:
                        out.problem = f"chunk at byte {off} does not decompress: {e}"
                        return off
                    raise
                self.records(data, 0, len(data), top=False)
            elif op == _SCHEMA_OP:
                (sid,) = _U16.unpack_from(buf, body)
                name, p = _string(buf, body + 2)
                enc, p = _string(buf, p)
                (n,) = _U32.unpack_from(buf, p)
                out.schemas[sid] = SchemaInfo(sid, name, enc, bytes(buf[p + 4 : p + 4 + n]))
            elif op == _CHANNEL_OP:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic, p = _string(buf, body + 4)
                enc, p = _string(buf, p)
                meta, p = _map(buf, p)
                schema = out.schemas.get(sid) if sid else None
                channel = ChannelInfo(cid, topic, enc, schema, meta)
                out.channels[cid] = channel
                sink = self.route(channel, out) if self.route is not None else None
                if sink is not None:
                    wanted[cid] = sink
            elif op == _METADATA_OP:
                name, p = _string(buf, body)
                meta, p = _map(buf, p)
                out.metadata[name] = meta
            elif op == _HEADER_OP:
                _profile, p = _string(buf, body)
                out.library, p = _string(buf, p)
            elif op in (_DATA_END_OP, _FOOTER_OP) and top:
                out.complete = True
                return int(nxt)
            off = nxt
        if top and off < end:
            out.problem = f"{end - off} stray bytes at byte {off} (a record header cut off)"
        return int(off)


def topics_with_schema(contents: McapContents, schema_name: str) -> Iterable[str]:
    """Topics whose schema is ``schema_name``."""
    return [
        c.topic
        for c in contents.channels.values()
        if c.schema is not None and c.schema.name == schema_name
    ]
