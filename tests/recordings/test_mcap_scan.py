"""The fast reader against files written by mcap's own writer, whole and cut off."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from recordings.mcap_scan import McapScanError, by_topic, scan_mcap


def _write(
    path: Path, compression: CompressionType, *, chunking: bool = True, finish: bool = True
) -> None:
    with path.open("wb") as f:
        w = Writer(f, chunk_size=2048, compression=compression, use_chunking=chunking)
        w.start(profile="ros2", library="test")
        w.add_metadata("run", {"mode": "lockstep", "text": "a\nb"})
        sid = w.register_schema(name="pkg/msg/T", encoding="ros2msg", data=b"int32 x\n")
        a = w.register_channel(
            topic="/a", message_encoding="cdr", schema_id=sid, metadata={"zenoh_key": "a"}
        )
        b = w.register_channel(topic="/b", message_encoding="application/octet-stream", schema_id=0)
        for i in range(500):
            w.add_message(a, log_time=1000 + i, data=i.to_bytes(4, "little") * 10, publish_time=i)
            if i % 5 == 0:
                w.add_message(b, log_time=1000 + i, data=b"raw%d" % i, publish_time=1000 + i)
        if finish:
            w.finish()
        else:
            w.flush()


@pytest.mark.parametrize(
    "compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE]
)
@pytest.mark.parametrize("chunking", [True, False])
def test_reads_every_message_schema_channel_and_metadata(
    tmp_path: Path, compression: CompressionType, chunking: bool
) -> None:
    path = tmp_path / "x.mcap"
    _write(path, compression, chunking=chunking)
    got: list[tuple[int, int, bytes, int]] = []
    c = scan_mcap(path, by_topic({"/a": lambda lt, pt, d, i: got.append((lt, pt, d, i))}))
    assert c.complete and c.problem == ""
    assert c.metadata == {"run": {"mode": "lockstep", "text": "a\nb"}}
    assert {ch.topic: ch.message_encoding for ch in c.channels.values()} == {
        "/a": "cdr",
        "/b": "application/octet-stream",
    }
    ch_a = c.channel_by_topic("/a")
    assert ch_a is not None and ch_a.schema is not None
    assert (ch_a.schema.name, ch_a.schema.encoding, ch_a.schema.data) == (
        "pkg/msg/T",
        "ros2msg",
        b"int32 x\n",
    )
    assert ch_a.metadata == {"zenoh_key": "a"}
    assert c.channel_by_topic("/b").schema is None  # type: ignore[union-attr]
    assert c.channel_by_topic("/none") is None
    assert sorted(c.counts.values()) == [100, 500]
    assert [g[0] for g in got] == list(range(1000, 1500))
    assert [g[1] for g in got] == list(range(500))
    assert all(g[2] == g[1].to_bytes(4, "little") * 10 for g in got)
    assert [g[3] for g in got] == sorted(g[3] for g in got)  # file order


def test_a_file_cut_off_anywhere_reads_up_to_its_last_whole_chunk(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    _write(path, CompressionType.ZSTD, finish=False)
    whole = path.read_bytes()
    n_full = scan_mcap(path).counts
    assert sum(n_full.values()) == 600
    previous = 0
    for cut in range(64, len(whole), max(1, len(whole) // 37)):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(whole[:cut])
        c = scan_mcap(part)
        assert not c.complete and c.problem
        n = sum(c.counts.values())
        assert previous <= n <= 600  # more file, never fewer messages
        previous = n
        if n:  # the metadata record comes before every chunk
            assert c.metadata["run"]["mode"] == "lockstep"
    assert previous > 500


def test_not_an_mcap_file(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not mcap")
    with pytest.raises(McapScanError, match="not an MCAP file"):
        scan_mcap(p)
