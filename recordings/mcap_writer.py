"""A chunked, indexed MCAP writer whose file every reader can read at any moment.

The records are those of ``mcap.writer.Writer`` with its defaults (https://mcap.dev/spec):
schemas, channels and messages in compressed chunks, each chunk followed by its message indexes;
on :meth:`McapWriter.finish` the data end (with the data section's CRC) and a summary with the
schemas, channels, statistics, chunk and metadata indexes, summary offsets and a footer with the
summary CRC. The per-message path is one ``struct.pack`` and two appends to the chunk in
progress (mcap's Writer spends ~5 us a message building a record object).

Crash safety. Between two writes the file always ends with a Footer whose summary start is 0
("no summary") and the closing magic: mcap's seeking reader reads that footer and then the whole
data section linearly, and stream readers stop at it. A chunk and its message indexes (and any
metadata record before them) are placed behind that footer in three ``pwrite`` calls:

1. a new no-summary footer at the new end of the file (37 bytes, never across a page boundary);
2. the new records, except their first 37 bytes, behind the old footer;
3. those first 37 bytes over the old footer (in place, within one page).

A SIGKILL can stop a write between two pages, so only writes within one page are taken as
atomic: until step 3 the old footer still ends every reader's walk, and the records behind it
are not read. A write that fails (ENOSPC, EFBIG) in step 1 or 2 is undone by truncating the
file back to the old footer's end, so the file stays as it was. A padding record (a
private-use opcode, skipped by every reader) keeps the footers off page boundaries.
"""

from __future__ import annotations

import errno
import mmap
import os
import struct
import zlib
from typing import IO, Any, Final

__all__ = ["MAGIC", "PADDING_OP", "TAIL", "McapWriter", "footer_no_summary", "padding_record"]

MAGIC: Final = b"\x89MCAP0\r\n"
PADDING_OP: Final = 0x80
"""Opcode of the padding record (0x80-0xFF: private use; readers skip unknown records)."""

_MESSAGE_HEAD: Final = struct.Struct("<BQHIQQ")
"""An MCAP Message record up to its data: opcode 0x05, record length, channel id, sequence,
log time, publish time."""
_MESSAGE_OP: Final = 0x05
_MESSAGE_INDEX_OP: Final = 0x07
_FOOTER: Final = struct.Struct("<BQQQI")
TAIL: Final = _FOOTER.size + len(MAGIC)
"""A Footer record and the closing magic: 37 bytes."""
_PAGE: Final[int] = mmap.PAGESIZE


def footer_no_summary() -> bytes:
    """A Footer without summary (start 0, offsets 0, CRC 0) and the closing magic."""
    return _FOOTER.pack(0x02, 20, 0, 0, 0) + MAGIC


def padding_record(n: int) -> bytes:
    """A padding record of exactly ``n`` bytes (``n >= 9``): opcode, length, zeros."""
    return struct.pack("<BQ", PADDING_OP, n - 9) + bytes(n - 9)


def _padding(start: int, n: int) -> int:
    """Bytes of padding (0 or >= 9) after ``n`` bytes placed at ``start`` so that they are at
    least :data:`TAIL` long and the footer after them does not cross a page boundary."""
    for pad in (0, *range(9, 9 + _PAGE + TAIL)):
        if n + pad >= TAIL and (start + n + pad) % _PAGE <= _PAGE - TAIL:
            return int(pad)
    raise AssertionError  # unreachable: every residue is reached within a page


def _pwrite_all(fd: int, data: bytes | memoryview, offset: int) -> None:
    view = memoryview(data)
    while view:
        n = os.pwrite(fd, view, offset)
        if n <= 0:  # pragma: no cover - a regular file reports ENOSPC instead
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = view[n:]
        offset += n


