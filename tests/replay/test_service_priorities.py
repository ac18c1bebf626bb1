"""Prioritized replay over real zenoh: batches name their transitions, the learner's priority updates
(learner/priorities.py's publisher on the run's router) reach the replay service and change what it
draws; stale updates are dropped and counted, malformed ones rejected and counted, never fatal."""

from __future__ import annotations

import contextlib
import dataclasses

import msgpack
import numpy as np
import torch
import zenoh

from common.wire import Batches, Control, PriorityUpdate, ReplayStats, SampleRequest, decode, encode
from learner.priorities import PriorityPublisher
from replay.service import PRIORITY_QUEUE
from tests.faults.fuzz_payloads import wire_variants
from tests.helpers import wait_for
from tests.replay.test_service import OBS, RUN, insert, make_chunk, query, served, service_config
from tests.run_network import run_hub

CAPACITY = 200  # 220 observation rows: 12 chunks of 16 transitions (18 rows) fit, the 13th evicts the first


@contextlib.contextmanager
def prioritized_service(tmp_path):
    """A prioritized replay service on a run's router; yields (router session, keys, incarnation, result):
    `result` holds serve()'s final counters once the block has left."""
    with run_hub(tmp_path, RUN) as hub:
        config = service_config(hub.zenoh, tmp_path / "replay", prioritized=True)
        config = dataclasses.replace(config, replay=dataclasses.replace(config.replay, capacity=CAPACITY))
        with served(hub, config, "a0") as (keys, _thread, result, inc):
            yield hub.session, keys, inc, result


def chunk(seq: int, inc: str, td: float = 1.0):
    c = make_chunk("a0", seq, k=16, d=OBS, incarnation=inc)
    return dataclasses.replace(c, priority=np.full(16, td, np.float32))


def sample(client, keys, batch_size: int = 64, num_batches: int = 1, request_id: int = 1) -> Batches:
    request = encode(SampleRequest(batch_size=batch_size, num_batches=num_batches, request_id=request_id), RUN)
    return decode(query(client, keys.replay_sample, request), Batches, RUN, obs_size=OBS)


class StatsWatch:
    """The latest `ReplayStats` the service published."""

    def __init__(self, session, keys):
        self._sub = session.declare_subscriber(keys.replay_stats, zenoh.handlers.RingChannel(16))
        self.latest: ReplayStats | None = None

    def until(self, cond, timeout: float = 20.0) -> ReplayStats:
        def seen() -> bool:
            while (s := self._sub.try_recv()) is not None:
                self.latest = decode(s.payload.to_bytes(), ReplayStats, RUN)
            return self.latest is not None and cond(self.latest)
        assert wait_for(seen, timeout), self.latest
        return self.latest


def test_priority_updates_round_trip_and_steer_sampling(tmp_path):
    with prioritized_service(tmp_path) as (client, keys, inc, _):
        stats = StatsWatch(client, keys)
        for seq in range(4):
            assert insert(client, keys, chunk(seq, inc)).status == "stored"  # positions 0..63, |TD| 1 each
        reply = sample(client, keys)
        assert reply.status == "ok"
        batch = reply.batches[0]
        assert batch.index.dtype == np.int64 and 0 <= batch.index.min() and batch.index.max() < 64
        np.testing.assert_allclose(batch.weight, 1.0)  # equal priorities: equal weights
        publisher = PriorityPublisher(client, keys, RUN)
        # chunk 0's transitions to |TD| 99.999, the others' to 0
        publisher.publish(torch.arange(0, 64), torch.cat([torch.full((16,), 99.999), torch.zeros(48)]))
        stats.until(lambda s: s.priorities_applied == 64)
        drawn = np.concatenate([b.index for b in sample(client, keys, 64, 2, 2).batches])
        # weights 16 x 100^0.6 = 253.6 against 48 x 0.001^0.6 = 0.76 (alpha 0.6): 99.7 % of draws expected
        assert (drawn < 16).mean() > 0.97
        publisher.close()


