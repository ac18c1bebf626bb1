"""The bridge's sim/* queryables against a real bridge process: bad requests are answered, never fatal.

Issue 16 found the bridge exiting on `sim/reset {"seed": 1e400}` (OverflowError) and on a deeply
nested JSON array (RecursionError). Both are reproduced here, and every sim/* queryable is fuzzed with
a few hundred malformed, huge and deep payloads: each gets one reply, the process lives and keeps
answering valid requests.
"""

from __future__ import annotations

import copy
import json
import time

import numpy as np
import pytest
import zenoh

from common.config import BridgeConfig
from common.transport import free_loopback_endpoint
from tests.deploy.test_bridge_agent import TOPICS, Probe, empty_world, running_bridge

MAX_BYTES = BridgeConfig().max_request_bytes
BAD_VALUES = [None, "x", [], {}, [[[]]], 1e308, -1e308, 10**400, -(10**30), True, 2**64, "1e400", [1e308] * 3]


@pytest.fixture(scope="module")
def bridge():
    with running_bridge() as (_, proc, probe):
        yield proc, probe
    rc, _, err = proc.result
    assert rc == 0, err[-3000:]
    assert "Traceback" not in err, err[-3000:]


def ask(probe: Probe, key: str, payload: bytes) -> tuple[bool, dict]:
    """One query; exactly one reply, whose body is JSON: (ok, body)."""
    replies = list(probe.session.get(key, payload=payload, timeout=10.0))
    assert len(replies) == 1, f"{len(replies)} replies to {payload[:80]!r}"
    reply = replies[0]
    sample = reply.ok if reply.ok is not None else reply.err
    return reply.ok is not None, json.loads(sample.payload.to_bytes())


def assert_serving(proc, probe: Probe) -> None:
    """The bridge process lives, its clock moves and it answers a valid reset and a snapshot."""
    assert proc.poll() is None, "the bridge exited"
    now = probe.state()["time_ns"]
    probe.wait_state(lambda s: s["time_ns"] > now, what="the clock moving on")
    assert probe.reset({"seed": 3})["ok"] is True
    ok, snapshot = ask(probe, TOPICS.sim_snapshot, b"")
    assert ok and "robot" in snapshot


def test_an_overflowing_seed_is_refused_and_the_bridge_keeps_serving(bridge):
    proc, probe = bridge
    ok, body = ask(probe, TOPICS.sim_reset, b'{"seed": 1e400}')
    assert not ok and "out of range" in body["error"]
    assert_serving(proc, probe)


def test_a_deeply_nested_request_is_refused_and_the_bridge_keeps_serving(bridge):
    proc, probe = bridge
    for key in (TOPICS.sim_reset, TOPICS.sim_snapshot):
        ok, body = ask(probe, key, b"[" * 100_000 + b"]" * 100_000)
        assert not ok and "nested" in body["error"]
    assert_serving(proc, probe)


def fuzz_payloads(rng: np.random.Generator) -> list[bytes]:
    """Malformed, huge and deep payloads, and valid scenarios with one value made implausible."""
    valid = empty_world()
    valid["obstacles"] = [{"kind": "circle", "center": [1.0, 0.3], "radius": 0.3},
                          {"kind": "polygon", "vertices": [[-1, -1.2], [-0.4, -1.2], [-0.7, -0.6]]}]
    valid["movers"] = [{"kind": "human", "radius": 0.2, "position": [0.5, 0.5], "heading": 0.3, "speed": 0.1,
                        "seed": 7}]
    payloads = [bytes(rng.integers(0, 256, int(n), dtype=np.uint8)) for n in rng.integers(1, 2000, 60)]
    payloads += [b"[" * int(d) for d in rng.integers(900, 200_000, 15)]
    payloads += [b'{"a":' * int(d) + b"1" + b"}" * int(d) for d in rng.integers(900, 40_000, 15)]
    payloads += [json.dumps({"seed": 1, "pad": "x" * int(n)}).encode() for n in (MAX_BYTES, 2_000_000, 8_000_000)]
    payloads += [f'{{"seed": {text}}}'.encode() for text in
                 ("1e400", "-1e400", "NaN", "Infinity", "-Infinity", "-1", "1.5", "true", "null", '"7"', "[1]",
                  "9" * 5000, str(2**63), str(-(2**63)))]
    payloads += [text.encode() for text in ("[]", '"reset"', "0", "null", "true", '{"stage": "semantic"}',
                                            '{"seed": 1, "scenario": {}}', '{"scenario": []}')]
    for _ in range(200):
        payloads.append(json.dumps({"scenario": mutated(valid, rng)}).encode())
    return payloads


def mutated(scenario: dict, rng: np.random.Generator) -> dict:
    """A copy of `scenario` with one value anywhere in it replaced by a bad one."""
    out = copy.deepcopy(scenario)
    node, path = out, []
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        key = keys[int(rng.integers(len(keys)))]
        path.append(key)
        if not isinstance(node[key], (dict, list)) or not node[key] or rng.random() < 0.3:
            node[key] = BAD_VALUES[int(rng.integers(len(BAD_VALUES)))]
            return out
        node = node[key]


