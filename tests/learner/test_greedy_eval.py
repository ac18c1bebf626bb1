"""Greedy evaluation, model export and training-curve plots."""

import json
import math

import pytest
import torch

from common.arena.families import family_scenarios
from common.arena.observation import layout_for
from common.config import Config
from common.network import build_q_network, load_model, save_model
from common.policy import Policy
from learner.export import export_model
from learner.greedy_eval import evaluate_greedy, social_line, wilson_interval
from learner.greedy_eval import main as greedy_main
from learner.plot import plot_runs, training_success


def test_wilson_interval_known_values():
    low, high = wilson_interval(95, 100)
    assert low == pytest.approx(0.8882, abs=1e-3)
    assert high == pytest.approx(0.9785, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == 1.0


def test_greedy_evaluation_counts_every_episode_once_and_is_reproducible():
    config = Config()
    torch.manual_seed(0)
    policy = Policy(layout_for("static"), config.network)
    first = evaluate_greedy(policy, config, episodes=6, seed=3, num_envs=3)
    second = evaluate_greedy(policy, config, episodes=6, seed=3, num_envs=3)
    assert first.episodes == 6
    assert first.success_rate + first.collision_rate + first.timeout_rate == pytest.approx(1.0)
    assert (first.successes, first.mean_return, first.mean_length) == (
        second.successes, second.mean_return, second.mean_length)


def test_greedy_evaluation_refuses_a_layout_mismatch():
    config = Config()
    config.arena.stage = "semantic"
    policy = Policy(layout_for("static"), config.network)
    with pytest.raises(ValueError, match="layout"):
        evaluate_greedy(policy, config, episodes=1)


def test_export_writes_a_weights_only_model_and_its_metadata(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    layout = layout_for("dynamic")
    net = build_q_network(layout, Config().network)
    save_model(run / "model.pt", net, {"layout": layout, "stage": "dynamic", "env_steps": 1234, "updates": 56,
                                       "config": Config().to_dict()})
    (run / "greedy.jsonl").write_text(json.dumps({"success_rate": 0.9, "time_s": 1.0, "env_steps": 1}) + "\n")
    model_path, info_path = export_model(run, "dynamic", tmp_path / "models", command="python -m learner")
    loaded, meta = load_model(model_path, expected_layout=layout)
    assert meta["stage"] == "dynamic"
    info = json.loads(info_path.read_text())
    assert info["stage"] == "dynamic"
    assert info["layout"]["name"] == layout.name
    assert info["training"]["env_steps"] == 1234
    assert info["training"]["last_greedy_check"]["success_rate"] == 0.9
    assert info["network"]["hidden"] == list(loaded.hidden)
    assert info["network"]["dueling"] is False
    assert "priorities_applied" not in info["training"]  # uniform replay


def test_export_records_the_dueling_heads_and_the_prioritized_replays_counters(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    layout = layout_for("static")
    config = Config()
    config.network.dueling = True
    config.replay.prioritized = True
    save_model(run / "model.pt", build_q_network(layout, config.network),
               {"layout": layout, "stage": "static", "config": config.to_dict()})
    lines = [{"replay": {"size": 10, "priorities_applied": n, "priorities_stale": n // 10}} for n in (100, 500)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    _, info_path = export_model(run, "static", tmp_path / "models")
    info = json.loads(info_path.read_text())
    assert info["network"]["dueling"] is True
    assert (info["training"]["priorities_applied"], info["training"]["priorities_stale"]) == (500, 50)


def test_plot_writes_a_png(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    rows = [{"time_s": 60.0 * i, "env_steps": 10_000 * i, "episodes": 100 + i, "success_rate": i / 10}
            for i in range(10)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "greedy.jsonl").write_text(json.dumps({"time_s": 300.0, "env_steps": 50_000, "success_rate": 0.5}) + "\n")
    out = tmp_path / "curves.png"
    plot_runs([run], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_training_curve_has_a_gap_where_the_success_window_restarted():
    records = [{"success_rate": 0.9, "mean_return": 70.0}, {"success_rate": 0.0, "mean_return": None},
               {"success_rate": 0.0, "mean_return": -50.0}]
    first, restarted, real_zero = training_success(records)
    assert first == 0.9 and math.isnan(restarted) and real_zero == 0.0


def test_greedy_social_metrics_come_from_every_episode_s_true_trajectory():
    config = Config()
    config.arena.timeout_s = 20.0
    torch.manual_seed(5)
    policy = Policy(layout_for("static"), config.network)  # untrained: with this seed 5 of 6 episodes collide
    plain = evaluate_greedy(policy, config, episodes=6, seed=3, num_envs=3)
    social = evaluate_greedy(policy, config, episodes=6, seed=3, num_envs=3, social_metrics=True)
    assert plain.metrics == {}
    assert (social.successes, social.mean_return, social.mean_length) == (  # recording changes nothing
        plain.successes, plain.mean_return, plain.mean_length)
    m = social.metrics
    assert m["runs"] == 6 and m["successes"] == social.successes
    assert m["timeout_rate"] == pytest.approx(social.timeout_rate)
    # every collision that ended an episode is in its recorded final state (static world: obstacles)
    collisions = round(6 * social.collision_rate)
    assert collisions > 0 and m["outcomes"].get("collision", 0) == collisions
    assert round(6 * m["collisions_per_run"]["hit_obstacle"]) >= collisions
    assert m["means"]["time_not_moving"]["n"] == 6 and math.isnan(m["means"]["min_human_clearance"]["mean"])
    line = social_line(m)  # the printed line names every collision kind with its mean per episode
    assert f"robot into a wall or static obstacle {m['collisions_per_run']['hit_obstacle']:.2f}" in line
    assert "robot into another robot 0.00" in line and "another robot into the robot 0.00" in line


def test_greedy_evaluation_on_a_family_plays_exactly_its_scenarios():
    config = Config()
    config.arena.stage = "semantic"
    torch.manual_seed(0)
    policy = Policy(layout_for("semantic"), config.network)
    scenarios = family_scenarios(config, "crowd", 5)
    for s in scenarios:  # a goal under the robot: every given scenario ends at its first step
        s.goal = (s.robot_pose[0] + 0.05, s.robot_pose[1])
    result = evaluate_greedy(policy, config, seed=1, num_envs=2, social_metrics=True, scenarios=scenarios,
                             family="crowd")
    assert (result.episodes, result.successes, result.mean_length, result.family) == (5, 5, 1.0, "crowd")
    assert result.metrics["means"]["min_human_clearance"]["n"] == 5  # each had the crowd's people
    played = evaluate_greedy(policy, config, seed=1, num_envs=2, scenarios=family_scenarios(config, "crowd", 3))
    assert played.episodes == 3


def test_greedy_eval_takes_a_family_or_a_stage_not_both(tmp_path, capsys):
    model = tmp_path / "model.pt"
    layout = layout_for("semantic")
    save_model(model, build_q_network(layout, Config().network), {"layout": layout, "stage": "semantic",
                                                                   "config": Config().to_dict()})
    assert greedy_main(["--model", str(model), "--family", "doorway", "--stage", "semantic"]) == 2
    assert "not both" in capsys.readouterr().err
    assert greedy_main(["--model", str(model), "--family", "doorway", "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert (result["family"], result["episodes"]) == ("doorway", 2)


def test_a_model_trained_on_variety_is_judged_on_its_stage(tmp_path):
    """model_config drops the training config's variety ranges (the bars are the stage's); a --set puts one back."""
    from common.config import apply_overrides
    from learner.greedy_eval import model_config

    trained = apply_overrides(Config(), ["arena.stage=static", "arena.variety_num_static_obstacles=[8, 16]",
                                         'arena.variety_noise=["none", "high"]']).validate()
    layout = layout_for("static")
    path = tmp_path / "model.pt"
    save_model(path, build_q_network(layout, trained.network),
               {"layout": layout, "stage": "static", "config": trained.to_dict()})
    policy = Policy.from_model_file(path)
    config = model_config(policy, None, [])
    assert config.arena.variety_num_static_obstacles == [] and config.arena.variety_noise == []
    assert config.arena.stage == "static"
    again = model_config(policy, None, ["arena.variety_num_static_obstacles=[8, 16]"])
    assert again.arena.variety_num_static_obstacles == [8, 16]
