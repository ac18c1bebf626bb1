"""What other processes report, believed only within what a run can physically produce.

The actors report their env steps (`wire.ActorStats`) and the replay service its counters
(`wire.ReplayStats`). The learner sums the env steps into the run's own (they stop a run on
`learner.max_env_steps` and drive epsilon) and logs both to metrics.jsonl, so a forged report could
stop a run or fill its metrics with absurd numbers. `ReportBounds` holds what a run of the config
can produce, with S = `actor.max_env_steps_per_s` (per env, well above any machine's simulation
speed: docs/benchmarks.md measures about 1,700) and E = `actor.num_envs`:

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

A report beyond them raises `ReportRefused` (a reason word); the caller counts and logs it and
keeps what it believed before.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from common.config import Config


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

    @classmethod
    def for_config(cls, config: Config) -> ReportBounds:
        ac, rc = config.actor, config.replay
        return cls(actor_steps_per_s=ac.num_envs * ac.max_env_steps_per_s, max_actors=rc.max_actors,
                   replay_capacity=rc.capacity, samples_per_insert=rc.samples_per_insert,
                   sample_tolerance=rc.samples_per_insert_tolerance)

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
        if previous is not None and (stats.inserted < previous.inserted or stats.sampled < previous.sampled):
            raise ReportRefused("decreased", "replay counters went backwards")
        max_insert_rate = self.max_actors * self.actor_steps_per_s
        if stats.insert_rate > max_insert_rate:
            raise ReportRefused("insert_rate", f"{stats.insert_rate:g} inserted/s, at most {max_insert_rate:g}")
        max_sample_rate = max(1.0, self.samples_per_insert) * max_insert_rate + self.sample_tolerance
        if stats.sample_rate > max_sample_rate:
            raise ReportRefused("sample_rate", f"{stats.sample_rate:g} sampled/s, at most {max_sample_rate:g}")
