"""Bad input on every key a running process subscribes to or answers, over zenoh, against real processes.

One system: `python -m learner` (replay + 2 actors as children), `python -m deploy.bridge` and
`python -m deploy.agent --policy scripted` (robot namespace `fz`), all on one loopback zenoh network.
Fed (each payload checked beforehand to be refused by the receiver's decoder): replay/insert and
replay/sample queries, weights puts and weights/latest replies (actors), episodes and actor stats
(learner), control (replay, actors), cmd_vel (bridge), scan/odom/goal/detections (agent).
Afterwards every process is alive and still does its job, nothing bad reached the replay buffer, and
the receivers' counters account for what was fed. Then a slow consumer: a cmd_vel flood fills the
bridge's bounded inbox (drop oldest), its counter rises and the bridge's memory stays bounded.

The decoders are what is fuzzed, so the run opts out of its logins and access control
(`zenoh.auth = false`): the test's one session may send on every key, as any peer could then.
With them on, who may send what at all is tests/test_trust_auth.py's.
"""

from __future__ import annotations

import json
import re
import threading
import time

import numpy as np
import pytest
import zenoh

from actors.sender import ChunkSender
from common import wire
from common.arena.observation import layout_for
from common.config import Config, NetworkConfig
from common.holders import TokenHolders
from common.keys import Keys
from common.network import build_q_network, state_to_arrays
from deploy.ros import messages as ros
from replay.buffer import ReplayBuffer
from replay.service import obs_size_for
from tests.faults.fuzz_payloads import cdr_variants, wire_variants
from tests.faults.harness import (
    SMALL,
    Latest,
    Proc,
    announce_actor,
    connected_session,
    free_loopback_endpoint,
    last_updates,
    module,
    rss_bytes,
    stop_all,
    test_chunk_payload,
    wait_for,
)
from tests.helpers import wait_idle

RUN = "faults-fuzz"
NS = "fz"


def _query_all(session, key: str, payloads: list[bytes], window: int = 64) -> list[bytes]:
    """Send each payload as a query (up to `window` outstanding); the reply payloads, in any order."""
    replies: list[bytes] = []
    lock = threading.Lock()
    done = threading.Semaphore(window)

    def on_reply(reply):
        if reply.ok is not None:
            with lock:
                replies.append(reply.ok.payload.to_bytes())

    for p in payloads:
        done.acquire()
        session.get(key, zenoh.handlers.Callback(on_reply, done.release), payload=p, timeout=10.0)
    for _ in range(window):
        done.acquire()
    return replies


def _put_paced(session, key: str, payloads: list[bytes], caught_up, burst: int = 50) -> None:
    """Put in bursts; before the next burst wait until the receiver has counted the previous one."""
    for i in range(0, len(payloads), burst):
        for p in payloads[i:i + burst]:
            session.put(key, p)
        target = min(i + burst, len(payloads))
        wait_for(lambda n=target: caught_up() >= n, 30, f"{key} rejects counted")


