"""`python -m deploy.evaluate` end to end, through the real bridge over zenoh: table, CSV, plots."""

import csv
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_evaluate_smoke_through_the_bridge(tmp_path):
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.evaluate", "--planners", "dwa", "--protocol", "seeded", "--stage", "static",
         "--scenarios", "2", "--time-factor", "4", "--out", str(out), "--set", "evaluation.time_limit_s=20"],
        cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[2/2] dwa seeded-static-0001" in proc.stderr  # progress, one line per run
    table = (out / "results.md").read_text()
    assert "| | dwa |" in table and "Error rate" in table and "Wilson" in table
    assert "mode: bridge" in table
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