class McapWriter:
    """Writes an MCAP file through ``os.pwrite`` on ``stream``'s descriptor (see the module).

    Attributes:
        counts: messages per channel id that are in the file (a chunk counts once written).
        damaged: why the file may not end at a record boundary ("" normally): a failed write
            could not be undone.
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int, compression: str) -> None:
        self._fd = stream.fileno()
        self._chunk_size = chunk_size
        self._compression = "" if compression == "none" else compression
        if compression == "zstd":
            import zstandard

            self._compress = zstandard.ZstdCompressor().compress
        elif compression == "lz4":
            import lz4.frame

            self._compress = lz4.frame.compress
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel id -> [log_time, offset, log_time, ...]
        self._pending = bytearray()  # top-level records not yet in the file (metadata)
        self._pending_meta: list[tuple[int, int, str]] = []  # (offset in _pending, length, name)
        self._schemas: list[Any] = []
        self._channels: list[Any] = []
        self._chunk_indexes: list[Any] = []
        self._metadata_indexes: list[Any] = []
        self.counts: dict[int, int] = {}
        self.damaged = ""
        self._t_first: int | None = None
        self._t_last = 0
        self._end = 0  # where the no-summary footer starts
        self._crc = 0  # CRC-32 of the file's bytes before _end (the data section so far)

    def _record(self, record: Any) -> bytes:
        from mcap.data_stream import RecordBuilder

        b = RecordBuilder()
        record.write(b)
        return bytes(b.end())  # type: ignore[no-untyped-call]

    # --- placing bytes ---------------------------------------------------------------------------
    def _place(self, body: bytes) -> None:
        """Put ``body`` (>= TAIL bytes, footer position checked) where the footer is now."""
        fd, at, n = self._fd, self._end, len(body)
        assert n >= TAIL and (at + n) % _PAGE <= _PAGE - TAIL
        try:
            _pwrite_all(fd, footer_no_summary(), at + n)
            _pwrite_all(fd, memoryview(body)[TAIL:], at + TAIL)
        except OSError:
            self._undo(at, rewrite_footer=False)
            raise
        try:
            _pwrite_all(fd, memoryview(body)[:TAIL], at)
        except OSError:  # in place, within a page: not seen on a file system that overwrites
            self._undo(at, rewrite_footer=True)
            raise
        self._crc = zlib.crc32(body, self._crc)
        self._end = at + n

    def _undo(self, at: int, *, rewrite_footer: bool) -> None:
        try:
            os.ftruncate(self._fd, at + TAIL)
            if rewrite_footer:
                _pwrite_all(self._fd, footer_no_summary(), at)
        except OSError as e:
            self.damaged = f"the failed write could not be undone ({e.strerror or e})"

    def _commit(self, records: bytes) -> None:
        pad = _padding(self._end, len(records))
        self._place(records + padding_record(pad) if pad else records)

    # --- records ---------------------------------------------------------------------------------
    def start(self, profile: str, library: str) -> None:
        """The magic and the Header, then the no-summary footer: one write at the start."""
        from mcap.records import Header

        head = MAGIC + self._record(Header(profile=profile, library=library))
        _pwrite_all(self._fd, head + footer_no_summary(), 0)
        self._end = len(head)
        self._crc = zlib.crc32(head)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record, written with the next chunk or :meth:`flush`."""
        from mcap.records import Metadata

        rec = self._record(Metadata(name=name, metadata=data))
        self._pending_meta.append((len(self._pending), len(rec), name))
        self._pending += rec

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        from mcap.records import Schema

        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._chunk += self._record(schema)
        return int(schema.id)

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        from mcap.records import Channel

        channel = Channel(id=len(self._channels) + 1, topic=topic, schema_id=schema_id,
                          message_encoding=message_encoding, metadata=metadata)  # fmt: skip
        self._channels.append(channel)
        self._chunk += self._record(channel)
        return int(channel.id)

    def declare(self, schema: Any = None, channel: Any = None) -> None:
        """A Schema or Channel record (mcap's classes) for the summary only: it is in a chunk
        already written with :meth:`add_chunk` (``hil recover``)."""
        if schema is not None:
            self._schemas.append(schema)
        if channel is not None:
            self._channels.append(channel)

    def add_chunk(self, record: bytes, index: dict[int, list[int]], info: Any) -> None:
        """A whole Chunk record as it is (``info``: its mcap Chunk, for the chunk index; its data
        may be empty), with message indexes built from ``index`` (channel id -> [log_time,
        offset in the chunk's records, ...]), written like a chunk of :meth:`add_message`."""
        self._close_chunk()
        self._write_chunk(record, index, info.message_start_time, info.message_end_time,
                          info.compression, info.uncompressed_size)  # fmt: skip

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        chunk = self._chunk
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        idx += (log_time, len(chunk))
        chunk += _MESSAGE_HEAD.pack(_MESSAGE_OP, 22 + len(data), channel_id,
                                    sequence & 0xFFFFFFFF, log_time, publish_time)  # fmt: skip
        chunk += data
        if len(chunk) >= self._chunk_size:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Write the pending metadata, the chunk in progress and its message indexes together
        (the chunk only if it has a message)."""
        from mcap.records import Chunk

        if not self._index:
            if self._pending:
                self._write_pending(b"", None)
            return
        data = bytes(self._chunk)
        packed = self._compress(data) if self._compression else data
        t0 = min(min(idx[0::2]) for idx in self._index.values())
        t1 = max(max(idx[0::2]) for idx in self._index.values())
        rec = self._record(Chunk(compression=self._compression, data=packed,
                                 message_start_time=t0, message_end_time=t1,
                                 uncompressed_crc=zlib.crc32(data),
                                 uncompressed_size=len(data)))  # fmt: skip
        self._write_chunk(rec, self._index, t0, t1, self._compression, len(data))
        self._chunk = bytearray()
        self._index = {}

    def _write_chunk(
        self, rec: bytes, index: dict[int, list[int]], t0: int, t1: int, compression: str,
        uncompressed_size: int,
    ) -> None:  # fmt: skip
        from mcap.records import ChunkIndex

        chunk_at = self._end + len(self._pending)
        offsets: dict[int, int] = {}
        indexes = bytearray()
        n_messages: dict[int, int] = {}
        for cid, idx in index.items():
            offsets[cid] = chunk_at + len(rec) + len(indexes)
            n = len(idx)
            indexes += struct.pack(f"<BQHI{n}Q", _MESSAGE_INDEX_OP, 6 + 8 * n, cid, 8 * n, *idx)
            n_messages[cid] = n // 2
        # the records' length field: after the 9-byte head, 28 fixed bytes and the compression
        (packed_size,) = struct.unpack_from("<Q", rec, 9 + 32 + len(compression))
        chunk_index = ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_at,
            chunk_length=len(rec), message_index_offsets=offsets,
            message_index_length=len(indexes), compression=compression,
            compressed_size=packed_size, uncompressed_size=uncompressed_size,
        )  # fmt: skip
        self._write_pending(rec + indexes, chunk_index)
        for cid, n in n_messages.items():
            self.counts[cid] = self.counts.get(cid, 0) + n
        if index:
            self._t_first = t0 if self._t_first is None else min(self._t_first, t0)
            self._t_last = max(self._t_last, t1)

    def _write_pending(self, chunk_records: bytes, chunk_index: Any) -> None:
        from mcap.records import MetadataIndex

        at = self._end
        self._commit(bytes(self._pending) + chunk_records)
        for off, length, name in self._pending_meta:
            self._metadata_indexes.append(MetadataIndex(offset=at + off, length=length, name=name))
        if chunk_index is not None:
            self._chunk_indexes.append(chunk_index)
        self._pending = bytearray()
        self._pending_meta = []

    def flush(self) -> None:
        """Write the chunk in progress (and pending metadata): it is in the file for any reader."""
        self._close_chunk()

    @property
    def written(self) -> int:
        """Messages in the file."""
        return sum(self.counts.values())

    def finish(self) -> None:
        """The last chunk, the data end, the summary and the footer."""
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        self._close_chunk()
        stats = Statistics(
            message_count=sum(self.counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_first or 0, message_end_time=self._t_last,
            channel_message_counts=dict(self.counts),
        )  # fmt: skip
        data_end_size = 13

        def summary_at(summary_start: int) -> tuple[bytes, int]:
            summary = bytearray()
            groups: list[Any] = []
            for opcode, records in (
                (Opcode.SCHEMA, self._schemas),
                (Opcode.CHANNEL, self._channels),
                (Opcode.STATISTICS, [stats]),
                (Opcode.CHUNK_INDEX, self._chunk_indexes),
                (Opcode.METADATA_INDEX, self._metadata_indexes),
            ):
                start = len(summary)
                for r in records:
                    summary += self._record(r)
                groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                            group_length=len(summary) - start))  # fmt: skip
            offsets_start = summary_start + len(summary)
            for g in groups:
                summary += self._record(g)
            return bytes(summary), offsets_start

        size = data_end_size + len(summary_at(0)[0])  # record sizes do not depend on offsets
        pad = _padding(self._end, size)
        head = padding_record(pad) if pad else b""
        summary_start = self._end + pad + data_end_size
        summary, offsets_start = summary_at(summary_start)
        data_end = self._record(DataEnd(data_section_crc=zlib.crc32(head, self._crc)))
        body = head + data_end + summary
        assert len(body) == pad + size
        footer_at = self._end + len(body)
        self._place(body)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start), crc)
        footer = self._record(
            Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc)
        )
        _pwrite_all(self._fd, footer, footer_at)  # over the no-summary footer, within a page
