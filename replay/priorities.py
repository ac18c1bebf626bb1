"""Proportional prioritized sampling (Schaul et al. 2016) over the replay's transition slots.

`SumTree` keeps one non-negative weight per slot of the transition ring (p_i^alpha; 0 for a slot that
holds no live transition) in a complete binary tree of partial sums, so that drawing B slots with
probability w_i / sum_j w_j and changing B weights both cost O(B log capacity), in numpy: every
operation works on all B slots at once, one tree level per step (about 20 steps for a million
slots), never one Python iteration per slot.

Layout: leaves at ``tree[L + slot]`` for L = the smallest power of two >= capacity, node i's children
at 2i and 2i + 1, the total at ``tree[1]``; float64 throughout (16 bytes per slot: 16 MB for 10^6).

Sampling is stratified, as in the paper: the total is cut into B equal segments and one point drawn
uniformly in each, then every point walks down from the root. A walk never enters a subtree of sum
0, so float rounding cannot land it on an empty slot.

`importance_weights` gives (N P(i))^-beta normalised by the largest in the batch (the paper
normalises by the largest possible weight; the batch's largest, as in Dopamine's prioritized replay,
needs no second tree for the minimum and keeps every weight in (0, 1]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class SumTree:
    """Partial sums of `capacity` non-negative weights; `update`, `total`, `sample`, `get`."""

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._leaves = 1 << max(0, (self.capacity - 1).bit_length())  # L: a power of two >= capacity
        self._depth = self._leaves.bit_length() - 1  # levels below the root
        self._tree = np.zeros(2 * self._leaves, dtype=np.float64)

    @property
    def total(self) -> float:
        """The sum of every weight."""
        return float(self._tree[1])

    def get(self, slots: np.ndarray) -> np.ndarray:
        """The weights of `slots` (copies)."""
        return self._tree[self._leaves + np.asarray(slots, dtype=np.int64)]

    def update(self, slots: np.ndarray, weights: np.ndarray) -> None:
        """Set the weights of `slots` (a slot named twice takes its last weight) and redo the sums above."""
        slots = np.asarray(slots, dtype=np.int64)
        weights = np.asarray(weights, dtype=np.float64)
        if slots.shape != weights.shape or slots.ndim != 1:
            raise ValueError(f"slots {slots.shape} and weights {weights.shape} must be one matching 1-D shape")
        if slots.size == 0:
            return
        if slots.min() < 0 or slots.max() >= self.capacity:
            raise ValueError(f"slots must be in [0, {self.capacity}), got {slots.min()}..{slots.max()}")
        if not np.isfinite(weights).all() or weights.min() < 0:
            raise ValueError("weights must be finite and >= 0")
        nodes = self._leaves + slots
        self._tree[nodes] = weights
        for _ in range(self._depth):  # a node named twice gets the same sum twice: no need to deduplicate
            nodes >>= 1
            self._tree[nodes] = self._tree[2 * nodes] + self._tree[2 * nodes + 1]

    def set_all(self, weights: np.ndarray) -> None:
        """Replace every weight at once (`capacity` of them), e.g. when the buffer reopens."""
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (self.capacity,) or not np.isfinite(weights).all() or weights.min() < 0:
            raise ValueError(f"set_all needs {self.capacity} finite weights >= 0")
        level = np.zeros(self._leaves, dtype=np.float64)
        level[: self.capacity] = weights
        self._tree[self._leaves:] = level
        width = self._leaves
        while width > 1:  # each level from the one below it, bottom up
            width //= 2
            self._tree[width:2 * width] = self._tree[2 * width:4 * width:2] + self._tree[2 * width + 1:4 * width:2]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """`n` slots drawn with probability weight / total, stratified; raises ValueError when the total is 0."""
        total = self._tree[1]
        if not total > 0:
            raise ValueError("no slot has a positive weight")
        points = (np.arange(n, dtype=np.float64) + rng.random(n)) * (total / n)
        points = np.minimum(points, np.nextafter(total, 0.0))
        nodes = np.ones(n, dtype=np.int64)
        for _ in range(self._depth):
            left = 2 * nodes
            left_sum = self._tree[left]
            right = (points >= left_sum) & (self._tree[left + 1] > 0)  # never into an empty subtree
            points = np.where(right, points - left_sum, points)
            nodes = left + right
        return nodes - self._leaves


def importance_weights(probabilities: np.ndarray, size: int, beta: float) -> np.ndarray:
    """(N P(i))^-beta / max over the batch, float32 in (0, 1]; `probabilities` P(i) > 0, N = `size` live ones."""
    w = np.power(size * np.asarray(probabilities, dtype=np.float64), -beta)
    return (w / w.max()).astype(np.float32)


def annealed_beta(start: float, steps: int, sampled: int) -> float:
    """beta rising linearly from `start` to 1 over `steps` sampled transitions, 1 after."""
    return float(start + (1.0 - start) * min(1.0, max(sampled, 0) / steps))


@dataclass(frozen=True)
class PrioritySettings:
    """`replay.priority_*`: p = (absolute TD error + eps)^alpha; beta from beta_start to 1 over beta_steps."""

    alpha: float
    beta_start: float
    beta_steps: int
    eps: float

    def weight(self, td: np.ndarray) -> np.ndarray:
        """The sum tree's weight p^alpha of absolute TD errors `td`."""
        return np.power(np.asarray(td, dtype=np.float64) + self.eps, self.alpha)

    def beta(self, sampled: int) -> float:
        return annealed_beta(self.beta_start, self.beta_steps, sampled)
