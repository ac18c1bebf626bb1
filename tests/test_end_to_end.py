"""End to end on loopback: `python -m learner` with a real replay service and 2 real actors over zenoh.

Checks that transitions reach the learner (updates > 0), that the actors act with weights versions
that advance, that the run folder holds config, metrics, episodes, checkpoint and a loadable model,
and that `--resume` continues the counters where the first run stopped.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from common.network import load_model
from learner.selection import confirm_seed

SMALL_RUN = [
    "--stage", "static", "--num-actors", "2",
    "--set", "replay.capacity=20000", "--set", "actor.num_envs=4",
    "--set", "learner.weights_every=10", "--set", "network.hidden=[64,64]",
]  # fmt: skip


def _learner(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "learner", *args], capture_output=True, text=True, timeout=timeout,
                          check=False)


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _checkpoint_counters(run_dir: Path) -> dict:
    newest = sorted((run_dir / "checkpoints").glob("step-*.pt"))[-1]
    return torch.load(newest, weights_only=True)["counters"]


@pytest.mark.timeout(300)
def test_training_run_on_loopback_then_resume(tmp_path):
    run_dir = tmp_path / "run"
    first = _learner(*SMALL_RUN, "--max-env-steps", "20000", "--run-dir", str(run_dir))
    assert first.returncode == 0, first.stdout + first.stderr
    assert "model written" in first.stdout

    assert (run_dir / "config.toml").is_file()
    metrics = _records(run_dir / "metrics.jsonl")
    episodes = _records(run_dir / "episodes.jsonl")
    assert metrics[-1]["updates"] > 0  # transitions reached the learner
    assert metrics[-1]["env_steps"] >= 20000
    assert episodes, "no episode results arrived"
    # the actors acted with broadcast weights whose version advanced beyond the initial one
    assert max(e["weights_version"] for e in episodes) >= 1
    assert max(v for r in metrics for v in r["actor_versions"].values()) >= 1

    net, meta = load_model(run_dir / "model.pt")
    assert meta["stage"] == "static" and meta["env_steps"] >= 20000 and meta["updates"] == metrics[-1]["updates"]
    assert net.hidden == [64, 64]
    counters = _checkpoint_counters(run_dir)
    assert counters["updates"] == metrics[-1]["updates"]

    # --resume: same run folder, counters continue, the replay reopens its storage
    second = _learner("--resume", str(run_dir), "--max-env-steps", "30000")
    assert second.returncode == 0, second.stdout + second.stderr
    assert "resumed from" in second.stdout
    resumed = _checkpoint_counters(run_dir)
    assert resumed["updates"] > counters["updates"]
    assert resumed["env_steps"] >= 30000
    assert resumed["episodes"] > counters["episodes"]
    assert resumed["weights_version"] > counters["weights_version"]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("evaluator", ["inline", "process"])
def test_semantic_run_goes_through_the_safety_phase(tmp_path, evaluator):
    """Bounds met on `semantic`: the actors switch to the safety penalty (a phase message, no restart),
    and the run stops only after schedule.safety_env_steps more env steps, when the bounds are met again;
    the evaluations on the learner's thread or in the evaluator's process alike."""
    run_dir = tmp_path / "run"
    run = _learner(
        "--stage", "semantic", "--num-actors", "2", "--run-dir", str(run_dir),
        "--set", f"learner.evaluator={evaluator}", "--set", "replay.capacity=20000", "--set", "actor.num_envs=4",
        "--set", "learner.weights_every=10",
        "--set", "network.hidden=[64,64]",
        # bounds that any policy meets once 100 episodes are in, so the phases follow each other
        "--set", "learner.success_window=100", "--set", "learner.success_bound=0",
        "--set", "schedule.greedy_bound_semantic=0",
        "--set", "schedule.safety_env_steps=8000", "--set", "schedule.safety_human_violation=-37.5",
        "--set", "schedule.safety_human_linger=-1.5",
        # candidates for the shipped weights: evaluated often, on few episodes
        "--set", "schedule.safety_select_every_s=0.5", "--set", "schedule.safety_select_episodes=20",
        "--set", "schedule.safety_confirm_episodes=30",
        "--max-env-steps", "200000",
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert ("safety phase, human-violation penalty -10 -> -37.5 per entry and 0 -> -1.5 per avoidable step "
            "inside, for 8000 more env steps") in run.stdout
    net, meta = load_model(run_dir / "model.pt")
    assert meta["stop_reason"].endswith("after the safety phase"), meta["stop_reason"]
    started = meta["safety_from_env_steps"]
    assert started is not None and meta["env_steps"] >= started + 8000
    assert _checkpoint_counters(run_dir)["safety_from_env_steps"] == started  # --resume goes on in the phase
    metrics = _records(run_dir / "metrics.jsonl")
    assert {r["stage"] for r in metrics} == {"semantic", "semantic+safety"}
    # the same actors really train with the safety penalty once the phase is announced
    log = (run_dir / "logs" / "actor-0.log").read_text()
    assert "plays phase 0: stage semantic, human-violation penalty -10" in log
    assert "plays phase 1: stage semantic, human-violation penalty -37.5, human linger -1.5" in log
    # the learner counts every actor's steps once: never more than all actor processes together took
    # (it hears them up to a second late), although the actors' counters carry on across the phases
    taken = sum(int(m) for name in ("actor-0", "actor-1")
                for m in re.findall(r"stops after (\d+) env steps", (run_dir / "logs" / f"{name}.log").read_text()))
    assert len(re.findall(r"stops after", log)) == 1  # one actor-0 process for both phases, not restarted
    episodes = _records(run_dir / "episodes.jsonl")
    assert {e["phase"] for e in episodes} == {0, 1}
    assert 0 < meta["env_steps"] <= taken
    # the shipped weights are the candidate with the fewest human-zone steps, not the last ones
    greedy = _records(run_dir / "greedy.jsonl")
    screens = [g for g in greedy if g["reason"] == "safety-select"]
    assert screens and all(g["env_steps"] >= started and g["episodes"] == 20 for g in screens)
    # a version is judged by its screen and its confirmation (other seed) together
    confirmed = []  # (combined human-zone steps, weights version); a version may be screened twice
    for screen, confirm in zip(greedy, greedy[1:], strict=False):
        if screen["reason"] == "safety-select" and confirm["reason"] == "safety-confirm":
            assert confirm["weights_version"] == screen["weights_version"] and confirm["seed"] == confirm_seed(
                    screen["seed"], 0)
            confirmed.append(((20 * screen["human_violation_steps_per_episode"]
                               + 30 * confirm["human_violation_steps_per_episode"]) / 50, screen["weights_version"]))
    chosen = meta["selected"]
    fewest = min(confirmed)[0]
    assert chosen["episodes"] == 50
    assert chosen["human_violation_steps_per_episode"] == pytest.approx(fewest)
    assert chosen["weights_version"] in {v for steps, v in confirmed if steps == pytest.approx(fewest)}
    assert "shipping the safest weights" in run.stdout
    kept = torch.load(sorted((run_dir / "checkpoints").glob("step-*.pt"))[-1], weights_only=True)["safest"]
    assert kept["record"] == chosen  # a resumed run goes on with the same candidate
    for name, tensor in net.state_dict().items():
        assert torch.equal(tensor, kept["weights"][name]), name
