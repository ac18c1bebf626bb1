"""Counters from other processes are believed only within what the run can produce (learner/reports.py)."""

from __future__ import annotations

import dataclasses
import json
import time

import pytest

from actors.actor import build_loop
from common import wire
from common.config import Config
from learner.progress import Progress
from learner.reports import ReportBounds, ReportRefused

RUN = "reports-test"
CONFIG = Config()
BOUNDS = ReportBounds.for_config(CONFIG)
PER_S = CONFIG.actor.num_envs * CONFIG.actor.max_env_steps_per_s


def received(message):
    """`message` as the learner receives it: encoded, sent, decoded (well-formed, so only the bounds stop it)."""
    return wire.decode(wire.encode(message, RUN), type(message), RUN)


def actor_stats(actor: str, env_steps: int, steps_per_s: float = 1000.0, version: int = 0) -> wire.ActorStats:
    return received(wire.ActorStats(actor, env_steps, steps_per_s, version, 0, 0, 0, 0, 0))


def replay_stats(**fields) -> wire.ReplayStats:
    values = dict(size=500, inserted=500, sampled=1000, insert_rate=100.0, sample_rate=800.0, duplicates=0,
                  rejected=0, capacity=CONFIG.replay.capacity)
    return received(wire.ReplayStats(**{**values, **fields}))


def test_the_bounds_follow_from_the_config():
    assert BOUNDS.actor_steps_per_s == 16 * 20_000
    assert BOUNDS.actor_steps(actor_stats("a", 1000), 500, 500, 1.0, 0) == 500
    assert BOUNDS.actor_steps(actor_stats("a", 300), 500, 500, 1.0, 0) == 300  # a restart counts from 0
    assert BOUNDS.actor_steps(actor_stats("a", int(PER_S)), None, 0, 1.0, 0) == PER_S  # all one second allows
    with pytest.raises(ReportRefused, match="env_steps"):
        BOUNDS.actor_steps(actor_stats("a", int(PER_S) + 1), None, 0, 1.0, 0)
    with pytest.raises(ReportRefused, match="env_steps"):
        BOUNDS.actor_steps(actor_stats("a", 10), 5, int(PER_S), 1.0, 0)  # beyond, counted with earlier lives
    with pytest.raises(ReportRefused, match="steps_per_s"):
        BOUNDS.actor_steps(actor_stats("a", 600, steps_per_s=PER_S * 2), 500, 500, 1.0, 0)
    with pytest.raises(ReportRefused, match="weights_version"):
        BOUNDS.actor_steps(actor_stats("a", 600, version=2**62), 500, 500, 1.0, 40)


def test_attack_7_forged_env_steps_cannot_stop_a_run_on_max_env_steps(tmp_path):
    """Forged actor stats of 10^13 env steps (under a new id and under a real actor's): refused; the real
    actors' steps keep counting and the run is nowhere near its --max-env-steps."""
    progress = Progress(run_dir=tmp_path, window=3, bounds=BOUNDS)
    max_env_steps = 1_000_000
    time.sleep(0.05)  # run time passes (the bound is a rate): 50 ms leave room for 16,000 real steps
    progress.add_actor_stats(actor_stats("actor-0", 16), 0)
    forged = [actor_stats("intruder", 10**13), actor_stats("actor-0", 10**13), actor_stats("actor-1", 10**13)]
    for message in forged:
        progress.add_actor_stats(message, 0)
    time.sleep(0.05)
    progress.add_actor_stats(actor_stats("actor-0", 16 + 1600), 0)
    progress.add_actor_stats(actor_stats("actor-1", 800, version=0), 0)
    assert progress.env_steps == 16 + 1600 + 800 < max_env_steps
    assert progress.refused == {"actor_stats/env_steps": 3}
    record = progress.maybe_report(epsilon=1.0, weights_version=0, stage="static", force=True)
    progress.close()
    assert record["env_steps"] == 2416 and record["refused_reports"] == {"actor_stats/env_steps": 3}
    print(f"\nattack 7 (actor stats): sent {len(forged)} forged reports of 10^13 env steps, refused "
          f"{progress.refused['actor_stats/env_steps']}, accepted 0; env steps {progress.env_steps}")


def test_no_more_actor_ids_than_the_run_can_have():
    bounds = ReportBounds.for_config(Config.from_dict({"replay": {"max_actors": 3}}))
    progress = Progress(window=3, bounds=bounds)
    time.sleep(0.01)
    for i in range(5):
        progress.add_actor_stats(actor_stats(f"actor-{i}", 1), 0)
    assert sorted(progress.actors) == ["actor-0", "actor-1", "actor-2"]
    assert progress.refused == {"actor_stats/actors": 2}
    progress.add_actor_stats(actor_stats("actor-0", 2), 0)  # the known ones go on
    assert progress.env_steps == 4