@pytest.mark.timeout(170)
def test_fuzz_every_key_against_running_processes(tmp_path):
    endpoint = free_loopback_endpoint()
    run_dir = tmp_path / "run"
    keys = Keys("arenaz", RUN)
    topics = ros.topics(NS)
    config = Config()
    obs_size = obs_size_for(config)
    rng = np.random.default_rng(6)
    fed: dict[str, int] = {}
    latest_replies = [0]
    with connected_session(endpoint) as session:
        # weights/latest as actors ask it at start: this queryable answers with bad weights as well
        example_weights = wire.encode(wire.Weights(
            5, 0.5, 0, layout_for("static", 360).name, [32, 32],
            state_to_arrays(build_q_network(layout_for("static", 360), NetworkConfig(hidden=[32, 32])))), RUN)
        bad_latest = wire_variants(example_weights, wire.Weights, RUN, rng, 20)

        def serve_bad_latest(query):
            with query:
                for p in bad_latest:
                    query.reply(keys.weights_latest, p)
            latest_replies[0] += len(bad_latest)

        junk_latest = session.declare_queryable(keys.weights_latest, serve_bad_latest)
        learner = Proc.start("learner", module(
            "learner", "--stage", "static", "--num-actors", "2", "--max-env-steps", "2000000", "--run-dir",
            str(run_dir), "--run-id", RUN, "--listen", endpoint, *SMALL, "--set", "replay.capacity=60000",
            "--set", "actor.num_envs=1", "--set", "zenoh.auth=false"), tmp_path)
        bridge = Proc.start("bridge", module("deploy.bridge", "--stage", "static", "--connect", endpoint,
                                             "--namespace", NS, "--progress-every", "1000"), tmp_path)
        agent = Proc.start("agent", module("deploy.agent", "--policy", "scripted", "--stage", "static",
                                           "--connect", endpoint, "--namespace", NS), tmp_path)
        procs = [learner, bridge, agent]
        try:
            actor_stats = Latest(session, keys.actor_stats_all, wire.ActorStats, RUN)
            replay_stats = Latest(session, keys.replay_stats, wire.ReplayStats, RUN)
            sim_state: list[dict] = []
            state_sub = session.declare_subscriber(topics.sim_state,
                                                   lambda s: sim_state.append(json.loads(s.payload.to_bytes())))
            wait_for(lambda: last_updates(run_dir) > 0 and len(actor_stats.latest) == 2, 90,
                     "training with 2 actors", procs)
            wait_for(lambda: sim_state, 30, "the bridge's state", procs)
            junk_latest.undeclare()
            fed["weights/latest (replies)"] = latest_replies[0]
            t_start = time.monotonic()

            # ---- replay/insert: every bad chunk answered "rejected" ----
            example_chunk = wire.encode(wire.Chunk("fuzz-actor", 0, 0, *_chunk_fields(rng, obs_size),
                                                   incarnation=str(session.zid())), RUN)
            bad = wire_variants(example_chunk, wire.Chunk, RUN, rng, 900, obs_size)
            bad.append(b"\x00" * (wire.MAX_MESSAGE_BYTES + 1))  # one payload over the size limit
            acks = [wire.decode(r, wire.Ack, RUN) for r in _query_all(session, keys.replay_insert, bad)]
            fed["replay/insert"] = len(bad)
            assert len(acks) == len(bad) and all(a.status == "rejected" for a in acks)

            # ---- replay/sample: every bad request answered "wait: rejected" ----
            example_request = wire.encode(wire.SampleRequest(64, 1, 1), RUN)
            bad = wire_variants(example_request, wire.SampleRequest, RUN, rng, 400)
            answers = [wire.decode(r, wire.Batches, RUN) for r in _query_all(session, keys.replay_sample, bad)]
            fed["replay/sample"] = len(bad)
            assert len(answers) == len(bad) and all(a.status == "wait" and a.reason.startswith("rejected")
                                                    for a in answers)

            # ---- weights (actors) ----
            bad = wire_variants(example_weights, wire.Weights, RUN, rng, 400)
            for p in bad:
                session.put(keys.weights, p)
            fed["weights"] = len(bad)

            # ---- control (replay, actors): none of them may stop anything ----
            bad = wire_variants(wire.encode(wire.Control("stop"), RUN), wire.Control, RUN, rng, 1000)
            for p in bad:
                session.put(keys.control, p)
            fed["control"] = len(bad)

            # ---- episodes, actor stats (learner): paced by the learner's own reject log lines ----
            learner_rejects = lambda what: len(re.findall(rf"rejected a message on {keys.prefix}/{what}",  # noqa: E731
                                                          learner.text()))
            example_episodes = wire.encode(wire.Episodes("fuzz", [wire.EpisodeResult(
                "fuzz", 0, 1.5, 10, True, 0, False, 0, 0, 3, "static")]), RUN)
            bad = wire_variants(example_episodes, wire.Episodes, RUN, rng, 400)
            _put_paced(session, keys.episodes("fuzz"), bad, lambda: learner_rejects("episodes/"))
            fed["episodes"] = len(bad)
            example_stats = wire.encode(wire.ActorStats("fuzz", 1, 1.0, 0, 1, 1, 0, 0, 0), RUN)
            bad = wire_variants(example_stats, wire.ActorStats, RUN, rng, 300)
            _put_paced(session, keys.actor_stats("fuzz"), bad, lambda: learner_rejects("actors/fuzz/stats"))
            fed["actors/<id>/stats"] = len(bad)

            # ---- cmd_vel (bridge) and the agent's inputs ----
            nan_twists = [ros.encode_twist(float("nan"), 0.0), ros.encode_twist(0.0, float("inf"))]
            bad = cdr_variants(ros.encode_twist(0.1, 0.2), lambda p: ros.decode_cmd_vel(p, "Twist"), rng, 500, 256,
                               nan_twists)
            for p in bad:
                session.put(topics.cmd_vel, p)
            fed["cmd_vel"] = len(bad)
            ranges = np.full(360, 2.0, dtype=np.float32)
            agent_inputs = {
                topics.scan: (ros.encode_scan(ranges, 1, 0.12, 3.5, 0.2), ros.decode_scan, 64 * 1024,
                              [ros.encode_scan(ranges, 1, float("nan"), 3.5, 0.2),
                               ros.encode_scan(ranges, 1, 3.5, 0.12, 0.2)]),
                topics.odom: (ros.encode_odometry((0, 0, 0), (0, 0), 1), ros.decode_odometry, 4096,
                              [ros.encode_odometry((float("nan"), 0, 0), (0, 0), 1),
                               ros.encode_odometry((0, 0, 0), (float("inf"), 0), 1)]),
                topics.goal: (ros.encode_point(1.0, 0.5, 1), ros.decode_point, 1024,
                              [ros.encode_point(float("nan"), 0.0, 1)]),
                topics.humans: (ros.encode_pose_array(np.ones((2, 2)), 1), ros.decode_pose_array, 64 * 1024,
                                [ros.encode_pose_array(np.array([[np.inf, 0.0]]), 1)]),
                topics.robots: (ros.encode_pose_array(np.ones((1, 2)), 1), ros.decode_pose_array, 64 * 1024,
                                [ros.encode_pose_array(np.array([[0.0, np.nan]]), 1)]),
            }
            for key, (valid, decode, limit, nans) in agent_inputs.items():
                bad = cdr_variants(valid, decode, rng, 200, limit, nans)
                for p in bad:
                    session.put(key, p)
                fed[key] = len(bad)
            fuzz_s = time.monotonic() - t_start

            # ---- everyone still works ----
            assert all(p.alive() for p in procs), [p.tail() for p in procs if not p.alive()]
            token = announce_actor(session, keys, "fuzz-valid")
            replay_holders = TokenHolders(session, keys, "replay", "0")
            sender = ChunkSender(session, keys.replay_insert, RUN, "fuzz-valid", ack_timeout_s=2.0,
                                 replay=replay_holders)
            sender.submit(test_chunk_payload(rng, obs_size), 0)
            assert wait_idle(sender, 20) and sender.counters().acked == 1
            sender.close(0.0)
            replay_holders.close()
            token.undeclare()
            ok = [wire.decode(r, wire.Batches, RUN) for r in
                  _query_all(session, keys.replay_sample, [wire.encode(wire.SampleRequest(8, 1, 99), RUN)])]
            assert ok[0].status == "ok" and ok[0].batches[0].obs.shape == (8, obs_size)
            updates = last_updates(run_dir)
            wait_for(lambda: last_updates(run_dir) > updates, 30, "learner updates after the fuzz", procs)
            # valid weights with a version far ahead (the attack 2) are refused: both actors go on
            # following the learner's versions
            forged = wire.decode(example_weights, wire.Weights, RUN)
            forged.version = 10**6
            forged_payload = wire.encode(forged, RUN)
            versions_before = {name: s.weights_version for name, s in actor_stats.latest.items()}

            def actors_follow_the_learner() -> bool:
                session.put(keys.weights, forged_payload)
                return all(s.weights_version > versions_before[name] for name, s in actor_stats.latest.items())

            wait_for(actors_follow_the_learner, 30, "both actors on newer weights of the learner", procs, interval=0.2)
            assert all(s.weights_version < 10**6 for s in actor_stats.latest.values())
            # out-of-limit commands are clamped, never executed as given
            clamped = sim_state[-1]["clamped_commands"]
            for _ in range(5):
                session.put(topics.cmd_vel, ros.encode_twist(5.0, 40.0))
            wait_for(lambda: sim_state[-1]["clamped_commands"] >= clamped + 1, 10, "clamped commands", procs)
            assert all(abs(s["velocity"][0]) <= 0.22 + 1e-9 and abs(s["velocity"][1]) <= 2.84 + 1e-9
                       for s in sim_state)
            bridge_seen = sim_state[-1]["malformed_cmd_vel"] + sim_state[-1]["cmd_vel_backlog_dropped"]
            assert sim_state[-1]["malformed_cmd_vel"] > 0 and bridge_seen >= fed["cmd_vel"]

            # ---- slow consumer: the bridge reads cmd_vel at 20 Hz; a flood fills its inbox (drop oldest) ----
            dropped_before, rss_before = sim_state[-1]["cmd_vel_backlog_dropped"], rss_bytes(bridge.pid)
            flood = ros.encode_twist(0.05, 0.0)
            for _ in range(20000):
                session.put(topics.cmd_vel, flood)
            wait_for(lambda: sim_state[-1]["cmd_vel_backlog_dropped"] > dropped_before + 10000, 30,
                     "the bridge's inbox counter", procs)
            rss_growth = rss_bytes(bridge.pid) - rss_before
            assert rss_growth < 50 * 2**20, rss_growth
            last_replay = replay_stats.get(keys.replay_stats)
            state_sub.undeclare()
            actor_stats.close()
            replay_stats.close()
            agent_rc = agent.stop()
            bridge_rc = bridge.stop()
            learner_rc = learner.stop()
        finally:
            stop_all(procs)
    assert (agent_rc, bridge_rc, learner_rc) == (0, 0, 0)

    # the counters account for what was fed
    agent_out = json.loads([line for line in agent.text().splitlines() if line.startswith('{"agent"')][-1])
    for key in agent_inputs:
        assert agent_out["rejected"].get(key, 0) >= fed[key], (key, agent_out["rejected"])
    assert learner_rejects("episodes/") == fed["episodes"]
    assert learner_rejects("actors/fuzz/stats") == fed["actors/<id>/stats"]
    assert last_replay.rejected >= fed["replay/insert"] + fed["replay/sample"]
    weights_rejected = []
    for i in range(2):
        log = (run_dir / "logs" / f"actor-{i}.log").read_text()
        # plain puts may drop under a flood, so not all 1000 need arrive; the first ten are each logged
        assert "control message rejected (10 so far)" in log
        weights_rejected.append(int(re.findall(r"weights_rejected=(\d+)", log)[-1]))
    assert all(0 < n <= fed["weights"] + fed["weights/latest (replies)"] for n in weights_rejected)
    # nothing bad reached the buffer: only the actors' chunks and the one valid test chunk, all finite
    with ReplayBuffer.open(run_dir / "replay") as buffer:
        live = buffer.live_chunks()
        t = buffer.live_transitions()
    assert {a for a, _, _ in live} <= {"actor-0", "actor-1", "fuzz-valid"}
    assert sum(1 for a, _, _ in live if a == "fuzz-valid") == 1
    assert all(np.isfinite(v).all() for v in t.values())
    print(f"\nfuzz: {sum(fed.values())} bad messages in {fuzz_s:.1f} s: {fed}; replay rejected "
          f"{last_replay.rejected}; learner rejected episodes {fed['episodes']}, stats {fed['actors/<id>/stats']}; "
          f"actors rejected weights {weights_rejected} (latest-only: overwritten ones are skipped, not decoded), "
          f"control: 1000 fed, actors still running; bridge malformed {sim_state[-1]['malformed_cmd_vel']} "
          f"+ inbox-dropped; agent "
          f"{agent_out['rejected']}; slow consumer: inbox dropped {sim_state[-1]['cmd_vel_backlog_dropped']}, "
          f"bridge RSS +{rss_growth / 2**20:.1f} MiB")


def _chunk_fields(rng, obs_size):
    p = test_chunk_payload(rng, obs_size)
    return p.obs, p.obs_index, p.next_obs_index, p.action, p.reward, p.discount
