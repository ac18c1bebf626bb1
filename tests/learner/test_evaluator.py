"""The evaluator plays the learner's rounds of greedy evaluations in a real child process
(`learner.evaluator = "process"`): each round on the weights it started with, the gate's first, a dead
child replaced, a failing evaluation reported; or inline, each round to its end when it starts."""

from __future__ import annotations

import json
import os
import signal

import pytest
import torch

from common.arena.observation import layout_for
from common.config import Config
from common.network import build_q_network, state_to_arrays
from common.policy import Policy
from learner import evaluator as evaluator_module
from learner.evaluator import Evaluator, Request, periodic_round
from learner.selection import GreedyGate, SafetySelection
from tests.helpers import wait_for

LAYOUT = layout_for("static")


def _config(where: str = "process") -> Config:
    config = Config()
    config.learner.evaluator = where
    config.schedule.greedy_episodes = 3
    config.schedule.safety_select_episodes = 2
    config.arena.stage = "static"
    return config


def _weights(fill: float = 0.5) -> dict:
    """Weights whose every parameter is `fill`: all actions tie, argmax takes the first (forward), and
    each episode ends soon at a wall."""
    net = build_q_network(LAYOUT, Config().network)
    with torch.no_grad():
        for p in net.parameters():
            p.fill_(fill)
    return state_to_arrays(net)


def _records(tmp_path) -> list[dict]:
    path = tmp_path / "greedy.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


@pytest.fixture
def evaluator(tmp_path):
    failures: list[str] = []
    ev = Evaluator(_config(), LAYOUT, tmp_path, fail=failures.append)
    ev.failures = failures
    yield ev
    ev.close()


def _until(evaluator: Evaluator, cond, timeout: float = 90.0) -> bool:
    """Poll the evaluator (as the learner's loop does) until `cond()`."""
    return wait_for(lambda: evaluator.poll() or cond(), timeout)


def test_rounds_play_their_own_weights_the_gate_first(evaluator, tmp_path):
    config = evaluator.config
    verdicts: dict[str, object] = {}
    evaluator.start("periodic", periodic_round(), _weights(), 1, "static", lambda v: verdicts.update(periodic=v),
                    time_s=1.0, env_steps=10, updates=1)
    assert evaluator.running("periodic") and not evaluator.periodic_due()  # one of each kind at a time
    with pytest.raises(RuntimeError, match="already running"):
        evaluator.start("periodic", periodic_round(), _weights(), 1, "static")
    selection = SafetySelection(config)
    weights = _weights(0.25)
    evaluator.start("selection", selection.screen(weights, elapsed_s=2.0, weights_version=2, env_steps=20,
                                                  updates=2), weights, 2, "static",
                    lambda v: verdicts.update(selection=v), time_s=2.0, env_steps=20, updates=2)
    gate = GreedyGate(config)
    weights = _weights()
    evaluator.start("gate", gate.judge("static", weights), weights, 3, "static", lambda v: verdicts.update(gate=v),
                    time_s=3.0, env_steps=30, updates=3)
    assert _until(evaluator, lambda: len(verdicts) == 3)
    assert not evaluator.failures and not evaluator.rounds
    # the child yields the CPU as the actors do (learner.evaluator_niceness above the learner's nice level)
    assert os.getpriority(os.PRIO_PROCESS, evaluator.process.pid) == min(
        19, os.getpriority(os.PRIO_PROCESS, 0) + config.learner.evaluator_niceness)
    records = _records(tmp_path)
    # the periodic check was with the child already; of the two waiting, the gate's went first
    assert [r["reason"] for r in records] == ["periodic", "gate", "safety-select"]
    assert [r["weights_version"] for r in records] == [1, 3, 2]  # dated by the weights each round started with
    assert [r["env_steps"] for r in records] == [10, 30, 20] and [r["episodes"] for r in records] == [3, 3, 2]
    # untrained weights reach neither bound: no verdict passes, nothing is kept
    assert verdicts == {"periodic": None, "selection": False, "gate": False}
    assert gate.candidate.weights is None and selection.safest.weights is None


