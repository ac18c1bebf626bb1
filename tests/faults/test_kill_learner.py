"""SIGKILL the learner; `python -m learner --resume RUN_DIR` continues the run.

Checked against the newest checkpoint before the kill: the first weights the resumed learner
broadcasts are exactly that checkpoint's network with its version; the optimizer's step count and
the target-sync counter keep counting from the checkpoint (Adam state restored, not fresh); the
metrics log (updates, env steps, time) continues where it stopped and epsilon keeps decaying from
where it was; the replay storage is reopened with everything it held; the orphaned children of the
killed learner are stopped.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
import torch

from common import wire
from common.keys import Keys
from learner.checkpoint import latest_checkpoint, list_checkpoints
from learner.progress import read_jsonl
from tests.faults.harness import (
    SMALL,
    Proc,
    child_pids,
    connected_session,
    free_loopback_endpoint,
    last_updates,
    module,
    pid_alive,
    stop_all,
    wait_for,
)

RUN = "faults-kill-learner"
TARGET_SYNC = 40


def _checkpoint(path):
    return torch.load(path, weights_only=True)


def _adam_step(state: dict) -> int:
    steps = {int(s["step"]) for s in state["learner"]["optimizer"]["state"].values()}
    assert len(steps) == 1, steps
    return steps.pop()


@pytest.mark.timeout(170)
def test_sigkill_learner_then_resume(tmp_path):
    endpoint = free_loopback_endpoint()
    run_dir = tmp_path / "run"
    keys = Keys("arenaz", RUN)
    settings = [*SMALL, "--set", "replay.capacity=60000", "--set", "learner.checkpoint_every_s=1",
                "--set", f"learner.target_sync_steps={TARGET_SYNC}", "--set", "actor.epsilon_decay_steps=20000"]
    first = Proc.start("learner", module(
        "learner", "--stage", "static", "--num-actors", "1", "--max-env-steps", "2000000", "--run-dir", str(run_dir),
        "--run-id", RUN, "--listen", endpoint, "-v", *settings), tmp_path)
    procs = [first]
    orphans: list[int] = []
    try:
        def good_checkpoint():
            newest = latest_checkpoint(run_dir)
            if not newest or not any(r["replay"].get("size") for r in read_jsonl(run_dir / "metrics.jsonl")):
                return None
            counters = _checkpoint(newest)["counters"]
            return newest if counters["updates"] >= 60 and counters["env_steps"] > 0 else None

        wait_for(good_checkpoint, 120, "a checkpoint after 60 updates and some env steps", procs, interval=0.3)
        orphans += child_pids(first.pid)
        first.popen.send_signal(signal.SIGKILL)
        first.popen.wait(10)
        procs.remove(first)
        before = _checkpoint(latest_checkpoint(run_dir))
        metrics_before = read_jsonl(run_dir / "metrics.jsonl")
        assert len(orphans) == 2  # replay + actor, still running without their learner

        # The resumed learner reuses its old endpoint (endpoint.txt) and the run's credentials. The test logs in
        # as an actor (actors receive weights) as soon as the router listens, waiting for it, so its weights
        # subscriber is in place before the first broadcast, which comes only after the orphans were stopped.
        first_weights: list[wire.Weights] = []
        got = threading.Event()

        def on_weights(sample):
            if not got.is_set():
                first_weights.append(wire.decode(sample.payload.to_bytes(), wire.Weights, RUN))
                got.set()

        second = Proc.start("learner-resumed", module(
            "learner", "--resume", str(run_dir), "--max-env-steps", "2000000", "-v"), tmp_path)
        procs.append(second)
        with connected_session(endpoint, credentials=run_dir / "credentials.json", role="actor") as session:
            sub = session.declare_subscriber(keys.weights, on_weights)
            updates_before = before["counters"]["updates"]
            # the resumed learner's own records (the killed one's last may be newer than its checkpoint)
            wait_for(lambda: len(read_jsonl(run_dir / "metrics.jsonl")) > len(metrics_before)
                     and last_updates(run_dir) > updates_before + 60, 120, "updates after the resume", procs)
            wait_for(got.is_set, 5, "the resumed learner's weights")
            sub.undeclare()
        assert second.stop() == 0, second.tail()
    finally:
        stop_all(procs)
        for pid in orphans:  # children of the killed learner, if the resumed one did not stop them
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)

    out = second.text()
    assert "resumed from" in out and f"{before['counters']['updates']} updates" in out, out[-2000:]
    assert "left over from the earlier run" in out
    assert not any(pid_alive(p) for p in orphans), "an orphan of the killed learner is still running"

    # network: the first broadcast after the resume is the checkpoint's network, same version
    w = first_weights[0]
    assert w.version == before["counters"]["weights_version"]
    for name, tensor in before["learner"]["net"].items():
        np.testing.assert_array_equal(w.state[name], tensor.numpy(), err_msg=name)

    # optimizer, target syncs, counters: every checkpoint of the resumed run continues the count
    after = [_checkpoint(p) for p in list_checkpoints(run_dir)]
    after = [c for c in after if c["counters"]["updates"] > before["counters"]["updates"]]
    assert after, "the resumed learner wrote no checkpoint"
    assert _adam_step(before) == before["counters"]["updates"]
    for c in after:
        assert _adam_step(c) == c["counters"]["updates"], "optimizer state was not restored"
        assert c["learner"]["target_syncs"] == c["counters"]["updates"] // TARGET_SYNC
        assert c["counters"]["episodes"] >= before["counters"]["episodes"]
        assert c["counters"]["env_steps"] >= before["counters"]["env_steps"]
        assert c["epsilon"]["value"] <= before["epsilon"]["value"]

    # the training curve continues: no step counter goes back
    metrics = read_jsonl(run_dir / "metrics.jsonl")
    resumed = metrics[len(metrics_before):]
    assert resumed and resumed[0]["updates"] >= before["counters"]["updates"]
    assert resumed[0]["time_s"] >= before["counters"]["elapsed_s"]
    assert resumed[-1]["env_steps"] >= before["counters"]["env_steps"]
    assert resumed[0]["epsilon"] <= before["epsilon"]["value"] + 5e-5  # metrics.jsonl rounds epsilon to 4 places
    assert all(b["updates"] >= a["updates"] for a, b in zip(metrics, metrics[1:], strict=False))
    # replay contents still there: the reopened service reports at least what it held at the kill
    sizes_before = [r["replay"]["size"] for r in metrics_before if r["replay"]]
    sizes_after = [r["replay"]["size"] for r in resumed if r["replay"]]
    assert sizes_before and sizes_after and min(sizes_after) >= max(sizes_before)
    print(f"\nkill learner: checkpoint at {before['counters']['updates']} updates / {before['counters']['env_steps']} "
          f"env steps / weights v{w.version} / epsilon {before['epsilon']['value']:.3f}; resumed run reached "
          f"{metrics[-1]['updates']} updates, {metrics[-1]['env_steps']} env steps, replay {min(sizes_after)} >= "
          f"{max(sizes_before)} transitions; {len(orphans)} orphans stopped")
