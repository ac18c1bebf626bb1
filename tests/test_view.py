"""The Rerun view: a world snapshot logs, the rate limit holds, a saved .rrd loads in the Rerun SDK."""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys

import numpy as np
import pytest
from rerun.chunk import RrdReader

from common.arena.vector import VectorArena
from common.cli import add_view_arguments, view_requested
from common.config import Config, ViewConfig
from common.view import ArenaView, RateLimiter, TrainingDashboard, ViewSession, open_recording
from deploy.ros import messages as ros
from deploy.ros.playback import playback
from deploy.ros.recording import McapRecorder


class FakeClock:
    """An injected wall clock: each call returns the current value; tests advance it."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _chunks(path) -> list:
    return list(RrdReader(path).stream().collect().stream().to_chunks())


def _entities(path) -> set[str]:
    return {chunk.entity_path for chunk in _chunks(path)}


def test_rate_limit_counts_frames_by_injected_clock():
    clock = FakeClock()
    limiter = RateLimiter(10.0, clock)
    passed = 0
    for _ in range(100):  # 100 calls over 1 s of clock time at 100 Hz -> 10 frames
        passed += limiter.due()
        clock.now += 0.01 + 1e-9
    assert passed == 10 and limiter.skipped == 90
    assert sum(RateLimiter(0.0, clock).due() for _ in range(5)) == 5  # 0 = every call


def test_arena_view_logs_semantic_world_and_saved_rrd_loads(tmp_path):
    config = Config()
    config.arena.stage = "semantic"
    env = VectorArena(config, 1, seed=5)
    obs, _ = env.reset()
    path = tmp_path / "view.rrd"
    rec = open_recording(path=str(path))
    clock = FakeClock()
    view = ArenaView(rec, ViewConfig(max_rate_hz=5.0), config.rewards, range_max=config.arena.range_max, rays=True,
                     clock=clock)
    dashboard = TrainingDashboard(rec, ViewConfig(dashboard_rate_hz=1.0), clock=clock)
    built = 0

    def snapshot():
        nonlocal built
        built += 1
        return env.snapshot(0)

    logged = 0
    for step in range(40):  # 40 steps of 0.05 s = 2 s at 5 Hz -> 10 frames, the snapshot built only for those
        action = step % 7
        obs, reward, *_ = env.step(np.array([action]))
        logged += view.maybe_log(snapshot, step=step, ranges=obs[0, :360], action=action, reward=float(reward[0]))
        dashboard.maybe_log(step, success_rate=0.5, loss=0.1, epsilon=0.9, mean_q=None, replay_size=step)
        clock.now += 0.05
    view.log_event("episode end")
    rec.flush()
    rec.disconnect()
    assert logged == view.frames == built == 10 and view.errors == 0
    assert dashboard.frames == 2
    entities = _entities(path)
    for e in ("/arena/static/outlines", "/arena/robot/body", "/arena/robot/heading", "/arena/robot/trail",
              "/arena/goal", "/arena/laser/hits", "/arena/laser/rays", "/arena/movers/bodies", "/arena/movers/safety",
              "/arena/movers/velocity", "/arena/reward", "/arena/command", "/arena/events", "/training/loss",
              "/training/success_rate"):
        assert e in entities, e
    assert "/training/mean_q" not in entities  # None is left out


def test_bad_snapshot_is_counted_not_raised(tmp_path):
    rec = open_recording(path=str(tmp_path / "bad.rrd"))
    view = ArenaView(rec, ViewConfig(max_rate_hz=0.0))
    assert view.maybe_log({"walls": []}) is False  # no robot
    assert view.errors == 1
    rec.disconnect()


def test_playback_of_a_recording_into_rrd(tmp_path):
    config = Config()
    config.arena.stage = "semantic"
    env = VectorArena(config, 1, seed=1)
    obs, _ = env.reset()
    mcap_path = tmp_path / "run.mcap"
    with McapRecorder(mcap_path) as recorder:
        for t in itertools.islice(itertools.count(0, 100_000_000), 6):
            obs, *_ = env.step(np.array([0]))
            recorder.write("/scan", ros.LASER_SCAN, ros.encode_scan(obs[0, :360], t, 0.12, 3.5, 0.1), t)
            recorder.write("/cmd_vel", ros.TWIST, ros.encode_twist(0.15, 0.0), t)
            recorder.write_world(env.snapshot(0), t)
    rrd = tmp_path / "play.rrd"
    rec = open_recording(path=str(rrd))
    frames = playback(str(mcap_path), ArenaView(rec, ViewConfig(max_rate_hz=0.0), config.rewards))
    rec.flush()
    rec.disconnect()
    assert frames == 6
    assert {"/arena/movers/bodies", "/arena/laser/hits", "/arena/command"} <= _entities(rrd)


@pytest.mark.timeout(120)
def test_view_connect_alone_asks_for_a_view_and_its_viewer_is_passed_on(tmp_path):
    """`--view-connect URL` is a view request like --view (the learner's too), and a session logging into
    that viewer hands its URL on (`ViewSession.url`), so the learner's actor 0 joins the same viewer."""
    parser = add_view_arguments(argparse.ArgumentParser())
    assert not view_requested(parser.parse_args([]))
    args = parser.parse_args(["--view-connect", "rerun+http://127.0.0.1:9876/proxy"])
    assert view_requested(args)
    session = ViewSession(open_recording(path=str(tmp_path / "v.rrd")), None, "connect", None,
                          connected_url=args.view_connect)
    try:
        assert session.url == args.view_connect
    finally:
        session.close()


def test_learner_view_saves_actor_arena_and_dashboards_in_one_recording(tmp_path):
    """`python -m learner --view --save X.rrd`: actor 0's env 0 and the learner's dashboards, one recording."""
    rrd = tmp_path / "train.rrd"
    run = subprocess.run(
        [sys.executable, "-m", "learner", "--stage", "semantic", "--num-actors", "1", "--max-env-steps", "3000",
         "--set", "replay.capacity=20000", "--set", "actor.num_envs=4", "--set", "network.hidden=[32,32]",
         # every step logged, so the short run surely holds frames with a trail on any machine's speed
         "--set", "view.max_rate_hz=0",
         "--run-dir", str(tmp_path / "run"), "--view", "--save", str(rrd)],
        capture_output=True, text=True, timeout=110, check=False)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "--view-connect" in (tmp_path / "run" / "logs" / "actor-0.log").read_text()
    recordings = RrdReader(rrd).recordings()
    assert len(recordings) == 1 and recordings[0].application_id == "arenaz"
    chunks = _chunks(rrd)
    entities = {c.entity_path for c in chunks}
    for e in ("/arena/static/outlines", "/arena/goal", "/arena/robot/body", "/arena/robot/trail", "/arena/laser/hits",
              "/arena/movers/bodies", "/arena/movers/safety", "/arena/command", "/arena/return"):
        assert e in entities, e
    for name in ("success_rate", "loss", "mean_q", "epsilon", "env_steps_per_s", "updates_per_s", "replay_size"):
        assert f"/training/{name}" in entities, name
    epsilon = [v for c in chunks if c.entity_path == "/training/epsilon"
               for row in c.to_record_batch().column("Scalars:scalars").to_pylist() for v in row]
    assert epsilon and all(0.0 <= v <= 1.0 for v in epsilon)
