"""A run's network is closed to strangers (zenoh logins) and each role may say only what the role table
(common/trust.py) allows (zenoh access control), over real sessions and processes.

Figures are printed (run with -s) for the closing note: what was sent and what reached anyone.
"""

from __future__ import annotations

import dataclasses
import json
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from actors.sender import ChunkSender
from common import wire
from common.config import Config, ConfigError, ZenohConfig
from common.holders import TokenHolders
from common.keys import Keys
from common.transport import (
    close_session,
    free_loopback_endpoint,
    open_insert_session,
    open_run_session,
    open_session,
)
from common.trust import ROLE_TABLE, load_credentials, make_credentials
from learner.sampler import BatchPrefetcher
from replay.service import obs_size_for
from tests.faults.harness import announce_actor, test_chunk_payload
from tests.helpers import wait_for
from tests.run_network import run_hub

RUN = "trusttest"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def hub(tmp_path):
    with run_hub(tmp_path, RUN) as network:
        yield network


class Heard:
    """Every sample a session of `role` receives on the keys its role may subscribe to (the learner: every
    key of the run), counted by key, and those whose payload is `b"forged"` (callback: no zenoh calls)."""

    def __init__(self, session: zenoh.Session, keys: Keys, role: str):
        self.keys: list[str] = []
        self.forged: list[str] = []
        self._lock = threading.Lock()
        allowed = ["**"] if role == "learner" else ROLE_TABLE[role]["subscribe"]
        self._subs = [session.declare_subscriber(f"{keys.prefix}/{key}", self._on) for key in allowed]

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.keys.append(str(sample.key_expr))
            if sample.payload.to_bytes() == b"forged":
                self.forged.append(str(sample.key_expr))

    def count(self, key: str) -> int:
        with self._lock:
            return self.keys.count(key)


def answer_all(session: zenoh.Session, key: str, payload_of) -> tuple[object, list[int]]:
    """A queryable on `key` answering every query with `payload_of(query)` from a worker thread; returns
    (queryable, [queries seen])."""
    queryable = session.declare_queryable(key)
    seen = [0]

    def serve():
        try:
            for query in queryable:
                with query:
                    seen[0] += 1
                    query.reply(query.key_expr, payload_of(query))
        except Exception:  # undeclared at the end of the test
            pass

    threading.Thread(target=serve, daemon=True).start()
    return queryable, seen


def replies(session: zenoh.Session, key: str, payload: bytes = b"") -> list[tuple[bytes, str]]:
    return [(r.ok.payload.to_bytes(), str(r.replier_id.zid)) for r in session.get(key, payload=payload, timeout=2.0)
            if r.ok is not None]


# ---- logins ----------------------------------------------------------------------------------
def test_a_stranger_cannot_open_a_session_to_the_run(hub):
    """No credentials: a client's open is refused outright; a peer opens, but no link to the run forms, so
    nothing it says arrives and nothing of the run reaches it."""
    keys = Keys("arenaz", RUN)
    with pytest.raises(ConfigError, match="Unable to connect"):
        open_session(ZenohConfig(mode="client", connect=[hub.endpoint]))
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps({"mode": "client", "connect": {"endpoints": [hub.endpoint]}})))
    heard = Heard(hub.session, keys, "learner")
    stranger = open_session(ZenohConfig(connect=[hub.endpoint]))  # peer mode: zenoh keeps retrying in the background
    try:
        stranger_heard = Heard(stranger, keys, "learner")
        sent = 50
        for _ in range(sent):
            stranger.put(keys.weights, b"forged")
            hub.session.put(keys.control, b"for members only")
        assert replies(stranger, keys.weights_latest) == []
        assert not wait_for(lambda: heard.count(keys.weights) or stranger_heard.count(keys.control), 2.0)
        print(f"\nstranger without credentials: client open refused; peer sent {sent}, the run received 0; "
              f"the run sent {sent}, the stranger received {stranger_heard.count(keys.control)}")
    finally:
        close_session(stranger)


def test_a_wrong_password_is_refused(hub, tmp_path):
    other = make_credentials(tmp_path / "other" / "credentials.json")  # another run's passwords
    zcfg = ZenohConfig(run_id=RUN, connect=[hub.endpoint], credentials=str(other.path), connect_timeout_s=1.0)
    for role in ("replay", "actor", "observer"):
        with pytest.raises(ConfigError, match="cannot open the .* zenoh session"):
            open_run_session(zcfg, role)
    session = open_run_session(hub.zenoh, "actor")  # the run's own file gets in
    close_session(session)


