"""Config: TOML round trip, --set overrides, the shared CLI options, clear errors."""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import subprocess
import sys

import pytest

from common.cli import add_common_arguments, config_from_args
from common.config import Config, ConfigError, apply_overrides, dump_toml, load_config


def parse(argv: list[str]) -> argparse.Namespace:
    return add_common_arguments(argparse.ArgumentParser()).parse_args(argv)


def test_toml_round_trip(tmp_path):
    config = apply_overrides(Config(), ["learner.batch_size=128", "network.hidden=[64, 32]", "zenoh.run_id=abc",
                                        "arena.semantic_observation=true", "replay.samples_per_insert=4.5"])
    path = tmp_path / "run.toml"
    path.write_text(config.to_toml())
    assert Config.from_toml(path) == config
    assert Config.from_toml(path).network.hidden == [64, 32]
    defaults = tmp_path / "defaults.toml"
    defaults.write_text(Config().to_toml())
    assert Config.from_toml(defaults) == Config()  # None values survive as "unset"


def test_set_overrides_and_precedence(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[learner]\nbatch_size = 32\nlearning_rate = 1e-3\n[zenoh]\nnamespace = "fromfile"\n')
    args = parse(["--config", str(path), "--set", "learner.batch_size=256", "--set", "arena.stage=dynamic",
                  "--connect", "tcp/127.0.0.1:7447", "--connect", "tcp/127.0.0.1:7448",
                  "--listen", "tcp/127.0.0.1:9000", "--namespace", "lab/x", "--run-id", "r1"])
    config = config_from_args(args)
    assert config.learner.batch_size == 256  # --set beats the file
    assert config.learner.learning_rate == 1e-3  # the file beats the defaults
    assert config.arena.stage == "dynamic"
    assert config.zenoh.connect == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert config.zenoh.listen == ["tcp/127.0.0.1:9000"]
    assert (config.zenoh.namespace, config.zenoh.run_id) == ("lab/x", "r1")
    assert config_from_args(parse([])) == Config()


def test_unknown_keys_name_the_allowed_ones(tmp_path):
    with pytest.raises(ConfigError) as e:
        load_config(None, ["learner.batchsize=3"])
    assert "batch_size" in str(e.value) and "learning_rate" in str(e.value)
    with pytest.raises(ConfigError) as e:
        load_config(None, ["lerner.batch_size=3"])
    assert "learner" in str(e.value)
    path = tmp_path / "bad.toml"
    path.write_text("[actor]\nnum_env = 4\n")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert "num_envs" in str(e.value)
    with pytest.raises(ConfigError):
        load_config(None, ["learner.batch_size=many"])


def test_cli_errors_exit_2_with_a_clean_message(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        config_from_args(parse(["--set", "learner.nope=1"]))
    assert e.value.code == 2
    assert "learner.nope" in capsys.readouterr().err
    for argv in (["--config", str(tmp_path / "missing.toml")], ["--listen", "tcp/0.0.0.0:7447"],
                 ["--namespace", "bad*ns"], ["--connect", "nonsense"]):
        with pytest.raises(SystemExit) as e:
            config_from_args(parse(argv))
        assert e.value.code == 2
    allowed = config_from_args(parse(["--listen", "tcp/0.0.0.0:7447", "--set", "zenoh.listen_beyond_loopback=true"]))
    assert allowed.zenoh.listen == ["tcp/0.0.0.0:7447"]


def test_cli_error_has_no_traceback_in_a_real_process():
    code = ("import argparse; from common.cli import add_common_arguments, config_from_args; "
            "config_from_args(add_common_arguments(argparse.ArgumentParser()).parse_args(['--set', 'x.y=1']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "unknown config section 'x'" in proc.stderr


def test_bridge_and_its_drivers_meet_on_the_robot_endpoint_unless_endpoints_are_configured():
    from common.config import Config, with_robot_endpoint

    bridge = with_robot_endpoint(Config(), listen=True)
    agent = with_robot_endpoint(Config(), listen=False)
    assert bridge.zenoh.listen == [bridge.bridge.endpoint] == agent.zenoh.connect
    configured = Config()
    configured.zenoh.listen = ["tcp/127.0.0.1:9000"]
    configured.zenoh.connect = ["tcp/127.0.0.1:9001"]
    assert with_robot_endpoint(configured, listen=True).zenoh.listen == ["tcp/127.0.0.1:9000"]
    assert with_robot_endpoint(configured, listen=False).zenoh.connect == ["tcp/127.0.0.1:9001"]


def test_a_stored_config_of_an_earlier_version_loads_without_its_retired_keys():
    stored = Config().to_dict()
    stored["bridge"]["detection_fov_deg"] = 90.0  # moved to arena in a later version
    stored["learner"]["greedy_bound"] = 0.96  # split per stage
    stored["arena"]["num_humans"] = 3
    config, dropped = Config.from_stored(stored)
    assert sorted(dropped) == ["bridge.detection_fov_deg", "learner.greedy_bound"]
    assert config.arena.num_humans == 3
    stored["arena"]["num_humans"] = "many"  # a kept key is still checked
    with pytest.raises(ConfigError, match="num_humans"):
        Config.from_stored(stored)
    with pytest.raises(ConfigError, match="unknown key"):
        Config.from_dict(Config().to_dict() | {"bridge": {"detection_fov_deg": 90.0}})  # user input stays strict


def test_the_greedy_gate_bound_is_per_stage():
    schedule = Config().schedule
    assert schedule.greedy_bound("static") == 0.96
    assert schedule.greedy_bound("dynamic") == schedule.greedy_bound("semantic") == 0.92
    assert apply_overrides(Config(), ["schedule.greedy_bound_dynamic=0.9"]).schedule.greedy_bound("dynamic") == 0.9


def test_the_experiment_knobs_moved_to_schedule_and_their_old_names_still_load(tmp_path):
    old = Config().to_dict()
    del old["schedule"]
    old["learner"].update(safety_env_steps=1234, greedy_bound_semantic=0.5, greedy_seed=7)
    old["rewards"].update(safety_human_violation=-37.5, safety_human_linger=-1.5)
    for config in (Config.from_stored(old)[0], Config.from_dict(old)):
        s = config.schedule
        assert (s.safety_env_steps, s.greedy_bound_semantic, s.greedy_seed) == (1234, 0.5, 7)
        assert (s.safety_human_violation, s.safety_human_linger) == (-37.5, -1.5)
    assert Config.from_stored(old)[1] == []  # moved, not dropped
    path = tmp_path / "config.toml"  # an old run folder's config, as --resume reads it
    path.write_text(dump_toml(old))
    assert Config.from_toml(path).schedule.safety_env_steps == 1234
    moved = apply_overrides(Config(), ["learner.safety_env_steps=99", "rewards.safety_human_linger=-3"])
    assert moved.schedule.safety_env_steps == 99 and moved.schedule.safety_human_linger == -3.0


@pytest.mark.parametrize("override, allowed", [
    ("arena.stage=outdoor", "allowed: static, dynamic, semantic"),
    ("arena.noise=loud", "allowed: none, low, medium, high"),
    ("rewards.violation_penalty=always", "allowed: enter, step"),
    ("arena.detection_fov_deg=0", "arena.detection_fov_deg must be > 0 and <= 360"),
    ("arena.detection_fov_deg=400", "arena.detection_fov_deg must be > 0 and <= 360"),
    ("arena.detection_range=-1", "arena.detection_range must be >= 0"),
    ("arena.detection_noise=-0.1", "arena.detection_noise must be >= 0"),
    ("arena.dt=0", "arena.dt must be > 0"),
    ("arena.timeout_s=-5", "arena.timeout_s must be > 0"),
    ("actor.chunk_size=0", "actor.chunk_size must be >= 1"),
    ("schedule.safety_select_episodes=0", "schedule.safety_select_episodes must be >= 1"),
    ("schedule.safety_env_steps=-1", "schedule.safety_env_steps must be >= 0"),
    ("schedule.greedy_bound_semantic=1.2", "schedule.greedy_bound_semantic must be >= 0 and <= 1"),
    ("network.hidden=[64, 0]", "network.hidden must be >= 1"),
    ("learner.loss=l1", "allowed: mse, huber"),
    ("rewards.towards=nan", "rewards.towards must be a finite number"),
    ("arena.range_min=4.0", "arena.range_min must be < arena.range_max"),
    ("replay.capacity=10", "replay.min_size must be <= replay.capacity"),
    ("arena.goal_distance_min=3.0", "arena.goal_distance_min must be <= arena.goal_distance_max"),
    ("evaluation.start_x=2.5", "evaluation.start_x must be inside the arena"),
    ("arena.laser_offset_x=0.2", "arena.laser_offset_x must put the laser on the robot"),
])
def test_every_check_raises_a_config_error_naming_what_is_allowed(override, allowed):
    with pytest.raises(ConfigError) as e:
        load_config(None, [override])
    assert allowed in str(e.value)


def test_the_arena_refuses_a_bad_config_with_the_same_error():
    from common.arena.env import ArenaEnv
    from common.arena.vector import VectorArena

    config = Config()
    config.arena.noise = "loud"
    with pytest.raises(ConfigError, match="allowed: none, low, medium, high"):
        VectorArena(config, 1, seed=0)
    with pytest.raises(ConfigError, match="allowed: static, dynamic, semantic"):
        ArenaEnv(stage="outdoor")


def test_every_number_is_checked_and_the_defaults_pass():
    assert Config().validate() == Config()
    config = Config()
    for section in dataclasses.fields(config):
        for f in dataclasses.fields(getattr(config, section.name)):
            if type(getattr(getattr(config, section.name), f.name)) in (int, float):
                bad = copy.deepcopy(config)
                setattr(getattr(bad, section.name), f.name, math.inf)
                with pytest.raises(ConfigError, match=f"{section.name}.{f.name}"):
                    bad.validate()


def test_a_stored_config_with_the_earlier_prioritized_replay_fields_loads():
    """models/*.pt carry an earlier version's (inactive) prioritized, priority_alpha and priority_beta: the
    first two are settings again (with the values stored: off, 0.6), priority_beta is dropped
    (priority_beta_start now)."""
    stored = Config().to_dict()
    for key in ("prioritized", "priority_alpha", "priority_beta_start", "priority_beta_steps", "priority_eps"):
        del stored["replay"][key]
    stored["replay"].update(prioritized=False, priority_alpha=0.6, priority_beta=0.4)
    config, dropped = Config.from_stored(stored)
    assert dropped == ["replay.priority_beta"]
    assert config.replay == Config().replay