def test_a_dead_child_is_replaced_and_one_that_keeps_dying_stops_the_run(evaluator, tmp_path, monkeypatch):
    monkeypatch.setattr(evaluator_module, "MAX_RESTARTS", 1)
    done = []
    evaluator.start("periodic", periodic_round(), _weights(), 5, "static", done.append)
    first = evaluator.process
    os.kill(first.pid, signal.SIGKILL)  # with its request, played or not yet
    assert _until(evaluator, lambda: done)
    assert evaluator.restarts == 1 and evaluator.process is not first and not evaluator.failures
    assert [r["weights_version"] for r in _records(tmp_path)] == [5]  # played once, by the new child
    evaluator.start("periodic", periodic_round(), _weights(), 6, "static", done.append)
    os.kill(evaluator.process.pid, signal.SIGKILL)
    assert _until(evaluator, lambda: evaluator.failures)
    assert "died 2 times" in evaluator.failures[0]


def test_an_evaluation_that_raises_stops_the_run_with_its_traceback(evaluator):
    def bad_round():
        yield Request("periodic", episodes=-1)  # evaluate_greedy refuses it: a bug in whatever asked

    evaluator.start("periodic", bad_round(), _weights(), 7, "static")
    assert _until(evaluator, lambda: evaluator.failures)
    assert "failed in the evaluator" in evaluator.failures[0] and "episodes must be >= 1" in evaluator.failures[0]


def test_the_child_ends_when_the_learner_goes(evaluator):
    done = []
    evaluator.start("periodic", periodic_round(), _weights(), 8, "static", done.append)
    assert _until(evaluator, lambda: done)
    process = evaluator.process
    evaluator.conn.close()  # what the learner's death does to its end of the pipe
    process.join(timeout=60)
    assert process.exitcode == 0
    evaluator.conn = None
    evaluator.close()
    assert evaluator.process is None


def test_a_round_that_asks_for_nothing_ends_at_once(evaluator):
    def nothing():
        return True
        yield  # a generator that returns before asking

    verdicts = []
    evaluator.start("gate", nothing(), _weights(), 9, "static", verdicts.append)
    assert verdicts == [True] and not evaluator.rounds and evaluator.process is None  # no child started for it
    with pytest.raises(ValueError, match="round kind"):
        evaluator.start("other", periodic_round(), _weights(), 9, "static")


def test_inline_rounds_are_played_to_their_end_when_they_start(tmp_path):
    config = _config("inline")
    evaluator = Evaluator(config, LAYOUT, tmp_path, fail=pytest.fail)
    verdicts = []
    gate = GreedyGate(config)
    weights = _weights()
    evaluator.start("periodic", periodic_round(), _weights(), 1, "static", verdicts.append, env_steps=10)
    evaluator.start("gate", gate.judge("static", weights), weights, 2, "static", verdicts.append, env_steps=20)
    assert verdicts == [None, False] and not evaluator.rounds and evaluator.process is None
    assert [(r["reason"], r["weights_version"], r["env_steps"]) for r in _records(tmp_path)] == [
        ("periodic", 1, 10), ("gate", 2, 20)]
    child = Evaluator(_config(), LAYOUT, tmp_path / "child", fail=pytest.fail)
    (tmp_path / "child").mkdir()
    try:  # the child plays the same episodes
        child.start("periodic", periodic_round(), _weights(), 1, "static", verdicts.append, env_steps=10)
        assert _until(child, lambda: len(verdicts) == 3)
    finally:
        child.close()
    here, there = _records(tmp_path)[0], _records(tmp_path / "child")[0]
    assert {k: v for k, v in here.items() if k not in ("seconds", "wall_s")} == {
        k: v for k, v in there.items() if k not in ("seconds", "wall_s")}


def test_an_evaluation_plays_the_stage_without_the_training_variety():
    """The gate judges the stage: a run trained on variety is evaluated on the stage's base setting."""
    from common.config import apply_overrides

    plain = _config("inline")
    varied = apply_overrides(_config("inline"), ["arena.variety_num_static_obstacles=[14, 16]",
                                                 'arena.variety_noise=["high"]']).validate()
    weights = _weights(0.5)
    first = evaluator_module.play(Policy(LAYOUT, plain.network), plain, weights, 1, "static", 6, 3)
    second = evaluator_module.play(Policy(LAYOUT, varied.network), varied, weights, 1, "static", 6, 3)
    assert first.episodes == second.episodes == 6
    assert (first.successes, first.mean_return, first.mean_length) == (
        second.successes, second.mean_return, second.mean_length)
