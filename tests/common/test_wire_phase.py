"""The `Phase` message: round trip, and every malformed one rejected with its reason."""

from __future__ import annotations

import math

import msgpack
import pytest

from common import wire
from common.keys import Keys
from common.wire import Phase, WireError, decode, encode

RUN = "20260101-000000-abcdef"


def _raw(**changes) -> bytes:
    body = {"v": wire.SCHEMA_VERSION, "kind": "phase", "run": RUN, "index": 1, "stage": "semantic",
            "rewards": {"human_violation": -40.0, "human_linger": -2.0}, "seed": 17}
    body.update(changes)
    return msgpack.packb(body, use_bin_type=True)


def _reason(payload: bytes) -> str:
    with pytest.raises(WireError) as e:
        decode(payload, Phase, RUN)
    return e.value.reason


def test_phase_round_trips_and_has_its_key():
    message = Phase(index=2, stage="dynamic", rewards={"human_violation": -40, "goal": 50.5}, seed=34)
    back = decode(encode(message, RUN), Phase, RUN)
    assert back == Phase(2, "dynamic", {"human_violation": -40.0, "goal": 50.5}, 34)
    assert type(back.rewards["human_violation"]) is float
    assert decode(encode(Phase(0, "static", {}, 0), RUN), Phase, RUN).rewards == {}
    assert Keys("arenaz", "r1").phase == "arenaz/r1/control/phase"


def test_every_float_reward_may_be_overridden_and_nothing_else():
    assert "human_violation" in wire.PHASE_REWARD_FIELDS and "human_linger" in wire.PHASE_REWARD_FIELDS
    assert "violation_penalty" not in wire.PHASE_REWARD_FIELDS  # a mode string, not a value


@pytest.mark.parametrize("changes,reason", [
    ({"index": -1}, "field"),
    ({"index": 1.5}, "field"),
    ({"index": True}, "field"),
    ({"seed": -3}, "field"),
    ({"stage": "lava"}, "field"),
    ({"stage": 3}, "field"),
    ({"rewards": [1.0]}, "field"),
    ({"rewards": {"no_such_reward": 1.0}}, "field"),
    ({"rewards": {"violation_penalty": 1.0}}, "field"),
    ({"rewards": {"goal": "high"}}, "field"),
    ({"rewards": {"goal": True}}, "field"),
    ({"rewards": {"goal": math.nan}}, "nonfinite"),
    ({"rewards": {"goal": math.inf}}, "nonfinite"),
    ({"rewards": {f"k{i}": 1.0 for i in range(100)}}, "size"),
    ({"extra": 1}, "field"),
    ({"run": "another-run"}, "run"),
    ({"v": 99}, "version"),
])
def test_malformed_phases_are_rejected(changes, reason):
    assert _reason(_raw(**changes)) == reason


def test_a_missing_field_is_rejected():
    body = msgpack.unpackb(_raw())
    del body["seed"]
    assert _reason(msgpack.packb(body)) == "field"


def test_episode_results_carry_their_phase():
    result = wire.EpisodeResult("actor-0", 0, 1.0, 10, True, 0, False, 0, 0, 3, "semantic", phase=4)
    back = decode(encode(wire.Episodes("actor-0", [result]), RUN), wire.Episodes, RUN).results[0]
    assert back.phase == 4
