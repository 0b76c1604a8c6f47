"""Corrupt recordings: seeded bit flips and truncations of every reference recording. The
scanner, ``hil replay`` and ``hil report`` either give the untouched file's results or refuse
it (exit 2) with a message naming the file and the byte; never a traceback."""

from __future__ import annotations

import contextlib
import io
import random
import re
import subprocess
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest

from recordings import replay, report
from recordings.mcap_scan import McapScanError, scan_mcap

SEED = 20240611
FLIPS_PER_FILE = 30
CUTS_PER_FILE = 2


def _call(main: Callable[[Sequence[str]], int], argv: list[str]) -> tuple[int, str, str]:
    """``main(argv)`` in process, as the CLI runs it: (exit code, stdout, stderr); a raised
    exception fails the test with its traceback (the CLI would have printed one)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except Exception:
            pytest.fail(f"{argv}: traceback:\n{traceback.format_exc()}")
    return rc, out.getvalue(), err.getvalue()


def _scan(path: Path) -> tuple[str, Any]:
    try:
        c = scan_mcap(path)
    except McapScanError as e:
        return "error", str(e)
    return "ok", (c.counts, c.metadata, c.complete, c.library, sorted(c.channels))


def _check(path: Path, ref: Path, base: dict[str, Any], png: Path | None, *, cut: bool) -> str:
    """One corrupt copy through the three readers; returns what they did. The figure is drawn
    only where ``png`` is given (it takes seconds)."""
    kind, got = _scan(path)
    if kind == "error":
        assert re.search(r"bytes? \d+", str(got)), got
    else:
        counts, metadata, complete, _library, _channels = got
        if not cut:
            assert got == base["scan"], "a flip the scanner did not see changed what it read"
        else:  # a truncated file: the complete chunks before the cut
            assert not complete and metadata == base["scan"][1]
            full = base["scan"][0]
            assert all(n <= full[c] for c, n in counts.items())
    rc, out, err = _call(replay.main, [str(path)])
    if rc == 2:
        assert err.startswith(f"hil replay: {path}: "), err
    elif cut:
        assert rc in (0, 1) and "the file was not finished" in out, (rc, out, err)
    else:
        assert rc == 0 and out.replace(str(path), str(ref)) == base["replay"], (rc, out, err)
    assert (rc == 2) == (kind == "error") or cut
    flags = ["--png", str(png)] if png is not None else ["--no-png"]
    rc_r, out_r, err_r = _call(report.main, [str(path), *flags])
    if rc_r == 2:
        assert err_r.startswith(f"hil report: {path}: "), err_r
    elif cut:
        assert rc_r == 0 and "file not finished" in out_r, (rc_r, out_r, err_r)
    else:
        assert rc_r == 0 and out_r.replace(str(path), str(ref)) == base["report"], err_r
    return "refused" if rc == 2 else "same" if not cut else "prefix"


def test_bit_flips_and_truncations_are_refused_or_harmless(
    tmp_path: Path, reference_files: list[Path]
) -> None:
    rng = random.Random(SEED)
    png = tmp_path / "out" / "figure.png"
    png.parent.mkdir()
    seen: dict[str, int] = {}
    for ref in reference_files:
        data = ref.read_bytes()
        summary_start = int.from_bytes(data[-37 + 9 : -37 + 17], "little")
        data_end = data[summary_start - 13 : summary_start]
        assert data_end[0] == 0x0F and data_end[9:] != bytes(4), (
            f"{ref} has no data-section CRC: re-record it, or `hil recover --in-place` it"
        )
        base: dict[str, Any] = {"scan": _scan(ref)[1]}
        rc, base["replay"], _ = _call(replay.main, [str(ref)])
        assert rc == 0
        rc, base["report"], _ = _call(report.main, [str(ref), "--no-png"])
        assert rc == 0
        bad = tmp_path / ref.name
        for _ in range(FLIPS_PER_FILE):
            pos, bit = rng.randrange(len(data)), rng.randrange(8)
            b = bytearray(data)
            b[pos] ^= 1 << bit
            bad.write_bytes(b)
            what = _check(bad, ref, base, None, cut=False)
            seen[what] = seen.get(what, 0) + 1
        for i in range(CUTS_PER_FILE):
            bad.write_bytes(data[: rng.randrange(8, len(data))])
            what = _check(bad, ref, base, png if i == 0 else None, cut=True)
            seen[what] = seen.get(what, 0) + 1
    assert seen.get("refused", 0) > FLIPS_PER_FILE  # most flips hit a checksummed byte


def test_a_flipped_chunk_byte_names_the_file_and_the_chunk_on_the_command_line(
    tmp_path: Path, reference_files: list[Path]
) -> None:
    ref = reference_files[0]
    data = bytearray(ref.read_bytes())
    c_at = _chunk_offsets(ref)[0]
    data[c_at + 200] ^= 0x10  # inside the compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data)
    for cmd in (["replay", str(bad)], ["report", str(bad), "--png", str(tmp_path / "x.png")]):
        res = subprocess.run([sys.executable, "-m", "hil", *cmd], capture_output=True,
                             text=True, timeout=120, check=False)  # fmt: skip
        assert res.returncode == 2, res.stderr
        assert "Traceback" not in res.stderr
        assert res.stderr.startswith(f"hil {cmd[0]}: {bad}: "), res.stderr
        assert f"chunk at byte {c_at}" in res.stderr, res.stderr


def _chunk_offsets(path: Path) -> list[int]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [ci.chunk_start_offset for ci in summary.chunk_indexes]


def test_a_huge_length_field_is_refused_without_allocating_it(
    tmp_path: Path, reference_files: list[Path]
) -> None:
    ref = reference_files[0]
    c_at = _chunk_offsets(ref)[0]
    data = bytearray(ref.read_bytes())
    data[c_at + 9 + 16 : c_at + 9 + 24] = (1 << 62).to_bytes(8, "little")  # uncompressed size
    bad = tmp_path / "huge.mcap"
    bad.write_bytes(data)
    with pytest.raises(McapScanError, match=rf"chunk .*at byte {c_at}.*uncompressed size"):
        scan_mcap(bad)
