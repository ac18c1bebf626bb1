"""Run set-up: the command line into a run (no processes started here)."""

from __future__ import annotations

import pytest

from common import wire
from common.arena.observation import arena_layout
from common.config import ConfigError
from learner.__main__ import build_parser
from learner.progress import Progress
from learner.setup import resolve


def _resolve(tmp_path, *argv: str):
    return resolve(build_parser().parse_args(["--run-dir", str(tmp_path / "run"), *argv]))


def test_no_spawn_keeps_the_curriculum_and_the_safety_phase(tmp_path):
    """Actors switch phase over the wire, so actors started by hand go through the schedule too."""
    setup = _resolve(tmp_path, "--no-spawn", "--stage", "curriculum", "--max-minutes", "30")
    assert not setup.spawn and setup.stages == ["static", "dynamic", "semantic"]
    assert [p.label for p in setup.phases] == ["static", "dynamic", "semantic", "semantic+safety"]
    assert setup.config.arena.semantic_observation and setup.config.arena.stage == "static"
    assert setup.config.learner.max_minutes == 30.0 and setup.config.learner.run_dir == str(tmp_path / "run")
    assert setup.config.schedule.safety_env_steps > 0


def test_every_stage_is_a_training_choice(tmp_path):
    """`--stage crowd` trains among the social-force people, as `--set arena.stage=crowd` does."""
    setup = _resolve(tmp_path, "--stage", "crowd")
    assert setup.stages == ["crowd"] and setup.config.arena.stage == "crowd"
    assert arena_layout(setup.config.arena).semantic  # its people are in the observation, as semantic's are
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--stage", "lava"])


def test_bad_stages_and_resumes_are_refused_with_a_reason(tmp_path):
    with pytest.raises(ConfigError, match="no config.toml"):
        resolve(build_parser().parse_args(["--resume", str(tmp_path)]))
    with pytest.raises(ConfigError, match="allowed: static, dynamic, semantic"):
        _resolve(tmp_path, "--set", "arena.stage=lava")


def test_the_success_window_counts_only_the_current_phase():
    progress = Progress(window=3)

    def result(phase: int, success: bool) -> wire.EpisodeResult:
        return wire.EpisodeResult("actor-0", 0, 1.0, 10, success, 0, False, 0, 0, -1, "semantic", phase)

    progress.add_episode(result(1, True), 0, in_window=True)
    progress.add_episode(result(0, False), 0, in_window=False)  # an actor still in the previous phase
    assert progress.episodes == 2 and progress.success_rate == 1.0 and not progress.window_full()


def test_an_init_model_starts_any_layout_that_only_appends_inputs(tmp_path):
    """A paper-layout (scan + goal) model starts a run with people, their velocities and past scans: the
    same Q-values where the new inputs are zero; a layout that changes the inputs it has is refused."""
    import torch

    from common.arena.observation import ObservationLayout
    from common.config import NetworkConfig
    from common.network import build_q_network, save_model
    from learner.setup import init_model_network

    paper = ObservationLayout(360)
    net = build_q_network(paper, NetworkConfig()).eval()
    save_model(tmp_path / "paper.pt", net, {"layout": paper, "stage": "static"})
    wide = ObservationLayout(360, semantic=True, humans=3, velocities=True, history=2)
    widened, meta = init_model_network(str(tmp_path / "paper.pt"), wide, NetworkConfig())
    obs = torch.zeros(4, wide.size)
    obs[:, : paper.size] = torch.rand(4, paper.size)
    with torch.no_grad():
        torch.testing.assert_close(widened.eval()(obs), net(obs[:, : paper.size]))
    assert meta["stage"] == "static"
    with pytest.raises(ConfigError, match="this run trains"):
        init_model_network(str(tmp_path / "paper.pt"), ObservationLayout(180, semantic=True), NetworkConfig())
