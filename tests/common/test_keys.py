"""Key expressions: everything namespaced per run; bad names refused."""

from __future__ import annotations

import re

import pytest
import zenoh

from common.keys import Keys, new_run_id
from tests.faults.harness import alive_role


def all_concrete_keys(k: Keys) -> list[str]:
    return [k.replay_insert, k.replay_sample, k.replay_stats, k.weights, k.weights_latest, k.control,
            k.episodes("a0"), k.actor_stats("a0"), k.alive("actor", "a0", "0123abcd")]


def all_patterns(k: Keys) -> list[str]:
    return [k.episodes_all, k.actor_stats_all, k.alive_all, alive_role(k, "actor"), k.alive_of("actor", "a0")]


def test_every_key_lives_under_namespace_and_run():
    k = Keys("lab/arenaz", "run1")
    for key in all_concrete_keys(k) + all_patterns(k):
        assert key.startswith("lab/arenaz/run1/")
        zenoh.KeyExpr(key)  # a valid zenoh key expression
    assert k.replay_insert == "lab/arenaz/run1/replay/insert"
    assert k.weights_latest == "lab/arenaz/run1/weights/latest"
    assert k.control == "lab/arenaz/run1/control/stop"
    assert k.actor_stats("a7") == "lab/arenaz/run1/actors/a7/stats"
    assert k.episodes_all == "lab/arenaz/run1/episodes/*"
    assert k.alive_all == "lab/arenaz/run1/alive/**"
    assert alive_role(k, "replay") == "lab/arenaz/run1/alive/replay/**"
    assert k.alive("replay", "0", "5f1e") == "lab/arenaz/run1/alive/replay/0/5f1e"
    assert k.alive_of("replay", "0") == "lab/arenaz/run1/alive/replay/0/*"
    assert k.alive_of("actor") == "lab/arenaz/run1/alive/actor/*/*"


def test_token_keys_name_role_ident_and_zid():
    k = Keys("lab/arenaz", "run1")
    assert k.parse_alive(k.alive("actor", "actor-3", "ab12")) == ("actor", "actor-3", "ab12")
    for other in (k.weights, "lab/arenaz/run2/alive/actor/a/z", k.prefix + "/alive/actor/a",
                  k.prefix + "/alive/a/b/c/d"):
        assert k.parse_alive(other) is None


def test_patterns_match_their_keys():
    k = Keys("arenaz", "r")
    assert zenoh.KeyExpr(k.episodes_all).intersects(zenoh.KeyExpr(k.episodes("a3")))
    assert zenoh.KeyExpr(k.actor_stats_all).intersects(zenoh.KeyExpr(k.actor_stats("a3")))
    assert zenoh.KeyExpr(k.alive_all).intersects(zenoh.KeyExpr(k.alive("learner", "0", "z")))
    assert zenoh.KeyExpr(alive_role(k, "actor")).intersects(zenoh.KeyExpr(k.alive("actor", "a1", "z")))
    assert not zenoh.KeyExpr(alive_role(k, "actor")).intersects(zenoh.KeyExpr(k.alive("replay", "a1", "z")))
    assert zenoh.KeyExpr(k.alive_of("actor", "a1")).intersects(zenoh.KeyExpr(k.alive("actor", "a1", "z")))
    assert not zenoh.KeyExpr(k.alive_of("actor", "a1")).intersects(zenoh.KeyExpr(k.alive("actor", "a2", "z")))


def test_two_runs_never_overlap():
    a, b = Keys("arenaz", "run1"), Keys("arenaz", "run2")
    c = Keys("other", "run1")
    for x, y in ((a, b), (a, c)):
        for pattern in all_patterns(x) + all_concrete_keys(x):
            for key in all_concrete_keys(y):
                assert not zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key)), (pattern, key)


@pytest.mark.parametrize("namespace, run_id", [
    ("", "r"), ("ns", ""), ("a*", "r"), ("ns", "r*"), ("ns", "r$1"), ("ns", "r#"), ("n?s", "r"),
    ("n s", "r"), ("ns", "r 1"), ("/ns", "r"), ("ns/", "r"), ("a//b", "r"), ("ns", "a/b"), ("ns", ".."),
])
def test_invalid_names_are_rejected(namespace, run_id):
    with pytest.raises(ValueError):
        Keys(namespace, run_id)


def test_invalid_actor_role_ident_rejected():
    k = Keys("ns", "r")
    for bad in ("", "a/b", "*", "a b", "x$"):
        with pytest.raises(ValueError):
            k.episodes(bad)
        with pytest.raises(ValueError):
            k.alive("actor", bad, "z")
        with pytest.raises(ValueError):
            k.alive("actor", "a0", bad)
        with pytest.raises(ValueError):
            alive_role(k, bad)


def test_token_keys_parse_back():
    k = Keys("lab/arenaz", "run1")
    assert k.parse_alive(k.alive("actor", "actor-3", "1f2e")) == ("actor", "actor-3", "1f2e")
    for other in (k.replay_insert, "lab/arenaz/run2/alive/actor/a0/1f2e", f"{k.prefix}/alive/actor/a0",
                  f"{k.prefix}/alive/actor/a0/1f2e/x", f"{k.prefix}/alive/actor//1f2e"):
        assert k.parse_alive(other) is None, other


def test_new_run_id_is_unique_and_key_safe():
    ids = {new_run_id() for _ in range(200)}
    assert len(ids) == 200
    for run_id in ids:
        assert re.fullmatch(r"\d{8}-\d{6}-[0-9a-f]{6}", run_id)
        Keys("arenaz", run_id)
