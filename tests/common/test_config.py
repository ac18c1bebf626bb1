"""Config: TOML round trip, --set overrides, the shared CLI options, clear errors."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from common.cli import add_common_arguments, config_from_args
from common.config import Config, ConfigError, apply_overrides, load_config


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
    learner = Config().learner
    assert learner.greedy_bound("static") == 0.96
    assert learner.greedy_bound("dynamic") == learner.greedy_bound("semantic") == 0.92
    assert apply_overrides(Config(), ["learner.greedy_bound_dynamic=0.9"]).learner.greedy_bound("dynamic") == 0.9


def test_a_stored_config_with_the_retired_prioritized_replay_loads():
    stored = Config().to_dict()
    stored["replay"].update(prioritized=False, priority_alpha=0.6, priority_beta=0.4)  # models/*.pt carry these
    config, dropped = Config.from_stored(stored)
    assert sorted(dropped) == ["replay.prioritized", "replay.priority_alpha", "replay.priority_beta"]
    assert config.replay == Config().replay
