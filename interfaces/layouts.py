"""The flat layouts of the hot messages, declared once as named fields.

``nav_msgs/msg/Odometry`` and ``geometry_msgs/msg/WrenchStamped`` are, in CDR, the encapsulation
header, ``header.stamp`` (int32 sec, uint32 nanosec), some strings, then only float64.
:data:`ODOMETRY` and :data:`WRENCH` name those float64 fields in wire order; every reader and
writer of the two messages (``interfaces.messages``, ``runtime.wirekernel``,
``recordings.batch``, ``recordings.tf``, ``recordings.channels``) takes its offsets from here.

``runtime.wirekernel`` is compiled by numba, whose on-disk cache sees only that file: it holds
the byte offsets of the default-frame layouts as literals, in a block ``runtime.codegen`` writes
from these declarations (``python -m runtime.codegen``; a test checks that it is current).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from interfaces.cdr import HEADER_SIZE

__all__ = [
    "BODY_FRAME",
    "ODOMETRY",
    "STAMP_AT",
    "STRINGS_AT",
    "WORLD_FRAME",
    "WRENCH",
    "Fields",
    "FlatMessage",
]

WORLD_FRAME: Final = "ned"
"""frame_id of the NED world frame."""
BODY_FRAME: Final = "base_link_frd"
"""frame_id of the body frame (x forward, y starboard, z down) at the CO."""

STAMP_AT: Final = HEADER_SIZE
"""Byte offset of header.stamp (int32 sec, then uint32 nanosec at STAMP_AT + 4)."""
STRINGS_AT: Final = HEADER_SIZE + 8
"""Byte offset of the first string's uint32 length (header.frame_id)."""


class Fields:
    """Named runs of a flat float64 array, in order; each run's offset follows from the sizes.

    A run is ``(name, size)`` or ``(name, member names)``; :meth:`at` is its first index,
    ``fields[name]`` its slice, :attr:`size` the total.
    """

    __slots__ = ("_at", "_runs", "size")

    def __init__(self, *runs: tuple[str, int | tuple[str, ...]]) -> None:
        self._runs = runs
        self._at: dict[str, tuple[int, int]] = {}
        at = 0
        for name, members in runs:
            n = members if isinstance(members, int) else len(members)
            if name in self._at or n < 1:
                msg = f"runs: {name!r} is repeated or empty"
                raise ValueError(msg)
            self._at[name] = (at, n)
            at += n
        self.size: Final = at

    def at(self, name: str) -> int:
        """The first index of run ``name``."""
        return self._at[name][0]

    def __getitem__(self, name: str) -> slice:
        first, n = self._at[name]
        return slice(first, first + n)

    def names(self) -> tuple[str, ...]:
        """Each run's name, in order."""
        return tuple(name for name, _ in self._runs)

    def wire_names(self) -> tuple[str, ...]:
        """The name of every element: ``run.member``, or ``run[i]`` for a sized run."""
        out: list[str] = []
        for name, members in self._runs:
            if isinstance(members, int):
                out += [f"{name}[{i}]" for i in range(members)]
            else:
                out += [f"{name}.{m}" for m in members]
        return tuple(out)


@dataclass(frozen=True)
class FlatMessage:
    """A message that is header.stamp, ``strings`` (wire order) and then the float64 ``floats``.

    ``default_strings`` are the strings the services send (UTF-8 with NUL); ``zero_runs`` the
    runs the services' one-call path writes as zeros and requires to be zero.
    """

    type_name: str
    strings: tuple[str, ...]
    floats: Fields
    default_strings: tuple[bytes, ...]
    zero_runs: tuple[str, ...] = ()

    def floats_at(self, strings: tuple[bytes, ...]) -> int:
        """Byte offset of the float64 block with these strings (each with its NUL)."""
        at = STRINGS_AT
        for raw in strings:
            at += -at % 4 + 4 + len(raw)
        return at + -(at - HEADER_SIZE) % 8

    def size(self, strings: tuple[bytes, ...]) -> int:
        """Payload length with these strings."""
        return self.floats_at(strings) + 8 * self.floats.size

    def default_at(self, run: str) -> int:
        """Byte offset of run ``run`` in the default-string layout."""
        return self.floats_at(self.default_strings) + 8 * self.floats.at(run)

    def zero_index_runs(self) -> tuple[tuple[int, int], ...]:
        """(first index, count) of each zero run."""
        return tuple((self.floats.at(r), self.floats[r].stop - self.floats.at(r))
                     for r in self.zero_runs)  # fmt: skip


_XYZ: Final = ("x", "y", "z")

ODOMETRY: Final = FlatMessage(
    "nav_msgs/msg/Odometry",
    ("header.frame_id", "child_frame_id"),
    Fields(
        ("pose.pose.position", _XYZ),
        ("pose.pose.orientation", ("x", "y", "z", "w")),
        ("pose.covariance", 36),
        ("twist.twist.linear", _XYZ),
        ("twist.twist.angular", _XYZ),
        ("twist.covariance", 36),
    ),
    (WORLD_FRAME.encode() + b"\0", BODY_FRAME.encode() + b"\0"),
    zero_runs=("pose.covariance", "twist.covariance"),
)
"""nav_msgs/msg/Odometry: the pose (position, orientation x y z w, covariance), then the twist."""

WRENCH: Final = FlatMessage(
    "geometry_msgs/msg/WrenchStamped",
    ("header.frame_id",),
    Fields(("wrench.force", _XYZ), ("wrench.torque", _XYZ)),
    (BODY_FRAME.encode() + b"\0",),
)
"""geometry_msgs/msg/WrenchStamped: force, then torque."""
