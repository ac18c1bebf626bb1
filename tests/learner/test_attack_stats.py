"""The issue's attack 7 against a real run: forged actor stats (10^13 env steps) and a forged replay/stats
put while `python -m learner` trains with its replay and actors. A stranger without the run's
credentials cannot even open a session (tests/test_trust_auth.py), so the forger here is the worst case
left: a peer logged in with the actor password. Its replay/stats never reach the learner (only the
replay role may put them); its actor stats do, and are refused by their bounds. The run stops on its
--max-env-steps only once its real actors made them; the forged numbers never reach metrics.jsonl."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from common import wire
from common.keys import Keys
from common.transport import free_loopback_endpoint
from tests.faults.harness import connected_session, wait_for

RUN = "attack7"
REPO = Path(__file__).resolve().parents[2]
MAX_ENV_STEPS = 6000
SMALL_RUN = [
    "--stage", "static", "--num-actors", "2", "--max-env-steps", str(MAX_ENV_STEPS),
    "--set", "replay.capacity=20000", "--set", "actor.num_envs=4", "--set", "network.hidden=[32,32]",
]  # fmt: skip


@pytest.mark.timeout(300)
def test_attack_7_forged_stats_neither_stop_a_real_run_nor_reach_its_metrics(tmp_path):
    endpoint = free_loopback_endpoint()
    keys = Keys("arenaz", RUN)
    run_dir = tmp_path / "run"
    learner = subprocess.Popen([sys.executable, "-m", "learner", *SMALL_RUN, "--run-dir", str(run_dir),
                                "--listen", endpoint, "--run-id", RUN], cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    credentials = run_dir / "credentials.json"
    wait_for(credentials.is_file, 60, "the run's credentials")
    forged = [
        (keys.actor_stats("actor-0"), wire.ActorStats("actor-0", 10**13, 1e6, 0, 0, 0, 0, 0, 0)),
        (keys.actor_stats("intruder"), wire.ActorStats("intruder", 10**13, 10.0, 0, 0, 0, 0, 0, 0)),
        (keys.replay_stats, wire.ReplayStats(size=10**15, inserted=10**15, sampled=0, insert_rate=1e30,
                                             sample_rate=0.0, duplicates=0, rejected=0, capacity=20000)),
    ]
    sent = 0
    try:
        with connected_session(endpoint, credentials=credentials, role="actor", run_id=RUN) as insider:
            while learner.poll() is None:
                for key, message in forged:
                    insider.put(key, wire.encode(message, RUN))
                    sent += 1
                try:
                    learner.wait(0.2)  # a put every 0.2 s per forged key until the run ends
                except subprocess.TimeoutExpired:
                    pass
    finally:
        if learner.poll() is None:
            learner.kill()
        output = learner.communicate(timeout=60)[0]
    assert learner.returncode == 0, output[-3000:]
    assert f"--max-env-steps {MAX_ENV_STEPS} reached" in output, output[-3000:]
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    last = records[-1]
    assert MAX_ENV_STEPS <= last["env_steps"] < 10 * MAX_ENV_STEPS  # the real actors' steps, not 10^13
    assert all(r["replay"].get("size", 0) <= 20000 for r in records)
    assert "intruder" not in last["actor_versions"]
    refused = last["refused_reports"]
    assert refused.get("actor_stats/env_steps", 0) + refused.get("actor_stats/steps_per_s", 0) > 0
    assert refused.get("replay_stats/size", 0) == 0  # the access control stopped them before the learner
    print(f"\nattack 7 (real run): sent {sent} forged stats (10^13 env steps; replay size 10^15): refused "
          f"{sum(refused.values())} {refused}, accepted 0; the run stopped at {last['env_steps']} real env steps")
