"""The run's schedule as data: the phases a training run goes through, and where it stands.

A phase is a stage to play, reward values that replace the config's while it lasts, and a stop rule.
Every phase ends the same way, the paper's rule plus the greedy gate: the mean success of the last
`learner.success_window` episodes of the phase reaches `learner.success_bound` (a run on variety:
`learner.variety_success_bound`, `stop_rule`) and the greedy policy
passes the stage's gate (learner/selection.py), after at least `StopRule.min_env_steps` env steps in
the phase. The run then moves on to the next phase, or stops after the last.

The gate judges weights, not the policy of the moment (`schedule.gate_rule` "confirmed", the
default): whenever the training bound is met (at most every `schedule.greedy_recheck_s`), the
current weights are checked greedily on `schedule.greedy_episodes` seeded episodes; if they reach
the stage's greedy bound they are checked again on `schedule.greedy_confirm_episodes` fresh
episodes, and if that confirmation reaches it too the phase is done, and a run that ends there ships
exactly those weights (a copy, not whatever the network holds later). A failed check or
confirmation changes nothing: the next check judges newer weights. Why: a greedy DQN policy swings
by several points from one weight version to the next, so the earlier rule ("consecutive": the
policy must pass `schedule.greedy_passes` checks in a row, a failure restarting the count) waited
for an oscillating policy to be on the good side twice running, which made the wall time a matter
of luck (issue 19: 13.6 min for a plain static run the README timed at 6.6). Two checks of the same
weights guard against luck as well: the check that passed was picked for its luck among many, but
the confirmation's episodes are fresh (each on its own seed, sharing no episode with any check), so
it is an unbiased estimate of those weights' success, and it must reach the bound on its own.
"consecutive" stays available to reproduce the shipped models, which were trained with it.

Two schedules are built from the config, one after the other:

- the stages: `static`, `dynamic` or `semantic` alone, or the curriculum static -> dynamic ->
  semantic (one network with the semantic observation layout throughout). The replay service and
  its contents are kept across stages: older stages' transitions are pushed out first-in-first-out
  as new ones arrive, which eases the switch;
- the safety phase (`schedule.safety_env_steps` > 0, after a last stage `semantic`): the same stage
  with `schedule.safety_human_violation` per entry into a human's zone and
  `schedule.safety_human_linger` per avoidable step inside one, for at least that many more env
  steps. The agent first learns to reach goals with the paper's rewards, then to keep away from
  humans at a price the DQN notices; meanwhile the shipped weights are chosen (learner/selection.py).

The learner announces each phase to the actors as a `wire.Phase` (learner/loop.py); its seed is
`learner.seed + 17 x` the index of the phase's stage (`SEED_STRIDE`), so each stage plays its own episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common import wire
from common.arena.variety import varies_sensors, varies_world
from common.config import CURRICULUM, CURRICULUM_STAGES, Config

SEED_STRIDE = 17  # a stage's seed: learner.seed + SEED_STRIDE x its index among the run's stages


@dataclass(frozen=True)
class StopRule:
    """When a phase is done: the success bounds and the greedy gate met, after at least
    `min_env_steps` env steps of the phase (0: as soon as they are met). `success_bound` is the
    training success that asks the gate (None: `learner.success_bound`)."""

    min_env_steps: int = 0
    success_bound: float | None = None


@dataclass(frozen=True)
class Phase:
    """One phase of a run: what the actors play, and when the learner moves on.

    `stage_index` is the position of `stage` among the run's stages (the curriculum's, or 0), which
    seeds the phase; `safety` marks the safety phase (progress lines say `<stage>+safety`, the
    shipped weights are selected during it); `note` is the line printed on entering it.
    """

    stage: str
    stage_index: int
    rewards: dict[str, float] = field(default_factory=dict)
    stop: StopRule = StopRule()
    safety: bool = False
    note: str = ""

    @property
    def label(self) -> str:
        return f"{self.stage}+safety" if self.safety else self.stage


def stop_rule(config: Config, stage: str, min_env_steps: int = 0) -> StopRule:
    """The stop rule of a phase on `stage`. A run on variety (`arena.variety_*`) trains on episodes drawn
    from ranges, harder than the stage by design, so its training success sits below the paper's bound
    while its greedy policy passes the stage (docs/experiments.md, "Training on variety"): where the stage
    has a gate, which plays the stage itself, `learner.variety_success_bound` asks it instead."""
    varied = varies_world(config.arena) or varies_sensors(config.arena)
    if varied and config.schedule.greedy_bound(stage) > 0:
        return StopRule(min_env_steps, config.learner.variety_success_bound)
    return StopRule(min_env_steps)


def stage_phases(stages: list[str], config: Config) -> list[Phase]:
    """One phase per stage with the config's rewards: a single stage, or the curriculum."""
    return [Phase(stage, i, stop=stop_rule(config, stage), note=f"success bound met: moving on to stage {stage}")
            for i, stage in enumerate(stages)]


