"""`python -m deploy.evaluate` end to end, through the real bridge over zenoh: table, CSV, plots."""

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_evaluate_smoke_through_the_bridge(tmp_path):
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.evaluate", "--planners", "dwa", "--protocol", "seeded", "--stage", "static",
         "--scenarios", "2", "--out", str(out), "--set", "evaluation.time_limit_s=20"],
        cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[2/2] dwa seeded-static-000" in proc.stderr  # progress, one line per run (two workers: any order)
    table = (out / "results.md").read_text()
    assert "| | dwa |" in table and "Error rate" in table and "Wilson" in table
    assert "mode: bridge" in table and "late commands dwa" in table
    clock = json.loads((out / "clock.json").read_text())
    assert clock["runs"] == 2 and set(clock["planners"]["dwa"]) == {"late_commands", "lockstep_timeouts"}
    with open(out / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["case_id"] for r in rows] == ["seeded-static-0000", "seeded-static-0001"]
    assert {"success", "time_to_goal", "path_length", "obstacles_hit", "min_human_clearance"} <= set(rows[0])
    for name in ("box_time.png", "box_distance.png", "paths_seeded-static-0000.png", "paths_seeded-static-0001.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_refuses_unknown_planner(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "deploy.evaluate", "--planners", "nope", "--direct",
                           "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "neither" in proc.stderr


def test_evaluate_refuses_an_unpaced_clock_without_lockstep(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "deploy.evaluate", "--planners", "dwa", "--time-factor", "0",
                           "--set", "evaluation.lockstep=false", "--out", str(tmp_path)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "needs evaluation.lockstep=true" in proc.stderr


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _state(pid: int) -> str | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None


def test_sigterm_stops_every_workers_bridge_and_planner(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.evaluate", "--planners", "dwa", "--protocol", "seeded", "--stage", "static",
         "--scenarios", "20", "--set", "evaluation.workers=2", "--out", str(tmp_path / "eval")],
        cwd=REPO, stderr=subprocess.PIPE, text=True)
    children: list[int] = []
    try:
        for line in proc.stderr:  # two finished runs: each worker's bridge and planner are up
            if line.startswith("[2/20]"):
                break
        children = _children(proc.pid)
        assert len(children) == 4  # two bridges, two planners
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130
        assert "interrupted" in proc.stderr.read()
        for child in children:  # stopped and reaped by the evaluation, so gone (at most a zombie)
            assert _state(child) in (None, "Z")
    finally:
        proc.kill()
        proc.wait()
        for child in children:  # a failed run must not leave them behind
            if _state(child) not in (None, "Z"):
                os.kill(child, signal.SIGKILL)


def test_a_bridge_whose_port_was_taken_starts_again_on_another(tmp_path, monkeypatch, caplog):
    """Between picking a free port and the bridge binding it another process may take it: the runner sees
    the bridge exit with "Address already in use" and starts it again on a new port."""
    import socket

    import common.transport as transport
    from common.config import Config
    from deploy.evaluation.bridge_runner import BridgeRunner

    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    taken = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
    picks = iter([taken])
    free = transport.free_loopback_endpoint
    monkeypatch.setattr(transport, "free_loopback_endpoint", lambda: next(picks, None) or free())
    runner = BridgeRunner(Config(), tmp_path, [])
    try:
        runner.wait_ready()
        assert runner.endpoint != taken and runner.bridge.poll() is None
        assert f"port {taken} was taken" in caplog.text
    finally:
        runner.close()
        holder.close()


def test_a_lock_stepped_run_is_the_same_whatever_ran_before_it(tmp_path):
    """One bridge and one planner run cases A B C B A: A and B again, later, after other cases, at another
    simulated time, give the same runs, sample for sample. What it takes: resets land at control instants,
    commands computed before a reset are dropped, the noise is seeded by the scenario, the sensors'
    frames count from the episode's start, and the planner handles its samples in arrival order."""
    import numpy as np

    from common.config import Config, apply_overrides
    from deploy.evaluation.bridge_runner import BridgeRunner
    from deploy.evaluation.protocol import build_cases

    overrides = ["arena.noise=medium", "evaluation.time_limit_s=10", "evaluation.seeded_scenarios=3"]
    config = apply_overrides(Config(), overrides)
    cases = build_cases(config, "seeded", family="crowd")
    runner = BridgeRunner(config, tmp_path, overrides)
    try:
        runner.wait_ready()
        runs = runner.run_planner("nav", [*cases, *cases[-2::-1]], lambda *args: None)  # A B C B A
        first, second = runs[:2], runs[:2:-1]
        stale = runner._last_state["stale_commands"]
    finally:
        runner.close()
    for a, b in zip(first, second, strict=True):
        assert len(a.t) >= 50 and a.outcome == b.outcome
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.people_xy, b.people_xy)
    assert len({tuple(t.xy[-1]) for t in runs[:3]}) == len(cases)  # three different runs
    assert stale >= 1  # the command in flight at a reset was computed on the world before
