"""A run whose children keep failing stops with an error (learner/supervisor.py), not exit 0.

Real processes over real zenoh on loopback: a child program that always crashes (a script in the
place of the Python interpreter), a real `python -m replay` that cannot open its storage, and the
learner command whose replay cannot work.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from common.config import load_config
from common.keys import Keys, new_run_id
from common.transport import close_session, free_loopback_endpoint, open_session
from learner.supervisor import Supervisor


def _poll(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _supervise(tmp_path, python: str = sys.executable, max_failures: int = 3):
    """A supervisor of one replay child whose failures are collected in the returned list."""
    config = load_config(None, ["replay.capacity=1000"])
    run = new_run_id()
    config.zenoh.run_id = run
    (tmp_path / "config.toml").write_text(config.to_toml())
    endpoint = free_loopback_endpoint()
    session = open_session(config.zenoh, listen=[endpoint])
    failures: list[str] = []
    supervisor = Supervisor(session, Keys(config.zenoh.namespace, run), run, tmp_path, tmp_path / "config.toml",
                            endpoint, namespace=config.zenoh.namespace, python=python,
                            max_failures_in_row=max_failures, on_failure=failures.append)
    supervisor.add_replay()
    return supervisor.start(), session, failures


@pytest.mark.timeout(60)
def test_a_child_that_keeps_crashing_stops_the_run_after_n_failures_in_row(tmp_path):
    crasher = tmp_path / "crashing-python"
    crasher.write_text("#!/bin/sh\necho 'boom: this child cannot work' >&2\nexit 1\n")
    crasher.chmod(0o755)
    sup, session, failures = _supervise(tmp_path, python=str(crasher), max_failures=3)
    try:
        _poll(lambda: failures, 30, "the supervisor to give up")
        assert sup.restarts("replay") == 2 and len(failures) == 1
        assert not sup.children["replay"].wanted and sup.pid("replay") is None  # never started again
    finally:
        sup.stop()
        close_session(session)
    assert failures[0].startswith("replay exited with code 1 (3 times in a row, each within a minute of its start)")
    assert "the run stops: boom: this child cannot work" in failures[0]
    assert (tmp_path / "logs" / "replay.log").read_text().count("=== ") == 3


def _damage_storage(run_dir) -> None:
    (run_dir / "replay").mkdir(parents=True)
    (run_dir / "replay" / "meta.json").write_text(json.dumps({"storage_version": 999}))


@pytest.mark.timeout(60)
def test_a_child_exiting_with_a_usage_error_is_restarted_once_only(tmp_path):
    _damage_storage(tmp_path)
    sup, session, failures = _supervise(tmp_path, max_failures=5)
    try:
        _poll(lambda: failures, 40, "the supervisor to give up")
        assert sup.restarts("replay") == 1
    finally:
        sup.stop()
        close_session(session)
    assert failures[0].startswith("replay exited with code 2 (a setting or storage it cannot use")
    assert "holds replay storage of version 999, this replay reads version" in failures[0]


@pytest.mark.timeout(120)
def test_the_learner_whose_replay_cannot_work_exits_1_saying_why(tmp_path):
    run_dir = tmp_path / "run"
    _damage_storage(run_dir)
    done = subprocess.run(
        [sys.executable, "-m", "learner", "--stage", "static", "--num-actors", "1", "--run-dir", str(run_dir),
         "--set", "replay.capacity=2000", "--set", "actor.num_envs=2", "--max-minutes", "2"],
        capture_output=True, text=True, timeout=110, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert done.returncode == 1, done.stdout + done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    assert errors[0].startswith("error: replay exited with code 2 (a setting or storage it cannot use")
    assert "holds replay storage of version 999" in errors[0] and "model written to" in errors[0]
