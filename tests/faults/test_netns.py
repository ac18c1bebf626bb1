"""Many machines by configuration alone: learner + replay in one network namespace, the actors in another.

The test makes two namespaces joined by a veth pair (10.66.0.1 <-> 10.66.0.2, addresses that exist only
inside them), starts `python -m learner --no-spawn` and `python -m replay` in the first (listening on its
veth address, which needs `zenoh.listen_beyond_loopback=true`) and two `python -m actors` in the second
(`--connect tcp/10.66.0.1:PORT`), trains for a bounded number of updates and checks that the actors act
with weight versions that advance. Needs root and `ip` (iproute2), as CI has; the namespaces are removed
in a finally. The processes log in with the run's credentials, made before and handed over as a
multi-machine run's are (`--credentials`). A second check: over TLS on loopback (`tls/127.0.0.1:PORT`,
certificates made here with openssl) `python -m replay` logs in to the run's router (the test, as the
learner) and acknowledges its chunks; a client whose certificate another CA signed cannot connect, even
with the run's credentials.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess

import numpy as np
import pytest

from actors.sender import ChunkSender
from common.config import Config, ConfigError, ZenohConfig
from common.holders import TokenHolders
from common.keys import Keys
from common.transport import close_session, open_run_session
from common.trust import make_credentials
from learner.progress import read_jsonl
from replay.service import obs_size_for
from tests.faults.harness import (
    SMALL,
    Proc,
    announce_actor,
    free_loopback_endpoint,
    make_certs,
    module,
    stop_all,
    test_chunk_payload,
    wait_for,
)
from tests.helpers import wait_idle

HUB_IP, ACTOR_IP, PORT = "10.66.0.1", "10.66.0.2", 7461


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.mark.timeout(150)
def test_learner_and_actors_in_two_network_namespaces(tmp_path):
    assert shutil.which("ip"), "this test needs `ip` (apt-get install -y iproute2)"
    assert os.geteuid() == 0, "this test makes network namespaces and must run as root (as CI does)"
    tag = secrets.token_hex(2)
    hub_ns, actor_ns = f"az6hub{tag}", f"az6act{tag}"
    run, run_dir = "faults-netns", tmp_path / "run"
    hub_ep = f"tcp/{HUB_IP}:{PORT}"
    procs: list[Proc] = []
    made: list[str] = []
    try:
        for ns in (hub_ns, actor_ns):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("link", "add", f"veh{tag}", "netns", hub_ns, "type", "veth", "peer", "name", f"vea{tag}", "netns", actor_ns)
        _ip("-n", hub_ns, "addr", "add", f"{HUB_IP}/24", "dev", f"veh{tag}")
        _ip("-n", actor_ns, "addr", "add", f"{ACTOR_IP}/24", "dev", f"vea{tag}")
        _ip("-n", hub_ns, "link", "set", f"veh{tag}", "up")
        _ip("-n", actor_ns, "link", "set", f"vea{tag}", "up")

        creds = make_credentials(run_dir / "credentials.json").path
        common = ["--run-id", run, "--credentials", str(creds), *SMALL, "--set", "replay.capacity=20000",
                  "--set", "zenoh.shared_memory=false"]
        beyond = ["--set", "zenoh.listen_beyond_loopback=true"]
        in_hub, in_actors = ["ip", "netns", "exec", hub_ns], ["ip", "netns", "exec", actor_ns]
        procs.append(Proc.start("learner", module(
            "learner", "--no-spawn", "--stage", "static", "--run-dir", str(run_dir), "--listen", hub_ep,
            "--max-env-steps", "2000000", *common, *beyond), tmp_path, prefix=in_hub))
        procs.append(Proc.start("replay", module(
            "replay", "--run-dir", str(run_dir), "--connect", hub_ep, *common), tmp_path, prefix=in_hub))
        for i in range(2):
            procs.append(Proc.start(f"actor-{i}", module(
                "actors", "--actor-index", str(i), "--num-actors", "2", "--seed", str(i), "--connect", hub_ep,
                *common), tmp_path, prefix=in_actors))

        def versions():
            records = read_jsonl(run_dir / "metrics.jsonl")
            return records[-1]["actor_versions"] if records else {}

        wait_for(lambda: len(v := versions()) == 2 and min(v.values()) >= 3, 120,
                 "both actors (other namespace) acting with weights v3+", procs)
        records = read_jsonl(run_dir / "metrics.jsonl")
        print(f"\nnetns: {records[-1]['updates']} updates, actor versions {records[-1]['actor_versions']}, "
              f"replay size {records[-1]['replay'].get('size')}")
        assert records[-1]["updates"] > 0
        for p in procs:
            assert p.stop() == 0, p.tail()
    finally:
        stop_all(procs)
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.mark.timeout(90)
def test_replay_over_tls_accepts_only_peers_of_its_ca(tmp_path):
    good, rogue = make_certs(tmp_path / "certs", "runca"), make_certs(tmp_path / "certs", "rogueca")
    run, keys = "faults-tls", Keys("arenaz", "faults-tls")
    tls_ep = free_loopback_endpoint().replace("tcp/", "tls/")
    creds = make_credentials(tmp_path / "run" / "credentials.json").path

    def tls_settings(c):
        return {"tls_root_ca": str(c["ca"]), "tls_certificate": str(c["cert"]), "tls_private_key": str(c["key"])}

    zcfg = ZenohConfig(run_id=run, connect=[tls_ep], credentials=str(creds), **tls_settings(good))
    hub = open_run_session(zcfg, "learner", listen=[tls_ep], connect=[])
    replay = Proc.start("replay", module(
        "replay", "--run-id", run, "--run-dir", str(tmp_path / "run"), "--connect", tls_ep, "--credentials", str(creds),
        *[x for k, v in tls_settings(good).items() for x in ("--set", f"zenoh.{k}={v}")],
        "--set", "replay.capacity=2000"), tmp_path)
    obs_size = obs_size_for(Config())
    rng = np.random.default_rng(0)
    holders = TokenHolders(hub, keys, "replay", "0")
    try:
        wait_for(holders.zids, 30, "the replay's token over TLS", [replay])
        token = announce_actor(hub, keys, "tls-tester")
        sender = ChunkSender(hub, keys.replay_insert, run, "tls-tester", ack_timeout_s=1.0, replay=holders)
        for _ in range(5):
            sender.submit(test_chunk_payload(rng, obs_size), 0)
        assert wait_idle(sender, 20), sender.counters()
        assert sender.counters().acked == 5 and sender.counters().rejected == 0
        sender.close(0.0)
        token.undeclare()
        rogue_cfg = ZenohConfig(run_id=run, connect=[tls_ep], credentials=str(creds), connect_timeout_s=2.0,
                                **tls_settings(rogue))
        with pytest.raises(ConfigError, match="Unable to connect"):
            open_run_session(rogue_cfg, "actor")
        assert replay.alive()
        assert replay.stop() == 0, replay.tail()
    finally:
        stop_all([replay])
        holders.close()
        close_session(hub)
    print("\ntls: 5 chunks acked over tls/ with the run's CA; a client with the other CA's certificate could not "
          "connect, even with the run's credentials")
