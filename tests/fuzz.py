"""Hostile payloads for the services' inputs.

Each generator yields (payload, label): label "reject" for a payload the decoder must refuse,
"valid" for one that decodes (hostile in content only: huge values, odd stamps, duplicates).
Deterministic for a seed.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Iterator

from interfaces.messages import (
    _ODOMETRY_CODEC,
    _POSE_CODEC,
    _WRENCH_CODEC,
    BODY_FRAME,
    WORLD_FRAME,
    Setpoint,
    VehicleState,
    Wrench,
)

NED = WORLD_FRAME.encode() + b"\0"
BODY = BODY_FRAME.encode() + b"\0"
NASTY = [math.nan, math.inf, -math.inf]
HUGE = [1e300, -1e300, 1e30, -1e30, 5e3, -5e3]


def _state_values(rng: random.Random) -> list[float]:
    q = [rng.gauss(0, 1) for _ in range(4)]
    n = math.sqrt(sum(c * c for c in q)) or 1.0
    x, y, z, w = (c / n for c in q)
    p = [rng.uniform(-20, 20) for _ in range(3)]
    nu = [rng.uniform(-1, 1) for _ in range(6)]
    return [*p, x, y, z, w, *([0.0] * 36), *nu, *([0.0] * 36)]


def _valid(kind: str, rng: random.Random, stamp: int) -> bytes:
    if kind == "state":
        return _ODOMETRY_CODEC.encode(stamp, (NED, BODY), _state_values(rng))
    if kind == "wrench":
        return _WRENCH_CODEC.encode(stamp, (BODY,), [rng.uniform(-100, 100) for _ in range(6)])
    v = _state_values(rng)
    return _POSE_CODEC.encode(stamp, (NED,), [0.0, 0.0, rng.uniform(0, 5), *v[3:7]])


def _others(kind: str, rng: random.Random) -> bytes:
    stamp = rng.randrange(0, 10**12)
    pool = {
        "state": Wrench(stamp_ns=stamp, tau=[1.0] * 6).to_bytes(),
        "wrench": VehicleState(stamp_ns=stamp, eta=[0, 0, 0, 1, 0, 0, 0], nu=[0] * 6).to_bytes(),
        "setpoint": Wrench(stamp_ns=stamp, tau=[1.0] * 6).to_bytes(),
    }
    alt = Setpoint(stamp_ns=stamp, eta_d=[0, 0, 1, 1, 0, 0, 0]).to_bytes()
    return rng.choice([pool[kind], alt if kind != "setpoint" else pool["state"]])


def _patched(kind: str, rng: random.Random, values_of: list[float] | None, stamp: int,
             new: float, index: int | None = None) -> bytes:  # fmt: skip
    v = values_of or (_state_values(rng) if kind == "state" else
                      [rng.uniform(-1, 1) for _ in range(6)] if kind == "wrench" else
                      [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])  # fmt: skip
    i = rng.randrange(len(v)) if index is None else index
    v = list(v)
    v[i] = new
    if kind == "state":
        return _ODOMETRY_CODEC.encode(stamp, (NED, BODY), v)
    if kind == "wrench":
        return _WRENCH_CODEC.encode(stamp, (BODY,), v)
    return _POSE_CODEC.encode(stamp, (NED,), v)


def hostile(kind: str, n: int, seed: int = 0, *, stamps: Iterator[int] | None = None
            ) -> Iterator[tuple[bytes, str]]:  # fmt: skip
    """``n`` hostile payloads for ``kind`` in "state", "wrench", "setpoint", "reset".

    ``stamps`` (optional) yields plausible current stamps (e.g. the live state stream's), used
    for the valid-but-hostile ones so they are not trivially stale.
    """
    rng = random.Random(seed)
    if kind == "reset":
        for i in range(n):
            size = rng.choice([1, 2, 5, 16, 100, 1000])
            yield (
                (bytes(rng.randrange(256) for _ in range(size)) if i % 2 else b"reset!" * size),
                "reject",
            )
        return
    prev = b""
    for i in range(n):
        stamp = next(stamps) if stamps is not None else rng.randrange(0, 10**12)
        good = _valid(kind, rng, stamp)
        c = i % 12
        if c == 0:
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(0, 800))), "reject"
        elif c == 1:
            yield good[: rng.randrange(0, len(good) - 3)], "reject"
        elif c == 2:
            yield good + bytes(rng.randrange(1, 256) for _ in range(rng.randrange(4, 64))), "reject"
        elif c == 3:
            yield _others(kind, rng), "reject"
        elif c == 4:
            yield _patched(kind, rng, None, stamp, rng.choice(NASTY)), "reject"
        elif c == 5:
            # a quaternion of zero or far from unit norm (states and setpoints)
            if kind == "wrench":
                yield _patched(kind, rng, None, stamp, rng.choice(NASTY)), "reject"
            else:
                scale = rng.choice([0.0, 0.5, 2.0, 1e6])
                base = _state_values(rng) if kind == "state" else [0, 0, 1.0, 0.0, 0.0, 0.0, 1.0]
                qi = 3
                v = list(base)
                for j in range(qi, qi + 4):
                    v[j] *= scale
                yield (_ODOMETRY_CODEC.encode(stamp, (NED, BODY), v) if kind == "state" else
                       _POSE_CODEC.encode(stamp, (NED,), v)), "reject"  # fmt: skip
        elif c == 6:
            bad = bytearray(good)
            bad[rng.randrange(0, 4)] ^= 1 << rng.randrange(8)  # the encapsulation header
            yield bytes(bad), "reject"
        elif c == 7:
            bad = bytearray(good)
            bad[4:8] = struct.pack("<i", -rng.randrange(1, 10**6))  # negative seconds
            yield bytes(bad), "reject"
        elif c == 8:
            # huge but finite values: decodable; the services' own limits must hold
            idx = rng.randrange(3) if kind != "wrench" else rng.randrange(6)
            yield _patched(kind, rng, None, stamp, rng.choice(HUGE), idx), "valid"
        elif c == 9:
            # stamps backwards or far in the future
            far = rng.choice([0, stamp // 2, 10**18, (2**31 - 1) * 10**9])
            yield _valid(kind, rng, far), "valid"
        elif c == 10:
            yield prev or good, "valid"  # a duplicate (or reordered) earlier sample
        else:
            bad = bytearray(good)
            k = rng.randrange(8, len(bad))
            bad[k] ^= 1 << rng.randrange(8)  # a flipped bit anywhere: either outcome is fine
            yield bytes(bad), "either"
        prev = good
