"""The prioritized DQN update: the TD loss weighted by the batch's importance-sampling weights, the new
|TD| priorities it keeps, and batches with their insert positions and weights from the wire."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from common.wire import Batch
from learner.dqn import DQNLearner, TensorBatch
from tests.learner.test_dqn import GAMMA, _batch, _fixed_linear

WEIGHT = [[1.0, 0.0], [0.0, 2.0]]


def hand_batch(weight=None) -> TensorBatch:
    """test_dqn's hand-computed case: Q(s, a) = [2, 2], y = [1 + gamma^2 3, -1]."""
    batch = _batch(obs=[[1.0, 1.0], [2.0, 0.0]], action=[1, 0], reward=[1.0, -1.0], discount=[GAMMA**2, 0.0],
                   next_obs=[[3.0, 1.0], [0.0, 5.0]])
    batch.index = torch.tensor([7, 3])
    batch.weight = None if weight is None else torch.tensor(weight)
    return batch


@pytest.mark.parametrize("loss", ["mse", "huber"])
def test_loss_is_weighted_by_importance_sampling_weights(loss):
    learner = DQNLearner(_fixed_linear(WEIGHT), _fixed_linear(WEIGHT), lr=1e-3, grad_clip=0.0, loss=loss,
                         prioritized=True)
    metrics = learner.update(hand_batch([0.25, 1.0]))
    y = np.array([1.0 + GAMMA**2 * 3.0, -1.0])
    td = np.abs(y - 2.0)  # [1.9403, 3]
    each = td**2 if loss == "mse" else np.where(td < 1, 0.5 * td**2, td - 0.5)
    assert np.isclose(metrics["losses/td_loss"], (0.25 * each[0] + 1.0 * each[1]) / 2, rtol=1e-5)
    np.testing.assert_allclose(learner.td_errors.numpy(), td, rtol=1e-5)  # before the step: the batch's own


def test_unit_weights_update_as_the_uniform_learner_does():
    torch.manual_seed(0)
    plain = DQNLearner(_fixed_linear(WEIGHT), _fixed_linear(WEIGHT), lr=1e-2)
    weighted = DQNLearner(_fixed_linear(WEIGHT), _fixed_linear(WEIGHT), lr=1e-2, prioritized=True)
    for _ in range(5):
        a, b = plain.update(hand_batch()), weighted.update(hand_batch([1.0, 1.0]))
        assert a["losses/td_loss"] == pytest.approx(b["losses/td_loss"], rel=1e-6)
    for p, q in zip(plain.net.parameters(), weighted.net.parameters(), strict=True):
        torch.testing.assert_close(p, q)
    assert plain.td_errors is None  # the uniform learner keeps none


def test_prioritized_update_needs_weights():
    learner = DQNLearner(_fixed_linear(WEIGHT), _fixed_linear(WEIGHT), prioritized=True)
    with pytest.raises(ValueError, match="importance-sampling"):
        learner.update(hand_batch())


def test_tensor_batch_carries_the_wire_batch_positions_and_weights():
    b = 4
    wire_batch = Batch(obs=np.zeros((b, 3), np.float32), action=np.arange(b, dtype=np.int64),
                       reward=np.ones(b, np.float32), discount=np.full(b, GAMMA, np.float32),
                       next_obs=np.ones((b, 3), np.float32), index=np.array([9, 8, 7, 6], np.int64),
                       weight=np.array([1.0, 0.5, 0.25, 1.0], np.float32))
    batch = TensorBatch.from_arrays(wire_batch).to("cpu")
    assert batch.index.dtype == torch.int64 and batch.index.tolist() == [9, 8, 7, 6]
    assert batch.weight.dtype == torch.float32 and batch.weight.tolist() == [1.0, 0.5, 0.25, 1.0]
