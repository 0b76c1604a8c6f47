"""``hil recover FILE``: rewrite an unfinished (or damaged-summary) recording as a complete one.

A recorder killed with SIGKILL, or stopped by a full disk, leaves a file with every chunk it
wrote but no summary: readers must walk it from the start. ``hil recover`` checks it
(:func:`recordings.mcap_scan.scan_mcap`: every chunk's CRC, every record's fields), then writes
a new file with the same records: the header, the metadata and each chunk byte for byte, fresh
message indexes, and the data end (with the data-section CRC), the summary (schemas, channels,
statistics, chunk and metadata indexes, summary offsets) and the footer. Nothing that was
complete is lost: a record cut off at the end is dropped (and said so). The old summary, if
any, is not read: a file whose summary is damaged is rewritten from its data.

The input is never written; ``--in-place`` replaces it, through a new file renamed over it.
Exit codes: 0 written; 2 the input cannot be read (not MCAP, corrupt: the message names the byte)
or the output is refused (exists, is the input); 1 the output could not be written.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from recordings.mcap_scan import McapScanError, scan_mcap
from recordings.mcap_writer import McapWriter

__all__ = ["RecoverError", "RecoverResult", "add_arguments", "main", "recover", "run_args"]

EXIT_UNREADABLE: Final = 2
EXIT_WRITE_FAILED: Final = 1
_PROGRESS_BYTES: Final = 64 << 20
"""Print progress every this many bytes of input (files larger than that)."""

_REC: Final = struct.Struct("<BQ")
_CHUNK: Final = struct.Struct("<QQQI")
_MSG_TIME: Final = struct.Struct("<HIQ")  # channel id, sequence, log time


class RecoverError(Exception):
    """The input cannot be recovered, or the output not written (the message says which)."""

    def __init__(self, msg: str, exit_code: int = EXIT_UNREADABLE) -> None:
        super().__init__(msg)
        self.exit_code = exit_code


@dataclass(frozen=True, slots=True)
class RecoverResult:
    """What was written: messages, chunks, metadata records; whether the input was finished
    already; and what was dropped at its end ("" if nothing)."""

    output: Path
    messages: int
    chunks: int
    metadata: int
    was_complete: bool
    dropped: str


def _walk(buf: bytes, w: McapWriter, progress: bool, name: str) -> tuple[int, str]:
    """Copy the data section's records into ``w``: (chunks, what was dropped at the end)."""
    from mcap.records import Chunk

    from recordings import mcap_scan as scan

    off, end, chunks = 8, len(buf), 0
    footer = scan._footer_at(buf)
    if footer is not None:
        end = footer
    next_report = _PROGRESS_BYTES
    started = False
    while off + 9 <= end:
        op, length = _REC.unpack_from(buf, off)
        body, nxt = off + 9, off + 9 + length
        if op in (0x02, 0x0F):  # Footer (a killed recorder's) or DataEnd: the data ends
            return chunks, ""
        if nxt > end:
            break
        if op == 0x01 and not started:
            profile, p = scan._string(buf, body, nxt)
            library, _ = scan._string(buf, p, nxt)
            w.start(profile, library)
            started = True
        elif op == 0x0C:
            meta_name, p = scan._string(buf, body, nxt)
            meta, _ = scan._map(buf, p, nxt)
            w.add_metadata(meta_name, meta)
        elif op == 0x06:
            t0, t1, size, _crc = _CHUNK.unpack_from(buf, body)
            compression, p = scan._string(buf, body + 28, nxt)
            (n,) = struct.unpack_from("<Q", buf, p)
            data = scan._decompress(compression, buf[p + 8 : p + 8 + n], size)
            index: dict[int, list[int]] = {}
            q = 0
            while q + 9 <= len(data):
                iop, ilen = _REC.unpack_from(data, q)
                if iop == 0x05:
                    cid, _seq, log_time = _MSG_TIME.unpack_from(data, q + 9)
                    index.setdefault(cid, []).extend((log_time, q))
                q += 9 + ilen
            info = Chunk(
                compression=compression,
                data=b"",
                message_start_time=t0,
                message_end_time=t1,
                uncompressed_crc=0,
                uncompressed_size=size,
            )
            w.add_chunk(buf[off:nxt], index, info)
            chunks += 1
        elif op in (0x03, 0x04, 0x05):
            msg = (
                f"{name}: a {('Schema', 'Channel', 'Message')[op - 3]} record outside chunks at "
                f"byte {off}: recover copies files of the dp-hil recorder and chunked MCAP files"
            )
            raise RecoverError(msg)
        if progress and nxt >= next_report:
            print(f"recover: {nxt >> 20} of {len(buf) >> 20} MiB", file=sys.stderr, flush=True)
            next_report += _PROGRESS_BYTES
        off = nxt
    if not started:
        msg = f"{name}: no Header record at the start"
        raise RecoverError(msg)
    return chunks, f"{len(buf) - off} bytes from byte {off} (a record cut off)" if off < end else ""


