"""The hand-written CDR primitives against mcap_ros2's independent serializer and decoder."""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from interfaces.cdr import (
    ENCAPSULATION_HEADER,
    MAX_STAMP_NS,
    CdrReader,
    CdrWriter,
    FlatCodec,
    block_struct,
    check_header,
    check_trailing,
    decode_string,
    encode_string,
    split_stamp,
)
from interfaces.errors import EncodingError, RejectReason

T = "dp_hil_test/msg/AllKinds"
SEP = "=" * 80
SCHEMA = f"""std_msgs/Header header
float64 a
float64[3] b
float64[] c
bool d
bool[2] e
bool[] f
uint32 g
uint64 h
uint64[] i
string j
string[] k
bool l
float64 m
{SEP}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
ENCODE = serialize_dynamic(T, SCHEMA)[T]
DECODE = generate_dynamic(T, SCHEMA)[T]

finite = st.floats(allow_nan=False, allow_infinity=False)
text = st.text(
    st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12
)
u64 = st.integers(0, 2**64 - 1)


def write_all(v: dict[str, Any]) -> bytes:
    w = CdrWriter()
    w.header(v["stamp_ns"], encode_string(v["frame_id"], "frame_id"))
    w.float64(v["a"])
    w.float64_array(v["b"])
    w.float64_sequence(v["c"])
    w.boolean(v["d"])
    w.boolean_array(tuple(v["e"]))
    w.boolean_sequence(tuple(v["f"]))
    w.uint32(v["g"])
    w.uint64(v["h"])
    w.uint64_sequence(v["i"])
    w.string(encode_string(v["j"], "j"))
    w.string_sequence([encode_string(s, "k") for s in v["k"]])
    w.boolean(v["l"])
    w.float64(v["m"])
    return w.to_bytes()


def read_all(data: bytes) -> dict[str, Any]:
    r = CdrReader(data, T)
    stamp_ns, frame_id = r.header()
    out = {"stamp_ns": stamp_ns, "frame_id": frame_id}
    out["a"] = r.float64("a")
    out["b"] = list(r.float64_array(3, "b"))
    out["c"] = list(r.float64_sequence("c"))
    out["d"] = r.boolean("d")
    out["e"] = list(r.boolean_array(2, "e"))
    out["f"] = list(r.boolean_sequence("f"))
    out["g"] = r.uint32("g")
    out["h"] = r.uint64("h")
    out["i"] = list(r.uint64_sequence("i"))
    out["j"] = r.string("j")
    out["k"] = list(r.string_sequence("k"))
    out["l"] = r.boolean("l")
    out["m"] = r.float64("m")
    r.finish()
    return out


def to_ros(v: dict[str, Any]) -> dict[str, Any]:
    sec, nanosec = divmod(v["stamp_ns"], 10**9)
    ros = {k: x for k, x in v.items() if k not in ("stamp_ns", "frame_id")}
    ros["header"] = {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": v["frame_id"]}
    return ros


all_kinds = st.fixed_dictionaries(
    {
        "stamp_ns": st.integers(0, MAX_STAMP_NS),
        "frame_id": text,
        "a": finite,
        "b": st.lists(finite, min_size=3, max_size=3),
        "c": st.lists(finite, max_size=5),
        "d": st.booleans(),
        "e": st.lists(st.booleans(), min_size=2, max_size=2),
        "f": st.lists(st.booleans(), max_size=5),
        "g": st.integers(0, 2**32 - 1),
        "h": u64,
        "i": st.lists(u64, max_size=4),
        "j": text,
        "k": st.lists(text, max_size=4),
        "l": st.booleans(),
        "m": finite,
    }
)


@settings(max_examples=150, deadline=None)
@given(all_kinds)
def test_writer_is_byte_exact_with_mcap_and_reader_inverts_both(v: dict[str, Any]) -> None:
    ours = write_all(v)
    assert ours == ENCODE(to_ros(v))
    assert read_all(ours) == v
    decoded = DECODE(ours)
    assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == v["stamp_ns"]
    assert (decoded.header.frame_id, decoded.j, decoded.k) == (v["frame_id"], v["j"], v["k"])
    assert (decoded.c, decoded.f, decoded.i) == (v["c"], v["f"], v["i"])


def test_writer_layout_by_hand() -> None:
    # Header: sec, nanosec, len 2 + "a\0"; then float64 aligned to 8 from the body start.
    w = CdrWriter()
    w.header(3_000_000_007, b"a\x00")
    w.float64(1.0)
    w.boolean(True)
    w.uint64(5)
    expected = (
        ENCAPSULATION_HEADER
        + struct.pack("<iII", 3, 7, 2)
        + b"a\x00"
        + b"\x00\x00"  # to body offset 16
        + struct.pack("<d", 1.0)
        + b"\x01"
        + b"\x00" * 7  # to body offset 32
        + struct.pack("<Q", 5)
    )
    assert w.to_bytes() == expected
    assert len(expected) == 4 + 40


def test_split_stamp_is_exact_for_large_values() -> None:
    assert split_stamp(0) == (0, 0)
    assert split_stamp(1_700_000_000_123_456_789) == (1_700_000_000, 123_456_789)
    assert split_stamp(MAX_STAMP_NS) == (2**31 - 1, 999_999_999)
    assert MAX_STAMP_NS == 2_147_483_647_999_999_999
    # float arithmetic would lose the last digits here
    assert int(MAX_STAMP_NS / 1e9) * 10**9 != MAX_STAMP_NS - 999_999_999


@given(st.integers(0, MAX_STAMP_NS))
def test_split_stamp_round_trips(stamp_ns: int) -> None:
    sec, nanosec = split_stamp(stamp_ns)
    assert 0 <= nanosec < 10**9
    assert sec * 10**9 + nanosec == stamp_ns


# --- header and trailing bytes -----------------------------------------------------------------


@pytest.mark.parametrize("options", [0, 1, 2, 3])
def test_check_header_accepts_little_endian_cdr_and_returns_padding(options: int) -> None:
    assert check_header(bytes([0, 1, 0, options]) + b"\x00" * 8, "t/msg/T") == options


@pytest.mark.parametrize(
    "header",
    [
        b"\x00\x00\x00\x00",
        b"\x00\x02\x00\x00",
        b"\x01\x01\x00\x00",
        b"\x00\x01\x01\x00",
        b"\x00\x01\x00\x04",
    ],
)
def test_check_header_rejects_other_encapsulations(header: bytes) -> None:
    with pytest.raises(EncodingError) as info:
        check_header(header + b"\x00" * 8, "t/msg/T")
    assert info.value.reason is RejectReason.BAD_HEADER
    assert str(info.value) == (
        "t/msg/T: expected CDR encapsulation header 00 01 00 00 (little-endian plain CDR; the "
        f"last byte may count 0-3 padding bytes), got {header.hex(' ')}"
    )


@pytest.mark.parametrize("n", [0, 1, 3])
def test_check_header_rejects_a_payload_shorter_than_the_header(n: int) -> None:
    with pytest.raises(EncodingError) as info:
        check_header(b"\x00\x01\x00"[:n], "t/msg/T")
    assert info.value.reason is RejectReason.TRUNCATED
    assert str(info.value) == f"t/msg/T: expected at least the 4-byte CDR header, got {n} bytes"


BODY = ENCAPSULATION_HEADER + b"\x07" * 8  # a 12-byte message


@pytest.mark.parametrize("pad", [0, 1, 2, 3])
def test_check_trailing_accepts_up_to_three_zero_bytes(pad: int) -> None:
    check_trailing(BODY + b"\x00" * pad, 12, "t/msg/T")
    # with the count declared in the options byte too (Cyclone DDS)
    check_trailing(BODY[:3] + bytes([pad]) + BODY[4:] + b"\x00" * pad, 12, "t/msg/T")


@pytest.mark.parametrize(
    ("data", "reason", "text"),
    [
        (BODY[:-1], RejectReason.TRUNCATED, "expected 12 bytes, got 11 (truncated by 1)"),
        (
            BODY + b"\x00" * 4,
            RejectReason.TOO_LONG,
            "expected 12 bytes plus at most 3 padding bytes, got 16 (4 extra)",
        ),
        (
            BODY + b"\x00\x01",
            RejectReason.BAD_PADDING,
            "expected 2 zero padding bytes after the message, got 00 01",
        ),
        (
            BODY[:3] + b"\x02" + BODY[4:],
            RejectReason.BAD_PADDING,
            "header declares 2 padding bytes, got none after the 12-byte message",
        ),
        (
            BODY[:3] + b"\x03" + BODY[4:] + b"\x00",
            RejectReason.BAD_PADDING,
            "header declares 3 padding bytes, got 1",
        ),
    ],
)
def test_check_trailing_rejects(data: bytes, reason: RejectReason, text: str) -> None:
    with pytest.raises(EncodingError) as info:
        check_trailing(data, 12, "t/msg/T")
    assert info.value.reason is reason
    assert str(info.value) == f"t/msg/T: {text}"


# --- strings -----------------------------------------------------------------------------------


def test_encode_string_appends_the_nul() -> None:
    assert encode_string("", "f") == b"\x00"
    assert encode_string("ned", "f") == b"ned\x00"
    assert encode_string("grüß", "f") == "grüß".encode() + b"\x00"


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ("a\x00b", "f: expected a string without NUL characters"),
        ("\ud800", "f: expected a string encodable as UTF-8"),
        (b"ned", "f: expected a str, got bytes"),
        (None, "f: expected a str, got NoneType"),
    ],
)
def test_encode_string_rejects(value: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        encode_string(value, "f")  # type: ignore[arg-type]


def test_decode_string() -> None:
    assert decode_string(b"ned\x00", "t/msg/T", "f") == "ned"
    assert decode_string(b"\x00", "t/msg/T", "f") == ""
    assert decode_string(b"", "t/msg/T", "f") == ""  # length 0 from NUL-less serializers
    assert decode_string("grüß".encode() + b"\x00", "t/msg/T", "f") == "grüß"


@pytest.mark.parametrize(
    ("raw", "text"),
    [
        (b"nedX", "expected a NUL-terminated string, got last byte 0x58"),
        (b"n\x00d\x00", "expected one NUL at the end, got a NUL at byte 1"),
        (b"n\xffd\x00", "expected UTF-8, got b'n\\xffd' (invalid start byte at byte 1)"),
    ],
)
def test_decode_string_rejects(raw: bytes, text: str) -> None:
    with pytest.raises(EncodingError) as info:
        decode_string(raw, "t/msg/T", "header.frame_id")
    assert info.value.reason is RejectReason.BAD_STRING
    assert str(info.value) == f"t/msg/T: header.frame_id: {text}"


# --- reader rejections -------------------------------------------------------------------------

GOOD: dict[str, Any] = {
    "stamp_ns": 5,
    "frame_id": "f",
    "a": 1.0,
    "b": [1.0, 2.0, 3.0],
    "c": [4.0],
    "d": True,
    "e": [False, True],
    "f": [True],
    "g": 7,
    "h": 8,
    "i": [9],
    "j": "j",
    "k": ["k1", "k2"],
    "l": False,
    "m": 2.5,
}


def test_reader_rejects_every_truncation_as_truncated() -> None:
    data = write_all(GOOD)
    for n in range(len(data)):
        with pytest.raises(EncodingError) as info:
            read_all(data[:n])
        assert info.value.reason is RejectReason.TRUNCATED, n
    with pytest.raises(EncodingError, match=r"^dp_hil_test/msg/AllKinds: m: expected 8 more bytes"):
        read_all(data[:-1])


def test_reader_rejects_a_huge_sequence_count_without_allocating() -> None:
    # header 4, stamp 8, frame length 4 + "f\0" 2 = 18, aligned to 20; a 8, b 24: c's count at 52
    data = bytearray(write_all(GOOD))
    assert struct.unpack_from("<I", data, 52)[0] == len(GOOD["c"]) == 1
    struct.pack_into("<I", data, 52, 2**32 - 1)
    with pytest.raises(EncodingError) as info:
        read_all(bytes(data))
    assert info.value.reason is RejectReason.TRUNCATED
    assert "c: sequence of 4294967295 elements needs at least 34359738360 bytes, got" in str(
        info.value
    )


@pytest.mark.parametrize(
    ("change", "reason", "text"),
    [
        ({"a": math.nan}, RejectReason.NON_FINITE, "a: expected a finite number, got nan"),
        ({"b": [0.0, math.inf, 0.0]}, RejectReason.NON_FINITE, "b[1]: expected a finite number"),
        ({"c": [-math.inf]}, RejectReason.NON_FINITE, "c[0]: expected a finite number, got -inf"),
        (
            {"header": {"stamp": {"sec": -1}}},
            RejectReason.BAD_VALUE,
            "header.stamp.sec: expected >= 0",
        ),
        (
            {"header": {"stamp": {"sec": 1, "nanosec": 10**9}}},
            RejectReason.BAD_VALUE,
            "header.stamp.nanosec: expected 0..999999999, got 1000000000",
        ),
    ],
)
def test_reader_rejects_bad_values(change: dict[str, Any], reason: RejectReason, text: str) -> None:
    ros = to_ros(GOOD)
    ros.update(change)
    with pytest.raises(EncodingError) as info:
        read_all(ENCODE(ros))
    assert info.value.reason is reason
    assert str(info.value).startswith(f"{T}: {text}")


def test_reader_rejects_a_bool_byte_other_than_0_or_1() -> None:
    data = bytearray(write_all(GOOD))
    other = write_all({**GOOD, "l": True})
    (offset,) = [i for i, (a, b) in enumerate(zip(data, other, strict=True)) if a != b]
    data[offset] = 2
    with pytest.raises(EncodingError) as info:
        read_all(bytes(data))
    assert info.value.reason is RejectReason.BAD_VALUE
    assert str(info.value) == f"{T}: l: expected a bool byte 0 or 1, got 2"


def test_flat_codec_requires_the_header_frame_first() -> None:
    with pytest.raises(
        ValueError, match=r"string_fields: expected to start with 'header\.frame_id'"
    ):
        FlatCodec("t/msg/T", ("child_frame_id",), ("x",))


def test_block_struct_inserts_cdr_alignment() -> None:
    layout = block_struct(("d", 2), ("B", 3), ("Q", 1), ("B", 1), ("I", 1))
    assert layout.format == "<2d3B5x1Q1B3x1I"
    assert layout.size == 16 + 3 + 5 + 8 + 1 + 3 + 4
    w = CdrWriter()
    w.header(0, b"ab\x00")  # body: stamp 8, length 4, 3 bytes = 15; one byte aligns to 16
    w.block(layout, [1.0, 2.0, True, False, True, 7, False, 9])
    data = w.to_bytes()
    assert len(data) == 4 + 16 + layout.size
    r = CdrReader(data, T)
    assert r.header() == (0, "ab")
    assert r.block(layout, "block") == (1.0, 2.0, 1, 0, 1, 7, 0, 9)
    r.finish()


def test_block_struct_must_start_8_aligned() -> None:
    with pytest.raises(ValueError, match=r"parts: expected to start with an 8-byte type"):
        block_struct(("B", 2), ("d", 1))
