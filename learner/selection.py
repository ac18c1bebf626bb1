"""Judging the greedy policy during training: the gate every phase must pass, and the shipped weights.

The gate. The paper stops when the mean success of the last 100 training episodes reaches its bound;
training episodes explore, and a greedy DQN policy swings by several points between weight versions.
So when the training bound is met, the greedy policy (epsilon 0) must also reach the stage's bound
(`schedule.greedy_bound_<stage>`, 0 = no gate) on `schedule.greedy_episodes` seeded episodes
(`schedule.greedy_seed`), checked at most every `schedule.greedy_recheck_s` (`GreedyGate`). The rule
that turns checks into a stop is `schedule.gate_rule`, stated with its reasons in learner/schedule.py
(one place): with "confirmed" (the default), a check that reaches the bound is confirmed on the same
weights on `schedule.greedy_confirm_episodes` episodes of a fresh seed (`confirm_seed`), and the
weights that pass both are kept (`GreedyGate.candidate`, a `KeptWeights`) to be shipped; with
"consecutive" (the shipped models'), `schedule.greedy_passes` checks must pass in a row.

The shipped weights. On `semantic` the greedy policy's time near humans swings a lot from one weight
version to the next at about the same success, so during the safety phase the learner evaluates its
weights every `schedule.safety_select_every_s` and keeps the version with the fewest human-violation
steps per episode among those whose success reaches the stage's greedy bound (`SafetySelection`,
keeping its candidate in `SafestWeights`): a validation set, as an early-stopping learner keeps its
best epoch. The count is heavy-tailed, so the best of many short screens is mostly luck: a version is
first screened on `schedule.safety_select_episodes` (`schedule.greedy_seed`) and, only when the
screen beats the kept candidate, confirmed on `schedule.safety_confirm_episodes` more
(`confirm_seed(schedule.greedy_seed, 0)`); the kept candidate is judged by both together (`combine_results`).
The measurements behind this: docs/experiments.md.

Both are rounds of evaluations (`GreedyGate.judge`, `SafetySelection.screen`): generators that ask
for the evaluations of one copy of the weights and return a verdict. The evaluator
(learner/evaluator.py) plays them, on the learner's thread or in its child process.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict

import numpy as np
import torch

from common.config import Config
from common.stats import wilson_interval
from learner.evaluator import Request, Steps
from learner.greedy_eval import GreedyResult

Weights = Mapping[str, np.ndarray | torch.Tensor]  # a network's state, as a round holds it

# Seeds this far apart share no episode: `evaluate_greedy`'s env i plays from `seed + i`, with fewer envs
# than this (a confirmation on `seed + 1` would replay nine tenths of the check's episodes, shifted by one env)
CONFIRM_SEED_STRIDE = 1000


def confirm_seed(greedy_seed: int, k: int) -> int:
    """The seed of confirmation `k` (0: the safety phase's; 1, 2, ...: the gate's, one each): episodes
    shared with no check and no other confirmation."""
    return greedy_seed + CONFIRM_SEED_STRIDE * (k + 1)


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


class KeptWeights:
    """Weights chosen by a greedy evaluation: CPU copies, and the record of the evaluation that chose them."""

    def __init__(self) -> None:
        self.weights: dict[str, torch.Tensor] | None = None
        self.record: dict | None = None

    def keep(self, result: GreedyResult, weights: Weights, **where) -> None:
        """Copy `weights` (a state dict, or its arrays); `where` (env_steps, updates, weights_version, ...)
        goes into the record."""
        self.weights = {k: torch.as_tensor(v).detach().to("cpu").clone() for k, v in weights.items()}
        evaluation = asdict(result)
        evaluation.pop("env_steps")  # the evaluation's own steps; `where` carries the run's
        evaluation.pop("seconds")
        self.record = {**evaluation, **where}

    def clear(self) -> None:
        self.weights = self.record = None

    def state_dict(self) -> dict | None:
        """For checkpoints (None: nothing kept yet), so a resumed run keeps its candidate."""
        if self.weights is None:
            return None
        return {"weights": self.weights, "record": self.record}

    def load_state_dict(self, state: dict | None) -> None:
        if not state:
            self.clear()
            return
        self.weights = dict(state["weights"])
        self.record = dict(state["record"])


class GreedyGate:
    """Turns greedy checks into a phase's stop (`schedule.gate_rule`); see the module docstring."""

    def __init__(self, config: Config) -> None:
        self.schedule = config.schedule
        self.passes = 0  # "consecutive": checks in a row that reached the bound
        # "confirmed": confirmations run so far, each on its own seed (a resumed run counts from 0 again)
        self.confirmations = 0
        self.candidate = KeptWeights()  # "confirmed": the weights that passed, once the phase is done

    def needed(self, stage: str) -> bool:
        """Whether `stage` has a gate (a bound above 0); without one, the training bound ends the phase."""
        return self.schedule.greedy_bound(stage) > 0

    def judge(self, stage: str, weights: Weights, **where) -> Steps:
        """The training bound is met: does the greedy policy with `weights` also pass `stage`'s gate?
        A round (learner/evaluator.py) whose verdict says so; the weights that pass become the candidate,
        `where` going into its record."""
        bound = self.schedule.greedy_bound(stage)
        check = yield Request("gate")
        if self.schedule.gate_rule == "consecutive":
            self.passes = self.passes + 1 if reaches(check, bound) else 0
            return self.passes >= self.schedule.greedy_passes
        if not reaches(check, bound):
            return False
        seed = confirm_seed(self.schedule.greedy_seed, 1 + self.confirmations)
        self.confirmations += 1
        confirmation = yield Request("gate-confirm", self.schedule.greedy_confirm_episodes, seed)
        if not reaches(confirmation, bound):
            return False
        self.candidate.keep(combine_results(check, confirmation), weights, **where,
                            seeds=[self.schedule.greedy_seed, seed])
        return True

    def reset(self) -> None:
        """A new phase: its checks start from none passed, with no candidate."""
        self.passes = 0
        self.candidate.clear()


