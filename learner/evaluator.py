"""The evaluator: the learner's greedy evaluations, on its own thread or in a child process.

A greedy evaluation (`learner.greedy_eval.evaluate_greedy`) of 200 to 2,000 episodes takes seconds to
tens of seconds. Played on the learner's thread (`learner.evaluator = "inline"`, the default) the
updates wait for it. With `"process"`, one spawned child plays them, one at a time, on a copy of the
weights taken when they were asked for, and the learner trains on meanwhile. The child runs at
`learner.evaluator_niceness` (the actors' level by default), so an evaluation takes its CPU from the
actors, not from the updates. That pays only where a core is free (a GPU learner, more cores than
processes); what each costs on the 2-core VM: docs/experiments.md, "The evaluator".

What asks for evaluations are *rounds*: generators that yield `Request`s, receive each request's
`GreedyResult`, and return a verdict (learner/selection.py: the gate's check and confirmation, the
safety phase's screen and confirmation; `periodic_round`: the learning curve's check). Every request
of a round plays the weights the round started with, so a check and its confirmation judge the same
weights. At most one round of each kind runs at a time; the gate's requests go first, then the
safety phase's, then the learning curve's (`KINDS`). `play_round` drives a round in this thread
instead, for tests and tools.

Each evaluation is one line of `<run_dir>/greedy.jsonl`, dated by when its weights were taken (the
run's time, env steps, updates and weights version then). Weights that cannot be played (NaN or
infinity in them) end the evaluation, not the run: a `GreedyResult.failed` that passes no bound.

Inline, `start` plays the whole round before it returns. The child reads its pipe until the learner
closes it, so it ends with the learner however that ends.
A child that dies is started again and plays the request it was playing; one that keeps dying, or an
evaluation that raises, stops the run (`fail`) with the reason: without evaluations no gate can pass.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import time
import traceback
from collections.abc import Callable, Generator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.arena.observation import ObservationLayout
from common.arena.variety import without_variety
from common.config import Config
from common.policy import Policy
from learner.greedy_eval import GreedyResult, evaluate_greedy
from learner.progress import json_line

log = logging.getLogger("learner")

KINDS = ("gate", "selection", "periodic")  # the kinds of rounds, first served first
MAX_RESTARTS = 3  # child deaths the run survives; the next one stops it


@dataclass(frozen=True)
class Request:
    """One greedy evaluation a round asks for: its reason (in greedy.jsonl), its episodes and seed
    (None: `schedule.greedy_episodes` and `schedule.greedy_seed`)."""

    reason: str
    episodes: int | None = None
    seed: int | None = None


# a round: yields Requests, is sent each one's GreedyResult, returns its verdict
Steps = Generator[Request, GreedyResult, Any]


def play_round(steps: Steps, evaluate: Callable[[Request], GreedyResult]) -> Any:
    """Drive a round in this thread, each request answered by `evaluate`; returns its verdict."""
    try:
        request = next(steps)
        while True:
            request = steps.send(evaluate(request))
    except StopIteration as stop:
        return stop.value


def periodic_round() -> Steps:
    """The learning curve's check: one evaluation, no verdict."""
    yield Request("periodic")


def play(policy: Policy, config: Config, weights: dict[str, np.ndarray], version: int, stage: str,
         episodes: int | None, seed: int | None) -> GreedyResult:
    """One greedy evaluation of `weights` on `stage` (what the evaluator does for each request)."""
    sc = config.schedule
    try:
        policy.load_weights(weights, version)
    except ValueError as e:
        return GreedyResult.failed(stage, str(e))
    config = Config.from_dict(config.to_dict())
    config.arena = without_variety(config.arena)  # judged on the stage, not on the training draws
    config.arena.stage = stage
    return evaluate_greedy(policy, config, episodes or sc.greedy_episodes, sc.greedy_seed if seed is None else seed)


