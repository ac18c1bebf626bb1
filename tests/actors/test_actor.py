"""The weights follower in-process, and a real `python -m actors` run against test-side zenoh services."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import msgpack
import numpy as np

from actors.weights import WeightsFollower
from common import wire
from common.arena.observation import layout_for
from common.config import NetworkConfig
from common.keys import Keys
from common.network import state_to_arrays
from common.policy import Policy
from common.transport import close_session, open_run_session
from tests.helpers import wait_for

RUN = "actortest"
ROOT = Path(__file__).resolve().parents[2]
HIDDEN = [16, 16]


def weights_message(version: int, epsilon: float = 0.5, layout=None, hidden=None, run: str = RUN) -> bytes:
    layout = layout or layout_for("static")
    hidden = hidden or HIDDEN
    policy = Policy(layout, NetworkConfig(hidden=hidden))
    w = wire.Weights(version, epsilon, 1000 * version, layout.name, hidden, state_to_arrays(policy.net))
    return wire.encode(w, run)


def test_weights_follower_takes_newer_versions_and_rejects_garbage(hub):
    server = hub.session
    keys = Keys("arenaz", RUN)
    layout = layout_for("static")
    latest = server.declare_queryable(keys.weights_latest)

    def serve_latest():
        try:
            for query in latest:
                with query:
                    query.reply(keys.weights_latest, weights_message(3))
        except Exception:
            pass

    threading.Thread(target=serve_latest, daemon=True).start()
    client = open_run_session(hub.zenoh, "actor")
    shapes = {k: tuple(v.shape) for k, v in Policy(layout, NetworkConfig(hidden=HIDDEN)).net.state_dict().items()}
    follower = WeightsFollower(client, keys, RUN, layout, expected_shapes=shapes, hidden=HIDDEN)
    try:
        got = []

        def polled(version):
            w = follower.poll()
            if w is not None:
                got.append(w.version)
            return version in got

        assert wait_for(lambda: polled(3))  # late joiner: from weights/latest
        bad = [
            b"\x93random",  # truncated msgpack
            os.urandom(300),
            msgpack.packb({"v": 1, "kind": "weights", "run": RUN}),  # missing fields
            weights_message(9, run="another-run"),
            weights_message(9, layout=layout_for("semantic")),
            weights_message(9, hidden=[8, 8]),
        ]
        wrong_shape = wire.decode(weights_message(9), wire.Weights, RUN)
        wrong_shape.state = {k: np.zeros((2, 2), np.float32) for k in wrong_shape.state}
        bad.append(wire.encode(wrong_shape, RUN))
        for i, payload in enumerate(bad):
            server.put(keys.weights, payload)
            assert wait_for(lambda i=i: follower.rejected_total == i + 1, 5)  # one at a time: none skipped
        assert follower.poll() is None
        server.put(keys.weights, weights_message(2))  # older than what we have: ignored
        assert wait_for(lambda: follower.stale >= 1)
        assert follower.poll() is None
        server.put(keys.weights, weights_message(5))
        assert wait_for(lambda: polled(5))
        assert got == [3, 5]
        assert follower.rejected["run"] == 1 and follower.rejected["layout"] == 1
        assert follower.rejected["hidden"] == 1 and follower.rejected["shape"] == 1
    finally:
        follower.close()
        latest.undeclare()
        close_session(client)


class ReplayAndLearnerStandIn:
    """Test-side services of a run: a replay/insert queryable that acks and keeps chunks (holding the
    replay's liveliness token), subscribers for episodes and actor stats, and a weights publisher (the
    session itself)."""

    def __init__(self, session, keys: Keys, obs_size: int):
        self.session = session
        self.keys = keys
        self.obs_size = obs_size
        self.chunks: list[wire.Chunk] = []
        self.bad_chunks = 0
        self.episodes: list[wire.EpisodeResult] = []
        self.stats: list[wire.ActorStats] = []
        self.queryable = session.declare_queryable(keys.replay_insert)
        self.token = session.liveliness().declare_token(keys.alive("replay", "0", str(session.zid())))
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()
        self.subs = [
            session.declare_subscriber(keys.episodes_all, lambda s: self.episodes.extend(
                wire.decode(s.payload.to_bytes(), wire.Episodes, RUN).results)),
            session.declare_subscriber(keys.actor_stats_all, lambda s: self.stats.append(
                wire.decode(s.payload.to_bytes(), wire.ActorStats, RUN))),
        ]

    def _serve(self):
        try:
            for query in self.queryable:
                with query:
                    try:
                        chunk = wire.decode(query.payload.to_bytes(), wire.Chunk, RUN, obs_size=self.obs_size)
                    except wire.WireError:
                        self.bad_chunks += 1
                        continue
                    self.chunks.append(chunk)
                    query.reply(query.key_expr, wire.encode(wire.Ack(chunk.actor, chunk.seq, "stored"), RUN))
        except Exception:
            pass

    def version_reported(self, version: int) -> bool:
        return any(s.weights_version == version for s in self.stats)

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.queryable.undeclare()
        self.token.undeclare()
        self.thread.join(5)


def start_actor(hub, *extra: str) -> subprocess.Popen:
    argv = [sys.executable, "-m", "actors", "--run-id", RUN, "--actor-index", "1", "--num-actors", "2",
            "--connect", hub.endpoint, "--credentials", hub.credentials, "--seed", "3",
            "--set", "actor.num_envs=4", "--set", "actor.chunk_size=16",
            "--set", f"network.hidden={','.join(map(str, HIDDEN))}", "--set", "arena.timeout_s=2", *extra]
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(proc: subprocess.Popen, timeout: float = 20.0) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"actor did not exit in {timeout} s:\n{out[-3000:]}") from None
    return proc.returncode, out


def test_actor_process_sends_chunks_follows_weights_and_stops_on_sigterm(hub):
    session = hub.session
    keys = Keys("arenaz", RUN)
    services = ReplayAndLearnerStandIn(session, keys, layout_for("static").size)
    proc = start_actor(hub)
    try:
        assert wait_for(lambda: len(services.chunks) >= 4 and services.episodes and services.version_reported(-1),
                        60), "no chunks/episodes/stats from the actor"
        chunk = services.chunks[0]
        assert chunk.actor == "actor-1" and chunk.obs.shape[1] == layout_for("static").size
        # the chunk's incarnation is the one the actor's liveliness token announces
        token = keys.alive("actor", "actor-1", chunk.incarnation)
        assert [str(r.ok.key_expr) for r in session.liveliness().get(token, timeout=2.0) if r.ok] == [token]
        assert chunk.weights_version == -1 and len(chunk.action) == 16
        assert services.episodes[0].actor == "actor-1" and services.episodes[0].stage == "static"
        # Garbage on the weights key: rejected (or overwritten by the next message, latest-only); never fatal.
        session.put(keys.weights, b"garbage on the weights key")
        session.put(keys.weights, weights_message(1, epsilon=0.3))
        assert wait_for(lambda: services.version_reported(1)), "the actor never reported weights version 1"
        session.put(keys.weights, weights_message(2, epsilon=0.2))
        assert wait_for(lambda: services.version_reported(2))
        assert wait_for(lambda: any(c.weights_version == 2 for c in services.chunks))
        seen = len(services.chunks)
        proc.send_signal(signal.SIGTERM)
        rc, out = finish(proc)
        assert rc == 0, out[-3000:]
        assert services.bad_chunks == 0
        # Every chunk was acked: the process reports nothing left unacknowledged.
        assert "unacked_at_exit=0" in out, out[-3000:]
        seqs = sorted(c.seq for c in services.chunks)
        assert seqs == list(range(len(seqs))) and len(seqs) >= seen
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        services.close()


def test_actor_process_stops_on_control_message(hub):
    session = hub.session
    keys = Keys("arenaz", RUN)
    services = ReplayAndLearnerStandIn(session, keys, layout_for("static").size)
    proc = start_actor(hub, "--set", "actor.apex_epsilon=true")
    try:
        assert wait_for(lambda: len(services.chunks) >= 1, 60)
        session.put(keys.control, wire.encode(wire.Control("stop"), "another-run"))  # not ours: ignored
        session.put(keys.control, wire.encode(wire.Control("stop"), RUN))
        rc, out = finish(proc)
        assert rc == 0, out[-3000:]
        assert "control/stop received" in out and "Ape-X" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        services.close()