def test_forged_weights_versions_do_not_reach_the_version_lag(tmp_path):
    progress = Progress(window=3, bounds=BOUNDS)
    progress.add_actor_stats(actor_stats("actor-0", 0, version=5), 6)
    progress.add_actor_stats(actor_stats("actor-1", 0, version=2**62), 6)
    assert progress.version_lag(6) == 1 and progress.refused == {"actor_stats/weights_version": 1}


@pytest.mark.parametrize("forged, reason", [
    (dict(size=10**15, inserted=10**15), "size"),
    (dict(size=600, inserted=500), "size"),
    (dict(capacity=10**12), "capacity"),
    (dict(sampled=10**15), "sampled"),
    (dict(inserted=400, size=400), "decreased"),
    (dict(insert_rate=1e30), "insert_rate"),
    (dict(sample_rate=1e300), "sample_rate"),
])
def test_a_forged_replay_stats_does_not_reach_the_metrics(tmp_path, forged, reason):
    progress = Progress(run_dir=tmp_path, window=3, bounds=BOUNDS)
    progress.add_replay_stats(replay_stats())
    progress.add_replay_stats(replay_stats(**forged))
    progress.add_replay_stats(replay_stats(size=700, inserted=700, sampled=1200))  # the real replay goes on
    progress.maybe_report(epsilon=1.0, weights_version=0, stage="static", force=True)
    progress.close()
    record = json.loads((tmp_path / "metrics.jsonl").read_text().splitlines()[-1])
    assert record["replay"]["size"] == 700 and record["replay"]["inserted"] == 700
    assert record["refused_reports"] == {f"replay_stats/{reason}": 1}


def real_episodes(config: Config, steps: int, until=None) -> list[wire.EpisodeResult]:
    """The episodes an actor of `config` finishes in `steps` vector steps of random play, or (with
    `until`) in as many as it takes for `until(episodes)` to hold, at most `steps` (deterministic: seed 0)."""
    loop = build_loop(config, "actor-0", 0)
    episodes: list[wire.EpisodeResult] = []
    for _ in range(steps):
        episodes += [received(r) for r in loop.step()[1]]
        if until is not None and until(episodes):
            break
    return episodes


def test_real_episodes_are_believed_and_forged_ones_are_not(tmp_path):
    config = Config()
    config.arena = dataclasses.replace(config.arena, stage="semantic", timeout_s=5.0)  # timeouts as well
    config.actor = dataclasses.replace(config.actor, num_envs=8)
    config.rewards = dataclasses.replace(config.rewards, **config.schedule.safety_rewards())
    def varied(episodes) -> bool:  # enough episodes, a timeout and a human violation among them
        return len(episodes) >= 8 and any(e.timeout for e in episodes) and any(e.human_violations for e in episodes)

    episodes = real_episodes(config.validate(), 2000, until=varied)
    assert varied(episodes)
    progress = Progress(run_dir=tmp_path, window=3, bounds=ReportBounds.for_config(config))
    for e in episodes:
        progress.add_episode(e, 0)
    assert progress.episodes == len(episodes) and not progress.refused
    real = episodes[0]
    forged = {
        "length": dataclasses.replace(real, length=10**9),
        "env": dataclasses.replace(real, env=99),
        "events": dataclasses.replace(real, collisions=real.length + 1),
        "return": dataclasses.replace(real, episode_return=1e300),
        "weights_version": dataclasses.replace(real, weights_version=2**62),
    }
    for e in forged.values():
        progress.add_episode(received(e), 0)
    progress.close()
    assert progress.episodes == len(episodes)
    assert progress.refused == {f"episode/{reason}": 1 for reason in forged}
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == len(episodes)


def test_metrics_name_the_dueling_heads_and_with_prioritized_replay_its_priority_counters(tmp_path):
    progress = Progress(run_dir=tmp_path, window=3, bounds=BOUNDS, dueling=True, prioritized=True)
    progress.add_replay_stats(replay_stats(priorities_applied=900, priorities_stale=12))
    progress.add_replay_stats(replay_stats(priorities_applied=800, priorities_stale=12))  # went backwards
    record = progress.maybe_report(epsilon=1.0, weights_version=0, stage="static", force=True)
    progress.close()
    assert progress.refused == {"replay_stats/decreased": 1}
    line = json.loads((tmp_path / "metrics.jsonl").read_text().splitlines()[-1])
    assert line == record and line["dueling"] is True
    assert line["replay"]["priorities_applied"] == 900 and line["replay"]["priorities_stale"] == 12
    plain = Progress(window=3, bounds=BOUNDS)  # uniform replay: no priority counters to show
    plain.add_replay_stats(replay_stats(priorities_applied=5))
    assert "priorities_applied" not in plain.replay
    assert plain.maybe_report(epsilon=1.0, weights_version=0, stage="static", force=True)["dueling"] is False
