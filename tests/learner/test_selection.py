"""The safety phase's choice of shipped weights: fewest human-zone steps among those good enough."""

import dataclasses

import pytest
import torch

from common.arena.observation import layout_for
from common.config import Config
from common.network import build_q_network
from learner.greedy_eval import GreedyResult
from learner.selection import SafestWeights, combine_results


def _result(success: float, zone_steps: float) -> GreedyResult:
    return GreedyResult(
        stage="semantic", episodes=100, successes=int(success * 100), success_rate=success, success_low=0.0,
        success_high=1.0, collision_rate=1 - success, timeout_rate=0.0,
        human_violation_steps_per_episode=zone_steps,
        avoidable_human_steps_per_episode=zone_steps / 2, robot_violation_steps_per_episode=0.0,
        episodes_with_human_violation=0.1, mean_return=50.0, mean_length=100.0, env_steps=10_000, seconds=1.0,
    )


def _net(fill: float) -> dict[str, torch.Tensor]:
    """The weights of a network whose every parameter is `fill`, as a round holds them."""
    net = build_q_network(layout_for("semantic"), Config().network)
    with torch.no_grad():
        for p in net.parameters():
            p.fill_(fill)
    return net.state_dict()


def test_keeps_the_fewest_zone_steps_among_versions_that_reach_the_bound():
    safest = SafestWeights(success_bound=0.92)
    assert not safest.consider(_result(0.91, 1.0), _net(1.0), weights_version=1)  # too few successes
    assert safest.weights is None and safest.state_dict() is None
    assert safest.consider(_result(0.93, 9.0), _net(2.0), weights_version=2)
    assert not safest.consider(_result(0.99, 9.0), _net(3.0), weights_version=3)  # a tie keeps the first
    assert not safest.consider(_result(0.80, 2.0), _net(4.0), weights_version=4)
    assert safest.consider(_result(0.92, 6.5), _net(5.0), weights_version=5)
    assert not safest.consider(_result(0.95, 7.0), _net(6.0), weights_version=6)
    assert safest.record["weights_version"] == 5
    assert safest.record["human_violation_steps_per_episode"] == 6.5
    assert all(torch.all(w == 5.0) for w in safest.weights.values())


def test_kept_weights_are_a_copy_and_survive_a_checkpoint(tmp_path):
    safest = SafestWeights(success_bound=0.5)
    weights = _net(1.0)
    safest.consider(_result(0.9, 3.0), weights, env_steps=123, weights_version=7)
    with torch.no_grad():  # training goes on in the same network
        for w in weights.values():
            w.fill_(-1.0)
    assert all(torch.all(w == 1.0) for w in safest.weights.values())
    torch.save({"safest": safest.state_dict()}, tmp_path / "ckpt.pt")
    restored = SafestWeights(success_bound=0.5)
    restored.load_state_dict(torch.load(tmp_path / "ckpt.pt", weights_only=True)["safest"])
    assert restored.record == safest.record and restored.record["env_steps"] == 123
    shipped = build_q_network(layout_for("semantic"), Config().network)
    shipped.load_state_dict(restored.weights)
    assert all(torch.all(p == 1.0) for p in shipped.parameters())
    # the env steps are the run's (given), not the evaluation's own 10_000
    assert "seconds" not in restored.record
    restored.load_state_dict(None)
    assert restored.weights is None and restored.record is None


def test_two_evaluations_combine_by_their_episodes():
    first = _result(0.90, 6.0)
    second = dataclasses.replace(_result(0.95, 10.0), episodes=300, successes=285)
    both = combine_results(first, second)
    assert both.episodes == 400 and both.successes == 375
    assert both.success_rate == pytest.approx(375 / 400)
    assert both.human_violation_steps_per_episode == pytest.approx((100 * 6.0 + 300 * 10.0) / 400)
    assert both.env_steps == 20_000 and both.success_low < both.success_rate < both.success_high
    # a screen that would not beat the kept candidate is not worth confirming
    safest = SafestWeights(success_bound=0.9)
    safest.consider(both, _net(1.0))
    assert not safest.better(_result(0.99, 9.5)) and safest.better(_result(0.91, 8.0))
