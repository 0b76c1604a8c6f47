"""A fast, checked MCAP reader: one pass over the data section, messages as raw bytes.

Written for replay speed and for files whose writer died: it walks the records in file order,
decompresses each chunk (zstd, lz4 or none) and stops cleanly at a record cut off at the end of
the file, so a file without its summary (a recorder killed with SIGKILL) still gives every
complete chunk. mcap's own reader stays the independent check in the tests.

Every read is checked, and a file that contradicts itself is refused with a
:class:`McapScanError` naming the byte offset (never a struct or decode error): each chunk's CRC
(``uncompressed_crc``, when not 0) and its sizes, the data section's CRC (DataEnd's, when not 0),
the summary's CRC (the footer's, when not 0) and every record's length and fields against the
bytes it has. A record that runs past the end is a cut-off file only when the file does not end
with a footer and magic; in a file that does, it is a corrupt length. Metadata records outside
a data-section CRC are not covered by any checksum in MCAP.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt

from recordings.mcap_kernel import message_run

__all__ = [
    "MAGIC",
    "BulkSink",
    "ChannelInfo",
    "McapContents",
    "McapScanError",
    "Route",
    "SchemaInfo",
    "Sink",
    "by_topic",
    "scan_mcap",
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
_FOOTER_LEN: Final = 29  # opcode, length, summary start, summary offset start, summary CRC
_MAX_CHUNK_SIZE: Final = 1 << 30
"""The largest uncompressed chunk accepted: a corrupt size field never allocates more."""
_NOT_IN_CHUNKS: Final = frozenset((_HEADER_OP, _FOOTER_OP, _CHUNK_OP, 0x07, 0x08, 0x09, 0x0A,
                                   0x0B, _METADATA_OP, 0x0D, 0x0E, _DATA_END_OP))  # fmt: skip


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


@dataclass(frozen=True, slots=True)
class BulkSink:
    """Takes a channel's messages many at once (a reader that wants arrays, e.g. replay):
    ``extend(log_times, publish_times, payloads, indices)``, ns as uint64 arrays, the payloads'
    bytes and their indices in the file (int64), in file order within the channel. Calls for
    different channels come in no particular order: the indices give it."""

    extend: Callable[[npt.NDArray[np.uint64], npt.NDArray[np.uint64], list[bytes],
                      npt.NDArray[np.int64]], None]  # fmt: skip


@dataclass(slots=True)
class McapContents:
    """What :func:`scan_mcap` found.

    Attributes:
        library: the Header's library string.
        schemas, channels: by id.
        metadata: Metadata records by name (a later record of the same name wins).
        counts: messages per channel id, over every channel (wanted or not).
        complete: the data section ended properly (DataEnd reached; a file whose writer was
            killed ends with a footer but without DataEnd).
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


class _FieldError(Exception):
    """A field that does not fit its record (reported with the record's offset)."""


