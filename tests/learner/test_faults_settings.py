"""Settings that make no sense are refused before anything starts, with the allowed range named."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import pytest

from common.config import Config, ConfigError
from learner.__main__ import main

LOWER, UPPER = ("gt", "ge"), ("lt", "le")


def _numeric_fields():
    """(section, field, type) of every int and float field of the config."""
    for section in dataclasses.fields(Config):
        for f in dataclasses.fields(section.default_factory):
            value = getattr(section.default_factory(), f.name)
            if type(value) in (int, float):
                yield section.name, f, type(value)


@pytest.mark.parametrize("section, f", [(s, f) for s, f, _ in _numeric_fields()], ids=lambda x: getattr(x, "name", x))
def test_every_number_declares_a_lower_and_an_upper_bound(section, f):
    assert any(k in f.metadata for k in LOWER) and any(k in f.metadata for k in UPPER), f"{section}.{f.name}"


@pytest.mark.parametrize("section, name", [(s, f.name) for s, f, t in _numeric_fields() if t is float])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_every_float_range_refuses_nan_and_the_infinities(section, name, bad):
    config = Config()
    setattr(getattr(config, section), name, bad)
    with pytest.raises(ConfigError, match=rf"{section}\.{name} must be a finite number"):
        config.validate()


@pytest.mark.parametrize("argv, message", [
    (["--set", "learner.batch_size=0"], "learner.batch_size must be >= 1 and <= 65536, got 0"),
    (["--set", "learner.batch_size=-64"], "learner.batch_size must be >= 1 and <= 65536, got -64"),
    (["--set", "arena.num_beams=-1"], "arena.num_beams must be >= 1 and <= 3600, got -1"),
    (["--set", "learner.learning_rate=nan"], "learner.learning_rate must be a finite number > 0 and <= 1, got nan"),
    (["--set", "learner.learning_rate=inf"], "learner.learning_rate must be a finite number > 0 and <= 1, got inf"),
    (["--set", "learner.learning_rate=-0.001"], "learner.learning_rate must be > 0 and <= 1, got -0.001"),
    (["--num-actors", "-3"], "learner.num_actors must be >= 0 and <= 4096, got -3"),
    (["--actors-per-core", "0"], "learner.actors_per_core must be >= 1 and <= 64, got 0"),
    (["--max-minutes", "nan"], "learner.max_minutes must be a finite number >= 0 and <= 1e+07, got nan"),
    (["--max-env-steps", "-1"], "learner.max_env_steps must be >= 0 and <= 1e+15, got -1"),
], ids=lambda x: " ".join(x) if isinstance(x, list) else None)
def test_the_learner_refuses_a_senseless_setting_before_anything_starts(tmp_path, capsys, argv, message):
    run_dir = tmp_path / "run"
    assert main(["--stage", "static", "--run-dir", str(run_dir), *argv]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"error: {message}"
    assert not run_dir.exists()  # nothing started: no run folder, no session, no children


def test_the_learner_command_exits_2_with_one_line(tmp_path):
    run_dir = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "learner", "--run-dir", str(run_dir), "--num-actors", "-3"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip() == "error: learner.num_actors must be >= 0 and <= 4096, got -3"
    assert done.stdout == "" and not run_dir.exists()
