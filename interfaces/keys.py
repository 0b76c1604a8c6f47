"""Zenoh key expressions of one vehicle's run, all under a namespace (default ``hil/bluerov2``).

| property | key | payload |
|---|---|---|
| state | {ns}/state | VehicleState (nav_msgs/msg/Odometry) |
| wrench | {ns}/wrench | Wrench (geometry_msgs/msg/WrenchStamped) |
| setpoint | {ns}/setpoint | Setpoint (geometry_msgs/msg/PoseStamped) |
| controller_status | {ns}/controller/status | ControllerStatus |
| controller_input | {ns}/controller/input | ControllerInput (each input the controller applied) |
| thrusters | {ns}/thrusters | ThrusterCommand |
| applied_wrench | {ns}/plant/applied_wrench | Wrench (what the simulated plant applied) |
| truth | {ns}/plant/truth | VehicleState (the simulated plant's true state) |
| reset | {ns}/controller/reset | (a request to reset the controller's estimates) |
| alive(role) | {ns}/alive/{role} | liveliness token of a plant, controller, bridge or recorder |
| alive_source(role, zid) | {ns}/alive/{role}/{zid} | the same token naming the Zenoh session |
| alive_any | {ns}/alive/* | every liveliness token of the namespace |
| alive_sources | {ns}/alive/*/* | every token that names its session (runtime.sources) |
| all | {ns}/** | everything of the namespace (what the recorder subscribes to) |
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

__all__ = ["DEFAULT_NAMESPACE", "Keys", "Role"]

DEFAULT_NAMESPACE: Final = "hil/bluerov2"

_ALLOWED: Final = re.compile(r"[A-Za-z0-9_/]+")


class Role(StrEnum):
    """A process that announces itself with a liveliness token."""

    PLANT = "plant"
    CONTROLLER = "controller"
    BRIDGE = "bridge"
    RECORDER = "recorder"


def _check_namespace(ns: object) -> str:
    """Return ``ns`` if it is a plain key-expression prefix, else raise ValueError saying why."""
    if not isinstance(ns, str):
        msg = f"namespace: expected a str such as {DEFAULT_NAMESPACE!r}, got {type(ns).__name__}"
        raise ValueError(msg)
    problem = None
    if not ns:
        problem = "it is empty"
    elif "*" in ns or "$" in ns:
        problem = "it holds a wildcard ('*' or '$')"
    elif ns.startswith("/") or ns.endswith("/"):
        problem = "it starts or ends with '/'"
    elif "//" in ns:
        problem = "it holds an empty chunk ('//')"
    elif _ALLOWED.fullmatch(ns) is None:
        bad = sorted({c for c in ns if _ALLOWED.fullmatch(c) is None})
        problem = f"it holds {''.join(bad)!r} (only A-Z a-z 0-9 _ and '/' between chunks)"
    elif (digit := next((c for c in ns.split("/") if c[0].isdigit()), None)) is not None:
        problem = f"chunk {digit!r} starts with a digit"
    elif "__" in ns:
        problem = "it holds a repeated underscore ('__')"
    if problem is not None:
        msg = (
            f"namespace: expected chunks of [A-Za-z0-9_] joined by '/', such as "
            f"{DEFAULT_NAMESPACE!r}, got {ns!r}: {problem} (the ROS 2 name rules: the keys are "
            "also ROS 2 topic names)"
        )
        raise ValueError(msg)
    return ns


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions of one namespace; ``Keys()`` is the default vehicle's.

    The namespace follows ROS 2's name rules as well as Zenoh's, since ``/{key}`` is the topic
    in recordings and on rmw_zenoh: chunks of letters, digits and '_', none starting with a digit,
    no '__'.

    Raises:
        ValueError: if ``namespace`` is empty, holds a wildcard, starts or ends with '/', has an
            empty chunk, a character outside [A-Za-z0-9_/], a chunk starting with a digit or '__'.
    """

    namespace: str = DEFAULT_NAMESPACE

    def __post_init__(self) -> None:
        _check_namespace(self.namespace)

    @property
    def state(self) -> str:
        """Vehicle state, published by the plant or the bridge."""
        return f"{self.namespace}/state"

    @property
    def wrench(self) -> str:
        """Commanded wrench, published by the controller."""
        return f"{self.namespace}/wrench"

    @property
    def setpoint(self) -> str:
        """Desired pose, published by the hil CLI or a scenario."""
        return f"{self.namespace}/setpoint"

    @property
    def controller_status(self) -> str:
        """Controller internals, published by the controller."""
        return f"{self.namespace}/controller/status"

    @property
    def controller_input(self) -> str:
        """Each setpoint, reset and bridge status as the controller applies it, and the step it
        applied at (ControllerInput), published by the controller."""
        return f"{self.namespace}/controller/input"

    @property
    def thrusters(self) -> str:
        """Per-thruster commands, published by the MAVLink bridge."""
        return f"{self.namespace}/thrusters"

    @property
    def applied_wrench(self) -> str:
        """The wrench the simulated plant actually applied (after thruster limits and the wrench
        timeout), published by plant-service with the stamp of the state it started from: every
        period in realtime mode; in lockstep only when it differs from the commanded wrench."""
        return f"{self.namespace}/plant/applied_wrench"

    @property
    def truth(self) -> str:
        """The simulated plant's true state, published by plant-service with the stamp of the
        state of the same step when its sensors or link are not ideal (``physics.link``):
        then ``state`` is what the controller gets, this what the vehicle did."""
        return f"{self.namespace}/plant/truth"

    @property
    def bridge_status(self) -> str:
        """The MAVLink bridge's link and output state (BridgeStatus), published by the bridge."""
        return f"{self.namespace}/bridge/status"

    @property
    def reset(self) -> str:
        """Request to reset the controller's adaptive estimates."""
        return f"{self.namespace}/controller/reset"

    def alive(self, role: Role | str) -> str:
        """Liveliness token key of ``role`` (a Role or its value, e.g. "plant").

        Raises:
            ValueError: naming the roles if ``role`` is not one of them.
        """
        try:
            r = Role(role)
        except ValueError:
            msg = f"role: expected one of {[m.value for m in Role]}, got {role!r}"
            raise ValueError(msg) from None
        return f"{self.namespace}/alive/{r.value}"

    def alive_source(self, role: Role | str, zid: object) -> str:
        """The token ``{ns}/alive/{role}/{zid}`` that ties ``role`` to one Zenoh session (zid: a
        ``zenoh.ZenohId`` or its hex), declared next to ``alive(role)`` by the processes whose
        samples others follow (see :mod:`runtime.sources`).

        Raises:
            ValueError: naming the roles if ``role`` is not one of them, or if ``zid`` is not hex.
        """
        z = str(zid)
        if not z or any(c not in "0123456789abcdef" for c in z):
            msg = f"zid: expected a Zenoh session id in lowercase hex, got {z!r}"
            raise ValueError(msg)
        return f"{self.alive(role)}/{z}"

    @property
    def alive_sources(self) -> str:
        """Every ``alive_source`` token of the namespace (for a liveliness subscriber)."""
        return f"{self.namespace}/alive/*/*"

    @property
    def alive_any(self) -> str:
        """Every liveliness token of the namespace (for a liveliness subscriber)."""
        return f"{self.namespace}/alive/*"

    @property
    def all(self) -> str:
        """Everything under the namespace."""
        return f"{self.namespace}/**"
