"""Judging the greedy policy during training: the gate every phase must pass, and the shipped weights.

The gate. The paper stops when the mean success of the last 100 training episodes reaches its bound;
training episodes explore, and a greedy DQN policy swings by several points between weight versions.
So when the training bound is met, the greedy policy (epsilon 0) must also reach the stage's bound
(`schedule.greedy_bound_<stage>`, 0 = no gate) on `schedule.greedy_episodes` seeded episodes, in
`schedule.greedy_passes` consecutive checks at least `schedule.greedy_recheck_s` apart (`GreedyGate`).

The shipped weights. On `semantic` the greedy policy's time near humans swings a lot from one weight
version to the next at about the same success, so during the safety phase the learner evaluates its
weights every `schedule.safety_select_every_s` and keeps the version with the fewest human-violation
steps per episode among those whose success reaches the stage's greedy bound (`SafetySelection`,
keeping its candidate in `SafestWeights`): a validation set, as an early-stopping learner keeps its
best epoch. The count is heavy-tailed, so the best of many short screens is mostly luck: a version is
first screened on `schedule.safety_select_episodes` (`schedule.greedy_seed`) and, only when the
screen beats the kept candidate, confirmed on `schedule.safety_confirm_episodes` more
(`schedule.greedy_seed + 1`); the kept candidate is judged by both together (`combine_results`).
The measurements behind this: docs/experiments.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict

import torch

from common.config import Config
from common.stats import wilson_interval
from learner.greedy_eval import GreedyMonitor, GreedyResult

# evaluate(reason, episodes=None, seed=None): a greedy evaluation of the learner's current weights
Evaluate = Callable[..., GreedyResult]


def combine_results(first: GreedyResult, second: GreedyResult) -> GreedyResult:
    """One result for the episodes of both (same stage): counts add, rates and means weigh by episodes."""
    n = first.episodes + second.episodes
    successes = first.successes + second.successes
    low, high = wilson_interval(successes, n)

    def mean(field: str) -> float:
        return (getattr(first, field) * first.episodes + getattr(second, field) * second.episodes) / n

    return GreedyResult(
        stage=first.stage, episodes=n, successes=successes, success_rate=successes / n, success_low=low,
        success_high=high, collision_rate=mean("collision_rate"), timeout_rate=mean("timeout_rate"),
        human_violation_steps_per_episode=mean("human_violation_steps_per_episode"),
        avoidable_human_steps_per_episode=mean("avoidable_human_steps_per_episode"),
        robot_violation_steps_per_episode=mean("robot_violation_steps_per_episode"),
        episodes_with_human_violation=mean("episodes_with_human_violation"), mean_return=mean("mean_return"),
        mean_length=mean("mean_length"), env_steps=first.env_steps + second.env_steps,
        seconds=first.seconds + second.seconds,
    )


class GreedyGate:
    """Counts consecutive greedy checks that reach the stage's bound; see the module docstring."""

    def __init__(self, config: Config, monitor: GreedyMonitor) -> None:
        self.schedule = config.schedule
        self.monitor = monitor
        self.passes = 0

    def passed(self, stage: str, evaluate: Evaluate) -> bool:
        """The training bound is met: does the greedy policy also reach `stage`'s greedy bound?"""
        bound = self.schedule.greedy_bound(stage)
        if bound <= 0:
            return True
        if not self.monitor.gate_due():
            return False
        if evaluate("gate").success_rate >= bound:
            self.passes += 1
        else:
            self.passes = 0
        return self.passes >= self.schedule.greedy_passes

    def reset(self) -> None:
        """A new phase: its checks start from none passed."""
        self.passes = 0


class SafestWeights:
    """The best candidate so far: its weights (CPU copies) and the evaluation that chose it."""

    def __init__(self, success_bound: float) -> None:
        self.success_bound = success_bound
        self.weights: dict[str, torch.Tensor] | None = None
        self.record: dict | None = None

    def qualifies(self, result: GreedyResult) -> bool:
        return not result.error and result.success_rate >= self.success_bound

    def better(self, result: GreedyResult) -> bool:
        """Whether `result` beats the kept candidate: it qualifies and has fewer human-zone steps."""
        if not self.qualifies(result):
            return False
        return self.record is None or result.human_violation_steps_per_episode < self.record[
            "human_violation_steps_per_episode"]

    def consider(self, result: GreedyResult, net: torch.nn.Module, **where) -> bool:
        """Keep `net`'s weights if `result` is better; `where` (env_steps, updates, ...) goes into the record."""
        if not self.better(result):
            return False
        self.weights = {k: v.detach().to("cpu", copy=True) for k, v in net.state_dict().items()}
        evaluation = asdict(result)
        evaluation.pop("env_steps")  # the evaluation's own steps; `where` carries the run's
        evaluation.pop("seconds")
        self.record = {**evaluation, **where}
        return True

    def state_dict(self) -> dict | None:
        """For checkpoints (None: nothing kept yet), so a resumed run keeps its candidate."""
        if self.weights is None:
            return None
        return {"weights": self.weights, "record": self.record}

    def load_state_dict(self, state: dict | None) -> None:
        if not state:
            self.weights = self.record = None
            return
        self.weights = dict(state["weights"])
        self.record = dict(state["record"])


class SafetySelection:
    """Screens, confirms and keeps the safest weights during the safety phase (module docstring)."""

    def __init__(self, config: Config) -> None:
        self.schedule = config.schedule
        self.safest = SafestWeights(config.schedule.greedy_bound("semantic"))
        self.last_s = -float("inf")  # learner time of the last screen

    def due(self, elapsed_s: float) -> bool:
        every = self.schedule.safety_select_every_s
        return every > 0 and elapsed_s - self.last_s >= every

    def select(self, evaluate: Evaluate, net: torch.nn.Module, *, elapsed_s: float, **where) -> None:
        """Screen the current weights; confirm and keep them if they beat the kept candidate."""
        sc = self.schedule
        self.last_s = elapsed_s
        result = evaluate("safety-select", sc.safety_select_episodes)
        if not self.safest.better(result):  # only a screen that beats the kept version is worth confirming
            return
        seeds = [sc.greedy_seed]
        if sc.safety_confirm_episodes > 0:
            seeds.append(sc.greedy_seed + 1)
            result = combine_results(result, evaluate("safety-confirm", sc.safety_confirm_episodes, seeds[-1]))
        if self.safest.consider(result, net, **where, time_s=round(elapsed_s, 3), seeds=seeds):
            print(f"safest weights so far: v{where['weights_version']}, human-zone steps/episode "
                  f"{result.human_violation_steps_per_episode:.2f} at {result.success_rate:.1%} success", flush=True)
