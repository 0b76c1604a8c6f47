"""bridge.mavlink_frames: the struct-packed MANUAL_CONTROL and RC_CHANNELS_OVERRIDE frames are
pymavlink's bytes, and ``MavlinkLink.send_actuators`` writes what pymavlink's ``*_send`` would."""

from __future__ import annotations

import dataclasses
import random
from typing import Any

import pytest

from bridge.config import config_from_dict
from bridge.link import MavlinkLink, mavutil_v2
from bridge.mappers import ManualControlOut, RcOverrideOut
from bridge.mavlink_frames import manual_control_frame, mcrf4xx, rc_channels_override_frame
from bridge.mavlink_ids import RC_IGNORE


class _Capture:
    """A pymavlink ``file``: keeps every buffer written."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def _pymavlink(system: int, component: int, seq: int) -> tuple[Any, _Capture]:
    mavlink = mavutil_v2().mavlink
    cap = _Capture()
    mav = mavlink.MAVLink(cap, srcSystem=system, srcComponent=component)
    mav.seq = seq
    return mav, cap


def test_the_checksum_is_crc16_mcrf4xx() -> None:
    assert mcrf4xx(b"123456789") == 0x6F91  # the catalogue's check value of CRC-16/MCRF4XX
    assert mcrf4xx(b"") == 0xFFFF


def test_manual_control_frames_are_pymavlinks_bytes() -> None:
    rng = random.Random(3)
    cases = [(0, 0, 500, 0, 0, 0, 0), (0, 0, 0, 0, 0, 0, 0),
             (-1000, 1000, 1000, -1000, 3, -400, 400), (12, 0, 500, 0, 3, 0, 0),
             (0, 0, 500, 0, 0, 0, 1)]  # fmt: skip
    cases += [(rng.randint(-1000, 1000), rng.randint(-1000, 1000), rng.randint(0, 1000),
               rng.randint(-1000, 1000), rng.choice((0, 3)), rng.randint(-400, 400),
               rng.randint(-400, 400)) for _ in range(300)]  # fmt: skip
    for k, (x, y, z, r, ext, s, t) in enumerate(cases):
        system, component, seq, target = rng.randint(1, 255), rng.randint(0, 255), k % 256, k % 7
        mav, cap = _pymavlink(system, component, seq)
        mav.manual_control_send(target, x, y, z, r, 0, 0, ext, s, t)
        ours = manual_control_frame(seq, system, component, target, x, y, z, r, 0, 0, ext, s, t)
        assert ours == cap.frames[0], (x, y, z, r, ext, s, t)


def test_rc_override_frames_are_pymavlinks_bytes() -> None:
    rng = random.Random(4)
    cases = [(RC_IGNORE,) * 18, (0,) * 18, (1500,) * 18, (1900, 1100) + (RC_IGNORE,) * 16,
             (RC_IGNORE,) * 17 + (1500,)]  # fmt: skip
    cases += [tuple(rng.choice((RC_IGNORE, rng.randint(1100, 1900))) for _ in range(18))
              for _ in range(300)]  # fmt: skip
    for k, ch in enumerate(cases):
        system, component, seq = rng.randint(1, 255), rng.randint(0, 255), (k * 37) % 256
        mav, cap = _pymavlink(system, component, seq)
        mav.rc_channels_override_send(1, 1, *ch)
        assert rc_channels_override_frame(seq, system, component, 1, 1, ch) == cap.frames[0]


@pytest.mark.parametrize("sign", [False, True])
def test_the_link_sends_what_pymavlink_would(sign: bool) -> None:
    """Both transports' messages, across the sequence number's wrap; a signing link keeps
    pymavlink's encoder (the frames carry its signature)."""
    cfg = config_from_dict({})
    link = MavlinkLink(dataclasses.replace(cfg.mavlink, connection="udpout:127.0.0.1:9"))
    ours = _Capture()
    mav = link._mav
    mav.file = ours
    theirs_mav, theirs = _pymavlink(mav.srcSystem, mav.srcComponent, 250)
    mav.seq = 250
    if sign:
        for m in (mav, theirs_mav):
            m.signing.secret_key = bytes(range(32))
            m.signing.sign_outgoing = True
            m.signing.link_id = 1
            m.signing.timestamp = 1000
    st = (ManualControlOut(x=10, y=-20, z=530, r=0, s=-30, t=40, extensions=3),)
    legacy = (ManualControlOut(x=1, y=0, z=500, r=-7),
              RcOverrideOut((1520, 1480) + (RC_IGNORE,) * 16))  # fmt: skip
    try:
        for _ in range(4):
            for msgs in (st, legacy):
                link.send_actuators((1, 1), msgs)
                for m in msgs:
                    if isinstance(m, ManualControlOut):
                        theirs_mav.manual_control_send(1, m.x, m.y, m.z, m.r, 0, 0, m.extensions,
                                                       m.s, m.t)  # fmt: skip
                    else:
                        theirs_mav.rc_channels_override_send(1, 1, *m.channels)
        assert ours.frames == theirs.frames
        assert len(ours.frames) == 12
        assert (mav.seq, mav.total_packets_sent, mav.total_bytes_sent) == (
            theirs_mav.seq,
            theirs_mav.total_packets_sent,
            theirs_mav.total_bytes_sent,
        )
    finally:
        link.close()
