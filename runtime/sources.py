"""Which publisher of a loop key a service follows: one plant per namespace, one controller.

Zenoh lets any session put on ``{ns}/state`` or ``{ns}/wrench``. The loop's publishers (plant-
service and mavlink-bridge on ``{ns}/state``, dp-service on ``{ns}/wrench``) therefore say who
they are twice:

- every sample carries Zenoh source info (:func:`source_info`): the publishing session's zid.
  It is a Zenoh message extension, so the payload stays plain ROS 2 CDR;
- next to its role token ``{ns}/alive/<role>`` each declares ``{ns}/alive/<role>/<zid>``
  (:meth:`interfaces.keys.Keys.alive_source`): Zenoh merges tokens of one key, so only a token
  that names its zid tells which session is alive.

A :class:`SourceFollower` turns these into one decision per sample, by these rules:

1. A source is *live* while its ``alive/<role>/<zid>`` token of an accepted role is there.
   A sample without source info comes from the *anonymous* source, which is never live.
2. Nothing followed yet: the first sample's source is followed if it is live, or if no source is
   live at all (a test or ``hil play`` feeding the service by hand).
3. The followed source's samples are always taken, whether its token is there or not (a
   stopped process that resumes keeps its zid and gets its token back).
4. Another source's samples are refused (counted by the service), unless the followed source is
   not live (its token went away, or it never had one) and the other one is: then the follower
   switches to it for good, and the next sample of the old one is refused in turn.

So a second publisher can never take a live plant's or controller's place; a restarted one (a
new zid with a token) takes over once the old token is gone, after the Zenoh lease at most.
Without ``--secure`` this is a rule for well-meaning mistakes and naive intruders: nothing stops
a peer from declaring someone else's token and source id. With ``--secure`` access control
decides who may put at all (:mod:`runtime.security`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Final

from interfaces.keys import Role

__all__ = ["ANONYMOUS", "Admission", "SourceFollower", "sample_source", "source_info", "token_zid"]

ANONYMOUS: Final = ""
"""The source of samples that carry no source info."""


def source_info(publisher: Any) -> Any:
    """The ``zenoh.SourceInfo`` a loop publisher attaches to every put (its own entity id).

    The sequence number is 0 on every sample: receivers use the id only, and the loop's messages
    carry their own order in their stamps."""
    import zenoh

    return zenoh.SourceInfo(publisher.id, 0)


def sample_source(sample: Any) -> str:
    """The zid (hex) of the session that published ``sample``, or ANONYMOUS without source info."""
    si = sample.source_info
    return ANONYMOUS if si is None else str(si.source_id.zid)


def token_zid(key: str) -> tuple[str, str] | None:
    """(role, zid) of a ``{ns}/alive/<role>/<zid>`` token key; None for any other key."""
    parts = key.rsplit("/", 3)
    if len(parts) != 4 or parts[1] != "alive" or not parts[3]:
        return None
    return parts[2], parts[3]


@dataclass(frozen=True, slots=True)
class Admission:
    """The decision on one sample.

    Attributes:
        accepted: take the sample.
        switched: the follower moved to this sample's source (the first one, or a new one).
        source: the sample's source (zid hex, or ANONYMOUS).
    """

    accepted: bool
    switched: bool
    source: str


@dataclass
class SourceFollower:
    """The source a service follows on one key, by the rules of this module.

    ``on_token`` may be called from any thread without the service's lock (Zenoh's liveliness
    callbacks run where taking a lock that a thread inside ``put`` holds would deadlock): it
    only queues the event. The rest is not thread-safe: the service calls it under its lock, and
    queued token events take effect there, before each decision.

    Attributes:
        roles: the roles whose ``alive/<role>/<zid>`` tokens make a source live (e.g. plant and
            bridge for ``{ns}/state``).
        followed: the followed source's zid, ANONYMOUS, or None before the first sample.
        refused: samples refused so far (from any other source).
        refused_sources: the distinct sources refused so far.
    """

    roles: tuple[Role, ...]
    followed: str | None = None
    refused: int = 0
    refused_sources: set[str] = field(default_factory=set)
    _tokens: set[tuple[str, str]] = field(default_factory=set)  # (role, zid) present now
    _live: dict[str, int] = field(default_factory=dict)  # zid -> its tokens in _tokens
    _events: deque[tuple[tuple[str, str], bool]] = field(default_factory=deque)

    def on_token(self, key: str, present: bool) -> tuple[str, str] | None:
        """A liveliness token appeared or went away (any thread, no lock needed). Returns its
        (role, zid) when it is an ``alive/<role>/<zid>`` token of an accepted role, else None."""
        parsed = token_zid(key)
        if parsed is None or parsed[0] not in self.roles:
            return None
        self._events.append((parsed, present))  # deque.append is atomic
        return parsed

    def _take_events(self) -> None:
        events = self._events
        while events:
            token, present = events.popleft()
            zid = token[1]
            if present and token not in self._tokens:
                self._tokens.add(token)
                self._live[zid] = self._live.get(zid, 0) + 1
            elif not present and token in self._tokens:
                self._tokens.discard(token)
                if self._live[zid] == 1:
                    del self._live[zid]
                else:
                    self._live[zid] -= 1

    @property
    def followed_live(self) -> bool:
        """Whether the followed source has a token now (False when nothing is followed yet)."""
        return self.followed is not None and self.is_live(self.followed)

    def is_live(self, source: str) -> bool:
        """Whether ``source`` has a token of an accepted role now."""
        self._take_events()
        return source in self._live

    def admit(self, source: str) -> Admission:
        """Take or refuse one sample of ``source`` (a zid, or ANONYMOUS); refusals are counted."""
        self._take_events()
        if source == self.followed:
            return Admission(True, False, source)
        live = self.is_live(source)
        if self.followed is None:
            ok = live or not self._tokens
        else:
            ok = live and not self.is_live(self.followed)
        if ok:
            self.followed = source
            return Admission(True, True, source)
        self.refused += 1
        self.refused_sources.add(source)
        return Admission(False, False, source)

    def summary(self) -> dict[str, Any]:
        """For a run's summary: who was followed and what was refused."""
        return {"followed": self.followed, "refused": self.refused,
                "refused_sources": sorted(self.refused_sources)}  # fmt: skip
