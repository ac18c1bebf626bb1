"""Checkpoints: atomic, loadable with weights_only=True, and a faithful round trip of training state."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from learner.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from learner.dqn import DQNLearner, TensorBatch


def _learner(seed: int) -> DQNLearner:
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 3))
    target = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 3))
    return DQNLearner(net, target, lr=1e-3, target_sync_steps=5)


def _batch() -> TensorBatch:
    g = torch.Generator().manual_seed(1)
    return TensorBatch(
        obs=torch.randn(16, 4, generator=g),
        action=torch.randint(0, 3, (16,), generator=g),
        reward=torch.randn(16, generator=g),
        discount=torch.full((16,), 0.98),
        next_obs=torch.randn(16, 4, generator=g),
    )


def test_round_trip_restores_networks_optimizer_and_counters(tmp_path):
    original = _learner(seed=0)
    batch = _batch()
    for _ in range(7):  # past one target sync, with Adam moments populated
        original.update(batch)
    state = {
        "learner": original.state_dict(),
        "counters": {"updates": original.updates, "env_steps": 1234, "episodes": 9, "weights_version": 3},
        "epsilon": {"start": 1.0, "end": 0.05, "decay_steps": 100_000},
        "progress": {"recent_success": [0.0, 1.0, 1.0]},
    }
    path = save_checkpoint(tmp_path, state, updates=original.updates)
    assert path.name == "step-00000007.pt"

    loaded = load_checkpoint(path)  # weights_only=True inside
    restored = _learner(seed=42)  # different initial weights
    restored.load_state_dict(loaded["learner"])
    assert restored.updates == 7 and restored.target_syncs == 1
    assert loaded["counters"]["env_steps"] == 1234
    assert loaded["progress"]["recent_success"] == [0.0, 1.0, 1.0]

    # continuing from the restored state is exactly continuing the original
    for _ in range(4):
        a = original.update(batch)
        b = restored.update(batch)
        assert a == b
    for p, q in zip(original.target_net.parameters(), restored.target_net.parameters(), strict=True):
        assert torch.equal(p, q)


def test_plain_torch_load_with_weights_only_accepts_a_checkpoint(tmp_path):
    learner = _learner(seed=0)
    learner.update(_batch())
    path = save_checkpoint(tmp_path, {"learner": learner.state_dict(), "counters": {"updates": 1}}, updates=1)
    state = torch.load(path, weights_only=True)
    assert state["counters"]["updates"] == 1


def test_only_the_newest_checkpoints_are_kept(tmp_path):
    for updates in (10, 20, 30, 40):
        save_checkpoint(tmp_path, {"learner": {}, "counters": {"updates": updates}}, updates=updates, keep=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step-00000030.pt", "step-00000040.pt"]
    assert latest_checkpoint(tmp_path).name == "step-00000040.pt"
    assert not list((tmp_path / "checkpoints").glob(".*tmp*"))


def test_truncated_or_foreign_files_are_refused_with_a_reason(tmp_path):
    path = save_checkpoint(tmp_path, {"learner": {}, "counters": {"updates": 1}}, updates=1)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="cannot be loaded"):
        load_checkpoint(path)
    other = tmp_path / "other.pt"
    torch.save({"something": torch.zeros(1)}, other)
    with pytest.raises(CheckpointError, match="not an arenaz learner checkpoint"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
