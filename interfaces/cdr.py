"""Plain little-endian CDR (XCDR1), the ROS 2 serialization, written and read with ``struct``.

A payload is the 4-byte encapsulation header ``00 01 00 00`` followed by the body. Every primitive
is aligned to its own size (at most 8) relative to the start of the body, i.e. after the header;
alignment bytes are written as zeros and skipped, unchecked, on reading (DDS serializers do not
promise to zero them). Strings are a uint32 length counting a NUL terminator, the UTF-8 bytes,
then the NUL. Fixed arrays (``float64[6]``) have no length prefix; sequences (``float64[]``) a
uint32 count.

Reading is strict: any structural problem raises :class:`interfaces.errors.EncodingError` with a
:class:`interfaces.errors.RejectReason` and a message naming the message type and field. Two
leniencies keep real ROS 2 traffic readable: up to 3 trailing zero padding bytes (RTPS pads
payloads to 4 bytes; Cyclone DDS also writes that count into the low bits of the header's options
field, ``00 01 00 0p``), and a zero-length string read as ``""`` (some serializers write empty
strings without their NUL).

Two tools: :class:`FlatCodec` for the hot messages whose body is a header, a few strings and a
run of float64 (Odometry, WrenchStamped, PoseStamped: precompiled ``struct.Struct`` objects), and
:class:`CdrWriter` / :class:`CdrReader` for everything else.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from functools import lru_cache
from typing import Any, Final

from interfaces.errors import EncodingError, RejectReason

__all__ = [
    "ENCAPSULATION_HEADER",
    "MAX_STAMP_NS",
    "MAX_TRAILING_PADDING",
    "CdrReader",
    "CdrWriter",
    "FixedLayout",
    "FlatCodec",
    "block_struct",
    "check_bools",
    "check_finite",
    "check_header",
    "check_trailing",
    "decode_string",
    "encode_string",
    "split_stamp",
]

ENCAPSULATION_HEADER: Final = b"\x00\x01\x00\x00"
"""CDR_LE encapsulation kind (00 01) and options (00 00): what every dp-hil encoder writes."""
HEADER_SIZE: Final = 4
MAX_TRAILING_PADDING: Final = 3
"""Zero bytes a serializer may append after the body to pad the payload to a multiple of 4."""
NS_PER_S: Final = 1_000_000_000
MAX_STAMP_NS: Final = (2**31 - 1) * NS_PER_S + NS_PER_S - 1
"""Largest stamp that fits builtin_interfaces/Time (int32 sec, uint32 nanosec), ns."""
MAX_UINT64: Final = 2**64 - 1

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """Exact (sec, nanosec) of a non-negative integer stamp in ns (integer arithmetic, no float)."""
    return divmod(stamp_ns, NS_PER_S)


def _fail(type_name: str, text: str, reason: RejectReason) -> EncodingError:
    return EncodingError(f"{type_name}: {text}", reason=reason)


def check_header(data: bytes, type_name: str) -> int:
    """Check the encapsulation header of ``data``; return the padding count in its options (0-3).

    Raises:
        EncodingError: TRUNCATED if shorter than 4 bytes, BAD_HEADER if not little-endian plain CDR.
    """
    if len(data) < HEADER_SIZE:
        msg = f"expected at least the {HEADER_SIZE}-byte CDR header, got {len(data)} bytes"
        raise _fail(type_name, msg, RejectReason.TRUNCATED)
    if data[0] != 0 or data[1] != 1 or data[2] != 0 or data[3] > MAX_TRAILING_PADDING:
        msg = (
            f"expected CDR encapsulation header 00 01 00 00 (little-endian plain CDR; the last "
            f"byte may count 0-3 padding bytes), got {data[:HEADER_SIZE].hex(' ')}"
        )
        raise _fail(type_name, msg, RejectReason.BAD_HEADER)
    return data[3]


def check_trailing(data: bytes, end: int, type_name: str) -> None:
    """Check that ``data`` ends at ``end`` (absolute), allowing up to 3 zero padding bytes.

    If the header's options declare a padding count p > 0, exactly p padding bytes must follow.

    Raises:
        EncodingError: TRUNCATED (short), TOO_LONG (more than 3 extra bytes) or BAD_PADDING.
    """
    n = len(data)
    if n == end:
        declared = data[3]
        if declared:
            msg = f"header declares {declared} padding bytes, got none after the {end}-byte message"
            raise _fail(type_name, msg, RejectReason.BAD_PADDING)
        return
    if n < end:
        msg = f"expected {end} bytes, got {n} (truncated by {end - n})"
        raise _fail(type_name, msg, RejectReason.TRUNCATED)
    extra = n - end
    if extra > MAX_TRAILING_PADDING:
        msg = (
            f"expected {end} bytes plus at most {MAX_TRAILING_PADDING} padding bytes, got {n} "
            f"({extra} extra)"
        )
        raise _fail(type_name, msg, RejectReason.TOO_LONG)
    tail = data[end:]
    if tail.count(0) != extra:
        msg = f"expected {extra} zero padding bytes after the message, got {tail.hex(' ')}"
        raise _fail(type_name, msg, RejectReason.BAD_PADDING)
    declared = data[3]
    if declared and declared != extra:
        msg = f"header declares {declared} padding bytes, got {extra}"
        raise _fail(type_name, msg, RejectReason.BAD_PADDING)


def encode_string(value: str, name: str) -> bytes:
    """UTF-8 bytes of ``value`` plus its NUL terminator (what follows the uint32 length).

    Raises:
        ValueError: naming ``name`` if ``value`` is not a str, holds a NUL or is not encodable.
    """
    if not isinstance(value, str):
        msg = f"{name}: expected a str, got {type(value).__name__} {value!r:.80}"
        raise ValueError(msg)
    if "\x00" in value:
        msg = f"{name}: expected a string without NUL characters, got {value!r:.80}"
        raise ValueError(msg)
    try:
        return value.encode("utf-8") + b"\x00"
    except UnicodeEncodeError as err:
        msg = f"{name}: expected a string encodable as UTF-8, got {value!r:.80} ({err.reason})"
        raise ValueError(msg) from None


def decode_string(raw: bytes, type_name: str, field: str) -> str:
    """The str of a CDR string's ``raw`` bytes (the ``length`` bytes after its uint32 length).

    Raises:
        EncodingError: BAD_STRING if it lacks its NUL, holds another NUL or is not UTF-8.
    """
    if not raw:
        return ""  # length 0: an empty string from a serializer that omits the NUL
    if raw[-1] != 0:
        msg = f"{field}: expected a NUL-terminated string, got last byte {raw[-1]:#04x}"
        raise _fail(type_name, msg, RejectReason.BAD_STRING)
    body = raw[:-1]
    if 0 in body:
        msg = f"{field}: expected one NUL at the end, got a NUL at byte {body.index(0)}"
        raise _fail(type_name, msg, RejectReason.BAD_STRING)
    try:
        return body.decode("utf-8")
    except UnicodeDecodeError as err:
        msg = f"{field}: expected UTF-8, got {body[:40]!r} ({err.reason} at byte {err.start})"
        raise _fail(type_name, msg, RejectReason.BAD_STRING) from None


def _pad(offset: int, size: int) -> int:
    """Alignment bytes needed at absolute ``offset`` for a primitive of ``size`` bytes."""
    return -(offset - HEADER_SIZE) % size


@lru_cache(maxsize=64)
def _flat_struct(string_sizes: tuple[int, ...], n_float64: int) -> struct.Struct:
    """Struct of header, int32 sec, uint32 nanosec, the strings (sizes incl. NUL), n float64."""
    fmt = ["<4siI"]
    offset = HEADER_SIZE + 8
    for size in string_sizes:
        pad = _pad(offset, 4)
        fmt.append(f"{pad}xI{size}s")
        offset += pad + 4 + size
    fmt.append(f"{_pad(offset, 8)}x{n_float64}d")
    return struct.Struct("".join(fmt))


class FlatCodec:
    """Codec of a message whose body is ``std_msgs/Header``, more strings, then only float64.

    The layout is fixed once the string lengths are known, so each call is one precompiled
    ``struct`` pack or unpack. ``string_fields`` names every string in wire order (the first is
    ``header.frame_id``); ``float_fields`` names every float64 in wire order (for error messages).
    """

    __slots__ = ("_floats", "_n_float64", "float_fields", "string_fields", "type_name")

    def __init__(
        self, type_name: str, string_fields: tuple[str, ...], float_fields: tuple[str, ...]
    ) -> None:
        if not string_fields or string_fields[0] != "header.frame_id":
            msg = f"string_fields: expected to start with 'header.frame_id', got {string_fields}"
            raise ValueError(msg)
        self.type_name = type_name
        self.string_fields = string_fields
        self.float_fields = float_fields
        self._n_float64 = len(float_fields)
        self._floats = struct.Struct(f"<{len(float_fields)}d")

    def encode(self, stamp_ns: int, strings: tuple[bytes, ...], values: list[float]) -> bytes:
        """Payload bytes, header included.

        Args:
            stamp_ns: header.stamp, ns, already checked to be in 0..MAX_STAMP_NS.
            strings: each string's UTF-8 bytes with NUL (from :func:`encode_string`), wire order.
            values: the float64 values in wire order, already checked finite.
        """
        st = _flat_struct(tuple(map(len, strings)), self._n_float64)
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        args: list[object] = [ENCAPSULATION_HEADER, sec, nanosec]
        for s in strings:
            args.append(len(s))
            args.append(s)
        return st.pack(*args, *values)

    def decode(self, data: bytes) -> tuple[int, tuple[str, ...], tuple[float, ...]]:
        """(stamp_ns, strings, float64 values) of a payload, strictly checked.

        Raises:
            EncodingError: any structural problem, a bad stamp or a non-finite value.
        """
        type_name = self.type_name
        if data[:HEADER_SIZE] != ENCAPSULATION_HEADER:
            check_header(data, type_name)  # raises, or accepts a padding count in the options
        n = len(data)
        raws = []
        offset = HEADER_SIZE + 8
        for field in self.string_fields:
            offset += -offset % 4  # 4-alignment; the 4-byte header keeps it body-relative
            if offset + 4 > n:
                msg = f"{field}: expected a string length at byte {offset}, got {n} bytes in all"
                raise _fail(type_name, msg, RejectReason.TRUNCATED)
            size = _U32.unpack_from(data, offset)[0]
            offset += 4
            if offset + size > n:
                msg = f"{field}: string of {size} bytes runs past the end of the {n}-byte payload"
                raise _fail(type_name, msg, RejectReason.TRUNCATED)
            raws.append(data[offset : offset + size])
            offset += size
        offset += -(offset - HEADER_SIZE) % 8
        end = offset + self._floats.size
        if n != end or data[3]:
            check_trailing(data, end, type_name)
        sec, nanosec = _TIME.unpack_from(data, HEADER_SIZE)
        if sec < 0 or nanosec >= NS_PER_S:
            _stamp_from_time(sec, nanosec, type_name)  # raises
        fields = self.string_fields
        strings = tuple(
            [decode_string(raw, type_name, f) for raw, f in zip(raws, fields, strict=True)]
        )
        values: tuple[float, ...] = self._floats.unpack_from(data, offset)
        total = sum(values)
        if total - total != 0.0:  # inf or nan somewhere, or a finite overflow: look closer
            self._check_finite(values)
        return sec * NS_PER_S + nanosec, strings, values

    def _check_finite(self, values: tuple[float, ...]) -> None:
        check_finite(values, self.float_fields, self.type_name)

    def fixed(
        self, strings: tuple[bytes, ...], zeros: tuple[tuple[int, int], ...] = ()
    ) -> FixedLayout:
        """The layout of this message with these strings (UTF-8 with NUL, wire order); see
        :class:`FixedLayout` for ``zeros``."""
        return FixedLayout(self, strings, zeros)


class FixedLayout:
    """One :class:`FlatCodec` layout with known strings: a message as a single ``struct`` call.

    The services' hot path: a state or wrench with the usual frame ids is packed or unpacked in
    one call with no per-field work. :meth:`unpack` returns None for anything else (another
    frame id, padding, a bad header, a bad stamp or a non-finite value), and the caller then
    decodes with :meth:`FlatCodec.decode`, which accepts what is valid and names what is not.
    """

    __slots__ = ("_blob", "_end", "_pack", "_unpack", "_zeros", "size", "strings")

    def __init__(self, codec: FlatCodec, strings: tuple[bytes, ...],
                 zeros: tuple[tuple[int, int], ...] = ()) -> None:  # fmt: skip
        """``zeros``: (first, count) runs of float64 fields that :meth:`pack` writes as zeros
        and does not take (e.g. the covariances of an Odometry nobody estimated)."""
        if len(strings) != len(codec.string_fields):
            n = len(codec.string_fields)
            msg = f"strings: expected {n} for {codec.type_name}, got {len(strings)}"
            raise ValueError(msg)
        args: list[object] = []
        for raw in strings:
            args += [len(raw), raw]
        full = _flat_struct(tuple(map(len, strings)), 0)
        blob = full.pack(ENCAPSULATION_HEADER, 0, 0, *args)[HEADER_SIZE + 8 :]
        self.strings = strings
        self._blob = blob  # string lengths, bytes, NULs and alignment zeros, as encoders write
        self._end = HEADER_SIZE + 8 + len(blob)
        n = codec._n_float64
        pack_fmt, unpack_fmt, at = [f"<4siI{len(blob)}s"], [f"<iI{len(blob)}x"], 0
        zero_slices = []
        for first, count in sorted(zeros):
            if first < at or count < 1 or first + count > n:
                msg = f"zeros: expected disjoint runs inside the {n} float64 fields, got {zeros}"
                raise ValueError(msg)
            pack_fmt.append(f"{first - at}d{8 * count}x")
            unpack_fmt.append(f"{first - at}d{8 * count}x")
            start = self._end + (-(self._end - HEADER_SIZE) % 8) + 8 * first
            zero_slices.append((start, start + 8 * count))
            at = first + count
        pack_fmt.append(f"{n - at}d")
        unpack_fmt.append(f"{n - at}d")
        self._pack = struct.Struct("".join(pack_fmt)).pack
        st = struct.Struct("".join(unpack_fmt))
        self._unpack = st.unpack_from
        self._zeros = tuple((a, b, bytes(b - a)) for a, b in zero_slices)
        self.size = HEADER_SIZE + st.size

    def pack(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """Payload bytes; ``stamp_ns`` already checked to be in 0..MAX_STAMP_NS and ``values``
        finite (as :meth:`FlatCodec.encode`), without the fields of the ``zeros`` runs."""
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        return self._pack(ENCAPSULATION_HEADER, sec, nanosec, self._blob, *values)

    def unpack(self, data: bytes) -> tuple[int, tuple[float, ...]] | None:
        """(stamp_ns, float64 values but those of the ``zeros`` runs) of a payload in exactly
        this layout, with a valid stamp, finite values and +0.0 in every ``zeros`` field; None
        otherwise (decode it with :meth:`FlatCodec.decode`)."""
        if (len(data) != self.size or data[:HEADER_SIZE] != ENCAPSULATION_HEADER
                or data[HEADER_SIZE + 8 : self._end] != self._blob):  # fmt: skip
            return None
        for a, b, zero in self._zeros:
            if data[a:b] != zero:
                return None
        fields = self._unpack(data, HEADER_SIZE)
        sec, nanosec, values = fields[0], fields[1], fields[2:]
        total = sum(values)
        if sec < 0 or nanosec >= NS_PER_S or total - total != 0.0:
            return None
        return sec * NS_PER_S + nanosec, values


def check_finite(values: Sequence[float], names: Sequence[str], type_name: str) -> None:
    """Raise NON_FINITE naming the first of ``values`` that is NaN or infinite (``names`` match)."""
    for name, v in zip(names, values, strict=True):
        if not math.isfinite(v):
            msg = f"{name}: expected a finite number, got {v}"
            raise _fail(type_name, msg, RejectReason.NON_FINITE)


def check_bools(raw: Sequence[int], names: Sequence[str], type_name: str) -> None:
    """Raise BAD_VALUE naming the first bool byte of ``raw`` that is not 0 or 1."""
    for name, byte in zip(names, raw, strict=True):
        if byte > 1:
            msg = f"{name}: expected a bool byte 0 or 1, got {byte}"
            raise _fail(type_name, msg, RejectReason.BAD_VALUE)


_ALIGNMENT: Final = {"d": 8, "Q": 8, "q": 8, "I": 4, "i": 4, "B": 1}


def block_struct(*parts: tuple[str, int]) -> struct.Struct:
    """Struct of a run of fixed-size fields that starts 8-aligned, CDR alignment padding included.

    ``parts`` are ``(code, count)`` with code d float64, Q uint64, q int64, I uint32, i int32 or
    B bool/uint8. For :meth:`CdrReader.block` and :meth:`CdrWriter.block`: one (un)pack for many
    fields instead of one call each.
    """
    if not parts or _ALIGNMENT.get(parts[0][0]) != 8:
        msg = f"parts: expected to start with an 8-byte type (d, Q, q), got {parts[:1]}"
        raise ValueError(msg)
    fmt = ["<"]
    offset = 0
    for code, count in parts:
        size = _ALIGNMENT[code]
        pad = -offset % size
        fmt.append(f"{pad}x{count}{code}" if pad else f"{count}{code}")
        offset += pad + size * count
    return struct.Struct("".join(fmt))


def _stamp_from_time(sec: int, nanosec: int, type_name: str) -> int:
    if sec < 0:
        msg = f"header.stamp.sec: expected >= 0 (stamps are non-negative ns), got {sec}"
        raise _fail(type_name, msg, RejectReason.BAD_VALUE)
    if nanosec >= NS_PER_S:
        msg = f"header.stamp.nanosec: expected 0..999999999, got {nanosec}"
        raise _fail(type_name, msg, RejectReason.BAD_VALUE)
    return sec * NS_PER_S + nanosec


class CdrWriter:
    """Builds one CDR payload field by field (header written on construction).

    Values must already be validated (finite floats, in-range ints, NUL-free strings): the
    message constructors do that, so writing never fails on a constructed message.
    """

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray(ENCAPSULATION_HEADER)

    def _align(self, size: int) -> None:
        pad = _pad(len(self._buf), size)
        if pad:
            self._buf += bytes(pad)

    def header(self, stamp_ns: int, frame_id: bytes) -> None:
        """std_msgs/Header: stamp (ns, 0..MAX_STAMP_NS) and frame_id (from encode_string)."""
        self._align(4)
        self._buf += _TIME.pack(*divmod(stamp_ns, NS_PER_S))
        self.string(frame_id)

    def string(self, raw: bytes) -> None:
        """One string: ``raw`` is its UTF-8 bytes with NUL, from :func:`encode_string`."""
        self._align(4)
        self._buf += _U32.pack(len(raw))
        self._buf += raw

    def string_sequence(self, raws: list[bytes]) -> None:
        """string[]: count, then each string."""
        self.uint32(len(raws))
        for raw in raws:
            self.string(raw)

    def uint32(self, value: int) -> None:
        """One uint32."""
        self._align(4)
        self._buf += _U32.pack(value)

    def uint64(self, value: int) -> None:
        """One uint64."""
        self._align(8)
        self._buf += _U64.pack(value)

    def uint8(self, value: int) -> None:
        """One uint8 (0..255)."""
        self._buf.append(value)

    def octet_sequence(self, raw: bytes) -> None:
        """uint8[]: count, then the bytes."""
        self.uint32(len(raw))
        self._buf += raw

    def uint64_sequence(self, values: list[int]) -> None:
        """uint64[]: count, then the values."""
        self.uint32(len(values))
        if values:
            self._align(8)
            self._buf += struct.pack(f"<{len(values)}Q", *values)

    def float64(self, value: float) -> None:
        """One float64."""
        self._align(8)
        self._buf += _F64.pack(value)

    def float64_array(self, values: list[float]) -> None:
        """float64[N] (fixed size, no count)."""
        if values:
            self._align(8)
            self._buf += struct.pack(f"<{len(values)}d", *values)

    def float64_sequence(self, values: list[float]) -> None:
        """float64[]: count, then the values."""
        self.uint32(len(values))
        self.float64_array(values)

    def block(self, layout: struct.Struct, values: Sequence[object]) -> None:
        """A run of fixed-size fields laid out by :func:`block_struct` (values in order)."""
        self._align(8)
        self._buf += layout.pack(*values)

    def boolean(self, value: bool) -> None:
        """One bool as a byte 0 or 1."""
        self._buf.append(1 if value else 0)

    def boolean_array(self, values: tuple[bool, ...]) -> None:
        """bool[N] (fixed size, no count)."""
        self._buf += bytes(1 if v else 0 for v in values)

    def boolean_sequence(self, values: tuple[bool, ...]) -> None:
        """bool[]: count, then the values."""
        self.uint32(len(values))
        self.boolean_array(values)

    def to_bytes(self) -> bytes:
        """The payload so far (no trailing padding, like the ROS 2 serializers)."""
        return bytes(self._buf)


class CdrReader:
    """Reads one CDR payload field by field, strictly; ``finish()`` checks that nothing is left.

    Every method takes the field's name (dotted ROS path) for the error message.
    """

    __slots__ = ("_data", "_n", "_offset", "type_name")

    def __init__(self, data: bytes, type_name: str) -> None:
        check_header(data, type_name)
        self._data = data
        self._n = len(data)
        self._offset = HEADER_SIZE
        self.type_name = type_name

    def _take(self, size: int, align: int, field: str) -> int:
        """Align, reserve ``size`` bytes, return their absolute start offset."""
        start = self._offset + _pad(self._offset, align)
        end = start + size
        if end > self._n:
            msg = (
                f"{field}: expected {size} more bytes at byte {start}, got "
                f"{max(self._n - start, 0)} (payload of {self._n} bytes)"
            )
            raise _fail(self.type_name, msg, RejectReason.TRUNCATED)
        self._offset = end
        return start

    def header(self) -> tuple[int, str]:
        """std_msgs/Header as (stamp_ns, frame_id)."""
        start = self._take(8, 4, "header.stamp")
        sec, nanosec = _TIME.unpack_from(self._data, start)
        stamp_ns = _stamp_from_time(sec, nanosec, self.type_name)
        return stamp_ns, self.string("header.frame_id")

    def block(self, layout: struct.Struct, field: str) -> tuple[Any, ...]:
        """A run of fixed-size fields laid out by :func:`block_struct`, unchecked values."""
        return layout.unpack_from(self._data, self._take(layout.size, 8, field))

    def uint32(self, field: str) -> int:
        """One uint32."""
        result: int = _U32.unpack_from(self._data, self._take(4, 4, field))[0]
        return result

    def uint64(self, field: str) -> int:
        """One uint64."""
        result: int = _U64.unpack_from(self._data, self._take(8, 8, field))[0]
        return result

    def uint8(self, field: str) -> int:
        """One uint8."""
        return self._data[self._take(1, 1, field)]

    def octet_sequence(self, field: str) -> bytes:
        """uint8[], as bytes."""
        count = self._count(field, 1)
        start = self._take(count, 1, field)
        return self._data[start : start + count]

    def _count(self, field: str, min_element_size: int) -> int:
        """A sequence count, checked against the bytes left so a bad count cannot allocate."""
        count = self.uint32(f"{field} (count)")
        left = self._n - self._offset
        if count * min_element_size > left:
            msg = (
                f"{field}: sequence of {count} elements needs at least {count * min_element_size} "
                f"bytes, got {left} left in the payload"
            )
            raise _fail(self.type_name, msg, RejectReason.TRUNCATED)
        return count

    def uint64_sequence(self, field: str) -> tuple[int, ...]:
        """uint64[]."""
        count = self._count(field, 8)
        if not count:
            return ()
        return struct.unpack_from(f"<{count}Q", self._data, self._take(8 * count, 8, field))

    def float64(self, field: str) -> float:
        """One finite float64."""
        value: float = _F64.unpack_from(self._data, self._take(8, 8, field))[0]
        if not math.isfinite(value):
            msg = f"{field}: expected a finite number, got {value}"
            raise _fail(self.type_name, msg, RejectReason.NON_FINITE)
        return value

    def float64_array(self, count: int, field: str) -> tuple[float, ...]:
        """float64[count] (fixed size), all finite."""
        if not count:
            return ()
        values: tuple[float, ...] = struct.unpack_from(
            f"<{count}d", self._data, self._take(8 * count, 8, field)
        )
        total = sum(values)
        if total - total != 0.0:
            check_finite(values, [f"{field}[{i}]" for i in range(count)], self.type_name)
        return values

    def float64_sequence(self, field: str) -> tuple[float, ...]:
        """float64[], all finite."""
        return self.float64_array(self._count(field, 8), field)

    def boolean(self, field: str) -> bool:
        """One bool; a byte other than 0 or 1 is rejected (as Fast CDR does)."""
        byte = self._data[self._take(1, 1, field)]
        if byte > 1:
            msg = f"{field}: expected a bool byte 0 or 1, got {byte}"
            raise _fail(self.type_name, msg, RejectReason.BAD_VALUE)
        return byte == 1

    def boolean_array(self, count: int, field: str) -> tuple[bool, ...]:
        """bool[count] (fixed size)."""
        start = self._take(count, 1, field)
        raw = self._data[start : start + count]
        if count and max(raw) > 1:
            check_bools(raw, [f"{field}[{i}]" for i in range(count)], self.type_name)
        return tuple([byte == 1 for byte in raw])

    def boolean_sequence(self, field: str) -> tuple[bool, ...]:
        """bool[]."""
        return self.boolean_array(self._count(field, 1), field)

    def string(self, field: str) -> str:
        """One string."""
        size = self.uint32(f"{field} (length)")
        start = self._take(size, 1, field)
        return decode_string(self._data[start : start + size], self.type_name, field)

    def string_sequence(self, field: str) -> tuple[str, ...]:
        """string[]."""
        count = self._count(field, 4)
        return tuple(self.string(f"{field}[{i}]") for i in range(count))

    def finish(self) -> None:
        """Check that only up to 3 zero padding bytes follow the last field read."""
        check_trailing(self._data, self._offset, self.type_name)
