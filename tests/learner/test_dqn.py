"""The DQN update: targets on a hand-computed case, the loss, and the target sync period."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from learner.dqn import DQNLearner, TensorBatch, compute_targets

GAMMA = 0.99


def test_double_dqn_target_uses_online_argmax_and_target_value():
    q_next_online = torch.tensor([[1.0, 3.0], [2.0, 0.0], [0.0, 1.0]])
    q_next_target = torch.tensor([[5.0, 4.0], [7.0, 9.0], [2.0, 6.0]])
    reward = torch.tensor([1.0, 2.0, -0.5])
    # 2-step discount, a terminal transition (0), and a transition cut to 1 step by the episode end
    discount = torch.tensor([GAMMA**2, 0.0, GAMMA])
    y = compute_targets(q_next_online, q_next_target, reward, discount, double=True)
    # online argmax: [1, 0, 1] -> target values [4, 7, 6]
    expected = torch.tensor([1.0 + GAMMA**2 * 4.0, 2.0, -0.5 + GAMMA * 6.0])
    torch.testing.assert_close(y, expected)


def test_plain_dqn_target_uses_max_of_target_network():
    q_next_online = torch.tensor([[1.0, 3.0], [2.0, 0.0], [0.0, 1.0]])
    q_next_target = torch.tensor([[5.0, 4.0], [7.0, 9.0], [2.0, 6.0]])
    reward = torch.tensor([1.0, 2.0, -0.5])
    discount = torch.tensor([GAMMA**2, 0.0, GAMMA])
    y = compute_targets(q_next_online, q_next_target, reward, discount, double=False)
    expected = torch.tensor([1.0 + GAMMA**2 * 5.0, 2.0, -0.5 + GAMMA * 6.0])
    torch.testing.assert_close(y, expected)


def test_terminal_transition_target_is_reward_only_whatever_the_next_values():
    huge = torch.full((1, 7), 1e6)
    y = compute_targets(huge, huge, torch.tensor([-100.0]), torch.tensor([0.0]), double=True)
    assert y.item() == -100.0


def _fixed_linear(weight: list[list[float]]) -> nn.Linear:
    layer = nn.Linear(len(weight[0]), len(weight), bias=False)
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(weight))
    return layer


def _batch(obs, action, reward, discount, next_obs) -> TensorBatch:
    return TensorBatch(
        obs=torch.tensor(obs, dtype=torch.float32),
        action=torch.tensor(action, dtype=torch.int64),
        reward=torch.tensor(reward, dtype=torch.float32),
        discount=torch.tensor(discount, dtype=torch.float32),
        next_obs=torch.tensor(next_obs, dtype=torch.float32),
    )


def test_first_update_loss_matches_hand_computation():
    # Q(s) = W s with W = [[1, 0], [0, 2]]; the target net starts as a copy.
    weight = [[1.0, 0.0], [0.0, 2.0]]
    learner = DQNLearner(_fixed_linear(weight), _fixed_linear(weight), lr=1e-3, grad_clip=0.0, double_dqn=True)
    batch = _batch(
        obs=[[1.0, 1.0], [2.0, 0.0]],
        action=[1, 0],
        reward=[1.0, -1.0],
        discount=[GAMMA**2, 0.0],
        next_obs=[[3.0, 1.0], [0.0, 5.0]],
    )
    # Q(s, a): [2, 2]. Next Q: [[3, 2], [0, 10]] -> argmax [0, 1]; target values [3, 10]
    # y = [1 + 0.9801 * 3, -1 + 0] = [3.9403, -1]; loss = mean((2 - 3.9403)^2, (2 + 1)^2)
    expected_loss = ((2.0 - (1.0 + GAMMA**2 * 3.0)) ** 2 + 3.0**2) / 2
    metrics = learner.update(batch)
    assert np.isclose(metrics["losses/td_loss"], expected_loss, rtol=1e-5)
    assert np.isclose(metrics["losses/mean_q"], 2.0)
    assert learner.updates == 1


def test_updates_fit_a_fixed_target():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 16), nn.ReLU(), nn.Linear(16, 2))
    target = nn.Sequential(nn.Linear(3, 16), nn.ReLU(), nn.Linear(16, 2))
    learner = DQNLearner(net, target, lr=1e-2, loss="huber")
    # terminal transitions: the regression target is the reward itself
    batch = _batch(
        obs=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        action=[0, 1, 0],
        reward=[1.0, -2.0, 3.0],
        discount=[0.0, 0.0, 0.0],
        next_obs=[[0.0, 0.0, 0.0]] * 3,
    )
    first = learner.update(batch)["losses/td_loss"]
    for _ in range(300):
        last = learner.update(batch)["losses/td_loss"]
    assert last < 1e-3 < first


def test_target_network_syncs_exactly_every_2000_updates():
    torch.manual_seed(0)
    learner = DQNLearner(nn.Linear(2, 2), nn.Linear(2, 2), lr=1e-3, target_sync_steps=2000)
    batch = _batch(obs=[[1.0, 2.0]], action=[1], reward=[1.0], discount=[GAMMA], next_obs=[[0.5, 0.5]])

    def target_equals_online() -> bool:
        pairs = zip(learner.net.parameters(), learner.target_net.parameters(), strict=True)
        return all(torch.equal(a, b) for a, b in pairs)

    assert target_equals_online()  # initial copy
    synced_at = []
    for _ in range(4001):
        learner.update(batch)
        if target_equals_online():
            synced_at.append(learner.updates)
    assert synced_at == [2000, 4000]
    assert learner.target_syncs == 2


def test_tensor_batch_from_numpy_arrays():
    class WireBatch:  # the numpy fields of common.wire.Batch
        obs = np.zeros((4, 3), np.float32)
        action = np.arange(4, dtype=np.int64)
        reward = np.ones(4, np.float32)
        discount = np.full(4, GAMMA, np.float32)
        next_obs = np.ones((4, 3), np.float32)

    batch = TensorBatch.from_arrays(WireBatch())
    assert batch.obs.shape == (4, 3) and batch.action.dtype == torch.int64
    assert batch.discount.dtype == torch.float32


def test_averaged_network_is_the_polyak_average_of_the_online_weights():
    torch.manual_seed(0)
    learner = DQNLearner(nn.Linear(2, 2), nn.Linear(2, 2), lr=1e-2, average_tau=0.25)
    batch = _batch(obs=[[1.0, 2.0]], action=[1], reward=[1.0], discount=[GAMMA], next_obs=[[0.5, 0.5]])
    expected = [p.detach().clone() for p in learner.net.parameters()]
    for _ in range(5):
        learner.update(batch)
        expected = [e + 0.25 * (p.detach() - e) for e, p in zip(expected, learner.net.parameters(), strict=True)]
    for avg, e in zip(learner.policy_net.parameters(), expected, strict=True):
        assert torch.allclose(avg, e, atol=1e-6)
    assert learner.policy_net is learner.average_net
    restored = DQNLearner(nn.Linear(2, 2), nn.Linear(2, 2), average_tau=0.25)
    restored.load_state_dict(learner.state_dict())
    for a, b in zip(restored.policy_net.parameters(), learner.policy_net.parameters(), strict=True):
        assert torch.equal(a, b)
    plain = DQNLearner(nn.Linear(2, 2), nn.Linear(2, 2))
    assert plain.policy_net is plain.net