# ---- the role table ----------------------------------------------------------------------------
def test_actor_credentials_cannot_serve_replay_nor_speak_for_the_learner_or_replay(hub):
    keys = Keys("arenaz", RUN)
    replay = open_run_session(hub.zenoh, "replay")
    actor = open_run_session(hub.zenoh, "actor")
    impostor = open_run_session(hub.zenoh, "actor")
    queryables = []
    try:
        real_q, real_seen = answer_all(replay, keys.replay_insert, lambda q: b"stored by the replay")
        fake_q, fake_seen = answer_all(impostor, keys.replay_insert, lambda q: b"stored by the impostor")
        fake_sample, fake_sample_seen = answer_all(impostor, keys.replay_sample, lambda q: b"wait")
        queryables += [real_q, fake_q, fake_sample]
        fake_token = impostor.liveliness().declare_token(keys.alive("replay", "0", str(impostor.zid())))
        real_token = replay.liveliness().declare_token(keys.alive("replay", "0", str(replay.zid())))
        assert wait_for(lambda: len(replies(actor, keys.replay_insert)) == 1, 10)
        asked = 20
        answers = [r for _ in range(asked) for r in replies(actor, keys.replay_insert)]
        answers += [r for _ in range(asked) for r in replies(hub.session, keys.replay_insert)]
        assert {a for a, _ in answers} == {b"stored by the replay"} and len(answers) == 2 * asked
        assert {z for _, z in answers} == {str(replay.zid())}
        learner_batches = [r for _ in range(asked) for r in replies(hub.session, keys.replay_sample)]
        assert learner_batches == [] and fake_seen[0] == 0 and fake_sample_seen[0] == 0
        tokens = [str(r.ok.key_expr) for r in hub.session.liveliness().get(keys.alive_role("replay"), timeout=2.0)
                  if r.ok is not None]
        assert tokens == [keys.alive("replay", "0", str(replay.zid()))]

        # puts only the learner or the replay may make: none reaches the learner, the replay or another actor
        forged = [keys.weights, keys.control, keys.phase, keys.replay_stats, keys.weights_latest,
                  keys.replay_priorities]
        listeners = {"learner": Heard(hub.session, keys, "learner"), "replay": Heard(replay, keys, "replay"),
                     "actor": Heard(actor, keys, "actor")}
        def learner_heard() -> bool:  # put again until the listeners' subscriptions have reached the router
            hub.session.put(keys.weights, b"the learner's")
            hub.session.put(keys.control, b"the learner's")
            hub.session.put(keys.replay_priorities, b"the learner's")
            return (listeners["actor"].count(keys.weights) > 0 and listeners["actor"].count(keys.control) > 0
                    and listeners["replay"].count(keys.control) > 0
                    and listeners["replay"].count(keys.replay_priorities) > 0)

        assert wait_for(learner_heard, 10)
        sent = 30
        for key in forged:
            for _ in range(sent):
                impostor.put(key, b"forged")
        impostor.put(keys.episodes("a0"), b"allowed: an actor's episodes")  # the one put here an actor may make
        assert wait_for(lambda: listeners["learner"].count(keys.episodes("a0")) == 1, 10)
        reached = {who: len(h.forged) for who, h in listeners.items()}
        assert reached == {"learner": 0, "replay": 0, "actor": 0}
        # an actor never receives batches: its replay/sample query reaches no queryable
        assert replies(actor, keys.replay_sample) == []
        print(f"\nimpostor with actor credentials: {2 * asked} replay/insert queries answered only by the replay "
              f"(impostor saw {fake_seen[0]} queries); {sent * len(forged)} forged weights/control/phase/"
              f"replay-stats/priorities puts, reached none of {sorted(listeners)}")
        fake_token.undeclare()
        real_token.undeclare()
    finally:
        for q in queryables:
            q.undeclare()
        for s in (impostor, actor, replay):
            close_session(s)


