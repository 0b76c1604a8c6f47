"""EncodingError's machine-readable reason and the RejectCounter services keep."""

from __future__ import annotations

import pickle

import pytest

from interfaces.errors import ConfigError, EncodingError, RejectCounter, RejectReason


def test_encoding_error_is_a_value_error_with_a_reason() -> None:
    err = EncodingError("nav_msgs/msg/Odometry: expected 724 bytes, got 3", reason="truncated")
    assert isinstance(err, ValueError)
    assert err.reason is RejectReason.TRUNCATED
    assert str(err) == "nav_msgs/msg/Odometry: expected 724 bytes, got 3"


def test_encoding_error_default_reason_is_bad_value() -> None:
    assert EncodingError("x").reason is RejectReason.BAD_VALUE


def test_encoding_error_rejects_an_unknown_reason() -> None:
    with pytest.raises(ValueError, match="'nope' is not a valid RejectReason"):
        EncodingError("x", reason="nope")  # type: ignore[arg-type]


def test_encoding_error_keeps_its_reason_through_pickle() -> None:
    err = pickle.loads(pickle.dumps(EncodingError("m", reason=RejectReason.WRONG_TYPE)))
    assert isinstance(err, EncodingError)
    assert (str(err), err.reason) == ("m", RejectReason.WRONG_TYPE)


def test_config_error_unchanged() -> None:
    assert issubclass(ConfigError, ValueError)
    assert not issubclass(ConfigError, EncodingError)


def test_reject_reason_values_are_stable_lowercase_names() -> None:
    assert {r.name.lower() for r in RejectReason} == {r.value for r in RejectReason}
    assert len(RejectReason) == 9


def test_reject_counter_counts_per_reason_and_in_total() -> None:
    c = RejectCounter()
    assert (c.total, c.as_lists()) == (0, ([], []))
    c.add(RejectReason.TRUNCATED)
    c.add("truncated", 2)
    c.add("stamp_not_increasing")
    c.add(RejectReason.BAD_QUATERNION)
    assert c.count(RejectReason.TRUNCATED) == 3
    assert c.count("bad_quaternion") == 1
    assert c.count(RejectReason.NON_FINITE) == 0
    assert c.total == 5
    assert c.as_lists() == (
        ["bad_quaternion", "stamp_not_increasing", "truncated"],
        [1, 1, 3],
    )
    assert all(type(r) is str for r in c.as_lists()[0])
    assert repr(c) == (
        "RejectCounter(total=5, counts={'bad_quaternion': 1, 'stamp_not_increasing': 1, "
        "'truncated': 3})"
    )


@pytest.mark.parametrize(
    ("reason", "n", "match"),
    [
        ("", 1, "reason: expected a non-empty str"),
        (3, 1, "reason: expected a non-empty str"),
        ("truncated", 0, "n: expected an int >= 1, got 0"),
        ("truncated", True, "n: expected an int >= 1, got True"),
        ("truncated", 1.0, r"n: expected an int >= 1, got 1\.0"),
    ],
)
def test_reject_counter_rejects_bad_arguments(reason: object, n: object, match: str) -> None:
    c = RejectCounter()
    with pytest.raises(ValueError, match=match):
        c.add(reason, n)  # type: ignore[arg-type]
    assert c.total == 0
