"""The DQN update, cleanrl-style: one readable `update` per batch.

Targets (Mnih et al. 2015; van Hasselt et al. 2016 for double DQN), with n-step transitions built by
the actors, so each transition already carries its discounted reward sum and its own discount:

    reward   = r_t + gamma r_{t+1} + ... + gamma^{k-1} r_{t+k-1}
    discount = gamma^k, or 0 where the episode terminated within those k steps
    y        = reward + discount * Q_target(s', argmax_a Q_online(s', a))    (double DQN)
    y        = reward + discount * max_a Q_target(s', a)                      (plain DQN)

Truncated episodes (timeouts) keep their discount: the actors bootstrap from the final observation.
The loss is MSE (the paper's) or Huber between Q_online(s, a) and y, over a batch drawn uniformly
from the replay. With prioritized replay (`prioritized`, Schaul et al. 2016) each transition's loss
is weighted by its importance-sampling weight (`batch.weight`, from the replay) before the mean, and
`td_errors` keeps |y - Q_online(s, a)| of the last update for the replay's new priorities.

Non-finite numbers never reach the networks: a batch whose loss or gradient norm is NaN or infinite
(values the replay should never have held, or a network diverging) is skipped before the optimizer
step, counted in `DQNLearner.skipped`, and the training goes on with the next batch.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

LOSSES = ("mse", "huber")
FUSED_DEVICES = ("cpu", "cuda")  # where torch has a fused Adam


@dataclass
class TensorBatch:
    """A training batch as torch tensors: the fields, dtypes and shapes `common.wire.Batch` declares
    (`index` and `weight` may be None where a batch has none: they matter to prioritized replay only)."""

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    discount: torch.Tensor
    next_obs: torch.Tensor
    index: torch.Tensor | None = None
    weight: torch.Tensor | None = None

    @classmethod
    def from_arrays(cls, batch, pin: bool = False) -> TensorBatch:
        """CPU tensors from anything with the `common.wire.Batch` numpy fields (their dtypes kept).

        `pin`: page-locked host memory (when CUDA is available), so that `to(cuda, non_blocking=True)`
        overlaps the copy to the GPU with compute.
        """
        pin = pin and torch.cuda.is_available()

        def convert(array: np.ndarray | None) -> torch.Tensor | None:
            if array is None:
                return None
            # a copy: decoded wire arrays are read-only views into the received payload
            tensor = torch.from_numpy(np.array(array, copy=True))
            return tensor.pin_memory() if pin else tensor

        return cls(**{f.name: convert(getattr(batch, f.name, None)) for f in dataclasses.fields(cls)})

    def to(self, device: torch.device | str, non_blocking: bool = False) -> TensorBatch:
        """The batch on `device` (itself when already there)."""
        device = torch.device(device)
        if self.obs.device == device:
            return self
        return TensorBatch(**{f.name: None if getattr(self, f.name) is None else
                              getattr(self, f.name).to(device, non_blocking=non_blocking)
                              for f in dataclasses.fields(self)})


def compute_targets(
    q_next_online: torch.Tensor,
    q_next_target: torch.Tensor,
    reward: torch.Tensor,
    discount: torch.Tensor,
    double: bool,
) -> torch.Tensor:
    """TD targets y (B,) from next-state Q-values (B, A) of the online and target networks.

    `discount` is gamma^k per transition and already 0 for terminal ones, so no done mask is needed.
    Double DQN picks the action with the online network and evaluates it with the target network.
    """
    if double:
        best_action = q_next_online.argmax(dim=1, keepdim=True)
        next_value = q_next_target.gather(1, best_action).squeeze(1)
    else:
        next_value = q_next_target.max(dim=1).values
    return reward + discount * next_value


class DQNLearner:
    """Online + target Q-networks, Adam, and the DQN update with a periodic hard target sync.

    No discount here: each n-step transition brings its own (gamma^k, 0 where terminal).
    `prioritized`: weight each transition's loss by `batch.weight` (required then) and keep `td_errors`.
    """

    def __init__(
        self,
        net: nn.Module,
        target_net: nn.Module,
        *,
        lr: float = 2.5e-4,
        double_dqn: bool = True,
        loss: str = "mse",
        grad_clip: float = 10.0,
        target_sync_steps: int = 2000,
        average_tau: float = 0.0,
        prioritized: bool = False,
        device: str | torch.device = "cpu",
    ) -> None:
        if loss not in LOSSES:
            raise ValueError(f"unknown loss {loss!r}; allowed: {', '.join(LOSSES)}")
        if target_sync_steps < 1:
            raise ValueError("target_sync_steps must be >= 1")
        self.device = torch.device(device)
        self.net = net.to(self.device)
        self.target_net = target_net.to(self.device)
        self.target_net.load_state_dict(self.net.state_dict())
        self.target_net.eval()
        for p in self.target_net.parameters():
            p.requires_grad_(False)
        # fused: one kernel for the whole step instead of one loop per parameter tensor, the same arithmetic
        # in less time per update (bench/dqn_update.py, docs/benchmarks.md)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr, fused=self.device.type in FUSED_DEVICES)
        self.double_dqn = double_dqn
        self.loss = loss
        self.grad_clip = grad_clip
        self.target_sync_steps = target_sync_steps
        self.prioritized = prioritized
        self.td_errors: torch.Tensor | None = None  # (B,) |y - Q(s, a)| of the last update (prioritized only)
        self.updates = 0  # optimizer steps so far
        self.skipped = 0  # batches skipped for a non-finite loss or gradient
        self.target_syncs = 0
        # Polyak average of the online weights (average += tau * (online - average) per update): the
        # greedy policy of the averaged net swings far less between updates than the online one's.
        if not 0.0 <= average_tau <= 1.0:
            raise ValueError(f"average_tau must be in [0, 1], got {average_tau}")
        self.average_tau = average_tau
        self.average_net = None
        if average_tau > 0:
            self.average_net = copy.deepcopy(self.net).eval()
            for p in self.average_net.parameters():
                p.requires_grad_(False)

    def update(self, batch: TensorBatch) -> dict[str, float] | None:
        """One gradient step on `batch`; returns namespaced metrics (floats), or None when the batch is
        skipped because its loss or gradient norm is not finite (the networks and the optimizer are left
        as they were, `skipped` counts it)."""
        self.net.train()
        # ALGO LOGIC: TD targets from the target network, no gradient through them
        with torch.no_grad():
            q_next_target = self.target_net(batch.next_obs)
            q_next_online = self.net(batch.next_obs) if self.double_dqn else q_next_target
            target = compute_targets(q_next_online, q_next_target, batch.reward, batch.discount, self.double_dqn)
        q_taken = self.net(batch.obs).gather(1, batch.action.unsqueeze(1)).squeeze(1)
        if self.prioritized:  # importance-sampling weights correct the prioritized draw's bias
            if batch.weight is None:
                raise ValueError("prioritized updates need batches with importance-sampling weights")
            each = (F.mse_loss(q_taken, target, reduction="none") if self.loss == "mse"
                    else F.smooth_l1_loss(q_taken, target, reduction="none"))
            loss = (batch.weight * each).mean()
        else:
            loss = F.mse_loss(q_taken, target) if self.loss == "mse" else F.smooth_l1_loss(q_taken, target)

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.grad_clip > 0:
            grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.grad_clip)
        else:
            grad_norm = torch.nn.utils.get_total_norm([p.grad for p in self.net.parameters() if p.grad is not None])
        if not bool(torch.isfinite(loss.detach() + grad_norm)):  # one check (one device sync) for both
            self.optimizer.zero_grad(set_to_none=True)
            self.skipped += 1
            self.td_errors = None
            return None
        self.optimizer.step()
        if self.prioritized:
            self.td_errors = (target - q_taken.detach()).abs()
        if self.average_net is not None:
            with torch.no_grad():
                for avg, p in zip(self.average_net.parameters(), self.net.parameters(), strict=True):
                    avg.lerp_(p, self.average_tau)
        self.updates += 1
        # CRUCIAL: hard target sync counted in learner updates (the paper's 2000)
        if self.updates % self.target_sync_steps == 0:
            self.sync_target()
        metrics = {
            "losses/td_loss": float(loss.detach()),
            "losses/mean_q": float(q_taken.detach().mean()),
            "losses/mean_target": float(target.mean()),
        }
        if self.grad_clip > 0:
            metrics["losses/grad_norm"] = float(grad_norm)
        return metrics

    @property
    def policy_net(self) -> nn.Module:
        """The network to evaluate and ship: the averaged one when averaging is on, else the online one."""
        return self.average_net if self.average_net is not None else self.net

    def sync_target(self) -> None:
        self.target_net.load_state_dict(self.net.state_dict())
        self.target_syncs += 1

    def state_dict(self) -> dict:
        """Everything needed to continue training: networks, optimizer and counters (tensors + ints)."""
        return {
            "net": self.net.state_dict(),
            "target_net": self.target_net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
            "target_syncs": self.target_syncs,
            **({"average_net": self.average_net.state_dict()} if self.average_net is not None else {}),
        }

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.target_net.load_state_dict(state["target_net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
        self.target_syncs = int(state["target_syncs"])
        if self.average_net is not None:
            self.average_net.load_state_dict(state.get("average_net", state["net"]))


def default_torch_threads(device: str) -> None:
    """One intra-op thread on CPU: the other core(s) run the actors and replay."""
    if torch.device(device).type == "cpu":
        torch.set_num_threads(1)
