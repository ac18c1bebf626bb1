"""Micro-benchmark of one DQN update (learner/dqn.py) on random batches, with one torch thread as the
learner uses on CPU.

    python bench/dqn_update.py [--batch-sizes 64 256] [--rounds 8] [--updates 300] [--hidden 64 64]

Compares the learner's Adam (fused, one kernel per step) with torch's default per-tensor Adam,
interleaved round by round in one process (the only fair comparison on a shared, noisy machine).
Prints the median and range of milliseconds per update; the last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from common.arena.observation import arena_layout
from common.config import Config
from common.network import build_q_network
from learner.dqn import DQNLearner, TensorBatch

OPTIMIZERS = ("fused", "default")


def learner(config: Config, layout, optimizer: str) -> DQNLearner:
    torch.manual_seed(0)
    dqn = DQNLearner(build_q_network(layout, config.network), build_q_network(layout, config.network),
                     lr=config.learner.learning_rate)
    if optimizer == "default":
        dqn.optimizer = torch.optim.Adam(dqn.net.parameters(), lr=config.learner.learning_rate)
    return dqn


def random_batch(batch_size: int, obs_size: int, num_actions: int) -> TensorBatch:
    return TensorBatch(obs=torch.rand(batch_size, obs_size), action=torch.randint(0, num_actions, (batch_size,)),
                       reward=torch.rand(batch_size), discount=torch.full((batch_size,), 0.98),
                       next_obs=torch.rand(batch_size, obs_size))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--updates", type=int, default=300, help="updates per round and optimizer")
    parser.add_argument("--hidden", type=int, nargs="+", default=None, help="hidden widths (default: the config's)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = Config()
    if args.hidden:
        config.network.hidden = args.hidden
    layout = arena_layout(config.arena, "static")
    results = {}
    for batch_size in args.batch_sizes:
        batch = random_batch(batch_size, layout.size, 7)
        dqns = {name: learner(config, layout, name) for name in OPTIMIZERS}
        times: dict[str, list[float]] = {name: [] for name in OPTIMIZERS}
        for dqn in dqns.values():
            for _ in range(50):  # warm-up
                dqn.update(batch)
        for _ in range(args.rounds):
            for name, dqn in dqns.items():
                started = time.perf_counter()
                for _ in range(args.updates):
                    dqn.update(batch)
                times[name].append((time.perf_counter() - started) / args.updates * 1e3)
        for name in OPTIMIZERS:
            ms = times[name]
            print(f"batch {batch_size:5d}  adam {name:8s} {statistics.median(ms):.3f} ms per update "
                  f"[{min(ms):.3f}, {max(ms):.3f}]", flush=True)
            results[f"batch{batch_size}_{name}_ms"] = round(statistics.median(ms), 4)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
