"""`Policy`: observation -> action, the same code for the actors and the deployed agent.

Greedy on the Q-network's values, epsilon-greedy for exploration (a scalar epsilon, or one per env
for Ape-X style exploration). Weights arrive as versioned numpy arrays (`wire.Weights.state`) and are
checked against the network before they replace anything.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from common.arena.actions import NUM_ACTIONS
from common.arena.observation import ObservationLayout
from common.config import NetworkConfig
from common.network import QNetwork, arrays_to_state, build_q_network, check_state_arrays, load_model

INITIAL_VERSION = -1  # the version of a policy's random initial weights


class Policy:
    """Acts with a `QNetwork` in eval mode; ``version`` is the weights version it acts with."""

    def __init__(self, layout: ObservationLayout, network_cfg: NetworkConfig, device: str | torch.device = "cpu"):
        self.layout = layout
        self.network_cfg = network_cfg
        self.device = torch.device(device)
        self.net: QNetwork = build_q_network(layout, network_cfg).to(self.device)
        self.net.eval()
        self.version = INITIAL_VERSION
        self.metadata: dict = {}  # a loaded model's metadata (from_model_file)

    @property
    def num_actions(self) -> int:
        return self.net.num_actions

    def load_weights(self, arrays: dict[str, np.ndarray], version: int) -> None:
        """Replace the weights; raises ValueError (network unchanged) when names or shapes do not fit."""
        check_state_arrays(self.net, arrays)
        self.net.load_state_dict(arrays_to_state(arrays))
        self.net.eval()
        self.version = int(version)

    def _check_obs(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.layout.size:
            raise ValueError(f"observations must be (N, {self.layout.size}) for layout {self.layout.name}, "
                             f"got {obs.shape}")
        return obs

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """(N, D) observations -> (N, num_actions) float32 Q-values."""
        obs = self._check_obs(obs)
        with torch.inference_mode():
            q = self.net(torch.from_numpy(obs).to(self.device))
        return q.to("cpu", torch.float32).numpy()

    def act(self, obs: np.ndarray, epsilon: float | np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Epsilon-greedy actions (N,) int64; ``epsilon`` is a scalar or one value per env (N,)."""
        obs = self._check_obs(obs)
        n = obs.shape[0]
        eps = np.broadcast_to(np.asarray(epsilon, dtype=np.float64), (n,))
        explore = rng.random(n) < eps
        actions = rng.integers(0, self.num_actions, size=n, dtype=np.int64)
        greedy = ~explore
        if greedy.any():
            actions[greedy] = self.q_values(obs[greedy]).argmax(axis=1)
        return actions

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """argmax-Q actions (N,) int64."""
        return self.q_values(obs).argmax(axis=1).astype(np.int64)

    @classmethod
    def from_model_file(cls, path: str | Path, expected_layout: ObservationLayout | None = None,
                        device: str | torch.device = "cpu") -> Policy:
        """A policy with a saved model's network (see `network.load_model`); version from its metadata."""
        net, meta = load_model(path, expected_layout)
        layout = ObservationLayout.from_dict(meta["layout"])
        policy = cls(layout, NetworkConfig(hidden=list(net.hidden), dropout=net.dropout, dueling=net.dueling),
                     device=device)
        policy.net.load_state_dict(net.state_dict())
        policy.net.eval()
        version = meta.get("weights_version", 0)
        policy.version = int(version) if isinstance(version, int) and not isinstance(version, bool) else 0
        policy.metadata = meta
        return policy


def apex_epsilons(num_actors: int, alpha: float = 7.0, base: float = 0.4) -> np.ndarray:
    """Ape-X per-actor exploration: eps_i = base ** (1 + alpha * i / (N - 1)); one actor gets ``base``."""
    if num_actors < 1:
        raise ValueError(f"num_actors must be >= 1, got {num_actors}")
    if num_actors == 1:
        return np.array([base], dtype=np.float64)
    i = np.arange(num_actors, dtype=np.float64)
    return base ** (1.0 + alpha * i / (num_actors - 1))


def linear_epsilon(step: int, start: float, end: float, decay_steps: int) -> float:
    """Linear schedule from ``start`` at step 0 to ``end`` at ``decay_steps``, constant after."""
    if decay_steps <= 0:
        return float(end)
    frac = min(max(step, 0) / decay_steps, 1.0)
    return float(start + frac * (end - start))


__all__ = ["Policy", "apex_epsilons", "linear_epsilon", "INITIAL_VERSION", "NUM_ACTIONS"]
