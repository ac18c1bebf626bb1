"""`python -m learner.robustness`: a model on its stage and on the variations that apply to it."""

from __future__ import annotations

import json

import pytest

from common.config import STAGES, Config, apply_overrides
from learner.robustness import MARGIN, VARIATIONS, main, variations_for


@pytest.mark.parametrize("stage", STAGES)
def test_every_variation_is_a_valid_change_of_its_stage(stage):
    base = Config()
    base.arena.stage = stage
    for name in variations_for(stage, semantic=True):
        varied = apply_overrides(base, VARIATIONS[name][1][stage]).validate()
        assert varied.arena != base.arena, name  # it changes something
        assert varied.arena.stage == stage


def test_which_variations_apply():
    assert variations_for("static", semantic=False) == ["laser_high", "denser_obstacles", "larger_room"]
    assert "camera_90" not in variations_for("semantic", semantic=False)  # no camera inputs to narrow
    assert set(variations_for("semantic", semantic=True)) == set(VARIATIONS)
    assert set(variations_for("crowd", semantic=True)) == set(VARIATIONS)


def test_the_command_plays_the_stage_and_its_variations(capsys):
    code = main(["--model", "models/static.pt", "--episodes", "5", "--only", "larger_room", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert set(out["results"]) == {"static", "larger_room"} and out["margin"] == MARGIN
    assert out["results"]["larger_room"]["overrides"] == ["arena.size=6"]
    assert all(r["episodes"] == 5 for r in out["results"].values())
    behind = out["results"]["larger_room"]["success_rate"] < out["results"]["static"]["success_rate"] - MARGIN
    assert out["behind"] == (["larger_room"] if behind else []) and code == (1 if behind else 0)


def test_a_variation_that_does_not_apply_is_refused(capsys):
    assert main(["--model", "models/static.pt", "--episodes", "5", "--only", "camera_90"]) == 2
    err = capsys.readouterr().err
    assert "camera_90 does not apply to a static model without semantic inputs" in err and "larger_room" in err