def test_an_observer_cannot_read_the_model_or_batches(hub):
    """The observer hears the phase but never the weights, and its queries for the model and for batches
    get no answer, while the same queryables answer an actor (the model) and the learner (batches)."""
    keys = Keys("arenaz", RUN)
    observer = open_run_session(hub.zenoh, "observer")
    replay = open_run_session(hub.zenoh, "replay")
    actor = open_run_session(hub.zenoh, "actor")
    try:
        latest, _ = answer_all(hub.session, keys.weights_latest, lambda q: b"the model")
        batches, seen = answer_all(replay, keys.replay_sample, lambda q: b"transitions")
        heard = Heard(observer, keys, "observer")
        weights_sub = observer.declare_subscriber(keys.weights, lambda s: heard.keys.append(str(s.key_expr)))

        def phase_heard() -> bool:  # a put before the router knows the observer's subscription is lost: repeat
            hub.session.put(keys.phase, b"a phase")
            return wait_for(lambda: heard.count(keys.phase) >= 1, 0.5)

        assert wait_for(phase_heard, 60), "the observer's subscriptions never reached the router"
        hub.session.put(keys.weights, b"the model")
        before = heard.count(keys.phase)
        hub.session.put(keys.phase, b"a later phase")  # in order after the weights, on the same session
        assert wait_for(lambda: heard.count(keys.phase) > before, 30)
        assert heard.count(keys.weights) == 0
        # The queryables are up and reachable for the roles that may ask them...
        assert wait_for(lambda: replies(actor, keys.weights_latest) != [], 60)
        assert wait_for(lambda: replies(hub.session, keys.replay_sample) != [], 60)
        answered = seen[0]
        # ...and the observer's queries reach neither.
        assert replies(observer, keys.weights_latest) == [] and replies(observer, keys.replay_sample) == []
        assert seen[0] == answered
        latest.undeclare()
        batches.undeclare()
        weights_sub.undeclare()
    finally:
        close_session(actor)
        close_session(replay)
        close_session(observer)




def test_every_key_of_the_role_table_is_a_key_of_the_run():
    keys = Keys("arenaz", RUN)
    known = [keys.replay_insert, keys.replay_sample, keys.replay_stats, keys.replay_priorities, keys.weights,
             keys.weights_latest, keys.control, keys.phase, keys.episodes("a0"), keys.actor_stats("a0"),
             keys.alive("actor", "a0", "z"), keys.alive("replay", "0", "z")]
    for role, permissions in ROLE_TABLE.items():
        for permission, relative in permissions.items():
            for key in relative:
                expr = zenoh.KeyExpr(f"{keys.prefix}/{key}")
                assert any(expr.intersects(zenoh.KeyExpr(k)) for k in known), (role, permission, key)


