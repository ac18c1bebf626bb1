"""The wire format: every kind round-trips; every kind of malformed message is rejected with its reason."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest

from common import wire
from common.wire import (
    MAX_PRIORITY,
    Ack,
    ActorStats,
    Batch,
    Batches,
    Chunk,
    Control,
    EpisodeResult,
    Episodes,
    Phase,
    PriorityUpdate,
    ReplayStats,
    SampleRequest,
    Weights,
    WireError,
    decode,
    encode,
)

RUN = "20260101-000000-abcdef"
D = 366


def make_chunk(k: int = 64, d: int = D, seed: int = 0) -> Chunk:
    rng = np.random.default_rng(seed)
    m = k + 2
    return Chunk(
        actor="actor-0", seq=7, weights_version=-1,
        obs=rng.random((m, d), dtype=np.float32),
        obs_index=np.arange(k, dtype=np.int32), next_obs_index=np.arange(2, k + 2, dtype=np.int32),
        action=rng.integers(0, 7, k).astype(np.int64), reward=rng.normal(size=k).astype(np.float32),
        discount=np.full(k, 0.99**2, dtype=np.float32), incarnation="1f2e3d4c5b6a79880796a5b4c3d2e1f0",
    )


def make_batch(b: int = 8, d: int = D, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(
        obs=rng.random((b, d), dtype=np.float32), action=rng.integers(0, 7, b).astype(np.int64),
        reward=rng.normal(size=b).astype(np.float32), discount=np.zeros(b, np.float32),
        next_obs=rng.random((b, d), dtype=np.float32), index=np.arange(100, 100 + b, dtype=np.int64),
        weight=rng.uniform(0.1, 1.0, b).astype(np.float32),
    )


def make_episode(actor: str = "actor-0") -> EpisodeResult:
    return EpisodeResult(actor=actor, env=3, episode_return=-12.5, length=200, success=False, collisions=1,
                         timeout=False, human_violations=2, robot_violations=0, weights_version=4, stage="semantic")


def all_messages(d: int = D) -> list:
    rng = np.random.default_rng(1)
    return [
        make_chunk(d=d),
        Ack("actor-0", 7, "stored"),
        Ack("actor-0", 8, "rejected", "shape: obs"),
        SampleRequest(batch_size=64, num_batches=4, request_id=12),
        make_batch(d=d),
        Batches(request_id=12, status="ok", batches=[make_batch(d=d, seed=1), make_batch(d=d, seed=2)]),
        Batches(request_id=13, status="wait", batches=[], reason="replay holds 10 < 64 transitions"),
        Weights(version=3, epsilon=0.5, env_steps=1000, layout="beams360+goal", hidden=[256, 256],
                state={"layers.0.weight": rng.random((4, 3), dtype=np.float32),
                       "layers.0.bias": rng.random(4, dtype=np.float32)}),
        make_episode(),
        Episodes("actor-0", [make_episode(), make_episode()]),
        Episodes("actor-0", []),
        ReplayStats(size=10, inserted=12, sampled=64, insert_rate=100.5, sample_rate=800.0, duplicates=2,
                    rejected=0, capacity=1_000_000),
        ActorStats(actor="actor-0", env_steps=500, steps_per_s=250.0, weights_version=-1, chunks_sent=8,
                   chunks_acked=7, chunks_resent=1, unacked=1, rejected=0),
        Control("stop"),
        Phase(index=1, stage="semantic", rewards={"human_violation": -40.0, "human_linger": -2.0}, seed=7),
        Phase(index=0, stage="static", rewards={}, seed=0),
        dataclasses.replace(make_chunk(d=d), priority=rng.uniform(0, 5, 64).astype(np.float32)),
        PriorityUpdate(index=np.array([5, 9, 5], np.int64), priority=np.array([0.0, 2.5, 1e6], np.float32)),
    ]


def assert_equal_messages(a, b) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert y.dtype == x.dtype and y.shape == x.shape and np.array_equal(x, y), f.name
        elif isinstance(x, dict) and any(isinstance(a, np.ndarray) for a in x.values()):
            assert x.keys() == y.keys()
            for k in x:
                assert np.array_equal(x[k], y[k]) and y[k].dtype == np.float32
        elif isinstance(x, list) and x and dataclasses.is_dataclass(x[0]):
            assert len(x) == len(y)
            for p, q in zip(x, y, strict=True):
                assert_equal_messages(p, q)
        else:
            assert x == y and type(x) is type(y), f.name


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: type(m).__name__)
def test_round_trip_every_kind(msg):
    payload = encode(msg, RUN)
    assert isinstance(payload, bytes)
    out = decode(payload, type(msg), RUN, obs_size=D)
    assert_equal_messages(msg, out)
    # memoryview payloads (zenoh ZBytes -> memoryview) decode the same
    assert_equal_messages(msg, decode(memoryview(payload), type(msg), RUN, obs_size=D))


def test_decode_accepts_a_tuple_of_expected_kinds():
    payload = encode(Control("stop"), RUN)
    assert decode(payload, (Weights, Control), RUN) == Control("stop")


def test_encode_converts_array_dtypes_and_numpy_scalars():
    c = make_chunk(k=4, d=5)
    c = dataclasses.replace(c, obs_index=c.obs_index.astype(np.int64), action=c.action.astype(np.int32),
                            seq=np.int64(3), obs=c.obs.astype(">f4"))
    out = decode(encode(c, RUN), Chunk, RUN)
    assert out.obs_index.dtype == np.int32 and out.action.dtype == np.int64 and out.seq == 3
    assert np.array_equal(out.obs, c.obs.astype(np.float32))


def _raw(msg) -> dict:
    return msgpack.unpackb(encode(msg, RUN), raw=False)


def _pack(m: dict) -> bytes:
    return msgpack.packb(m, use_bin_type=True)


def reason_of(payload: bytes, expected=Chunk, obs_size: int | None = D, **kw) -> str:
    with pytest.raises(WireError) as e:
        decode(payload, expected, RUN, obs_size=obs_size, **kw)
    return e.value.reason


def test_rejects_garbage_and_truncation():
    assert reason_of(b"") == "bad_msgpack"
    assert reason_of(np.random.default_rng(0).bytes(1000)) in ("bad_msgpack", "version")
    payload = encode(make_chunk(), RUN)
    assert reason_of(payload[: len(payload) // 2]) == "bad_msgpack"
    assert reason_of(payload + b"\x00") == "bad_msgpack"  # trailing bytes
    assert reason_of(_pack([1, 2, 3])) == "bad_msgpack"  # valid msgpack, not a map
    assert reason_of("not bytes") == "bad_msgpack"


def test_rejects_version_run_and_kind():
    m = _raw(make_chunk())
    assert reason_of(_pack({**m, "v": 0})) == "version"  # an older schema
    assert reason_of(_pack({**m, "v": wire.SCHEMA_VERSION + 1})) == "version"
    assert reason_of(_pack({k: v for k, v in m.items() if k != "v"})) == "version"
    assert reason_of(_pack({**m, "v": True})) == "version"  # bool is not the int 1
    assert reason_of(_pack({**m, "run": "another-run"})) == "run"
    assert reason_of(_pack({k: v for k, v in m.items() if k != "run"})) == "run"
    assert reason_of(_pack({**m, "kind": "nonsense"})) == "kind"
    assert reason_of(encode(Control("stop"), RUN)) == "kind"  # a valid message of another kind


def test_rejects_missing_and_extra_keys_and_wrong_types():
    m = _raw(make_chunk())
    assert reason_of(_pack({k: v for k, v in m.items() if k != "seq"})) == "field"
    assert reason_of(_pack({**m, "extra": 1})) == "field"
    assert reason_of(_pack({**m, "seq": True})) == "field"  # bool is not int
    assert reason_of(_pack({**m, "seq": -1})) == "field"
    assert reason_of(_pack({**m, "seq": 1.0})) == "field"
    assert reason_of(_pack({**m, "actor": 5})) == "field"
    assert reason_of(_pack({**m, "actor": "x" * 129})) == "size"
    assert reason_of(_pack({**m, "obs": [1.0, 2.0]})) == "field"
    assert reason_of(_pack({**m, "obs": {**m["obs"], "extra": 1}})) == "field"


def test_rejects_bad_dtype_shape_and_lengths():
    m = _raw(make_chunk())
    obs64 = wire.pack_array(make_chunk().obs.astype(np.float64))
    assert reason_of(_pack({**m, "obs": obs64})) == "dtype"
    assert reason_of(_pack({**m, "obs": {**m["obs"], "dtype": "object"}})) == "dtype"
    assert reason_of(_pack({**m, "obs": {**m["obs"], "shape": [66, 365]}})) == "shape"  # bytes do not match
    assert reason_of(_pack({**m, "obs": {**m["obs"], "data": m["obs"]["data"][:-4]}})) == "shape"
    assert reason_of(_pack({**m, "obs": {**m["obs"], "shape": [66, -366]}})) == "shape"
    assert reason_of(_pack({**m, "action": wire.pack_array(np.zeros(63, np.int64))})) == "shape"
    assert reason_of(encode(make_chunk(d=10), RUN)) == "shape"  # obs size differs from the expected
    assert decode(encode(make_chunk(d=10), RUN), Chunk, RUN).obs.shape == (66, 10)  # fine without obs_size


def test_rejects_nonfinite_values():
    for field, value in (("obs", np.nan), ("obs", np.inf), ("reward", -np.inf)):
        c = make_chunk()
        getattr(c, field).flat[5] = value
        assert reason_of(encode(c, RUN)) == "nonfinite"
    stats = _raw(ReplayStats(1, 1, 1, 1.0, 1.0, 0, 0, 10))
    assert reason_of(_pack({**stats, "insert_rate": float("nan")}), ReplayStats) == "nonfinite"
    w = all_messages()[7]
    w.state["layers.0.bias"][0] = np.nan
    assert reason_of(encode(w, RUN), Weights) == "nonfinite"


def test_rejects_indices_and_values_out_of_range():
    c = make_chunk()
    c.obs_index[3] = c.obs.shape[0]  # one past the end of the chunk's observations
    assert reason_of(encode(c, RUN)) == "field"
    c = make_chunk()
    c.next_obs_index[0] = -1
    assert reason_of(encode(c, RUN)) == "field"
    c = make_chunk()
    c.action[0] = 7
    assert reason_of(encode(c, RUN)) == "field"
    c = make_chunk()
    c.discount[0] = 1.5
    assert reason_of(encode(c, RUN)) == "field"
    assert reason_of(encode(SampleRequest(0, 1, 1), RUN), SampleRequest) == "field"
    assert reason_of(encode(SampleRequest(65537, 1, 1), RUN), SampleRequest) == "field"
    assert reason_of(encode(SampleRequest(64, 257, 1), RUN), SampleRequest) == "field"
    w = dataclasses.replace(all_messages()[7], epsilon=1.5)
    assert reason_of(encode(w, RUN), Weights) == "field"
    assert reason_of(encode(Ack("a", 1, "maybe"), RUN), Ack) == "field"
    assert reason_of(encode(Control("explode"), RUN), Control) == "field"
    assert reason_of(encode(Batches(1, "wait", [make_batch()]), RUN), Batches) == "field"


def test_rejects_oversize_payloads_and_chunks():
    payload = encode(make_chunk(), RUN)
    assert reason_of(payload, max_bytes=len(payload) - 1) == "size"
    assert decode(payload, Chunk, RUN, max_bytes=len(payload)).seq == 7
    big = make_chunk(k=wire.MAX_CHUNK_TRANSITIONS + 1, d=2)
    assert reason_of(encode(big, RUN), obs_size=2) == "size"
    c = make_chunk(k=2, d=2)
    c = dataclasses.replace(c, obs=np.zeros((2 + wire.MAX_CHUNK_EXTRA_OBS + 1, 2), np.float32))
    assert reason_of(encode(c, RUN), obs_size=2) == "size"
    names = {f"w{i}": np.zeros(1, np.float32) for i in range(wire.MAX_WEIGHT_ARRAYS + 1)}
    w = Weights(1, 0.1, 0, "beams360+goal", [8], names)
    assert reason_of(encode(w, RUN), Weights) in ("size", "bad_msgpack")


def test_nested_messages_are_validated():
    e = _raw(Episodes("a", [make_episode()]))
    e["results"][0]["success"] = 1  # int is not bool
    assert reason_of(_pack(e), Episodes) == "field"
    e = _raw(Episodes("a", [make_episode()]))
    del e["results"][0]["stage"]
    assert reason_of(_pack(e), Episodes) == "field"
    b = _raw(Batches(1, "ok", [make_batch()]))
    b["batches"][0]["next_obs"] = wire.pack_array(np.zeros((8, D - 1), np.float32))
    assert reason_of(_pack(b), Batches) == "shape"


def _mutations(rng: np.random.Generator, m):
    """Random structural mutations of a decoded message map (recursively)."""
    junk = [None, True, -1, 2**40, 1.5, float("nan"), "x", b"\x00\x01", [], {}, [1, "a"], {"dtype": "float32"}]
    if isinstance(m, dict) and m:
        m = dict(m)
        key = list(m)[rng.integers(len(m))]
        op = rng.integers(4)
        if op == 0:
            del m[key]
        elif op == 1:
            m[key] = junk[rng.integers(len(junk))]
        elif op == 2:
            m[key] = _mutations(rng, m[key])
        else:
            m["k" + str(rng.integers(5))] = 1
        return m
    if isinstance(m, list) and m:
        m = list(m)
        i = rng.integers(len(m))
        m[i] = _mutations(rng, m[i]) if rng.random() < 0.5 else junk[rng.integers(len(junk))]
        return m
    if isinstance(m, bytes) and m:
        cut = int(rng.integers(len(m)))
        return m[:cut]
    return junk[rng.integers(len(junk))]


def test_fuzz_only_wire_errors():
    """Thousands of random and mutated payloads: each decodes or raises WireError, nothing else."""
    rng = np.random.default_rng(1234)
    small = all_messages(d=6)
    small[0] = make_chunk(k=4, d=6)
    valid = [(encode(m, RUN), type(m)) for m in small]
    expected_all = tuple(wire.KIND_OF)
    outcomes = {"ok": 0, "rejected": 0}

    def feed(payload, expected):
        try:
            decode(payload, expected, RUN, obs_size=6)
            outcomes["ok"] += 1
        except WireError:
            outcomes["rejected"] += 1

    for i in range(4000):
        payload, kind = valid[i % len(valid)]
        style = i % 4
        if style == 0:  # random bytes
            feed(rng.bytes(int(rng.integers(0, 200))), expected_all)
        elif style == 1:  # truncated or bit-flipped valid payloads
            b = bytearray(payload)
            if rng.random() < 0.5:
                b = b[: int(rng.integers(len(b)))]
            else:
                for _ in range(int(rng.integers(1, 4))):
                    b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            feed(bytes(b), kind)
        else:  # structurally mutated valid maps, re-packed
            m = msgpack.unpackb(payload, raw=False)
            for _ in range(int(rng.integers(1, 3))):
                m = _mutations(rng, m)
            try:
                packed = msgpack.packb(m, use_bin_type=True)
            except (TypeError, ValueError):
                continue
            feed(packed, kind)
    assert outcomes["rejected"] > 3000  # nearly every mutation must be caught


def test_pack_array_refuses_unknown_dtypes():
    with pytest.raises(TypeError):
        wire.pack_array(np.array(["a"]))


def test_empty_chunk_is_rejected():
    c = make_chunk(k=4, d=6)
    c = dataclasses.replace(c, obs_index=c.obs_index[:0], next_obs_index=c.next_obs_index[:0],
                            action=c.action[:0], reward=c.reward[:0], discount=c.discount[:0])
    assert reason_of(encode(c, RUN), obs_size=6) == "shape"


def test_zenoh_zbytes_payloads_decode():
    import zenoh

    payload = encode(Control("stop"), RUN)
    assert decode(zenoh.ZBytes(payload), Control, RUN) == Control("stop")
    assert reason_of(zenoh.ZBytes(payload), Control, max_bytes=len(payload) - 1) == "size"
    assert reason_of(12345, Control) == "bad_msgpack"


def test_phase_is_validated():
    good = _raw(Phase(index=2, stage="semantic", rewards={"human_violation": -40.0}, seed=3))
    assert reason_of(_pack({**good, "stage": "moon"}), Phase) == "field"
    assert reason_of(_pack({**good, "index": -1}), Phase) == "field"
    assert reason_of(_pack({**good, "seed": -1}), Phase) == "field"
    assert reason_of(_pack({**good, "rewards": {"violation_penalty": 1.0}}), Phase) == "field"  # not a float field
    assert reason_of(_pack({**good, "rewards": {"nonsense": 1.0}}), Phase) == "field"
    assert reason_of(_pack({**good, "rewards": {"goal": float("nan")}}), Phase) == "nonfinite"
    assert reason_of(_pack({**good, "rewards": {"goal": "high"}}), Phase) == "field"
    assert reason_of(_pack({**good, "rewards": [1.0]}), Phase) == "field"
    many = {f"k{i}": 1.0 for i in range(wire.MAX_REWARD_OVERRIDES + 1)}
    assert reason_of(_pack({**good, "rewards": many}), Phase) == "size"
    assert decode(_pack({**good, "rewards": {"goal": 50}}), Phase, RUN).rewards == {"goal": 50.0}


def test_chunk_priorities_are_one_per_transition_or_none_finite_and_bounded():
    good = make_chunk(k=8)
    assert decode(encode(good, RUN), Chunk, RUN, obs_size=D).priority.shape == (0,)  # none: prioritized replay off
    cases = {
        "shape": np.ones(7, np.float32),  # not K
        "nonfinite": np.array([1, 1, 1, np.inf, 1, 1, 1, 1], np.float32),
        "field": np.array([1, 1, -0.5, 1, 1, 1, 1, 1], np.float32),  # negative
    }
    for reason, priority in cases.items():
        assert reason_of(encode(dataclasses.replace(good, priority=priority), RUN)) == reason, reason
    over = dataclasses.replace(good, priority=np.full(8, 2 * MAX_PRIORITY, np.float32))
    assert reason_of(encode(over, RUN)) == "field"
    matrix = _raw(dataclasses.replace(good, priority=np.ones(8, np.float32)))
    matrix["priority"] = {"dtype": "float32", "shape": [8, 1], "data": np.ones(8, np.float32).tobytes()}
    assert reason_of(_pack(matrix)) == "shape"


def test_priority_updates_are_checked_like_every_message():
    good = PriorityUpdate(index=np.array([3, 4], np.int64), priority=np.array([0.5, 2.0], np.float32))
    assert decode(encode(good, RUN), PriorityUpdate, RUN).index.tolist() == [3, 4]
    mismatched = _raw(good)
    mismatched["priority"] = _raw(PriorityUpdate(np.array([1], np.int64), np.array([1.0], np.float32)))["priority"]
    assert reason_of(_pack(mismatched), PriorityUpdate) == "shape"
    negative_index = _raw(good)
    negative_index["index"]["data"] = np.array([-1, 4], np.int64).tobytes()
    assert reason_of(_pack(negative_index), PriorityUpdate) == "field"
    assert reason_of(encode(PriorityUpdate(np.array([1], np.int64), np.array([np.nan], np.float32)), RUN),
                     PriorityUpdate) == "nonfinite"