def test_every_sim_queryable_survives_fuzzing(bridge):
    proc, probe = bridge
    payloads = fuzz_payloads(np.random.default_rng(16))
    before = probe.state()["malformed_queries"]
    counts = {}
    for key in (TOPICS.sim_reset, TOPICS.sim_snapshot):
        answered = refused = 0
        for payload in payloads:
            ok, body = ask(probe, key, payload)
            answered += 1
            if not ok:
                refused += 1
                assert body["ok"] is False and body["error"]
        assert proc.poll() is None, f"the bridge exited while fuzzing {key}"
        counts[key] = (len(payloads), answered, refused)
    print("fuzz (sent, answered, refused) per key:", counts)
    sent = len(payloads)
    assert counts[TOPICS.sim_snapshot] == (sent, sent, sent)  # a snapshot takes no request at all
    assert counts[TOPICS.sim_reset][1] == sent and counts[TOPICS.sim_reset][2] >= sent - 60
    refused = counts[TOPICS.sim_reset][2] + counts[TOPICS.sim_snapshot][2]
    state = probe.wait_state(lambda s: s["malformed_queries"] >= before + refused, what="the refusals counted")
    assert state["malformed_queries"] == before + refused and state["failed_queries"] == 0
    assert_serving(proc, probe)


def test_a_flood_of_concurrent_requests_is_answered_every_one(bridge):
    """200 bad queries in flight at once on both queryables: each is answered exactly once."""
    proc, probe = bridge
    bad = b'{"seed": 1e400}'
    receivers = [probe.session.get(key, payload=bad, timeout=10.0)
                 for _ in range(100) for key in (TOPICS.sim_reset, TOPICS.sim_snapshot)]
    errors = []
    for receiver in receivers:
        replies = list(receiver)
        assert len(replies) == 1 and replies[0].err is not None
        errors.append(json.loads(replies[0].err.payload.to_bytes())["error"])
    print(f"flood: {len(receivers)} sent, {len(errors)} answered")
    assert all("out of range" in e for e in errors), errors
    assert_serving(proc, probe)


def test_a_handler_that_raises_is_answered_and_the_queries_keep_serving():
    """The last line of defence, over a real zenoh session: an exception becomes an error reply."""
    from common.config import ZenohConfig
    from common.transport import close_session, open_session
    from deploy.bridge.queries import BridgeQueries

    endpoint = free_loopback_endpoint()
    server = open_session(ZenohConfig(listen=[endpoint]))
    client = open_session(ZenohConfig(connect=[endpoint]))
    queries = BridgeQueries(server, "t/sim/reset", "t/sim/snapshot", max_request_bytes=100)

    def handler(kind: str, payload: bytes) -> tuple[bool, dict]:
        if payload == b"boom":
            raise OverflowError("cannot convert float infinity to integer")
        return True, {"kind": kind}

    try:
        for payload, expected in ((b"boom", "OverflowError"), (b"x" * 101, "at most 100 bytes"), (b"", None)):
            receiver = client.get("t/sim/reset", payload=payload, timeout=10.0)
            deadline = time.monotonic() + 10.0
            reply = None
            while reply is None:
                assert time.monotonic() < deadline, f"no answer to {payload[:20]!r}"
                queries.serve_pending(handler)  # what the bridge's main loop does every tick
                try:
                    reply = receiver.try_recv()
                except zenoh.ZError:  # closed without a reply: asked before the queryable reached the client
                    receiver = client.get("t/sim/reset", payload=payload, timeout=10.0)
                time.sleep(0.005)
            if expected is None:
                assert json.loads(reply.ok.payload.to_bytes()) == {"kind": "reset"}
            else:
                assert expected in json.loads(reply.err.payload.to_bytes())["error"]
        assert queries.handler_errors == 1 and queries.oversized == 1
    finally:
        queries.close()
        close_session(client)
        close_session(server)


def test_a_reset_held_back_by_the_main_loop_waits_and_snapshots_are_answered_meanwhile():
    """Lock-stepped, the bridge's tick serves snapshots only; a reset waits, in its order, for the control
    instant's call that serves every kind."""
    from common.config import ZenohConfig
    from common.transport import close_session, open_session
    from deploy.bridge.queries import BridgeQueries

    endpoint = free_loopback_endpoint()
    server = open_session(ZenohConfig(listen=[endpoint]))
    client = open_session(ZenohConfig(connect=[endpoint]))
    queries = BridgeQueries(server, "t/sim/reset", "t/sim/snapshot", max_request_bytes=100)
    served = []

    def handler(kind: str, payload: bytes) -> tuple[bool, dict]:
        served.append(kind)
        return True, {"kind": kind}

    def answered(key: str, kinds, receiver=None) -> dict:
        """`key`'s answer while the main loop serves `kinds`; asked again if the query found no route yet."""
        receiver = receiver or client.get(key, payload=b"", timeout=10.0)
        deadline = time.monotonic() + 10.0
        while True:
            assert time.monotonic() < deadline, f"no answer on {key}"
            queries.serve_pending(handler, kinds)
            try:
                reply = receiver.try_recv()
            except zenoh.ZError:  # closed without a reply: asked before the queryable reached the client
                receiver = client.get(key, payload=b"", timeout=10.0)
                continue
            if reply is not None:
                return json.loads(reply.ok.payload.to_bytes())
            time.sleep(0.005)

    try:
        assert answered("t/sim/snapshot", ("snapshot",)) == {"kind": "snapshot"}  # both routes are up
        assert answered("t/sim/reset", ("reset",)) == {"kind": "reset"}
        reset = client.get("t/sim/reset", payload=b"", timeout=10.0)
        assert answered("t/sim/snapshot", ("snapshot",)) == {"kind": "snapshot"}
        deadline = time.monotonic() + 10.0
        while queries.held != ("reset",):  # until the reset reached the main loop, which holds it
            assert time.monotonic() < deadline, "the reset never reached the main loop"
            queries.serve_pending(handler, ("snapshot",))
            time.sleep(0.005)
        assert served == ["snapshot", "reset", "snapshot"] and reset.try_recv() is None
        assert answered("t/sim/reset", ("reset", "snapshot"), reset) == {"kind": "reset"}
        assert served == ["snapshot", "reset", "snapshot", "reset"]
    finally:
        queries.close()
        close_session(client)
        close_session(server)
