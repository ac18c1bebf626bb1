"""The motion inputs (issue 19): the layout's sizes, slices and names; the velocity estimator on
hand-made sequences; the simulator's memory of them, emptied at every episode start."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.arena.detection import nearest_detections, track_velocities
from common.arena.observation import NO_DETECTION_ROW, ObservationLayout, arena_layout, observation_bounds
from common.arena.vector import VectorArena
from common.config import Config

DT = 0.1


# ---- the layout ------------------------------------------------------------------------
def test_the_papers_layouts_keep_their_names_sizes_and_slices():
    static, semantic = ObservationLayout(360, False), ObservationLayout(360, True)
    assert (static.name, static.size) == ("beams360+goal", 362)
    assert (semantic.name, semantic.size) == ("beams360+goal+semantic", 366)
    assert (semantic.human, semantic.robot) == (slice(362, 364), slice(364, 366))
    assert arena_layout(Config().arena) == static  # the defaults are the paper's
    config = Config()
    config.arena.stage = "semantic"
    assert arena_layout(config.arena) == semantic
    # a model file written before the motion inputs existed
    old = {"name": "beams360+goal+semantic", "num_beams": 360, "semantic": True, "size": 366}
    assert ObservationLayout.from_dict(old) == semantic


@pytest.mark.parametrize(("humans", "robots", "velocities", "history", "name", "size"), [
    (3, 1, False, 0, "beams360+goal+semantic+humans3", 370),
    (1, 2, True, 0, "beams360+goal+semantic+robots2+velocities", 366 + 2 + 9),
    (3, 2, True, 2, "beams360+goal+semantic+humans3+robots2+velocities+history2", 362 + 10 + 15 + 720),
    (1, 1, False, 4, "beams360+goal+semantic+history4", 366 + 1440),
])
def test_every_setting_is_in_the_name_and_appended_after_the_papers_inputs(humans, robots, velocities, history,
                                                                        name, size):
    layout = ObservationLayout(360, True, humans, robots, velocities, history)
    assert (layout.name, layout.size) == (name, size)
    assert ObservationLayout.from_dict(layout.to_dict()) == layout
    assert (layout.human, layout.robot) == (slice(362, 364), slice(364, 366))  # the paper's first six
    slices = [layout.ranges, layout.goal]
    for cls, k in (("human", humans), ("robot", robots)):
        slices += [layout.mover(cls, j) for j in range(k)]
        slices += [layout.velocity(cls, j) for j in range(k)] if velocities else []
    slices.append(layout.history_slice)
    covered = np.zeros(layout.size, dtype=int)
    for sl in slices:
        covered[sl] += 1
    assert (covered == 1).all()  # every index has exactly one meaning
    low, high = observation_bounds(Config(), layout)
    assert low.shape == high.shape == (size,) and (low <= high).all()


def test_a_layout_extends_another_when_the_others_inputs_come_first():
    static, semantic = ObservationLayout(360, False), ObservationLayout(360, True)
    motion = ObservationLayout(360, True, humans=3, velocities=True)
    assert semantic.extends(static) and motion.extends(semantic) and motion.extends(static)
    assert not static.extends(semantic) and not semantic.extends(motion)
    # the history comes after the semantic inputs: a static model with history does not start a semantic one
    assert not ObservationLayout(360, True, history=1).extends(ObservationLayout(360, False, history=1))
    assert motion.inputs()[366:369] == ["human[1].clearance", "human[1].angle", "human[2].clearance"]
    everything = ObservationLayout(8, True, 2, 2, True, 2)
    assert len(set(everything.inputs())) == everything.size  # one name each, none left blank


def test_a_layout_that_cannot_be_is_refused():
    with pytest.raises(ValueError, match="semantic"):
        ObservationLayout(360, False, humans=3)
    with pytest.raises(ValueError, match="gives 1 humans"):
        ObservationLayout(360, True).mover("human", 1)
    with pytest.raises(ValueError, match="no velocity"):
        ObservationLayout(360, True).velocity("human", 0)
    with pytest.raises(ValueError, match="inconsistent"):
        ObservationLayout.from_dict({"name": "beams360+goal+semantic", "num_beams": 360, "semantic": True,
                                     "humans": 3})


def test_the_counts_and_velocities_apply_to_semantic_layouts_and_the_history_to_all():
    config = Config()
    config.arena.observed_humans, config.arena.observed_velocities, config.arena.scan_history = 3, True, 2
    assert arena_layout(config.arena, "static").name == "beams360+goal+history2"
    assert arena_layout(config.arena, "semantic").name == "beams360+goal+semantic+humans3+velocities+history2"


# ---- the velocity estimator ------------------------------------------------------------
def run_frames(frames, poses, gate_speed=3.0, smoothing=0.0):
    """track_velocities over robot-frame detections `frames` seen from `poses`: per frame (velocity, tracked)."""
    previous = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=bool))
    out = []
    for k, (reported, pose) in enumerate(zip(frames, poses, strict=True)):
        world, world_velocity, tracked, velocity = track_velocities(
            *previous, len(previous[0]), np.asarray(reported, dtype=np.float64).reshape(-1, 2),
            np.asarray(pose, dtype=np.float64), DT if k else 0.0, gate_speed, smoothing)
        previous = (world, world_velocity, tracked)
        out.append((velocity, tracked))
    return out


def robot_frame(pose, point):
    x, y, theta = pose
    dx, dy = point[0] - x, point[1] - y
    return [math.cos(theta) * dx + math.sin(theta) * dy, -math.sin(theta) * dx + math.cos(theta) * dy]


def test_a_walker_seen_from_a_turning_robot_has_its_own_velocity_in_the_robot_frame():
    """A person walks +x at 1 m/s while the robot drives and turns: the estimate is the person's own
    velocity (the robot's motion taken out), turned into the current robot frame."""
    poses = [(0.05 * k, 0.0, 0.3 * k) for k in range(6)]
    person = [(1.0 + 1.0 * DT * k, 1.0) for k in range(6)]
    out = run_frames([[robot_frame(p, q)] for p, q in zip(poses, person, strict=True)], poses)
    assert out[0][1].tolist() == [False] and out[0][0].tolist() == [[0.0, 0.0]]  # first frame: not tracked
    for k in range(1, 6):
        velocity, tracked = out[k]
        theta = poses[k][2]
        assert tracked.tolist() == [True]
        assert velocity[0] == pytest.approx([math.cos(theta), -math.sin(theta)], abs=1e-9)


def test_smoothing_keeps_a_share_of_the_previous_estimate():
    poses = [(0.0, 0.0, 0.0)] * 3
    frames = [[[1.0, 0.0]], [[1.1, 0.0]], [[1.1, 0.0]]]  # 1 m/s, then standing still
    out = run_frames(frames, poses, smoothing=0.25)
    assert out[1][0][0] == pytest.approx([1.0, 0.0])  # the first pairing: the raw difference
    assert out[2][0][0] == pytest.approx([0.25, 0.0])  # 0.25 * 1 + 0.75 * 0


def test_a_person_appearing_is_untracked_and_one_beyond_the_gate_is_a_new_person():
    poses = [(0.0, 0.0, 0.0)] * 3
    frames = [[[1.0, 0.0]], [[1.05, 0.0], [2.0, 1.0]], [[1.6, 0.0], [2.0, 1.05]]]
    out = run_frames(frames, poses, gate_speed=1.0)  # 0.1 m per frame
    assert out[1][1].tolist() == [True, False]  # the newcomer has no past
    assert out[1][0][0] == pytest.approx([0.5, 0.0]) and out[1][0][1].tolist() == [0.0, 0.0]
    assert out[2][1].tolist() == [False, True]  # 0.55 m in one frame is beyond the 0.1 m gate
    assert out[2][0][1] == pytest.approx([0.0, 0.5])


def test_two_people_crossing_keep_their_own_velocities():
    """Two people walk towards each other along a line and pass 0.1 m apart; the list order of the
    detections swaps half-way (a PoseArray has no identities): each keeps its own velocity."""
    poses = [(0.0, 0.0, 0.0)] * 10
    a = [(1.0 + 0.05 * k, 0.05) for k in range(10)]  # +0.5 m/s in x
    b = [(1.45 - 0.05 * k, -0.05) for k in range(10)]  # -0.5 m/s in x
    frames = [[a[k], b[k]] if k < 5 else [b[k], a[k]] for k in range(10)]
    out = run_frames(frames, poses, gate_speed=1.0)
    for k in range(1, 10):
        velocity, tracked = out[k]
        va, vb = (velocity[0], velocity[1]) if k < 5 else (velocity[1], velocity[0])
        assert tracked.all() and va == pytest.approx([0.5, 0.0]) and vb == pytest.approx([-0.5, 0.0])


def test_nearest_detections_are_ordered_by_clearance_and_padded():
    reported = np.array([[2.0, 0.0], [0.0, 1.0], [-3.0, 0.0]])
    velocity = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    table = nearest_detections(reported, np.full(3, 0.2), 0.11, velocity, np.array([True, False, True]), 4)
    assert table[0] == pytest.approx([1.0 - 0.31, math.pi / 2, 3.0, 4.0, 0.0])
    assert table[1] == pytest.approx([2.0 - 0.31, 0.0, 1.0, 2.0, 1.0])
    assert table[2] == pytest.approx([3.0 - 0.31, math.pi, 5.0, 6.0, 1.0])
    assert tuple(table[3]) == NO_DETECTION_ROW


# ---- the simulator's memory ---------------------------------------------------------------
def motion_config() -> Config:
    config = Config()
    config.arena.stage = "semantic"
    config.arena.timeout_s = 3.0  # episodes of 30 steps
    config.arena.observed_humans, config.arena.observed_robots = 2, 2
    config.arena.observed_velocities, config.arena.scan_history = True, 2
    return config


def test_an_episodes_first_observation_has_no_past_and_tracks_nothing():
    env = VectorArena(motion_config(), 3, seed=4)
    layout = env.layout
    tracked = [layout.velocity(cls, j).start + 2 for cls in ("human", "robot") for j in range(2)]
    obs, _ = env.reset()
    assert (obs[:, layout.history_slice] == 0).all() and (obs[:, tracked] == 0).all()
    saw_tracked = saw_history = starts = 0
    for _ in range(70):
        obs, _, terminated, truncated, infos = env.step(np.full(3, 3))  # Left: driving and turning
        done = terminated | truncated
        saw_tracked += (infos["final_obs"][:, tracked] == 1).any()
        saw_history += (infos["final_obs"][:, layout.history_slice] != 0).any()
        for i in np.flatnonzero(done):
            starts += 1
            assert (obs[i, layout.history_slice] == 0).all() and (obs[i, tracked] == 0).all()
    assert saw_tracked and saw_history and starts >= 3