def _serve(conn, config_dict: dict, layout: ObservationLayout) -> None:
    """The child: plays each (weights, version, stage, episodes, seed) it reads; ends at end of file."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the learner's to handle; it closes the pipe
    config = Config.from_dict(config_dict)
    os.nice(config.learner.evaluator_niceness)
    torch.set_num_threads(1)
    policy = Policy(layout, config.network)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        try:
            conn.send(("result", play(policy, config, **job)))
        except Exception:  # a bug: reported to the learner, which stops the run with it
            conn.send(("error", traceback.format_exc()))


@dataclass
class Round:
    """A round being played: its steps, the weights it judges and when they were taken."""

    kind: str
    steps: Steps
    weights: dict[str, np.ndarray]
    version: int
    stage: str
    when: dict  # time_s, env_steps, updates: the run's when the weights were taken
    on_done: Callable[[Any], None] | None
    request: Request | None = None  # the request it waits for
    sent: bool = False  # whether that request is with the child
    asked: float = 0.0  # when it asked for it (monotonic)


class Evaluator:
    """Plays the learner's evaluation rounds, inline or in a child process (module docstring); `poll` in
    the loop takes the child's answers."""

    def __init__(self, config: Config, layout: ObservationLayout, run_dir, fail: Callable[[str], None]) -> None:
        self.config = config
        self.layout = layout
        self.path = Path(run_dir) / "greedy.jsonl"
        self.fail = fail
        self.rounds: dict[str, Round] = {}
        self.last_check = -float("inf")
        self.last_periodic = time.monotonic()
        self.restarts = 0
        self.process = None
        self.conn = None
        self.inline = config.learner.evaluator == "inline"
        self.policy = Policy(layout, config.network) if self.inline else None  # the one inline rounds play

    # ---- when ---------------------------------------------------------------------------------
    def periodic_due(self) -> bool:
        """Time for a learning-curve check (`schedule.greedy_every_s`) and none running."""
        every = self.config.schedule.greedy_every_s
        if every > 0 and "periodic" not in self.rounds and time.monotonic() - self.last_periodic >= every:
            self.last_periodic = time.monotonic()
            return True
        return False

    def gate_due(self) -> bool:
        """Time for a gate check (`schedule.greedy_recheck_s` since the last) and none running."""
        if "gate" not in self.rounds and time.monotonic() - self.last_check >= self.config.schedule.greedy_recheck_s:
            self.last_check = time.monotonic()
            return True
        return False

    def running(self, kind: str) -> bool:
        return kind in self.rounds

    # ---- rounds -------------------------------------------------------------------------------
    def start(self, kind: str, steps: Steps, weights: dict[str, np.ndarray], version: int, stage: str,
              on_done: Callable[[Any], None] | None = None, **when) -> None:
        """Play round `steps` on `weights` (a copy, `common.network.state_to_arrays`, that the round may
        keep); `on_done(verdict)` when it returns (at once if it asks for nothing). `when`: time_s,
        env_steps, updates."""
        if kind not in KINDS:
            raise ValueError(f"round kind must be one of {KINDS}, got {kind!r}")
        if kind in self.rounds:
            raise RuntimeError(f"a {kind} round is already running")
        played = Round(kind, steps, weights, version, stage, when, on_done)
        self.rounds[kind] = played
        self._advance(played, None)
        if self.inline:
            while kind in self.rounds:  # the round, played here to its end
                result = play(self.policy, self.config, weights, version, stage, played.request.episodes,
                              played.request.seed)
                self._record(played, result)
                self._advance(played, result)
            return
        self._dispatch()

    def poll(self) -> None:
        """Take the child's answer, if one came, and hand the child the next request."""
        if self.conn is not None and any(r.sent for r in self.rounds.values()):
            try:
                answer = self.conn.recv() if self.conn.poll() else None
            except (EOFError, OSError):
                self._child_died()
                return
            if answer is not None:
                self._answered(*answer)
        self._dispatch()

    def _answered(self, what: str, payload) -> None:
        played = next(r for r in self.rounds.values() if r.sent)
        if what == "error":
            self.fail(f"a greedy evaluation ({played.request.reason}) failed in the evaluator:\n{payload}")
            return
        played.sent = False
        self._record(played, payload)
        self._advance(played, payload)

    def _advance(self, played: Round, result: GreedyResult | None) -> None:
        """The round's next request, or its end."""
        try:
            played.request = next(played.steps) if result is None else played.steps.send(result)
            played.asked = time.monotonic()
        except StopIteration as stop:
            del self.rounds[played.kind]
            if played.on_done is not None:
                played.on_done(stop.value)

    def _dispatch(self) -> None:
        """Hand the child the first waiting request, unless it is playing one."""
        if not self.rounds or any(r.sent for r in self.rounds.values()):
            return
        played = min(self.rounds.values(), key=lambda r: KINDS.index(r.kind))
        if self.process is None:
            self._start_child()
        self.conn.send({"weights": played.weights, "version": played.version, "stage": played.stage,
                        "episodes": played.request.episodes, "seed": played.request.seed})
        played.sent = True

    # ---- the child ----------------------------------------------------------------------------
    def _start_child(self) -> None:
        ctx = multiprocessing.get_context("spawn")  # never fork a process that has a zenoh session open
        self.conn, child_end = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child_end, self.config.to_dict(), self.layout),
                                   name="arenaz-evaluator", daemon=True)
        self.process.start()
        child_end.close()  # so that the child's death reads as end of file here

    def _child_died(self) -> None:
        self.process.join(timeout=5)
        code = self.process.exitcode
        self._drop_child()
        self.restarts += 1
        if self.restarts > MAX_RESTARTS:
            self.fail(f"the greedy evaluator process died {self.restarts} times (last exit code {code}); "
                      f"the run cannot judge its weights without it")
            return
        log.warning("the greedy evaluator process died (exit code %s); starting it again (%d of %d)", code,
                    self.restarts, MAX_RESTARTS)
        for played in self.rounds.values():
            played.sent = False  # its request is played again by the new child
        self._dispatch()

    def _drop_child(self) -> None:
        if self.conn is not None:
            self.conn.close()
        if self.process is not None and self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout=5)
        self.conn = self.process = None

    def close(self) -> None:
        """Stop the child; rounds still running are dropped."""
        self.rounds.clear()
        self._drop_child()

    # ---- the record ---------------------------------------------------------------------------
    def _record(self, played: Round, result: GreedyResult) -> None:
        request = played.request
        seed = self.config.schedule.greedy_seed if request.seed is None else request.seed
        evaluation = asdict(result)
        evaluation["evaluation_env_steps"] = evaluation.pop("env_steps")
        del evaluation["metrics"]  # the learner's evaluations record no trajectories (social_metrics off)
        record = {**evaluation, "time_s": round(played.when.get("time_s", 0.0), 3),
                  "env_steps": played.when.get("env_steps", 0), "updates": played.when.get("updates", 0),
                  "weights_version": played.version, "reason": request.reason, "seed": seed,
                  "wall_s": round(time.monotonic() - played.asked, 3)}
        with open(self.path, "a") as f:
            f.write(json_line(record))
        if result.error:
            log.error("greedy evaluation (%s) of weights v%d failed, counted as no success: %s", request.reason,
                      played.version, result.error)
            return
        print(f"greedy evaluation ({request.reason}) of v{played.version}: {played.stage} success "
              f"{result.successes}/{result.episodes} = {result.success_rate:.1%}, collisions "
              f"{result.collision_rate:.1%}, timeouts {result.timeout_rate:.1%}, human-zone steps/episode "
              f"{result.human_violation_steps_per_episode:.2f} ({result.avoidable_human_steps_per_episode:.2f} "
              f"avoidable; {result.seconds:.1f} s)", flush=True)
