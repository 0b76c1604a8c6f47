"""Key expressions under a validated namespace."""

from __future__ import annotations

import dataclasses

import pytest

from interfaces.keys import DEFAULT_NAMESPACE, Keys, Role


def test_default_keys() -> None:
    k = Keys()
    assert k.namespace == DEFAULT_NAMESPACE == "hil/bluerov2"
    assert k.state == "hil/bluerov2/state"
    assert k.wrench == "hil/bluerov2/wrench"
    assert k.setpoint == "hil/bluerov2/setpoint"
    assert k.controller_status == "hil/bluerov2/controller/status"
    assert k.thrusters == "hil/bluerov2/thrusters"
    assert k.reset == "hil/bluerov2/controller/reset"
    assert k.alive_any == "hil/bluerov2/alive/*"
    assert k.all == "hil/bluerov2/**"


@pytest.mark.parametrize("role", list(Role), ids=lambda r: r.value)
def test_alive_key_per_role(role: Role) -> None:
    k = Keys("lab/rov_2a")
    assert k.alive(role) == f"lab/rov_2a/alive/{role.value}"
    assert k.alive(role.value) == k.alive(role)


def test_roles() -> None:
    assert [r.value for r in Role] == ["plant", "controller", "bridge", "recorder"]


@pytest.mark.parametrize("role", ["Plant", "dp", "", 3])
def test_alive_rejects_unknown_roles(role: object) -> None:
    with pytest.raises(ValueError) as info:
        Keys().alive(role)  # type: ignore[arg-type]
    assert str(info.value) == (
        f"role: expected one of ['plant', 'controller', 'bridge', 'recorder'], got {role!r}"
    )


@pytest.mark.parametrize("ns", ["a", "hil/bluerov2", "A_b9/x/_Y_z", "t3f0a/rov1"])
def test_namespace_accepted(ns: str) -> None:
    k = Keys(ns)
    assert k.state == f"{ns}/state"
    assert k.all == f"{ns}/**"


@pytest.mark.parametrize(
    ("ns", "problem"),
    [
        ("", "it is empty"),
        ("hil/*", "it holds a wildcard ('*' or '$')"),
        ("hil/**", "it holds a wildcard ('*' or '$')"),
        ("hil/$*x", "it holds a wildcard ('*' or '$')"),
        ("hil/a$b", "it holds a wildcard ('*' or '$')"),
        ("/hil", "it starts or ends with '/'"),
        ("hil/", "it starts or ends with '/'"),
        ("hil//x", "it holds an empty chunk ('//')"),
        ("hil x", "it holds ' ' (only A-Z a-z 0-9 _ and '/' between chunks)"),
        ("hil#?", "it holds '#?' (only A-Z a-z 0-9 _ and '/' between chunks)"),
        ("blå", "it holds 'å' (only A-Z a-z 0-9 _ and '/' between chunks)"),
        ("hil/blue-rov2", "it holds '-' (only A-Z a-z 0-9 _ and '/' between chunks)"),
        ("hil/2rov", "chunk '2rov' starts with a digit"),
        ("3fa/rov", "chunk '3fa' starts with a digit"),
        ("hil/rov__1", "it holds a repeated underscore ('__')"),
    ],
)
def test_namespace_rejected_with_the_reason(ns: str, problem: str) -> None:
    with pytest.raises(ValueError) as info:
        Keys(ns)
    assert str(info.value) == (
        "namespace: expected chunks of [A-Za-z0-9_] joined by '/', such as 'hil/bluerov2', "
        f"got {ns!r}: {problem} (the ROS 2 name rules: the keys are also ROS 2 topic names)"
    )


@pytest.mark.parametrize(
    "ns", ["a", "hil/bluerov2", "A_b9/x/_Y_z", "hil/blue-rov2", "hil/2rov", "hil/rov__1"]
)
def test_namespace_rules_agree_with_pamoja_ros2(ns: str) -> None:
    ros2 = pytest.importorskip("pamoja.ros2")
    try:
        Keys(ns)
        ours = True
    except ValueError:
        ours = False
    assert ours == ros2.is_valid_name(f"/{ns}/state")


@pytest.mark.parametrize("ns", [None, 5, b"hil"])
def test_namespace_must_be_a_str(ns: object) -> None:
    with pytest.raises(ValueError, match=r"namespace: expected a str such as 'hil/bluerov2', got"):
        Keys(ns)  # type: ignore[arg-type]


def test_keys_are_frozen_values() -> None:
    k = Keys("a/b")
    with pytest.raises(dataclasses.FrozenInstanceError):
        k.namespace = "c"  # type: ignore[misc]
    assert k == Keys("a/b")
    assert hash(k) == hash(Keys("a/b"))