def _string(buf: bytes | memoryview, off: int, end: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if off + n > end:
        msg = f"a string of {n} bytes runs past the record's end"
        raise _FieldError(msg)
    return bytes(buf[off : off + n]).decode("utf-8"), off + n


def _map(buf: bytes | memoryview, off: int, end: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    stop = off + n
    if stop > end:
        msg = f"a map of {n} bytes runs past the record's end"
        raise _FieldError(msg)
    out: dict[str, str] = {}
    while off < stop:
        k, off = _string(buf, off, stop)
        v, off = _string(buf, off, stop)
        out[k] = v
    return out, stop


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """The chunk's records, exactly ``size`` bytes (never more are allocated)."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        declared = zstandard.frame_content_size(data)
        if declared not in (-1, size):
            msg = f"its zstd frame holds {declared} bytes, the chunk says {size}"
            raise _FieldError(msg)
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        out: bytes = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
        return out
    msg = f"chunk compression {compression!r}: expected 'zstd', 'lz4' or none"
    raise _FieldError(msg)


def _footer_at(buf: bytes) -> int | None:
    """Where the Footer record that closes the file starts, if the file ends with one."""
    at = len(buf) - _FOOTER_LEN - len(MAGIC)
    if at < len(MAGIC) or buf[-len(MAGIC) :] != MAGIC or buf[at] != _FOOTER_OP:
        return None
    return at if _U64.unpack_from(buf, at + 1)[0] == _FOOTER_LEN - 9 else None


Route = Callable[[ChannelInfo, "McapContents"], Sink | BulkSink | None]
"""Called once per channel when its record is met (metadata read so far is in the contents):
the sink for that channel's messages, or None to only count them."""


def by_topic(sinks: dict[str, Sink]) -> Route:
    """A route that sends each topic of ``sinks`` to its sink."""
    return lambda channel, _contents: sinks.get(channel.topic)


def scan_mcap(
    path: str | Path, route: Route | None = None, *, summary: bool = True
) -> McapContents:
    """Walk ``path`` once, handing each message of a routed channel to its sink, in file order.

    Args:
        path: the .mcap file.
        route: picks a sink per channel (see :data:`Route`, :func:`by_topic`); messages of
            other channels are only counted. None: read schemas, channels, metadata and counts.
        summary: check the summary section's CRC and place (``hil recover`` does not need it).

    Raises:
        McapScanError: not an MCAP file, or a corrupt one: a CRC that does not match, a record
            or field that does not fit; the message names the byte offset (not the path).
        OSError: the file cannot be read.
    """
    buf = Path(path).read_bytes()
    if buf[:8] != MAGIC:
        msg = f"not an MCAP file (expected magic {MAGIC!r}, got {buf[:8]!r})"
        raise McapScanError(msg)
    out = McapContents()
    footer = _footer_at(buf)
    state = _ScanState(out, route)
    end = state.records(buf, 8, len(buf) if footer is None else footer, top=True,
                        sealed=footer is not None)  # fmt: skip
    if footer is not None and summary:
        _check_summary(buf, footer, end if out.complete else footer)
    if not out.complete and not out.problem:
        out.problem = (
            f"the data section ends at byte {end} without a DataEnd record: the writer did not "
            "finish (`hil recover` adds the summary)"
        )
    return out


def _check_summary(buf: bytes, footer: int, data_end: int) -> None:
    """The footer's summary start within the file and its CRC over the summary, if set."""
    summary_start, _offsets, crc = struct.unpack_from("<QQI", buf, footer + 9)
    if summary_start == 0:
        return
    if not data_end <= summary_start <= footer:
        msg = (
            f"the footer at byte {footer} puts the summary at byte {summary_start}, "
            f"outside bytes {data_end}-{footer}"
        )
        raise McapScanError(msg)
    if crc and zlib.crc32(memoryview(buf)[summary_start : footer + 25]) != crc:
        msg = (
            f"the summary section (bytes {summary_start}-{footer}) does not match the footer's "
            "CRC: it is corrupt (`hil recover -o NEW.mcap` rewrites it from the data)"
        )
        raise McapScanError(msg)


class _ScanState:
    __slots__ = ("at", "index", "out", "route", "wanted")

    def __init__(self, out: McapContents, route: Route | None) -> None:
        self.out = out
        self.route = route
        self.wanted: dict[int, Sink | BulkSink] = {}
        self.index = 0
        self.at = (0, 0)  # (offset, opcode) of the record being parsed, for the error message

    def records(
        self, buf: bytes, off: int, end: int, *, top: bool, sealed: bool = False, chunk: int = 0
    ) -> int:
        """Walk the records of ``buf[off:end]`` (the file's, or a chunk's at byte ``chunk``);
        returns where the walk stopped. ``sealed``: the file ends with a footer at ``end``."""
        where = "" if top else f"chunk at byte {chunk}: "
        try:
            return self._walk(buf, off, end, top=top, sealed=sealed, chunk=chunk)
        except McapScanError:
            raise
        except (_FieldError, struct.error, UnicodeDecodeError, ValueError) as e:
            off, op = self.at
            what = e.reason if isinstance(e, UnicodeDecodeError) else str(e)
            if isinstance(e, UnicodeDecodeError):
                what = f"a string is not UTF-8 ({what})"
            elif isinstance(e, struct.error):
                what = "a field runs past the record's end"
            rec = "chunk" if op == _CHUNK_OP else f"record (opcode 0x{op:02x})"
            msg = f"{where}{rec} at byte {off} is corrupt: {what}"
            raise McapScanError(msg) from None

    def _walk(self, buf: bytes, off: int, end: int, *, top: bool, sealed: bool, chunk: int) -> int:
        out = self.out
        counts = out.counts
        wanted = self.wanted
        rec_unpack = _REC.unpack_from
        msg_unpack = _MSG.unpack_from
        while off + 9 <= end:
            if buf[off] == _MESSAGE_OP:
                stop = self._messages(buf, off, end)
                if stop != off:
                    off = stop
                    continue  # else a message that does not fit: read below, for the error
            op, length = rec_unpack(buf, off)
            body = off + 9
            nxt = body + length
            if nxt > end:
                self.at = (off, op)
                if top and not sealed:
                    out.problem = (
                        f"record (opcode 0x{op:02x}) at byte {off} is cut off: "
                        f"needs {length} bytes, {end - body} left"
                    )
                    return off
                msg = f"needs {length} bytes, {end - body} left before " + (
                    "the footer" if top else "the chunk's end"
                )
                raise _FieldError(msg)
            if op == _MESSAGE_OP:
                if length < 22:
                    self.at = (off, op)
                    msg = f"a message of {length} bytes is shorter than its 22-byte header"
                    raise _FieldError(msg)
                cid, _seq, log_time, pub_time = msg_unpack(buf, body)
                counts[cid] = counts.get(cid, 0) + 1
                sink = wanted.get(cid)
                if isinstance(sink, BulkSink):
                    sink.extend(np.array([log_time], dtype=np.uint64),
                                np.array([pub_time], dtype=np.uint64), [buf[body + 22 : nxt]],
                                np.array([self.index], dtype=np.int64))  # fmt: skip
                elif sink is not None:
                    sink(log_time, pub_time, buf[body + 22 : nxt], self.index)
                self.index += 1
            else:
                self.at = (off, op)
                if op == _CHUNK_OP and top:
                    self._chunk(buf, off, body, nxt)
                elif op == _SCHEMA_OP:
                    (sid,) = _U16.unpack_from(buf, body)
                    name, p = _string(buf, body + 2, nxt)
                    enc, p = _string(buf, p, nxt)
                    data, _p = _bytes(buf, p, nxt)
                    out.schemas[sid] = SchemaInfo(sid, name, enc, data)
                elif op == _CHANNEL_OP:
                    cid, sid = struct.unpack_from("<HH", buf, body)
                    topic, p = _string(buf, body + 4, nxt)
                    enc, p = _string(buf, p, nxt)
                    meta, p = _map(buf, p, nxt)
                    schema = out.schemas.get(sid) if sid else None
                    channel = ChannelInfo(cid, topic, enc, schema, meta)
                    out.channels[cid] = channel
                    sink = self.route(channel, out) if self.route is not None else None
                    if sink is not None:
                        wanted[cid] = sink
                elif op == _METADATA_OP and top:
                    name, p = _string(buf, body, nxt)
                    meta, p = _map(buf, p, nxt)
                    out.metadata[name] = meta
                elif op == _HEADER_OP and top:
                    _profile, p = _string(buf, body, nxt)
                    out.library, p = _string(buf, p, nxt)
                elif op == _DATA_END_OP and top:
                    (crc,) = _U32.unpack_from(buf, body)
                    if crc and zlib.crc32(memoryview(buf)[:off]) != crc:
                        msg = (
                            "the data section does not match its CRC: a byte before it is "
                            "corrupt outside the chunks (whose own CRCs match)"
                        )
                        raise _FieldError(msg)
                    out.complete = True
                    return int(nxt)
                elif op == _FOOTER_OP and top:
                    return int(off)  # a writer killed between its writes: the data ends here
                elif not top and op in _NOT_IN_CHUNKS:
                    msg = "this record is not allowed inside a chunk"
                    raise _FieldError(msg)
            off = nxt
        if off < end:
            self.at = (off, buf[off])
            if top and not sealed:
                out.problem = f"{end - off} stray bytes at byte {off} (a record header cut off)"
            else:
                msg = f"{end - off} bytes left, too few for a record"
                raise _FieldError(msg)
        return int(off)

    def _messages(self, buf: bytes, off: int, end: int) -> int:
        """The Message records from ``off`` on in one compiled walk (``mcap_kernel``), handed to
        their sinks in file order (a BulkSink's at once); returns where the run stopped."""
        stop, rows, times = message_run(buf, off, end)
        n = len(rows)
        if not n:
            return off
        cids = rows[:, 0]
        counts = self.out.counts
        ids, per_id = np.unique(cids, return_counts=True)
        for cid, m in zip(ids.tolist(), per_id.tolist(), strict=True):
            counts[cid] = counts.get(cid, 0) + m
        singles: list[int] = []
        for cid in ids.tolist():
            sink = self.wanted.get(cid)
            if isinstance(sink, BulkSink):
                sel = np.nonzero(cids == cid)[0]
                spans = map(slice, rows[sel, 1].tolist(), rows[sel, 2].tolist())
                sink.extend(times[sel, 0], times[sel, 1], list(map(buf.__getitem__, spans)),
                            self.index + sel)  # fmt: skip
            elif sink is not None:
                singles.append(cid)
        if singles:
            sel = np.nonzero(np.isin(cids, singles))[0]
            wanted = self.wanted
            for i, cid, a, b, log_time, pub_time in zip(
                    sel.tolist(), cids[sel].tolist(), rows[sel, 1].tolist(),
                    rows[sel, 2].tolist(), times[sel, 0].tolist(), times[sel, 1].tolist(),
                    strict=True):  # fmt: skip
                wanted[cid](log_time, pub_time, buf[a:b], self.index + i)  # type: ignore[operator]
        self.index += n
        return int(stop)

    def _chunk(self, buf: bytes, off: int, body: int, nxt: int) -> None:
        _start, _end, size, crc = _CHUNK.unpack_from(buf, body)
        compression, p = _string(buf, body + 28, nxt)
        (n,) = _U64.unpack_from(buf, p)
        p += 8
        if p + n > nxt:
            msg = f"its records' length {n} exceeds the record"
            raise _FieldError(msg)
        if size > _MAX_CHUNK_SIZE:
            msg = f"its uncompressed size {size} exceeds the {_MAX_CHUNK_SIZE} bytes accepted"
            raise _FieldError(msg)
        try:
            data = _decompress(compression, buf[p : p + n], size)
        except _FieldError:
            raise
        except Exception as e:  # zstd/lz4 raise their own error types
            msg = f"it does not decompress ({compression}): {e}"
            raise _FieldError(msg) from None
        if len(data) != size:
            msg = f"it decompresses to {len(data)} bytes, its header says {size}"
            raise _FieldError(msg)
        if crc and zlib.crc32(data) != crc:
            msg = f"CRC mismatch (records {zlib.crc32(data):08x}, header {crc:08x})"
            raise _FieldError(msg)
        self.records(data, 0, len(data), top=False, chunk=off)
        self.at = (off, _CHUNK_OP)


def _bytes(buf: bytes | memoryview, off: int, end: int) -> tuple[bytes, int]:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if off + n > end:
        msg = f"a byte array of {n} bytes runs past the record's end"
        raise _FieldError(msg)
    return bytes(buf[off : off + n]), off + n
