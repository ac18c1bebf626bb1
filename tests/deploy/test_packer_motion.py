"""The deployed packer makes the simulator's motion inputs (issue 19) from the messages the bridge
publishes: the same sequence of scans, poses and detections gives the same observations."""

from __future__ import annotations

import numpy as np
import pytest

from common.arena.detection import detect
from common.arena.observation import ObservationLayout
from common.arena.vector import VectorArena
from common.config import Config
from common.geometry import to_robot_frame
from deploy.control.packer import ObservationPacker, PackerError
from deploy.ros import messages as ros

STEP_NS = 100_000_000  # arena.dt, 0.1 s


def motion_config() -> Config:
    config = Config()
    config.arena.stage = "semantic"
    config.arena.num_humans, config.arena.num_robots = 4, 3
    config.arena.detection_fov_deg, config.arena.detection_range = 150.0, 3.0  # movers leave and enter the view
    config.arena.detection_noise = 0.0  # the reports are then the true positions, which the test can compute
    config.arena.noise = "low"
    config.arena.observed_humans, config.arena.observed_robots = 3, 2
    config.arena.observed_velocities, config.arena.scan_history = True, 3
    return config


def feed(packer: ObservationPacker, env: VectorArena, stamp: int) -> np.ndarray:
    """What the bridge publishes of env 0 at `stamp`: its scan, odometry and the camera's detections."""
    arena, scene = env.config.arena, env._scene
    pose = env._poses[0]
    ranges = env._ranges[0]  # the observation's ranges, noise and all
    packer.on_odom(ros.Odom(stamp, float(pose[0]), float(pose[1]), float(pose[2]), 0.0, 0.0))
    packer.on_scan(ros.decode_scan(ros.encode_scan(ranges, stamp, arena.range_min, arena.range_max, 0.1)))
    relative = to_robot_frame(env._poses[:1], scene.circles[:1, :, :2])
    for cls, mask in (("human", scene.human_mask[:1]), ("robot", scene.robot_mask[:1])):
        seen, reported = detect(relative, mask, arena.detection_fov_deg, arena.detection_range, None)
        packer.on_detections(cls, ros.decode_pose_array(ros.encode_pose_array(reported[seen], stamp)))
    return packer.observation(stamp)


def test_the_packer_makes_the_simulators_motion_inputs_bit_for_bit():
    config = motion_config()
    env = VectorArena(config, 1, seed=7)
    obs, _ = env.reset()
    layout = env.layout
    assert layout.name == "beams360+goal+semantic+humans3+robots2+velocities+history3"
    packer = ObservationPacker.for_arena(layout, config.arena)
    goal = env._goals[0]
    packer.on_goal_pose(ros.Pose(0, ros.ODOM_FRAME, float(goal[0]), float(goal[1]), 0.0), lambda *_: (0.0, 0.0, 0.0))
    assert np.array_equal(feed(packer, env, 0), obs[0])
    tracked_columns = [layout.velocity(c, j).start + 2 for c, k in (("human", 3), ("robot", 2)) for j in range(k)]
    actions = np.random.default_rng(3).choice([2, 3, 5, 6], size=60)  # stop and turn: long episodes
    steps = tracked = 0
    for k, action in enumerate(actions, start=1):
        obs, _, terminated, truncated, _ = env.step(np.array([action]))
        if terminated[0] or truncated[0]:
            break  # a new episode starts afresh in the simulator; the packer knows no episodes
        assert np.array_equal(feed(packer, env, k * STEP_NS), obs[0]), f"step {k}"
        steps += 1
        tracked += int(obs[0, tracked_columns].sum())
    assert steps >= 20 and tracked > 0
    assert (obs[0, layout.history_slice] != 0).any()


def test_the_history_and_the_tracks_of_the_packer_advance_once_per_sensor_frame():
    layout = ObservationLayout(4, True, velocities=True, history=2)
    packer = ObservationPacker(layout, 0.12, 3.5, robot_radius=0.11, human_radius=0.2, other_robot_radius=0.11)
    packer.on_odom(ros.Odom(0, 0.0, 0.0, 0.0, 0.0, 0.0))
    packer.on_goal_pose(ros.Pose(0, ros.ODOM_FRAME, 1.0, 0.0, 0.0), lambda *_: (0.0, 0.0, 0.0))
    human = layout.velocity("human", 0)
    for k, (r, x) in enumerate([(1.0, 1.0), (2.0, 1.1), (3.0, 1.2)]):
        packer.on_scan(ros.decode_scan(ros.encode_scan(np.full(4, r, dtype=np.float32), k * STEP_NS, 0.12, 3.5, 0.1)))
        packer.on_detections("human", ros.Points(k * STEP_NS, ros.BASE_FRAME, np.array([[x, 0.0]])))
        obs = packer.observation(k * STEP_NS)
    assert obs[layout.history_slice].tolist() == pytest.approx([-1.0] * 4 + [-2.0] * 4)
    assert obs[human] == pytest.approx([1.0, 0.0, 1.0])  # 0.1 m per 0.1 s frame, twice
    again = packer.observation(2 * STEP_NS + 1)  # no new scan, no new detections: the same frames
    assert again[human] == pytest.approx([1.0, 0.0, 1.0]) and np.array_equal(again, obs)
    stale = packer.observation(4 * STEP_NS + int(1.5e9))  # detections gone stale: nothing, nothing tracked
    assert stale[layout.mover("human", 0).start] == 10.0 and stale[human].tolist() == [0.0, 0.0, 0.0]


def test_the_direct_mode_packs_the_papers_layouts_only():
    packer = ObservationPacker(ObservationLayout(360, True, humans=3), 0.12, 3.5, robot_radius=0.11,
                               human_radius=0.2, other_robot_radius=0.11)
    with pytest.raises(PackerError, match="motion inputs"):
        packer.pack(np.full(360, 2.0), 1.0, 0.0)
