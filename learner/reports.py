"""What other processes report, believed only within what a run can physically produce.

The actors report their env steps (`wire.ActorStats`) and episodes (`wire.EpisodeResult`), the
replay service its counters (`wire.ReplayStats`). The learner sums the env steps into the run's own
(they stop a run on `learner.max_env_steps` and drive epsilon) and logs all of it to metrics.jsonl
and episodes.jsonl, so a forged report could stop a run or fill its records with absurd numbers.
`ReportBounds` holds what a run of the config can produce, with S = `actor.max_env_steps_per_s`
(per env, well above any machine's simulation speed: docs/benchmarks.md measures about 1,700) and
E = `actor.num_envs`:

| report                      | bound                                                            |
|-----------------------------|------------------------------------------------------------------|
| an actor's env steps        | what the run counts of one actor id is at most E x S x the       |
|                             | seconds since the learner started (a restarted actor's count     |
|                             | starts again from 0; reports drained late in a burst still fit)  |
| actor ids                   | at most `replay.max_actors` (the replay stores no more)          |
| an actor's steps per second | at most E x S                                                    |
| an actor's weights version  | at most the learner's latest broadcast                           |
| replay capacity             | `replay.capacity`                                                |
| replay size                 | at most the capacity and at most the transitions inserted        |
| replay inserted, sampled    | never decrease (the storage keeps them across restarts)          |
| replay sampled              | at most samples_per_insert x inserted + tolerance (its limiter)  |
| replay insert rate          | at most `replay.max_actors` x E x S                              |
| replay sample rate          | at most max(1, samples_per_insert) x that + tolerance            |
| an episode's length         | 1 .. the steps of `arena.timeout_s`                              |
| an episode's env            | below E                                                          |
| an episode's event counts   | collisions, violations: at most its length                      |
| an episode's return         | L - 1 shaping steps and an ending one of the run's reward tables |
|                             | (`common.arena.rewards.step_reward_bounds`), L its length        |
| an episode's weights version| at most the learner's latest broadcast                           |

A report beyond them raises `ReportRefused` (a reason word); the caller counts and logs it and
keeps what it believed before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from common.arena.rewards import reward_tables, step_reward_bounds
from common.config import Config

RETURN_TOLERANCE = 1e-4  # relative slack of the episode return bounds (rewards summed in float32)


class ReportRefused(ValueError):
    """A report no process of the run can have sent; ``reason`` names the value, e.g. "env_steps"."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class ReportBounds:
    """The bounds of the module docstring's table for one run."""

    actor_steps_per_s: float  # E x S: the most env steps one actor process makes per second
    max_actors: int
    replay_capacity: int
    samples_per_insert: float
    sample_tolerance: float
    num_envs: int
    max_episode_steps: int
    shaping: tuple[float, float]  # (least, largest) reward of a step that does not end an episode
    ending: tuple[float, float]  # the same of the step that ends one

    @classmethod
    def for_config(cls, config: Config) -> ReportBounds:
        ac, rc, arena = config.actor, config.replay, config.arena
        tables = reward_tables(config)
        shaping = [step_reward_bounds(t, terminal=False) for t in tables]
        ending = [step_reward_bounds(t, terminal=True) for t in tables]
        return cls(actor_steps_per_s=ac.num_envs * ac.max_env_steps_per_s, max_actors=rc.max_actors,
                   replay_capacity=rc.capacity, samples_per_insert=rc.samples_per_insert,
                   sample_tolerance=rc.samples_per_insert_tolerance, num_envs=ac.num_envs,
                   max_episode_steps=max(1, round(arena.timeout_s / arena.dt)),  # as common/arena/vector.py
                   shaping=(min(b[0] for b in shaping), max(b[1] for b in shaping)),
                   ending=(min(b[0] for b in ending), max(b[1] for b in ending)))

    def new_actor(self, known: int) -> None:
        """Raise ReportRefused when an actor id beyond the `known` ones cannot exist."""
        if known >= self.max_actors:
            raise ReportRefused("actors", f"{known} actors report already, at most {self.max_actors} exist "
                                          f"(replay.max_actors)")

    def actor_steps(self, stats: Any, last_steps: int | None, counted: int, seconds: float,
                    latest_version: int) -> int:
        """The env steps `stats` (a `wire.ActorStats`) adds to the run: its count minus the actor's last
        believed one (`last_steps`, None before its first), or all of it after a restart. `counted`: what
        the run counted of this actor so far, in the `seconds` since the learner started."""
        if stats.steps_per_s > self.actor_steps_per_s:
            raise ReportRefused("steps_per_s", f"{stats.actor} claims {stats.steps_per_s:g} env steps/s, at most "
                                               f"{self.actor_steps_per_s:g} are possible")
        if stats.weights_version > latest_version:
            raise ReportRefused("weights_version", f"{stats.actor} acts with version {stats.weights_version}, "
                                                   f"the learner has published up to {latest_version}")
        restarted = last_steps is None or stats.env_steps < last_steps
        added = stats.env_steps if restarted else stats.env_steps - last_steps
        possible = self.actor_steps_per_s * max(0.0, seconds)
        if counted + added > possible:
            raise ReportRefused("env_steps", f"{stats.actor} claims {counted + added} env steps in {seconds:.1f} s, "
                                             f"at most {possible:.0f} are possible")
        return added

    def check_replay(self, stats: Any, previous: Any | None) -> None:
        """Raise ReportRefused unless `stats` (a `wire.ReplayStats`) is possible, after `previous` (the last
        believed one, or None)."""
        if stats.capacity != self.replay_capacity:
            raise ReportRefused("capacity", f"replay capacity {stats.capacity}, this run's is {self.replay_capacity}")
        if stats.size > min(stats.capacity, stats.inserted):
            raise ReportRefused("size", f"replay size {stats.size} exceeds its capacity or the {stats.inserted} "
                                        f"transitions inserted")
        if self.samples_per_insert > 0 and stats.sampled > self.samples_per_insert * stats.inserted \
                + self.sample_tolerance:
            raise ReportRefused("sampled", f"{stats.sampled} sampled of {stats.inserted} inserted is beyond the "
                                           f"replay's sample-to-insert limit")
        if previous is not None and (stats.inserted < previous.inserted or stats.sampled < previous.sampled
                                     or stats.priorities_applied < previous.priorities_applied
                                     or stats.priorities_stale < previous.priorities_stale):
            raise ReportRefused("decreased", "replay counters went backwards")
        max_insert_rate = self.max_actors * self.actor_steps_per_s
        if stats.insert_rate > max_insert_rate:
            raise ReportRefused("insert_rate", f"{stats.insert_rate:g} inserted/s, at most {max_insert_rate:g}")
        max_sample_rate = max(1.0, self.samples_per_insert) * max_insert_rate + self.sample_tolerance
        if stats.sample_rate > max_sample_rate:
            raise ReportRefused("sample_rate", f"{stats.sample_rate:g} sampled/s, at most {max_sample_rate:g}")

    def check_episode(self, result: Any, latest_version: int) -> None:
        """Raise ReportRefused unless `result` (a `wire.EpisodeResult`) is an episode the run can play."""
        n = result.length
        if not 1 <= n <= self.max_episode_steps:
            raise ReportRefused("length", f"episode of {n} steps; 1..{self.max_episode_steps} are possible")
        if result.env >= self.num_envs:
            raise ReportRefused("env", f"env {result.env} of an actor with {self.num_envs}")
        if max(result.collisions, result.human_violations, result.robot_violations) > n:
            raise ReportRefused("events", f"more collisions or violations than the {n} steps of the episode")
        if result.weights_version > latest_version:
            raise ReportRefused("weights_version", f"played with version {result.weights_version}, the "
                                                   f"learner has published up to {latest_version}")
        low = (n - 1) * self.shaping[0] + self.ending[0]
        high = (n - 1) * self.shaping[1] + self.ending[1]
        slack = RETURN_TOLERANCE * max(1.0, abs(low), abs(high))
        if not low - slack <= result.episode_return <= high + slack or not math.isfinite(result.episode_return):
            raise ReportRefused("return", f"return {result.episode_return:g} in {n} steps; the reward tables "
                                          f"allow [{low:g}, {high:g}]")