def reaches(result: GreedyResult, bound: float) -> bool:
    """Whether a greedy evaluation reaches a success bound (one that could not run reaches none)."""
    return not result.error and result.success_rate >= bound


class SafestWeights(KeptWeights):
    """The safest candidate so far: its weights and the evaluation that chose it."""

    def __init__(self, success_bound: float) -> None:
        super().__init__()
        self.success_bound = success_bound

    def qualifies(self, result: GreedyResult) -> bool:
        return reaches(result, self.success_bound)

    def better(self, result: GreedyResult) -> bool:
        """Whether `result` beats the kept candidate: it qualifies and has fewer human-zone steps."""
        if not self.qualifies(result):
            return False
        return self.record is None or result.human_violation_steps_per_episode < self.record[
            "human_violation_steps_per_episode"]

    def consider(self, result: GreedyResult, weights: Weights, **where) -> bool:
        """Keep `weights` if `result` is better; `where` (env_steps, updates, ...) goes into the record."""
        if not self.better(result):
            return False
        self.keep(result, weights, **where)
        return True


class SafetySelection:
    """Screens, confirms and keeps the safest weights during the safety phase (module docstring)."""

    def __init__(self, config: Config) -> None:
        self.schedule = config.schedule
        self.safest = SafestWeights(config.schedule.greedy_bound("semantic"))
        self.last_s = -float("inf")  # learner time of the last screen

    def due(self, elapsed_s: float) -> bool:
        every = self.schedule.safety_select_every_s
        return every > 0 and elapsed_s - self.last_s >= every

    def screen(self, weights: Weights, *, elapsed_s: float, **where) -> Steps:
        """Screen `weights`; confirm and keep them if they beat the kept candidate (a round,
        learner/evaluator.py, whose verdict is whether they were kept)."""
        sc = self.schedule
        self.last_s = elapsed_s
        result = yield Request("safety-select", sc.safety_select_episodes)
        if not self.safest.better(result):  # only a screen that beats the kept version is worth confirming
            return False
        seeds = [sc.greedy_seed]
        if sc.safety_confirm_episodes > 0:
            seeds.append(confirm_seed(sc.greedy_seed, 0))
            result = combine_results(result, (yield Request("safety-confirm", sc.safety_confirm_episodes, seeds[-1])))
        if not self.safest.consider(result, weights, **where, time_s=round(elapsed_s, 3), seeds=seeds):
            return False
        print(f"safest weights so far: v{where['weights_version']}, human-zone steps/episode "
              f"{result.human_violation_steps_per_episode:.2f} at {result.success_rate:.1%} success", flush=True)
        return True
