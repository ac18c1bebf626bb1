"""Prioritized replay in the buffer: the sum tree's sums and proportional draws, importance-sampling
weights, the buffer sampling by priority, priority updates (applied, stale, refused), reopening, and
storage of the version before (no priorities) upgraded.

Statistical checks use fixed seeds; their tolerances are stated where they are made.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from replay.buffer import Geometry, PriorityRejected, ReplayBuffer, ReplayStorageError
from replay.priorities import PrioritySettings, SumTree, annealed_beta, importance_weights
from replay.storage import STORAGE_VERSION, UPGRADABLE_VERSION
from tests.replay.test_buffer import INC, D, check_batch, make_chunk

SETTINGS = PrioritySettings(alpha=1.0, beta_start=0.4, beta_steps=1000, eps=1e-3)


def prioritized_buffer(path, capacity: int = 200, settings: PrioritySettings = SETTINGS) -> ReplayBuffer:
    buf = ReplayBuffer.create(path, Geometry.for_capacity(capacity, D, max_actors=8), priorities=settings)
    assert buf.announce("a0", INC)
    return buf


def with_priority(seq: int, td: float, k: int = 16):
    return dataclasses.replace(make_chunk("a0", seq, k=k), priority=np.full(k, td, np.float32))


# ---- the sum tree ---------------------------------------------------------------------------------
def test_sum_tree_sums_after_updates_and_set_all():
    rng = np.random.default_rng(0)
    tree = SumTree(1000)  # not a power of two: 24 padding leaves stay 0
    weights = np.zeros(1000)
    for _ in range(50):
        slots = rng.integers(0, 1000, 64)
        values = rng.random(64) * 10
        tree.update(slots, values)
        weights[slots] = values  # numpy's last-wins, as the tree's
        assert tree.total == pytest.approx(weights.sum(), rel=1e-12)
    np.testing.assert_array_equal(tree.get(np.arange(1000)), weights)
    rebuilt = SumTree(1000)
    rebuilt.set_all(weights)
    assert rebuilt.total == pytest.approx(tree.total, rel=1e-12)
    np.testing.assert_array_equal(rebuilt.sample(256, np.random.default_rng(1)),
                                  tree.sample(256, np.random.default_rng(1)))
    with pytest.raises(ValueError):
        tree.update(np.array([1000]), np.array([1.0]))
    with pytest.raises(ValueError):
        tree.update(np.array([3]), np.array([-1.0]))


def test_sum_tree_draws_in_proportion_to_weights():
    """200,000 draws over weights 0, 1, 2, 3, 4, 0, 10 (and 0 beyond): each slot's share within 0.003 of
    weight / 20 (the binomial standard deviation of a share is at most 0.0011 here; stratification only
    narrows it), and slots of weight 0 never drawn."""
    tree = SumTree(13)
    tree.update(np.arange(7), np.array([0.0, 1.0, 2.0, 3.0, 4.0, 0.0, 10.0]))
    draws = tree.sample(200_000, np.random.default_rng(42))
    share = np.bincount(draws, minlength=13) / draws.size
    expected = np.array([0, 1, 2, 3, 4, 0, 10, 0, 0, 0, 0, 0, 0]) / 20
    np.testing.assert_allclose(share, expected, atol=0.003)
    assert share[[0, 5, *range(7, 13)]].sum() == 0


def test_sum_tree_never_lands_on_an_empty_slot_at_the_edges():
    tree = SumTree(8)
    tree.update(np.array([0, 7]), np.array([1e-300, 1.0]))  # a tiny weight beside a large one
    draws = tree.sample(10_000, np.random.default_rng(3))
    assert set(draws.tolist()) <= {0, 7}
    with pytest.raises(ValueError):
        SumTree(4).sample(1, np.random.default_rng(0))


def test_importance_weights_on_a_hand_made_case():
    # P = (0.5, 0.25, 0.25) of N = 4 live: (N P)^-1 = (0.5, 1, 1), the largest is 1
    np.testing.assert_allclose(importance_weights(np.array([0.5, 0.25, 0.25]), 4, 1.0), [0.5, 1.0, 1.0])
    np.testing.assert_allclose(importance_weights(np.array([0.5, 0.25, 0.25]), 4, 0.5), [0.5**0.5, 1.0, 1.0],
                               rtol=1e-6)
    np.testing.assert_array_equal(importance_weights(np.array([0.5, 0.25]), 4, 0.0), [1.0, 1.0])
    assert annealed_beta(0.4, 100, 0) == 0.4
    assert annealed_beta(0.4, 100, 50) == pytest.approx(0.7)
    assert annealed_beta(0.4, 100, 10**9) == 1.0


# ---- the buffer -----------------------------------------------------------------------------------
def test_uniform_sampling_names_positions_and_weighs_one(tmp_path):
    buf = ReplayBuffer.create(tmp_path / "r", Geometry.for_capacity(200, D, max_actors=8))
    assert buf.announce("a0", INC)
    for seq in range(3):
        buf.insert(make_chunk("a0", seq))
    batch = buf.sample(64, np.random.default_rng(5))
    np.testing.assert_array_equal(batch.index, np.random.default_rng(5).integers(0, 48, 64))  # the draw is unchanged
    np.testing.assert_array_equal(batch.weight, np.ones(64, np.float32))
    with pytest.raises(ValueError, match="uniformly"):
        buf.update_priorities(np.array([0]), np.array([1.0]))


def test_prioritized_sampling_follows_the_actors_priorities(tmp_path):
    buf = prioritized_buffer(tmp_path / "r")
    buf.insert(with_priority(0, 0.0))  # positions 0..15: weight eps = 0.001 each
    buf.insert(with_priority(1, 9.999))  # positions 16..31: weight 10 each
    batch = buf.sample(4000, np.random.default_rng(0))
    check_batch(batch, {0, 1})
    # the transition at position p has observation id seq * 1000 + p % 16 (make_chunk's ground truth)
    np.testing.assert_array_equal(batch.obs[:, 0], (batch.index // 16) * 1000 + batch.index % 16)
    low = batch.index < 16
    assert low.sum() <= 5  # expected 4000 * 0.016 / 160.016 = 0.4
    # weights: (N P)^-beta / max with beta = 0.4 (nothing sampled before); the rarer, the heavier
    total = 16 * 0.001 + 16 * 10.0
    expected_high = (32 * 10.0 / total) ** -0.4 / (32 * 0.001 / total) ** -0.4 if low.any() else 1.0
    np.testing.assert_allclose(batch.weight[~low], expected_high, rtol=1e-5)
    assert buf.stats().sampled == 4000


def test_chunks_without_priorities_get_the_largest_known(tmp_path):
    buf = prioritized_buffer(tmp_path / "r")
    buf.insert(with_priority(0, 5.0))
    buf.insert(make_chunk("a0", 1))  # no priorities: the largest |TD| seen, 5
    draws = buf.sample(20_000, np.random.default_rng(1)).index
    assert abs((draws < 16).mean() - 0.5) < 0.02  # stratified draws over two equal halves


def test_priority_updates_apply_drop_stale_and_refuse_unknown_positions(tmp_path):
    buf = prioritized_buffer(tmp_path / "r", capacity=80)  # 88 observation rows: 4 chunks of 18 fit, 5 do not
    for seq in range(4):
        buf.insert(with_priority(seq, 1.0))  # positions 0..63
    assert buf.update_priorities(np.arange(16, 64), np.zeros(48)) == (48, 0)
    assert (buf.sample(1000, np.random.default_rng(2)).index < 16).mean() > 0.99
    buf.insert(with_priority(4, 1.0))  # evicts chunk 0 (positions 0..15: its rows are needed), stores 64..79
    applied, stale = buf.update_priorities(np.array([3, 70, 15, 20]), np.array([2.0, 2.0, 2.0, 2.0]))
    assert (applied, stale) == (2, 2)
    with pytest.raises(PriorityRejected, match="never inserted"):
        buf.update_priorities(np.array([20, 80]), np.array([1.0, 1.0]))  # 80 is beyond the newest, 79
    s = buf.stats()
    assert (s.priorities_applied, s.priorities_stale, s.priority_rejected) == (50, 2, 1)
    td = buf.live_priorities()
    assert td[70 - 16] == 2.0 and td[20 - 16] == 2.0 and td[21 - 16] == 0.0  # the refused update changed nothing


def test_priorities_survive_reopening(tmp_path):
    buf = prioritized_buffer(tmp_path / "r")
    buf.insert(with_priority(0, 1.0))
    buf.insert(make_chunk("a0", 1))  # none known: the largest known, 1
    buf.update_priorities(np.arange(16), np.zeros(16))
    before = buf.live_priorities()
    buf.close()
    reopened = ReplayBuffer.open(tmp_path / "r", priorities=SETTINGS)
    after = reopened.live_priorities()
    np.testing.assert_array_equal(after, before)
    assert np.isnan(after[16:]).all()  # stored as "none known" ...
    assert (reopened.sample(1000, np.random.default_rng(4)).index >= 16).mean() > 0.99  # ... drawn at the largest
    reopened.close()
    uniform = ReplayBuffer.open(tmp_path / "r")  # the same storage, sampled uniformly
    assert uniform.sample(8, np.random.default_rng(0)).weight.tolist() == [1.0] * 8
    uniform.close()


def test_storage_of_the_version_before_gains_priorities_when_reopened(tmp_path):
    """Version 2 storage (no priority.bin) reopens as version 3 with no priority known; its chunks stay."""
    buf = prioritized_buffer(tmp_path / "r")
    for seq in range(3):
        buf.insert(with_priority(seq, 1.0))
    before = buf.live_transitions()
    buf.close()
    meta_path = tmp_path / "r" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "storage_version": UPGRADABLE_VERSION}))
    (tmp_path / "r" / "priority.bin").unlink()  # what version 2 storage looks like
    reopened = ReplayBuffer.open(tmp_path / "r", priorities=SETTINGS)
    assert json.loads(meta_path.read_text())["storage_version"] == STORAGE_VERSION
    for name, values in reopened.live_transitions().items():
        np.testing.assert_array_equal(values, before[name])
    assert np.isnan(reopened.live_priorities()).all()
    check_batch(reopened.sample(32, np.random.default_rng(0)), {0, 1, 2})
    reopened.close()
    meta_path.write_text(json.dumps({**meta, "storage_version": 1}))  # anything older is still refused
    with pytest.raises(ReplayStorageError, match="version 1"):
        ReplayBuffer.open(tmp_path / "r")