def safety_phases(config: Config, last: Phase) -> list[Phase]:
    """The safety phase after `last`, when the config asks for one and `last` plays `semantic`."""
    sc = config.schedule
    if last.stage != "semantic" or sc.safety_env_steps <= 0:
        return []
    r = config.rewards
    note = (f"success bound met on {last.stage}: safety phase, human-violation penalty "
            f"{r.human_violation:g} -> {sc.safety_human_violation:g} per entry and "
            f"{r.human_linger:g} -> {sc.safety_human_linger:g} per avoidable step inside, "
            f"for {sc.safety_env_steps} more env steps")
    return [Phase(last.stage, last.stage_index, sc.safety_rewards(), stop_rule(config, last.stage, sc.safety_env_steps),
                  safety=True, note=note)]


def build_schedule(stage: str, config: Config) -> list[Phase]:
    """The phases of a run of `stage` (one of STAGES, or "curriculum")."""
    stages = list(CURRICULUM_STAGES) if stage == CURRICULUM else [stage]
    phases = stage_phases(stages, config)
    return phases + safety_phases(config, phases[-1])


class Schedule:
    """Where a run stands in its phases: the current one, and the env steps at which each began."""

    def __init__(self, phases: list[Phase]) -> None:
        if not phases:
            raise ValueError("a schedule needs at least one phase")
        self.phases = phases
        self.index = 0
        self.starts = [0]  # env steps of the run when phase i began

    @property
    def current(self) -> Phase:
        return self.phases[self.index]

    @property
    def stages(self) -> list[str]:
        """The run's stages, in order (the curriculum's three, or one)."""
        return list(dict.fromkeys(p.stage for p in self.phases))

    @property
    def is_last(self) -> bool:
        return self.index + 1 >= len(self.phases)

    @property
    def safety_from_env_steps(self) -> int | None:
        """Env steps when the safety phase began; None before it (or without one)."""
        return next((self.starts[i] for i in range(self.index + 1) if self.phases[i].safety), None)

    def min_steps_done(self, env_steps: int) -> bool:
        """Whether the current phase has run its stop rule's minimum of env steps."""
        return env_steps - self.starts[self.index] >= self.current.stop.min_env_steps

    def advance(self, env_steps: int) -> Phase:
        """Enter the next phase at `env_steps`; returns it. Not on the last phase."""
        if self.is_last:
            raise ValueError("the last phase has no next one")
        self.index += 1
        self.starts.append(int(env_steps))
        return self.current

    def message(self, run_seed: int) -> wire.Phase:
        """The current phase as the actors are told it."""
        p = self.current
        return wire.Phase(index=self.index, stage=p.stage, rewards=dict(p.rewards),
                          seed=run_seed + SEED_STRIDE * p.stage_index)

    # ---- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Checkpoint counters: the phase and when each began; `safety_from_env_steps` (-1 = not
        reached) as earlier versions wrote it, for the model's metadata and older readers."""
        safety_from = self.safety_from_env_steps
        return {"phase_index": self.index, "phase_starts": list(self.starts),
                "safety_from_env_steps": -1 if safety_from is None else safety_from}

    def load_state_dict(self, counters: dict, env_steps: int) -> None:
        """Restore from checkpoint counters, also those of earlier versions (`stage_index` and
        `safety_from_env_steps`, written before phases were data); `env_steps` is the run's now."""
        if "phase_index" in counters:
            self.index = min(int(counters["phase_index"]), len(self.phases) - 1)
            self.starts = [int(s) for s in counters["phase_starts"]][: self.index + 1]
            return
        stage_index = int(counters.get("stage_index", 0))
        safety_from = int(counters.get("safety_from_env_steps", -1))
        wanted = [i for i, p in enumerate(self.phases)
                  if p.stage_index == stage_index and p.safety == (safety_from >= 0)]
        self.index = wanted[0] if wanted else min(stage_index, len(self.phases) - 1)
        # an earlier version did not record when a stage began; its stop rule needs no minimum
        self.starts = [0] * self.index + [safety_from if safety_from >= 0 else int(env_steps)]
