"""MAVLink 2 frames of the two messages the bridge sends per wrench, packed with ``struct``.

pymavlink's ``*_send`` builds a message object, packs its header and payload through several
layers and computes the X.25 checksum byte by byte in Python; for MANUAL_CONTROL and
RC_CHANNELS_OVERRIDE this module gives the same bytes (unsigned MAVLink 2: trailing zero bytes
of the payload dropped, checksum over header and payload then CRC_EXTRA) with one ``struct``
pack per part and a table-driven checksum. The field layouts and CRC_EXTRA values are those
of the common.xml definitions as pymavlink's generated dialect has them
(``MAVLink_manual_control_message``, ``MAVLink_rc_channels_override_message``);
``tests/bridge/test_mavlink_frames.py`` checks the bytes against pymavlink's.
"""

from __future__ import annotations

import struct
from typing import Final

__all__ = [
    "MSG_ID_MANUAL_CONTROL",
    "MSG_ID_RC_CHANNELS_OVERRIDE",
    "manual_control_frame",
    "mcrf4xx",
    "rc_channels_override_frame",
]

MSG_ID_MANUAL_CONTROL: Final = 69
MSG_ID_RC_CHANNELS_OVERRIDE: Final = 70
_CRC_EXTRA_MANUAL_CONTROL: Final = 243
_CRC_EXTRA_RC_CHANNELS_OVERRIDE: Final = 124

# Payloads in wire order (fields sorted by size, extensions last), as pymavlink packs them.
_MANUAL_CONTROL: Final = struct.Struct("<hhhhHBHBhhhhhhhh")
_RC_CHANNELS_OVERRIDE: Final = struct.Struct("<HHHHHHHHBBHHHHHHHHHH")
_HEADER: Final = struct.Struct("<BBBBBBBHB")
_STX_V2: Final = 0xFD


def _crc_table() -> tuple[int, ...]:
    table = []
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_TABLE: Final = _crc_table()


def mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum: reflected polynomial 0x8408) of ``data``."""
    t = _TABLE
    for b in data:
        crc = (crc >> 8) ^ t[(crc ^ b) & 0xFF]
    return crc


def _frame(msg_id: int, crc_extra: int, payload: bytes, seq: int, system: int,
           component: int) -> bytes:  # fmt: skip
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:  # MAVLink 2 payload truncation
        n -= 1
    head = _HEADER.pack(_STX_V2, n, 0, 0, seq, system, component, msg_id & 0xFFFF, msg_id >> 16)
    body = head[1:] + payload[:n]
    crc = mcrf4xx(bytes((crc_extra,)), mcrf4xx(body))
    return head + payload[:n] + struct.pack("<H", crc)


def manual_control_frame(seq: int, system: int, component: int, target: int, x: int, y: int,
                         z: int, r: int, buttons: int = 0, buttons2: int = 0,
                         enabled_extensions: int = 0, s: int = 0, t: int = 0) -> bytes:  # fmt: skip
    """MANUAL_CONTROL (aux1..6 zero) from ``system``/``component`` with sequence ``seq``."""
    payload = _MANUAL_CONTROL.pack(x, y, z, r, buttons, target, buttons2, enabled_extensions,
                                   s, t, 0, 0, 0, 0, 0, 0)  # fmt: skip
    return _frame(MSG_ID_MANUAL_CONTROL, _CRC_EXTRA_MANUAL_CONTROL, payload, seq, system,
                  component)  # fmt: skip


def rc_channels_override_frame(
    seq: int,
    system: int,
    component: int,
    target_system: int,
    target_component: int,
    channels: tuple[int, ...],
) -> bytes:
    """RC_CHANNELS_OVERRIDE of channels 1..18 (us) with sequence ``seq``."""
    c = channels
    payload = _RC_CHANNELS_OVERRIDE.pack(*c[:8], target_system, target_component, *c[8:18])
    return _frame(MSG_ID_RC_CHANNELS_OVERRIDE, _CRC_EXTRA_RC_CHANNELS_OVERRIDE, payload, seq,
                  system, component)  # fmt: skip
