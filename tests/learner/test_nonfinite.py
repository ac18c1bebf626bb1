"""The learner never trains on or writes non-finite numbers: a poisoned batch is skipped, metrics stay
strict JSON, a greedy evaluation of bad weights reports the problem instead of raising."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from common.arena.observation import layout_for
from common.config import Config
from common.network import build_q_network, state_to_arrays
from learner.dqn import DQNLearner, TensorBatch
from learner.evaluator import Evaluator, periodic_round
from learner.greedy_eval import GreedyResult
from learner.progress import Progress, json_line
from learner.selection import GreedyGate, SafestWeights
from tests.helpers import wait_for

LAYOUT = layout_for("static")


def strict_loads(line: str):
    """json.loads that refuses NaN and infinity (Python's accepts them by default, RFC 8259 does not)."""
    def refuse(constant: str):
        raise ValueError(f"non-standard JSON constant {constant}")

    return json.loads(line, parse_constant=refuse)


def real_batch(rng: np.random.Generator, b: int = 64) -> TensorBatch:
    obs = rng.uniform(0.12, 3.5, size=(2, b, LAYOUT.size)).astype(np.float32)
    return TensorBatch(obs=torch.from_numpy(obs[0]), action=torch.from_numpy(rng.integers(0, 7, b)),
                       reward=torch.from_numpy(rng.normal(size=b).astype(np.float32)),
                       discount=torch.full((b,), 0.99**2), next_obs=torch.from_numpy(obs[1]))


def learner(grad_clip: float) -> DQNLearner:
    torch.manual_seed(0)
    config = Config()
    return DQNLearner(build_q_network(LAYOUT, config.network), build_q_network(LAYOUT, config.network),
                      lr=1e-3, grad_clip=grad_clip)


def snapshot(dqn: DQNLearner) -> dict:
    return {k: v.clone() for k, v in dqn.net.state_dict().items()}


@pytest.mark.parametrize("grad_clip", [10.0, 0.0])
def test_a_poisoned_batch_is_skipped_and_training_goes_on(grad_clip):
    """Attack 1's batches reaching the learner: rewards of 1e30 (finite in float32, the loss is not),
    an observation of 1e30 (the gradient overflows), NaN. None moves a weight or the optimizer."""
    rng = np.random.default_rng(0)
    dqn = learner(grad_clip)
    assert dqn.update(real_batch(rng)) is not None
    before, adam_steps = snapshot(dqn), [s["step"].item() for s in dqn.optimizer.state.values()]
    good = real_batch(rng)
    poisoned = [
        TensorBatch(**{**vars(good), "reward": torch.full_like(good.reward, 1e30)}),
        TensorBatch(**{**vars(good), "obs": good.obs.clone().index_fill_(0, torch.tensor([3]), 1e30)}),
        TensorBatch(**{**vars(good), "next_obs": good.next_obs.clone().index_fill_(0, torch.tensor([0]), math.nan)}),
    ]
    for batch in poisoned:
        assert dqn.update(batch) is None
    assert dqn.skipped == 3 and dqn.updates == 1
    assert all(torch.equal(before[k], v) for k, v in dqn.net.state_dict().items())
    assert [s["step"].item() for s in dqn.optimizer.state.values()] == adam_steps
    metrics = dqn.update(good)
    assert metrics is not None and math.isfinite(metrics["losses/td_loss"]) and dqn.updates == 2
    assert all(torch.isfinite(p).all() for p in dqn.net.parameters())


def test_metrics_count_the_skipped_batches_and_stay_strict_json(tmp_path):
    progress = Progress(run_dir=tmp_path, window=3)
    progress.add_update({"losses/td_loss": math.inf, "losses/mean_q": math.nan})
    progress.add_skipped_batch()
    progress.add_skipped_batch()
    record = progress.maybe_report(epsilon=0.5, weights_version=1, stage="static", force=True)
    progress.close()
    assert record["skipped_batches"] == 2
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    written = [strict_loads(line) for line in lines]
    assert written[0]["skipped_batches"] == 2 and written[0]["loss"] is None and written[0]["mean_q"] is None
    line = json_line({"a": [1.0, math.nan], "b": {"c": -math.inf}})
    assert strict_loads(line) == {"a": [1.0, None], "b": {"c": None}}


def test_greedy_evaluation_of_bad_weights_reports_it_instead_of_raising(tmp_path):
    config = Config()
    config.schedule.greedy_episodes = 2
    failures: list[str] = []
    evaluator = Evaluator(config, LAYOUT, tmp_path, fail=failures.append)
    net = build_q_network(LAYOUT, config.network)
    with torch.no_grad():
        next(net.parameters())[0, 0] = math.nan
    weights = state_to_arrays(net)
    verdicts: list = []
    try:
        evaluator.start("gate", GreedyGate(config).judge("static", weights), weights, 7, "static", verdicts.append,
                        time_s=1.0, env_steps=100, updates=10)
        assert wait_for(lambda: evaluator.poll() or verdicts, 60)
        # it passes no bound: neither the gate nor the safest-weights selection takes it
        assert verdicts == [False] and not failures
        record = strict_loads((tmp_path / "greedy.jsonl").read_text().splitlines()[-1])
        assert record["weights_version"] == 7 and "NaN" in record["error"] and record["reason"] == "gate"
        assert record["episodes"] == 0 and record["success_rate"] == 0.0
        assert not SafestWeights(0.0).qualifies(GreedyResult.failed("static", record["error"]))
        evaluator.start("periodic", periodic_round(), state_to_arrays(build_q_network(LAYOUT, config.network)), 8,
                        "static", verdicts.append, time_s=2.0, env_steps=200, updates=20)
        assert wait_for(lambda: evaluator.poll() or len(verdicts) == 2, 60)
        good = strict_loads((tmp_path / "greedy.jsonl").read_text().splitlines()[-1])
        assert good["episodes"] == 2 and good["error"] == "" and good["reason"] == "periodic" and not failures
    finally:
        evaluator.close()
