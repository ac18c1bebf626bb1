"""ChunkSender against a real replay-like zenoh queryable served from a worker thread.

The sessions are a plain peer mesh (no logins, no access control), so an impostor can answer
`replay/insert`: only the sender's pinning to the replay's token keeps its acks out.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from actors.sender import ChunkSender
from common import wire
from common.config import ZenohConfig
from common.holders import TokenHolders
from common.keys import Keys
from common.transport import close_session, free_loopback_endpoint, open_session
from tests.helpers import wait_for, wait_idle

RUN = "sendertest"
ACTOR = "actor-0"


def payload(k: int = 4, d: int = 5, value: float = 0.0) -> wire.Chunk:
    return wire.Chunk(actor="", seq=0, weights_version=-1, obs=np.full((k + 1, d), value, np.float32),
                      obs_index=np.arange(k, dtype=np.int32), next_obs_index=np.arange(1, k + 1, dtype=np.int32),
                      action=np.zeros(k, np.int64), reward=np.ones(k, np.float32),
                      discount=np.full(k, 0.99, np.float32))


class FakeReplay:
    """A replay-like queryable: `policy(chunk, attempt)` says how to answer ("drop" = no reply,
    ("stored", hold_s) = stored with a hold).

    It holds the replay's liveliness token unless it is an `impostor`."""

    def __init__(self, session, key: str, policy, impostor: bool = False):
        self.policy = policy
        keys = Keys("arenaz", RUN)
        self.token = None if impostor else session.liveliness().declare_token(
            keys.alive("replay", "0", str(session.zid())))
        self.stored: dict[int, wire.Chunk] = {}
        self.queries: dict[int, int] = {}  # seq -> queries seen
        self.replied_at: dict[int, float] = {}  # seq -> monotonic time of the last reply
        self.lock = threading.Lock()
        self.queryable = session.declare_queryable(key)
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        try:
            for query in self.queryable:
                with query:
                    chunk = wire.decode(query.payload.to_bytes(), wire.Chunk, RUN)
                    with self.lock:
                        attempt = self.queries.get(chunk.seq, 0)
                        self.queries[chunk.seq] = attempt + 1
                    answer = self.policy(chunk, attempt)
                    if answer == "drop":
                        continue
                    if answer == "stored":
                        with self.lock:
                            if chunk.seq in self.stored:
                                answer = "duplicate"
                            self.stored[chunk.seq] = chunk
                    if answer == "garbage":
                        query.reply(query.key_expr, b"\x00not an ack")
                        continue
                    hold_s = 0.0
                    if isinstance(answer, tuple):  # ("stored", hold_s)
                        answer, hold_s = answer
                        with self.lock:
                            self.stored[chunk.seq] = chunk
                    reply = wire.Ack(chunk.actor, chunk.seq, answer, "test says no" if answer == "rejected" else "",
                                     hold_s=hold_s)
                    with self.lock:
                        self.replied_at[chunk.seq] = time.monotonic()
                    query.reply(query.key_expr, wire.encode(reply, RUN))
        except Exception:  # the queryable is undeclared at the end of the test
            pass

    def close(self):
        self.queryable.undeclare()
        if self.token is not None:
            self.token.undeclare()
        self.thread.join(5)


@pytest.fixture
def sessions():
    hub = free_loopback_endpoint()
    zcfg = ZenohConfig()
    a = open_session(zcfg, listen=[hub])
    b = open_session(zcfg, connect=[hub])
    try:
        yield a, b
    finally:
        close_session(b)
        close_session(a)


def make_sender(session, **kwargs) -> ChunkSender:
    """A sender that believes the holder of `alive/replay/0/*` only."""
    keys = Keys("arenaz", RUN)
    return ChunkSender(session, keys.replay_insert, RUN, ACTOR, replay=TokenHolders(session, keys, "replay", "0"),
                       **kwargs)


def test_acks_resends_duplicates_and_rejections(sessions):
    replay_session, actor_session = sessions
    key = Keys("arenaz", RUN).replay_insert

    def policy(chunk, attempt):
        if chunk.seq == 1 and attempt == 0:
            return "drop"  # lost answer: the sender must resend
        if chunk.seq == 2 and attempt == 0:
            return "garbage"  # an undecodable reply counts as a bad ack and is retried
        if chunk.seq == 3:
            return "duplicate"  # e.g. stored before a replay restart
        if chunk.seq == 4:
            return "rejected"
        return "stored"

    replay = FakeReplay(replay_session, key, policy)
    sender = make_sender(actor_session, ack_timeout_s=1.0, max_unacked=16)
    try:
        assert sender.submit(payload(value=-1), 7) == 0
        seqs = [sender.submit(payload(value=i), 7) for i in range(1, 10)]
        assert seqs == list(range(1, 10))
        assert wait_idle(sender, 20)
        c = sender.counters()
        assert c.acked == 9 and c.rejected == 1 and c.unacked == 0
        assert c.resent >= 2 and c.sent == 10
        assert c.duplicates == 1 and c.bad_acks >= 1
        assert sorted(replay.stored) == [0, 1, 2, 5, 6, 7, 8, 9]
        assert replay.queries[1] >= 2 and replay.queries[2] >= 2
        got = replay.stored[6]
        assert got.actor == ACTOR and got.weights_version == 7
        np.testing.assert_array_equal(got.obs, payload(value=6).obs)
    finally:
        assert sender.close(1.0) == 0
        replay.close()


