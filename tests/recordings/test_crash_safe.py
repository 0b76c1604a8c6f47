"""The recorder's writer stopped at any byte: a file-size limit (EFBIG, as a full disk) at many
points of a real recording, inside chunks, message indexes and the summary. What it leaves is
read by mcap's seeking reader in its default order, and ``hil recover`` makes it complete for
mcap's reader and @mcap/core."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from recordings.mcap_scan import scan_mcap
from recordings.mcap_writer import TAIL, McapWriter
from recordings.recover import recover

pytestmark = pytest.mark.integration

REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "reference" / "schedule.mcap"


def _messages() -> tuple[list[Any], list[Any], list[tuple[int, int, bytes, int]]]:
    """The reference run's schemas, channels and first 3000 messages (channel id, log time,
    data, publish time)."""
    from mcap.reader import make_reader

    with REFERENCE.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        msgs = [(c.id, m.log_time, bytes(m.data), m.publish_time)
                for _, c, m in reader.iter_messages(log_time_order=False)]  # fmt: skip
        return list(summary.schemas.values()), list(summary.channels.values()), msgs[:3000]


def _write(path: Path, limit: int | None, inputs: Any) -> int:
    """Record ``inputs`` into ``path`` as the recorder does (4 KiB chunks, a flush every 700
    messages), in a child process whose files may not grow past ``limit``; returns how many
    messages the writer counted as written when it stopped."""
    schemas, channels, msgs = inputs
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: no test machinery, just the writer and the limit
        code = 0
        try:
            os.close(r)
            if limit is not None:
                resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
            with path.open("wb", buffering=0) as f:
                mw = McapWriter(f, chunk_size=4096, compression="zstd")
                try:
                    mw.start("ros2", "dp-hil recorder")
                    mw.add_metadata("run", {"a": "1"})
                    for s in schemas:
                        mw.register_schema(s.name, s.encoding, s.data)
                    for c in channels:
                        mw.register_channel(c.topic, c.message_encoding, c.schema_id, c.metadata)
                    for k, (cid, log_t, data, pub_t) in enumerate(msgs):
                        mw.add_message(cid, log_t, data, pub_t)
                        if k % 700 == 699:
                            mw.flush()
                    mw.finish()
                except OSError:
                    code = 1
                os.write(w, f"{mw.written} {mw.damaged}".encode())
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r) as rf:
        said = rf.read()
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status), status
    assert (os.WEXITSTATUS(status) == 1) == (limit is not None), said
    written, _, damaged = said.partition(" ")
    assert damaged == ""
    return int(written)


def _cut_points(full: Path) -> list[int]:
    """Byte limits inside the header, chunks, message indexes, the summary and the footer."""
    from mcap.reader import make_reader

    size = full.stat().st_size
    with full.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    points = {20, 200, size - 1, size - TAIL, size - TAIL - 10}
    for ci in summary.chunk_indexes[:: max(1, len(summary.chunk_indexes) // 4)]:
        at, n = ci.chunk_start_offset, ci.chunk_length
        points |= {at + 5, at + n // 2, at + n + 3, at + n + ci.message_index_length - 1}
    data_end = full.read_bytes().rindex(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00")
    points |= {data_end + 3, data_end + 40, (data_end + size) // 2}
    points |= set(range(1000, size, size // 5))
    return sorted(points)


def test_a_write_stopped_at_any_byte_leaves_a_file_every_reader_reads(
    tmp_path: Path, read_node: Any
) -> None:
    from mcap.reader import make_reader

    inputs = _messages()
    full = tmp_path / "full.mcap"
    assert _write(full, None, inputs) == len(inputs[2])
    whole = scan_mcap(full)
    assert whole.complete and sum(whole.counts.values()) == len(inputs[2])
    start = 8 + 9 + int.from_bytes(full.read_bytes()[9:17], "little") + TAIL  # magic, Header
    previous = 0
    for limit in _cut_points(full):
        out = tmp_path / f"cut{limit}.mcap"
        written = _write(out, limit, inputs)
        assert out.stat().st_size <= limit
        assert previous <= written <= len(inputs[2])
        previous = written
        if limit < start:
            continue  # the limit cut the header: the recorder refuses to start (exit 2)
        with out.open("rb") as f:  # the seeking reader, default (log-time) order
            stock = [
                (c.id, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages()
            ]
        assert len(stock) == written
        assert sorted(stock) == sorted((c, lt, d) for c, lt, d, _ in inputs[2][:written])
        fixed = tmp_path / f"fixed{limit}.mcap"
        assert recover(out, fixed).messages == written
        with fixed.open("rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            assert summary.statistics.message_count == written
            again = [(c.id, m.log_time, bytes(m.data)) for _, c, m in reader.iter_messages()]
        assert again == stock
        assert scan_mcap(fixed).complete
    assert previous == len(inputs[2]) and not scan_mcap(out).complete  # size - 1: no summary
    cmd = [sys.executable, "-m", "hil", "recover", str(out), "-o", str(fixed), "--force"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0, res.stderr
    assert f"{previous} messages" in res.stdout
    lines = read_node(fixed)
    assert lines[-1] == {"type": "end", "complete": True}
    assert len([x for x in lines if x["type"] == "message"]) == previous


def test_recover_reads_a_file_cut_anywhere_and_refuses_what_it_cannot_read(
    tmp_path: Path, read_node: Any
) -> None:
    from mcap.reader import make_reader

    inputs = _messages()
    full = tmp_path / "full.mcap"
    _write(full, None, inputs)
    data = full.read_bytes()
    cuts = _cut_points(full)[1::2]
    for cut in cuts:
        part = tmp_path / "part.mcap"
        part.write_bytes(data[:cut])
        n = sum(scan_mcap(part).counts.values())
        fixed = tmp_path / "part.recovered.mcap"
        fixed.unlink(missing_ok=True)
        assert recover(part, fixed).messages == n
        with fixed.open("rb") as f:
            assert sum(1 for _ in make_reader(f).iter_messages()) == n
        if cut not in (cuts[len(cuts) // 2], cuts[-1]):
            continue  # Node.js takes a second or two a file: two of them
        nodes = read_node(fixed)
        assert nodes[-1]["complete"] and sum(x["type"] == "message" for x in nodes) == n
    assert part.read_bytes() == data[:cut]  # the input is never written
    res = subprocess.run([sys.executable, "-m", "recordings.recover", str(part), "--force"],
                         capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert res.returncode == 0 and f"{n} messages" in res.stdout, res.stderr
    res = subprocess.run([sys.executable, "-m", "hil", "recover", str(part), "-o", str(part)],
                         capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert res.returncode == 2 and "is the input" in res.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    res = subprocess.run([sys.executable, "-m", "hil", "recover", str(junk)],
                         capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.startswith(f"hil recover: {junk}: cannot be read: not an MCAP file")
