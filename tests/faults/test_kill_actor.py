"""SIGKILL an actor of a running `python -m learner` (replay + 2 actors as children).

The learner's supervisor notices (the process exits and its liveliness token disappears) and starts a
new actor-0; the new process declares `alive/actor/actor-0/<zid>` again (its new session's zid) and sends chunks
under that new incarnation; training goes on. Afterwards the replay storage holds every chunk at most once and
at least every chunk each actor incarnation reported as acknowledged.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from common import wire
from common.keys import Keys
from common.trust import make_credentials
from replay.buffer import ReplayBuffer
from tests.faults.harness import (
    SMALL,
    Latest,
    LivelinessLog,
    Proc,
    alive_role,
    connected_session,
    find_child,
    free_loopback_endpoint,
    last_updates,
    module,
    stop_all,
    wait_for,
)

RUN = "faults-kill-actor"


@pytest.mark.timeout(150)
def test_sigkill_actor_is_restarted_and_training_goes_on(tmp_path):
    endpoint = free_loopback_endpoint()
    run_dir = tmp_path / "run"
    keys = Keys("arenaz", RUN)
    creds = make_credentials(run_dir / "credentials.json").path  # the learner uses the run folder's
    learner = Proc.start("learner", module(
        "learner", "--stage", "static", "--num-actors", "2", "--max-env-steps", "2000000", "--run-dir", str(run_dir),
        "--run-id", RUN, "--listen", endpoint, "-v", *SMALL, "--set", "replay.capacity=60000",
    ), tmp_path)
    procs = [learner]
    try:
        with connected_session(endpoint, credentials=creds) as session:
            tokens = LivelinessLog(session, alive_role(keys, "actor"))
            stats = Latest(session, keys.actor_stats_all, wire.ActorStats, RUN)
            wait_for(lambda: tokens.seen("actor-0", "put") and tokens.seen("actor-1", "put"), 60,
                     "both actor tokens", procs)
            wait_for(lambda: last_updates(run_dir) > 0, 60, "first learner updates", procs)
            old_pid = wait_for(lambda: find_child(learner.pid, "--actor-index", "0"), 10, "actor-0 pid")
            wait_for(lambda: (s := stats.get(keys.actor_stats("actor-0"))) is not None and s.chunks_acked > 0, 30,
                     "acked chunks from actor-0", procs)
            before = stats.get(keys.actor_stats("actor-0"))
            updates_at_kill = last_updates(run_dir)

            os.kill(old_pid, signal.SIGKILL)
            killed_at = time.monotonic()

            deleted = wait_for(lambda: tokens.seen("actor-0", "delete", after=killed_at), 10,
                               "actor-0 token to disappear", procs)
            new_pid = wait_for(lambda: (p := find_child(learner.pid, "--actor-index", "0")) not in (None, old_pid)
                               and p, 10, "a new actor-0 process", procs)
            respawned_at = time.monotonic()
            assert new_pid != old_pid
            back = wait_for(lambda: tokens.seen("actor-0", "put", after=killed_at), 60, "actor-0 token back", procs)
            # the new incarnation reports from zero env steps again, and sends chunks that get acked
            wait_for(lambda: any(k.endswith("/actor-0/stats") and m.chunks_acked > 0 for _, k, m in stats.since(back)),
                     60, "acked chunks from the new actor-0", procs)
            wait_for(lambda: last_updates(run_dir) > updates_at_kill + 20, 60, "updates after the restart", procs)
            acked_new = stats.get(keys.actor_stats("actor-0")).chunks_acked
            acked_other = stats.get(keys.actor_stats("actor-1")).chunks_acked
            stats.close()
            tokens.close()
        assert learner.stop() == 0, learner.tail()
    finally:
        stop_all(procs)

    log = (run_dir / "logs" / "actor-0.log").read_text()
    assert log.count(" start ") >= 2, "actor-0 was not started twice"
    assert "actor-0 exited with code -9" in learner.text()
    print(f"\nkill actor: token gone after {deleted - killed_at:.3f} s, new process after "
          f"{respawned_at - killed_at:.2f} s, token back after {back - killed_at:.1f} s; "
          f"updates {updates_at_kill} at the kill -> {last_updates(run_dir)}")

    with ReplayBuffer.open(run_dir / "replay") as buffer:
        live = buffer.live_chunks()
        s = buffer.stats()
    assert len(live) == len(set(live)), "a chunk is stored twice"
    assert s.size == s.inserted, "something was evicted: raise replay.capacity so every chunk can be checked"
    incarnations = list(dict.fromkeys((a, i) for a, i, _ in live))  # oldest first
    per_incarnation = {key: sum(1 for a, i, _ in live if (a, i) == key) for key in incarnations}
    actor0 = [key for key in incarnations if key[0] == "actor-0"]
    assert len(actor0) >= 2, incarnations  # a new incarnation after the restart
    # everything the killed incarnation had acked before the kill is in the buffer, and the new one's too
    assert per_incarnation[actor0[0]] >= before.chunks_acked
    assert per_incarnation[actor0[-1]] >= acked_new
    assert sum(1 for a, _, _ in live if a == "actor-1") >= acked_other
    print(f"kill actor: stored chunks {len(live)} ({s.inserted_chunks} inserted, {s.duplicates} duplicates dropped); "
          f"actor-0 incarnations {[per_incarnation[k] for k in actor0]},"
          f" acked before kill {before.chunks_acked}, new {acked_new}")

