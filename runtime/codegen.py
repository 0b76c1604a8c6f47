"""The literal block of ``runtime/wirekernel.py``, written from the declarations of
``interfaces.layouts``.

numba freezes global values into its on-disk cache and notices only changes in a compiled
function's own file, so the wirekernel's byte offsets are literals in that file rather than
values read from the declarations at import. ``python -m runtime.codegen`` rewrites the block
between the BEGIN and END markers; ``runtime.wirekernel.check_constants`` (at every service's
start) and a test check that it is current.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Final

from interfaces import layouts

__all__ = ["WIREKERNEL", "literal_block", "main", "wirekernel_literals"]


def _blob(message: layouts.FlatMessage) -> bytes:
    """The bytes from STRINGS_AT to the float block in the default layout, as encoders write."""
    out = bytearray()
    at = layouts.STRINGS_AT
    for raw in message.default_strings:
        pad = -at % 4
        out += bytes(pad) + len(raw).to_bytes(4, "little") + raw
        at += pad + 4 + len(raw)
    out += bytes(message.floats_at(message.default_strings) - at)
    return bytes(out)


def _bytes_literal(raw: bytes) -> str:
    """``raw`` as a double-quoted bytes literal, as ``ruff format`` writes it (``make lint``)."""
    text = "".join(chr(b) if 32 <= b < 127 and b not in b'"\\' else f"\\x{b:02x}" for b in raw)
    return f'b"{text}"'


def wirekernel_literals() -> str:
    """The literal block of ``runtime/wirekernel.py`` for today's declarations."""
    o, w = layouts.ODOMETRY, layouts.WRENCH
    pose, cov1 = o.default_at("pose.pose.position"), o.default_at("pose.covariance")
    twist, cov2 = o.default_at("twist.twist.linear"), o.default_at("twist.covariance")
    lines = [
        _BEGIN,
        f"ODOMETRY_SIZE = {o.size(o.default_strings)}",
        f"ODOMETRY_BLOB = np.frombuffer(\n    {_bytes_literal(_blob(o))},\n    dtype=np.uint8,\n)",
        f"_ODOM_POSE, _ODOM_COV1, _ODOM_TWIST, _ODOM_COV2 = {pose}, {cov1}, {twist}, {cov2}",
        f"WRENCH_SIZE = {w.size(w.default_strings)}",
        f"WRENCH_BLOB = np.frombuffer(\n    {_bytes_literal(_blob(w))},\n    dtype=np.uint8,\n)",
        f"_WRENCH_TAU = {w.default_at('wrench.force')}",
        f"_BLOB_AT = {layouts.STRINGS_AT}",
        _END,
    ]
    return "\n".join(lines) + "\n"


_BEGIN: Final = "# BEGIN layouts: written by `python -m runtime.codegen` from interfaces.layouts"
_END: Final = "# END layouts"
WIREKERNEL: Final = Path(__file__).with_name("wirekernel.py")


def literal_block(text: str) -> str:
    """The literal block of a wirekernel.py text (empty if it has none)."""
    m = re.search(rf"^{re.escape(_BEGIN)}\n.*?^{re.escape(_END)}\n", text, re.M | re.S)
    return m.group(0) if m else ""


def main() -> int:
    """Rewrite the literal block of runtime/wirekernel.py."""
    text = WIREKERNEL.read_text()
    old = literal_block(text)
    if not old:
        print(f"{WIREKERNEL}: no block between {_BEGIN!r} and {_END!r}", file=sys.stderr)
        return 1
    new = wirekernel_literals()
    if new != old:
        WIREKERNEL.write_text(text.replace(old, new))
        print(f"{WIREKERNEL}: layout literals rewritten")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