def recover(src: str | Path, dst: str | Path) -> RecoverResult:
    """Write ``src``'s complete records into ``dst`` as a finished, indexed MCAP file.

    Raises:
        RecoverError: ``src`` cannot be read or is corrupt (exit_code 2), or ``dst`` cannot be
            written (exit_code 1); the message names the file and the byte.
    """
    from mcap.records import Channel, Schema

    src, dst = Path(src), Path(dst)
    try:
        contents = scan_mcap(src, summary=False)
        buf = src.read_bytes()
    except (McapScanError, OSError) as e:
        why = e.strerror if isinstance(e, OSError) and e.strerror else e
        msg = f"{src}: cannot be read: {why}"
        raise RecoverError(msg) from None
    progress = len(buf) > _PROGRESS_BYTES
    try:
        with dst.open("wb", buffering=0) as f:
            w = McapWriter(f, chunk_size=1 << 20, compression="none")
            chunks, dropped = _walk(buf, w, progress, str(src))
            for s in contents.schemas.values():
                w.declare(schema=Schema(id=s.id, name=s.name, encoding=s.encoding, data=s.data))
            for c in contents.channels.values():
                w.declare(
                    channel=Channel(
                        id=c.id,
                        topic=c.topic,
                        message_encoding=c.message_encoding,
                        schema_id=c.schema.id if c.schema else 0,
                        metadata=c.metadata,
                    )
                )
            w.finish()
    except OSError as e:
        msg = f"cannot write {dst}: {e.strerror or e}"
        raise RecoverError(msg, EXIT_WRITE_FAILED) from None
    return RecoverResult(
        output=dst,
        messages=w.written,
        chunks=chunks,
        metadata=len(contents.metadata),
        was_complete=contents.complete,
        dropped=dropped,
    )


def default_output(src: Path) -> Path:
    """``NAME.recovered.mcap`` next to ``NAME.mcap``."""
    return src.with_name(src.stem + ".recovered.mcap")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``hil recover``."""
    p.add_argument("recording", metavar="FILE.mcap", help="the recording to recover")
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT.mcap",
        help="file to write (default: FILE.recovered.mcap; never FILE itself)",
    )
    p.add_argument(
        "--in-place",
        action="store_true",
        help="replace FILE with the recovered file (written beside it, then renamed)",
    )
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")


DESCRIPTION: Final = (
    "Rewrite a recording whose recorder was killed or ran out of disk (no summary, no index) "
    "as a complete MCAP file: every complete chunk and metadata record as it is, plus message "
    "indexes, statistics, chunk and metadata indexes and the footer. Checks every chunk's CRC "
    "first. Exit code 0: written; 2: the file cannot be read or the output is refused; 1: the "
    "output could not be written."
)


def run_args(args: argparse.Namespace) -> int:
    """``hil recover`` with parsed flags."""
    src = Path(args.recording)
    if args.in_place and args.output:
        print("hil recover: give either -o OUT or --in-place, not both", file=sys.stderr)
        return EXIT_UNREADABLE
    if not src.is_file():
        print(f"hil recover: {src}: no such file", file=sys.stderr)
        return EXIT_UNREADABLE
    dst = (
        src.with_name(f".{src.name}.recover-{os.getpid()}")
        if args.in_place
        else (Path(args.output) if args.output else default_output(src))
    )
    if not args.in_place:
        if dst.exists() and dst.resolve() == src.resolve():
            print(
                f"hil recover: {dst}: is the input (use --in-place to replace it)", file=sys.stderr
            )
            return EXIT_UNREADABLE
        if dst.exists() and not args.force:
            print(f"hil recover: {dst} exists (--force overwrites it)", file=sys.stderr)
            return EXIT_UNREADABLE
    t0 = time.monotonic()
    try:
        res = recover(src, dst)
        if args.in_place:
            os.replace(dst, src)
            res = RecoverResult(
                src, res.messages, res.chunks, res.metadata, res.was_complete, res.dropped
            )
    except RecoverError as e:
        if args.in_place:
            dst.unlink(missing_ok=True)
        print(f"hil recover: {e}", file=sys.stderr)
        return e.exit_code
    note = " (it was complete: summary rebuilt)" if res.was_complete else ""
    print(
        f"recovered {src}{note} -> {res.output}: {res.messages} messages in {res.chunks} "
        f"chunks, {res.metadata} metadata records, in {time.monotonic() - t0:.2f} s"
    )
    if res.dropped:
        print(f"  dropped at the end: {res.dropped}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m recordings.recover FILE.mcap``."""
    p = argparse.ArgumentParser(prog="python -m recordings.recover", description=DESCRIPTION)
    add_arguments(p)
    return run_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
