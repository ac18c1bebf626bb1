"""The greedy gate's stop rule on scripted greedy results: the "confirmed" rule ends a phase at the first
weights that pass a check and its confirmation, and those weights are the ones shipped; the
"consecutive" rule (the shipped models') needs passes in a row."""

from types import SimpleNamespace

import torch

from common.arena.observation import layout_for
from common.config import Config
from common.network import build_q_network
from learner.evaluator import Request, play_round
from learner.greedy_eval import GreedyResult
from learner.loop import Training
from learner.selection import CONFIRM_SEED_STRIDE, GreedyGate, SafestWeights, confirm_seed

LAYOUT = layout_for("static")


def _result(success: float, episodes: int = 200) -> GreedyResult:
    successes = round(success * episodes)
    return GreedyResult(
        stage="static", episodes=episodes, successes=successes, success_rate=successes / episodes,
        success_low=0.0, success_high=1.0, collision_rate=1 - successes / episodes, timeout_rate=0.0,
        human_violation_steps_per_episode=0.0, avoidable_human_steps_per_episode=0.0,
        robot_violation_steps_per_episode=0.0, episodes_with_human_violation=0.0, mean_return=50.0,
        mean_length=100.0, env_steps=episodes * 100, seconds=1.0,
    )


class ScriptedPolicy:
    """A training run's weights, version after version, with the greedy success each version has on
    the gate's check and on its confirmation (`confirm`, default the same). `evaluate` is the
    learner's greedy evaluation of the current version; the network holds the version number."""

    def __init__(self, check: list[float], confirm: list[float] | None = None) -> None:
        self.check = check
        self.confirm = confirm or check
        self.net = build_q_network(LAYOUT, Config().network)
        self.version = -1
        self.calls: list[tuple[str, int | None, int | None]] = []

    def train_to(self, version: int) -> None:
        self.version = version
        with torch.no_grad():
            for p in self.net.parameters():
                p.fill_(float(version))

    def evaluate(self, request: Request) -> GreedyResult:
        self.calls.append((request.reason, request.episodes, request.seed))
        success = self.confirm[self.version] if request.reason == "gate-confirm" else self.check[self.version]
        return _result(success, request.episodes or 200)


def _gate(tmp_path, rule: str = "confirmed") -> GreedyGate:
    config = Config()
    config.schedule.gate_rule = rule
    return GreedyGate(config)


def _first_stop(gate: GreedyGate, policy: ScriptedPolicy) -> int | None:
    """The version at which the gate ends the phase (one round per version), or None."""
    for version in range(len(policy.check)):
        policy.train_to(version)
        steps = gate.judge("static", policy.net.state_dict(), weights_version=version, env_steps=1000 * version)
        if play_round(steps, policy.evaluate):
            return version
    return None


def test_an_oscillating_policy_stops_at_its_first_passing_weights_and_ships_them(tmp_path):
    bound = Config().schedule.greedy_bound("static")  # 0.96
    policy = ScriptedPolicy([0.90, 0.98, 0.91, 0.99, 0.92, 0.98] * 3)
    gate = _gate(tmp_path)
    assert _first_stop(gate, policy) == 1
    assert [reason for reason, _, _ in policy.calls] == ["gate", "gate", "gate-confirm"]
    kept = gate.candidate
    assert kept.record["weights_version"] == 1 and kept.record["success_rate"] >= bound
    assert kept.record["episodes"] == 200 + Config().schedule.greedy_confirm_episodes  # check and confirmation
    policy.train_to(2)  # the network moves on; the candidate is a copy
    assert all(torch.all(w == 1.0) for w in kept.weights.values())
    # the same scripted run under the earlier rule never has two good checks in a row
    assert _first_stop(_gate(tmp_path, "consecutive"), ScriptedPolicy(policy.check)) is None


def test_a_lucky_check_is_not_enough_the_confirmation_must_pass_too(tmp_path):
    policy = ScriptedPolicy(check=[0.97, 0.98, 0.97, 0.97], confirm=[0.93, 0.95, 0.96, 0.99])
    gate = _gate(tmp_path)
    assert _first_stop(gate, policy) == 2
    assert gate.candidate.record["weights_version"] == 2
    seeds = [seed for reason, _, seed in policy.calls if reason == "gate-confirm"]
    greedy_seed = Config().schedule.greedy_seed
    # each confirmation on episodes of its own: no overlap with the checks' or another confirmation's
    assert len(set(seeds)) == 3 and all(seed - greedy_seed >= CONFIRM_SEED_STRIDE for seed in seeds)
    assert all(abs(a - b) >= CONFIRM_SEED_STRIDE for a, b in zip(seeds, seeds[1:], strict=False))
    assert confirm_seed(greedy_seed, 0) not in seeds  # the safety phase's confirmations have their own


def test_a_policy_that_never_passes_never_stops(tmp_path):
    policy = ScriptedPolicy([0.95, 0.90, 0.955, 0.80] * 10)
    gate = _gate(tmp_path)
    assert _first_stop(gate, policy) is None
    assert gate.candidate.weights is None
    assert all(reason == "gate" for reason, _, _ in policy.calls)  # no check reached the bound to confirm


def test_the_consecutive_rule_needs_passes_in_a_row_and_a_failure_restarts_the_count(tmp_path):
    gate = _gate(tmp_path, "consecutive")
    assert _first_stop(gate, ScriptedPolicy([0.97, 0.90, 0.97, 0.90, 0.97, 0.98, 0.99])) == 5
    assert gate.candidate.weights is None  # this rule ships the last weights


def test_a_new_phase_starts_without_a_candidate(tmp_path):
    gate = _gate(tmp_path)
    assert _first_stop(gate, ScriptedPolicy([0.99])) == 0
    gate.reset()
    assert gate.candidate.weights is None and gate.candidate.record is None


def test_the_run_ships_the_safest_weights_else_the_gate_candidate_else_the_last(tmp_path):
    gate = _gate(tmp_path)
    policy = ScriptedPolicy([0.90, 0.99])
    _first_stop(gate, policy)
    safest = SafestWeights(success_bound=0.92)
    run = SimpleNamespace(selection=SimpleNamespace(safest=safest), gate=gate, solved=True)
    what, kept = Training.shipped_selection(run)
    assert kept is gate.candidate and "greedy gate" in what and kept.record["weights_version"] == 1
    run.solved = False  # stopped on --max-minutes: no gate passed on the last phase, the last weights
    assert Training.shipped_selection(run) is None
    safest.consider(_result(0.95), policy.net.state_dict(), weights_version=7, env_steps=1)
    what, kept = Training.shipped_selection(run)
    assert kept is safest and "safest" in what
