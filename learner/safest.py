"""The safest weights of a semantic run's safety phase: what the learner ships instead of the last ones.

A greedy DQN policy swings from one weight version to the next, and on `semantic` the human-zone
time swings most: measured on three runs' last checkpoints (1000 greedy episodes each, 0.5 M env
steps apart), 7.9 / 12.9 / 13.0, 7.5 / 14.5 / 11.0 and 9.5 / 14.6 / 8.7 steps per episode within
0.7 m of the human, at 93-95 % success throughout. So during the safety phase the learner
evaluates its weights every `learner.safety_select_every_s` and keeps the version with the fewest
human-violation steps per episode among those whose success reaches the stage's greedy bound: a
validation set, as an early-stopping learner keeps its best epoch. The figures the README reports
come from other seeds.

The count is heavy-tailed (an episode stuck beside the human adds hundreds of steps; over 2000
episodes its standard deviation is 26-38 steps), so 500 episodes judge a version to about +-1.5
steps, and the best of twenty such screens is mostly luck: one version chosen at 7.4 had 10.2 on
4000 other episodes. A version is therefore first screened on `learner.safety_select_episodes`
(`learner.greedy_seed`) and, only when the screen beats the kept candidate, confirmed on
`learner.safety_confirm_episodes` more (`learner.greedy_seed + 1`); the kept candidate is judged by
both together.
"""

from __future__ import annotations

from dataclasses import asdict

import torch

from learner.greedy_eval import GreedyResult


class SafestWeights:
    """The best candidate so far: its weights (CPU copies) and the evaluation that chose it."""

    def __init__(self, success_bound: float) -> None:
        self.success_bound = success_bound
        self.weights: dict[str, torch.Tensor] | None = None
        self.record: dict | None = None

    def qualifies(self, result: GreedyResult) -> bool:
        return result.success_rate >= self.success_bound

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
