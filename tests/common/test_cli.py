"""Config flags: a shorthand for one config field, declared once, applied after --set."""

from __future__ import annotations

import argparse

import pytest

from common.cli import ConfigFlag, add_common_arguments, add_config_flags, config_from_args
from learner.__main__ import CONFIG_FLAGS, build_parser

FLAGS = (ConfigFlag("--max-minutes", "learner.max_minutes", float, "M", "stop after M minutes"),
         ConfigFlag("--device", "learner.device", str, "D", "where"))


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_config_flags(parser, FLAGS)
    add_common_arguments(parser)
    return parser.parse_args(argv)


def test_a_config_flag_sets_its_field_and_wins_over_set():
    config = config_from_args(_parse("--set", "learner.max_minutes=5", "--max-minutes", "30", "--device", "cuda:1"))
    assert config.learner.max_minutes == 30.0 and config.learner.device == "cuda:1"
    assert config_from_args(_parse("--set", "learner.max_minutes=5")).learner.max_minutes == 5.0
    assert config_from_args(_parse()).learner.device == "cpu"  # unset flags leave the config alone


def test_every_learner_flag_names_a_real_field_and_the_readme_commands_parse():
    args = build_parser().parse_args(["--stage", "curriculum", "--max-minutes", "30", "--num-actors", "2",
                                      "--max-env-steps", "100", "--run-dir", "runs/x", "--init-model", "m.pt",
                                      "--actors-per-core", "3", "--device", "cpu"])
    lc = config_from_args(args).learner
    assert (lc.max_minutes, lc.num_actors, lc.max_env_steps, lc.run_dir) == (30.0, 2, 100, "runs/x")
    assert (lc.init_model, lc.actors_per_core, lc.device) == ("m.pt", 3, "cpu")
    assert len({f.field for f in CONFIG_FLAGS}) == len(CONFIG_FLAGS)


def test_a_config_flag_takes_its_fields_choices_and_refuses_an_unknown_field():
    parser = argparse.ArgumentParser()
    add_config_flags(parser, (ConfigFlag("--noise", "arena.noise", str, None, "laser noise"),))
    assert parser.parse_args(["--noise", "low"]).noise == "low"
    assert "{none,low,medium,high}" in parser.format_help()
    with pytest.raises(SystemExit):
        parser.parse_args(["--noise", "loud"])
    with pytest.raises(ValueError, match="no field 'nosie'"):
        add_config_flags(argparse.ArgumentParser(), (ConfigFlag("--noise", "arena.nosie", str, None, "x"),))