def test_stale_and_malformed_updates_are_dropped_and_counted(tmp_path):
    with prioritized_service(tmp_path) as (client, keys, inc, result):
        stats = StatsWatch(client, keys)
        publisher = PriorityPublisher(client, keys, RUN)
        for seq in range(4):
            assert insert(client, keys, chunk(seq, inc)).status == "stored"
        publisher.publish(torch.arange(0, 16), torch.full((16,), 2.0))
        stats.until(lambda s: s.priorities_applied == 16)
        for seq in range(4, 13):  # the 13th chunk evicts chunk 0: positions 0..15
            assert insert(client, keys, chunk(seq, inc)).status == "stored"
        publisher.publish(torch.arange(0, 20), torch.ones(20))  # 0..15 overwritten since, 16..19 live
        stats.until(lambda s: s.priorities_stale == 16 and s.priorities_applied == 20)
        rejected_before = stats.latest.rejected
        nan = encode(PriorityUpdate(index=np.array([20], np.int64), priority=np.array([np.nan], np.float32)), RUN)
        negative = msgpack.unpackb(encode(PriorityUpdate(index=np.array([20], np.int64),
                                                         priority=np.array([1.0], np.float32)), RUN))
        negative["priority"]["data"] = np.array([-1.0], np.float32).tobytes()
        bad = {
            "bad_msgpack": b"\x00garbage",
            "nonfinite": nan,
            "field": msgpack.packb(negative),
            "kind": encode(Control("stop"), RUN),
            "range": encode(PriorityUpdate(index=np.array([20, 10**6], np.int64),
                                           priority=np.ones(2, np.float32)), RUN),  # never inserted
        }
        for payload in bad.values():
            client.put(keys.replay_priorities, payload)
        stats.until(lambda s: s.rejected == rejected_before + len(bad))
        publisher.publish(torch.tensor([30]), torch.tensor([3.0]))  # and the service goes on
        stats.until(lambda s: s.priorities_applied == 21)
        assert sample(client, keys, 8, 1, 9).status == "ok"
        publisher.close()
    for reason in bad:
        assert result["rejects"][("priorities", reason)] == 1, result["rejects"]


def test_fuzzed_priority_updates_are_all_rejected_and_the_service_goes_on(tmp_path):
    """500 mutations of a valid update (tests/faults/fuzz_payloads.py: each refused by the decoder, which
    raised nothing but WireError while they were made), put on replay/priorities: all counted as
    rejected, none applied, and the service still applies a valid update afterwards. Sent in groups
    that fit the service's queue (a flood would have it drop the oldest, by design)."""
    valid = encode(PriorityUpdate(index=np.arange(8, dtype=np.int64), priority=np.ones(8, np.float32)), RUN)
    bad = wire_variants(valid, PriorityUpdate, RUN, np.random.default_rng(7), 500)
    with prioritized_service(tmp_path) as (client, keys, inc, result):
        stats = StatsWatch(client, keys)
        assert insert(client, keys, chunk(0, inc)).status == "stored"
        before = stats.until(lambda s: s.inserted == 16).rejected  # (an insert retried before the token: 1)
        publisher = client.declare_publisher(keys.replay_priorities,
                                             congestion_control=zenoh.CongestionControl.BLOCK)  # none lost here
        group = PRIORITY_QUEUE // 2  # at most this many waiting: the service's queue drops none
        for start in range(0, len(bad), group):
            for payload in bad[start:start + group]:
                publisher.put(payload)
            sent = min(len(bad), start + group)
            stats.until(lambda s, sent=sent: s.rejected == before + sent, timeout=60)
        client.put(keys.replay_priorities, valid)
        stats.until(lambda s: s.priorities_applied == 8)
        publisher.undeclare()
    assert sum(n for (what, _), n in result["rejects"].items() if what == "priorities") == len(bad)
