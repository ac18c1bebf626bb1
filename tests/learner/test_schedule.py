"""The run's schedule as data: phases built from the config, where a run stands, old checkpoints."""

from __future__ import annotations

import pytest
import torch

from common import wire
from common.config import Config
from learner.schedule import Phase, Schedule, StopRule, build_schedule


def test_a_single_stage_is_one_phase_with_the_config_rewards():
    phases = build_schedule("static", Config())
    assert phases == [Phase("static", 0, note="success bound met: moving on to stage static")]
    assert phases[0].stop == StopRule(0) and phases[0].rewards == {} and phases[0].label == "static"


def test_semantic_is_followed_by_the_safety_phase_built_from_the_config():
    config = Config()
    config.schedule.safety_env_steps = 8000
    config.schedule.safety_human_violation = -37.5
    config.schedule.safety_human_linger = -1.5
    semantic, safety = build_schedule("semantic", config)
    assert semantic == Phase("semantic", 0, note="success bound met: moving on to stage semantic")
    assert (safety.stage, safety.stage_index, safety.safety, safety.label) == ("semantic", 0, True, "semantic+safety")
    assert safety.rewards == {"human_violation": -37.5, "human_linger": -1.5}
    assert safety.stop == StopRule(min_env_steps=8000)
    assert safety.note == ("success bound met on semantic: safety phase, human-violation penalty -10 -> -37.5 per "
                           "entry and 0 -> -1.5 per avoidable step inside, for 8000 more env steps")
    config.schedule.safety_env_steps = 0
    assert len(build_schedule("semantic", config)) == 1  # 0 = no safety phase
    assert len(build_schedule("dynamic", Config())) == 1  # only after semantic


def test_the_curriculum_goes_through_the_three_stages_then_the_safety_phase():
    phases = build_schedule("curriculum", Config())
    assert [(p.stage, p.stage_index, p.safety) for p in phases] == [
        ("static", 0, False), ("dynamic", 1, False), ("semantic", 2, False), ("semantic", 2, True)]
    assert Schedule(phases).stages == ["static", "dynamic", "semantic"]


def test_a_schedule_moves_on_and_says_when_its_minimum_is_done():
    config = Config()
    config.learner.seed = 3
    config.schedule.safety_env_steps = 100
    schedule = Schedule(build_schedule("curriculum", config))
    assert schedule.message(3) == wire.Phase(0, "static", {}, 3)
    assert schedule.min_steps_done(0) and schedule.safety_from_env_steps is None
    schedule.advance(50)
    schedule.advance(80)
    assert schedule.message(3) == wire.Phase(2, "semantic", {}, 3 + 2 * 17)  # the old restart's seeds
    assert schedule.advance(200).safety and schedule.is_last and schedule.safety_from_env_steps == 200
    assert schedule.message(3).rewards == {"human_violation": -40.0, "human_linger": -2.0}
    assert schedule.message(3).seed == 3 + 2 * 17
    assert not schedule.min_steps_done(299) and schedule.min_steps_done(300)
    with pytest.raises(ValueError):
        schedule.advance(400)
    restored = Schedule(build_schedule("curriculum", config))
    restored.load_state_dict(schedule.state_dict(), env_steps=500)
    assert (restored.index, restored.starts, restored.safety_from_env_steps) == (3, [0, 50, 80, 200], 200)
    assert schedule.state_dict()["safety_from_env_steps"] == 200


@pytest.mark.parametrize("counters,index,starts", [
    ({"stage_index": 1, "safety_from_env_steps": -1}, 1, [0, 700]),  # in the curriculum's dynamic stage
    ({"stage_index": 2, "safety_from_env_steps": 650}, 3, [0, 0, 0, 650]),  # in the safety phase
    ({}, 0, [700]),  # older still: no stage counter at all
])
def test_checkpoints_of_earlier_versions_resume_in_their_phase(counters, index, starts):
    schedule = Schedule(build_schedule("curriculum", Config()))
    schedule.load_state_dict({"updates": 1, **counters}, env_steps=700)
    assert (schedule.index, schedule.starts) == (index, starts)
    if counters.get("safety_from_env_steps", -1) >= 0:
        assert schedule.safety_from_env_steps == 650 and not schedule.min_steps_done(700)


def _varied() -> Config:
    config = Config()
    config.arena.variety_num_static_obstacles = [8, 16]
    return config


def test_a_run_on_variety_asks_the_gate_at_a_lower_training_success_where_the_stage_has_one():
    config = _varied()
    config.learner.variety_success_bound = 0.8
    phases = build_schedule("semantic", config)
    assert [p.stop.success_bound for p in phases] == [0.8, 0.8]  # the stage and its safety phase
    assert all(p.stop.success_bound is None for p in build_schedule("semantic", Config()))  # learner.success_bound
    config.schedule.greedy_bound_static = 0.0  # no gate: the paper's training bound is all there is
    assert build_schedule("static", config)[0].stop.success_bound is None


@pytest.mark.parametrize(("config", "success", "gate_started"), [
    (Config(), 0.9, False), (_varied(), 0.9, True), (_varied(), 0.8, False), (Config(), 0.95, True)])
def test_the_learner_asks_the_gate_at_its_phases_training_bound(config, success, gate_started):
    """Training._should_stop with a full training window at `success` (plain 0.95; variety 0.85)."""
    from types import SimpleNamespace

    from learner.loop import Training
    from learner.selection import GreedyGate

    started = []
    run = SimpleNamespace(
        config=config, stage="static", gate_passed=False, gate=GreedyGate(config),
        schedule=Schedule(build_schedule("static", config)),
        progress=SimpleNamespace(window_full=lambda: True, success_rate=success, env_steps=1000, elapsed_s=10.0),
        evaluator=SimpleNamespace(gate_due=lambda: True, running=lambda kind: False),
        dqn=SimpleNamespace(policy_net=torch.nn.Linear(2, 2)),
        _where=lambda: {}, _gate_verdict=None, _start_round=lambda kind, *args, **kw: started.append(kind),
    )
    assert Training._should_stop(run) is False
    assert started == (["gate"] if gate_started else [])
