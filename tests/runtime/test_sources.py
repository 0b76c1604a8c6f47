"""The source-following rules of runtime.sources, on token and sample events."""

from __future__ import annotations

import pytest

from interfaces.keys import Keys, Role
from runtime.sources import ANONYMOUS, SourceFollower, token_zid

K = Keys("lab/rov")
A, B = "a1", "b2"


def _follower() -> SourceFollower:
    return SourceFollower((Role.PLANT, Role.BRIDGE))


def test_token_keys_name_role_and_session() -> None:
    assert K.alive_source(Role.PLANT, "0af3") == "lab/rov/alive/plant/0af3"
    assert token_zid("lab/rov/alive/plant/0af3") == ("plant", "0af3")
    assert token_zid("lab/rov/alive/plant") is None
    assert token_zid("lab/rov/state/x/y") is None
    with pytest.raises(ValueError, match="zid"):
        K.alive_source(Role.PLANT, "not hex!")


def test_a_live_source_is_never_left_for_another() -> None:
    f = _follower()
    f.on_token(K.alive_source(Role.PLANT, A), True)
    f.on_token(K.alive_source(Role.PLANT, B), True)  # a second plant, with its own token
    assert f.admit(A).switched and f.followed == A and f.followed_live
    for _ in range(5):
        assert not f.admit(B).accepted
        assert not f.admit(ANONYMOUS).accepted
    assert f.admit(A).accepted
    assert (f.refused, f.refused_sources) == (10, {B, ANONYMOUS})


def test_nothing_live_yet_a_live_source_is_waited_for_and_a_dead_one_is_kept() -> None:
    f = _follower()
    f.on_token(K.alive_source(Role.BRIDGE, A), True)
    assert not f.admit(B).accepted  # no token, while a live source exists: not followed
    assert f.admit(A).accepted
    f.on_token(K.alive_source(Role.BRIDGE, A), False)
    assert not f.followed_live
    assert f.admit(A).accepted  # its samples are still taken (a stopped process resumes)
    assert not f.admit(B).accepted  # no liveliness: never a reason to switch
    f.on_token(K.alive_source(Role.PLANT, B), True)
    adm = f.admit(B)
    assert adm.accepted and adm.switched and f.followed == B
    assert not f.admit(A).accepted  # and the old one is refused from now on


def test_without_tokens_the_first_source_is_followed_until_a_live_one_comes() -> None:
    f = _follower()
    assert f.admit(ANONYMOUS).accepted and not f.followed_live
    assert not f.admit(B).accepted  # neither is live: stay
    f.on_token(K.alive_source(Role.CONTROLLER, B), True)  # not a role this follower accepts
    assert not f.admit(B).accepted
    f.on_token(K.alive_source(Role.PLANT, B), True)
    assert f.admit(B).switched


def test_tokens_of_other_keys_are_ignored() -> None:
    f = _follower()
    assert f.on_token(K.alive(Role.PLANT), True) is None
    assert f.on_token("lab/rov/alive/recorder/a1", True) is None
    assert f.on_token(K.alive_source(Role.PLANT, A), True) == ("plant", A)


def test_a_session_is_live_while_any_of_its_tokens_is() -> None:
    f = _follower()
    f.on_token(K.alive_source(Role.PLANT, A), True)
    f.on_token(K.alive_source(Role.PLANT, A), True)  # the same token twice counts once
    f.on_token(K.alive_source(Role.BRIDGE, A), True)
    f.on_token(K.alive_source(Role.PLANT, A), False)
    assert f.is_live(A)
    f.on_token(K.alive_source(Role.BRIDGE, A), False)
    assert not f.is_live(A)
    f.on_token(K.alive_source(Role.BRIDGE, A), False)  # gone already: nothing changes
    assert not f.is_live(A) and not f.is_live(B)