# ---- an impostor's acknowledgements --------------------------------------------------------------
def test_an_impostor_answering_stored_is_never_an_ack(hub, tmp_path):
    """A real `python -m replay` and an impostor (actor credentials) answering every replay/insert "stored":
    every chunk the actor's sender counts as acknowledged is in the replay's storage, exactly once."""
    keys = Keys("arenaz", RUN)
    proc = subprocess.Popen(
        [sys.executable, "-m", "replay", "--run-id", RUN, "--run-dir", str(tmp_path / "run"),
         "--connect", hub.endpoint, "--credentials", hub.credentials, "--set", "replay.capacity=5000",
         "--set", "replay.min_size=1"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    impostor = open_run_session(hub.zenoh, "actor")
    actor = open_run_session(hub.zenoh, "actor")
    ack = wire.Ack("x", 0, "stored")
    fake_q, fake_seen = answer_all(impostor, keys.replay_insert, lambda q: wire.encode(ack, RUN))
    token = announce_actor(actor, keys, "actor-0")
    holders = TokenHolders(actor, keys, "replay", "0")
    sender = ChunkSender(actor, keys.replay_insert, RUN, "actor-0", ack_timeout_s=1.0, max_unacked=16,
                         replay=holders)
    try:
        assert wait_for(lambda: holders.zids(), 60), "the replay did not come up"
        rng = np.random.default_rng(0)
        sent = 40
        for _ in range(sent):
            sender.submit(test_chunk_payload(rng, obs_size_for(Config()), k=8), 0)
        assert wait_for(lambda: sender.counters().unacked == 0, 60), sender.counters()
        c = sender.counters()
    finally:
        sender.close(0.0)
        holders.close()
        token.undeclare()
        fake_q.undeclare()
        close_session(impostor)
        close_session(actor)
        proc.terminate()
        err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 0, err[-2000:]
    assert c.acked == sent and c.rejected == 0 and fake_seen[0] == 0
    assert f"({sent} chunks stored, 0 duplicates" in err, err[-2000:]
    print(f"\nimpostor answering replay/insert: sent {c.sent}, acked {c.acked}, stored by the replay {sent}, "
          f"impostor saw {fake_seen[0]} queries, replies from strangers {c.from_strangers}")


def test_chunks_take_the_replays_insert_network_where_only_the_replay_answers(hub, tmp_path):
    """With `replay.insert_endpoint`, a real `python -m replay` serves replay/insert on its own router: an
    actor's chunks go there, one hop, and are acked by the replay's token holder. On that network an
    impostor with the actor password answering "stored" never gets a query, cannot put or ask anything
    else, and a session with a wrong password never reaches it."""
    keys = Keys("arenaz", RUN)
    insert_ep = free_loopback_endpoint()
    proc = subprocess.Popen(
        [sys.executable, "-m", "replay", "--run-id", RUN, "--run-dir", str(tmp_path / "run"),
         "--connect", hub.endpoint, "--credentials", hub.credentials, "--set", "replay.capacity=5000",
         "--set", "replay.min_size=1", "--set", f"replay.insert_endpoint={json.dumps(insert_ep)}"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    actor = open_run_session(hub.zenoh, "actor")
    direct = open_insert_session(hub.zenoh, "actor", insert_ep)
    impostor = open_insert_session(hub.zenoh, "actor", insert_ep)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"passwords": {"actor": "not-the-password"}}))
    stranger = open_insert_session(dataclasses.replace(hub.zenoh, credentials=str(wrong)), "actor", insert_ep)
    ack = wire.Ack("x", 0, "stored")
    fake_q, fake_seen = answer_all(impostor, keys.replay_insert, lambda q: wire.encode(ack, RUN))
    heard = Heard(hub.session, keys, "learner")
    token = announce_actor(actor, keys, "actor-0")
    holders = TokenHolders(actor, keys, "replay", "0")
    sender = ChunkSender(actor, keys.replay_insert, RUN, "actor-0", ack_timeout_s=1.0, max_unacked=16,
                         replay=holders, via=direct)
    try:
        assert wait_for(lambda: holders.zids(), 60), "the replay did not come up"
        assert wait_for(lambda: replies(direct, keys.replay_sample) == [] and direct.info.routers_zid(), 30)
        replay_zid = next(iter(holders.zids()))
        assert [str(z) for z in direct.info.routers_zid()] == [replay_zid]  # the insert router is the replay
        rng = np.random.default_rng(0)
        sent = 40
        for _ in range(sent):
            sender.submit(test_chunk_payload(rng, obs_size_for(Config()), k=8), 0)
        assert wait_for(lambda: sender.counters().unacked == 0, 60), sender.counters()
        c = sender.counters()
        for key in (keys.weights, keys.control, keys.episodes("actor-0")):
            impostor.put(key, b"forged")
        asked = replies(impostor, keys.replay_sample, b"forged") + replies(stranger, keys.replay_insert, b"forged")
        stranger_links = list(stranger.info.routers_zid()) + list(stranger.info.peers_zid())
    finally:
        sender.close(0.0)
        holders.close()
        token.undeclare()
        fake_q.undeclare()
        for session in (stranger, impostor, direct, actor):
            close_session(session)
        proc.terminate()
        err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 0, err[-2000:]
    assert c.acked == sent and c.rejected == 0 and c.from_strangers == 0 and fake_seen[0] == 0
    assert f"({sent} chunks stored, 0 duplicates" in err, err[-2000:]
    assert "chunks straight from the actors" in err
    assert asked == [] and stranger_links == [] and heard.forged == []
    print(f"\ninsert network: sent {c.sent}, acked {c.acked}, stored {sent}; impostor saw {fake_seen[0]} queries, "
          f"its 3 forged puts reached {len(heard.forged)}; the wrong password made {len(stranger_links)} links")


# ---- credentials -------------------------------------------------------------------------------
def test_credentials_are_private_and_bad_files_are_clear_errors(tmp_path):
    creds = make_credentials(tmp_path / "c" / "credentials.json")
    for path in (creds.path, creds.dictionary):
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert sorted(creds.passwords) == ["actor", "observer", "replay"]
    assert load_credentials(creds.path) == creds
    lines = creds.dictionary.read_text().splitlines()
    assert sorted(lines) == sorted(f"{r}:{p}" for r, p in creds.passwords.items())
    with pytest.raises(ConfigError, match="python -m common.trust make"):
        load_credentials(tmp_path / "missing.json")
    for text in ("not json", "[]", '{"passwords": {}}', '{"passwords": {"root": "x"}}', '{"passwords": {"actor": 1}}'):
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        with pytest.raises(ConfigError, match="zenoh.credentials"):
            load_credentials(bad)
    only_actor = tmp_path / "actor-only.json"
    only_actor.write_text(json.dumps({"passwords": {"actor": creds.passwords["actor"]}}))
    with pytest.raises(ConfigError, match="no password for role 'replay'"):
        load_credentials(only_actor).password("replay")
    with pytest.raises(ConfigError, match="zenoh.credentials"):
        open_run_session(ZenohConfig(run_id=RUN, connect=["tcp/127.0.0.1:1"]), "actor")


def test_make_command_writes_both_files_and_keeps_an_existing_one(tmp_path):
    def trust(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "common.trust", *args], cwd=ROOT, capture_output=True, text=True)

    assert "make" in trust("--help").stdout
    path = tmp_path / "creds.json"
    made = trust("make", str(path))
    assert made.returncode == 0, made.stderr
    assert path.is_file() and path.with_suffix(".dict").is_file() and "zenoh.credentials" in made.stdout
    first = load_credentials(path).passwords
    again = trust("make", str(path))
    assert again.returncode == 2 and "--force" in again.stderr and load_credentials(path).passwords == first
    assert trust("make", str(path), "--force").returncode == 0 and load_credentials(path).passwords != first