def test_keeps_chunks_while_replay_is_down_and_blocks_at_max_unacked(sessions):
    replay_session, actor_session = sessions
    key = Keys("arenaz", RUN).replay_insert
    sender = make_sender(actor_session, ack_timeout_s=0.3, max_unacked=3)
    replay = None
    try:
        for i in range(3):
            assert sender.submit(payload(value=i), 0) == i
        # Nobody answers: the fourth submit blocks (backpressure) until `abort` is set.
        abort = threading.Event()
        threading.Timer(0.3, abort.set).start()
        assert sender.submit(payload(value=3), 0, abort=abort) is None
        assert wait_for(lambda: sender.counters().resent >= 3)
        assert sender.counters().unacked == 3
        # The replay comes (back) up: everything kept is delivered exactly once into its store.
        replay = FakeReplay(replay_session, key, lambda chunk, attempt: "stored")
        assert wait_idle(sender, 20)
        assert sorted(replay.stored) == [0, 1, 2]
        assert sender.submit(payload(value=3), 0) == 3
        assert wait_idle(sender, 20)
        assert sorted(replay.stored) == [0, 1, 2, 3]
    finally:
        assert sender.close(1.0) == 0
        if replay is not None:
            replay.close()


def test_an_ack_that_holds_delays_the_next_submit(sessions):
    """replay.limit_inserts: chunk 0's ack asks for 0.4 s; the next submit returns no earlier than 0.4 s
    after that ack left the replay, and a set `abort` ends a hold at once."""
    replay_session, actor_session = sessions
    key = Keys("arenaz", RUN).replay_insert
    replay = FakeReplay(replay_session, key,
                        lambda chunk, attempt: ("stored", 0.4) if chunk.seq in (0, 2) else "stored")
    sender = make_sender(actor_session, ack_timeout_s=1.0)
    try:
        assert sender.submit(payload(value=0), 0) == 0
        assert wait_idle(sender, 20)
        assert sender.submit(payload(value=1), 0) == 1
        assert time.monotonic() - replay.replied_at[0] >= 0.4
        assert wait_idle(sender, 20)
        assert sender.counters().held_s > 0
        assert sender.submit(payload(value=2), 0) == 2
        assert wait_idle(sender, 20)
        abort = threading.Event()
        abort.set()
        assert sender.submit(payload(value=3), 0, abort=abort) is None  # held, and told to stop: not taken
        assert sorted(replay.stored) == [0, 1, 2]
    finally:
        assert sender.close(1.0) == 0
        replay.close()


def test_close_reports_chunks_left_unacknowledged(sessions):
    _, actor_session = sessions
    sender = make_sender(actor_session, ack_timeout_s=0.2)
    sender.submit(payload(), 0)
    assert sender.close(0.3) == 1
    assert sender.submit(payload(), 0) is None  # closed: nothing more is taken


def test_an_impostors_stored_is_never_an_ack(sessions):
    """A second replay/insert queryable without the replay's token answers "stored" to everything: none of
    it counts; the chunks stay unacked until the real replay (the token holder) has stored each once."""
    replay_session, actor_session = sessions
    key = Keys("arenaz", RUN).replay_insert
    impostor = FakeReplay(actor_session, key, lambda chunk, attempt: "stored", impostor=True)
    sender = make_sender(actor_session, ack_timeout_s=0.3, max_unacked=8)
    replay = None
    try:
        for i in range(5):
            sender.submit(payload(value=i), 0)
        assert wait_for(lambda: sender.counters().from_strangers >= 10)
        c = sender.counters()
        assert c.acked == 0 and c.unacked == 5 and len(impostor.stored) == 5
        replay = FakeReplay(replay_session, key, lambda chunk, attempt: "stored")
        assert wait_idle(sender, 20)
        c = sender.counters()
        assert c.acked == 5 and sorted(replay.stored) == list(range(5))  # each stored once (dict by seq)
        print(f"impostor: {c.sent} sent, {c.from_strangers} impostor acks dropped, {c.acked} acked, "
              f"{len(replay.stored)} stored by the replay")
    finally:
        assert sender.close(1.0) == 0
        impostor.close()
        if replay is not None:
            replay.close()