def test_the_learner_makes_private_credentials_and_its_router_refuses_strangers(tmp_path):
    """A real `python -m learner --no-spawn`: its run folder gets the credentials (0600); a stranger's client
    cannot open; a client with the run folder's actor password gets the run's phase from the learner."""
    endpoint, run_dir = free_loopback_endpoint(), tmp_path / "run"
    learner = subprocess.Popen(
        [sys.executable, "-m", "learner", "--no-spawn", "--stage", "static", "--run-dir", str(run_dir),
         "--run-id", RUN, "--listen", endpoint, "--max-minutes", "2"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    keys = Keys("arenaz", RUN)
    try:
        creds = run_dir / "credentials.json"
        assert wait_for(creds.is_file, 60), "the learner made no credentials"
        for path in (creds, creds.with_suffix(".dict")):
            assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
        zcfg = ZenohConfig(run_id=RUN, connect=[endpoint], credentials=str(creds), connect_timeout_s=60.0)
        actor = open_run_session(zcfg, "actor")  # waits for the router
        try:
            assert wait_for(lambda: replies(actor, keys.phase), 30), "no phase from the learner"
            learner_tokens = list(actor.liveliness().get(keys.alive_of("learner", "0"), timeout=2.0))
            assert [keys.parse_alive(str(r.ok.key_expr))[0] for r in learner_tokens] == ["learner"]
        finally:
            close_session(actor)
        with pytest.raises(ConfigError, match="Unable to connect"):
            open_session(ZenohConfig(mode="client", connect=[endpoint]))
    finally:
        learner.terminate()
        out = learner.communicate(timeout=60)[0]
    assert learner.returncode == 0, out[-3000:]


def test_the_learner_believes_only_the_replay_token_holders_batches(tmp_path):
    """With the logins off (a plain peer mesh, where anyone may answer `replay/sample`), an impostor's
    "wait" is dropped and counted; only the token holder's answers reach the prefetcher's state."""
    keys = Keys("arenaz", RUN)
    endpoint = free_loopback_endpoint()
    learner = open_session(ZenohConfig(), listen=[endpoint])
    replay, impostor = (open_session(ZenohConfig(), connect=[endpoint]) for _ in range(2))

    def wait_reply(reason: str):
        def payload(query) -> bytes:
            request = wire.decode(query.payload.to_bytes(), wire.SampleRequest, RUN)
            return wire.encode(wire.Batches(request.request_id, "wait", [], reason), RUN)
        return payload

    fake, fake_seen = answer_all(impostor, keys.replay_sample, wait_reply("impostor"))
    real, _ = answer_all(replay, keys.replay_sample, wait_reply("the replay"))
    token = replay.liveliness().declare_token(keys.alive("replay", "0", str(replay.zid())))
    prefetcher = BatchPrefetcher(learner, keys, RUN, 8, 1, 2, query_timeout_s=1.0).start()
    states = []
    try:
        assert wait_for(lambda: states.append(prefetcher.state) or prefetcher.from_strangers >= 5, 30)
        assert fake_seen[0] >= 5 and "impostor" not in " ".join(states)
        assert wait_for(lambda: prefetcher.state == "replay says wait (the replay)", 10)
        print(f"\nimpostor answering replay/sample: {fake_seen[0]} answers, {prefetcher.from_strangers} dropped")
    finally:
        prefetcher.stop()
        for entity in (fake, real, token):
            entity.undeclare()
        for s in (impostor, replay, learner):
            close_session(s)
