"""--resume with a damaged newest checkpoint falls back to the older good one; counters never go back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.arena.observation import layout_for
from common.config import Config, ConfigError
from common.network import build_q_network
from learner.__main__ import build_parser
from learner.checkpoint import list_checkpoints, save_checkpoint
from learner.dqn import DQNLearner
from learner.progress import Progress
from learner.schedule import Schedule, build_schedule
from learner.selection import SafestWeights
from learner.setup import resolve, resume

LAYOUT = layout_for("static", Config().arena.num_beams, None)


def _parts(run_dir):
    config = Config()
    dqn = DQNLearner(build_q_network(LAYOUT, config.network), build_q_network(LAYOUT, config.network), lr=1e-3)
    progress = Progress(run_dir=run_dir, window=config.learner.success_window)
    return dqn, progress, Schedule(build_schedule("static", config)), SafestWeights(0.9)


def _write_run(run_dir, checkpoints: dict[int, dict]) -> None:
    """A run folder: its config and a checkpoint per update count with the given progress counters."""
    run_dir.mkdir(parents=True)
    config = Config()
    config.learner.run_dir = str(run_dir)
    (run_dir / "config.toml").write_text(config.to_toml())
    for updates, counters in checkpoints.items():
        dqn, progress, schedule, safest = _parts(None)
        progress.episodes, progress.env_steps_offset = counters["episodes"], counters["env_steps"]
        state = {"learner": dqn.state_dict(), "progress": progress.state_dict(), "safest": safest.state_dict(),
                 "counters": {"updates": updates, "weights_version": updates // 10, **schedule.state_dict()},
                 "layout": LAYOUT.name}
        save_checkpoint(run_dir, state, updates)


def _truncate(path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


def test_a_truncated_newest_checkpoint_falls_back_to_the_older_good_one_and_says_so(tmp_path, capsys):
    run_dir = tmp_path / "run"
    _write_run(run_dir, {100: {"episodes": 10, "env_steps": 5000}, 200: {"episodes": 20, "env_steps": 9000}})
    newest = list_checkpoints(run_dir)[-1]
    _truncate(newest)
    setup = resolve(build_parser().parse_args(["--resume", str(run_dir)]))
    assert setup.resume_from.name == "step-00000100.pt"
    captured = capsys.readouterr()
    assert "resuming from the older checkpoint step-00000100.pt, the newest that loads" in captured.out
    assert f"checkpoint {newest} cannot be loaded" in captured.err and "set aside as step-00000200.pt.damaged" \
        in captured.err
    assert [p.name for p in list_checkpoints(run_dir)] == ["step-00000100.pt"]  # the damaged one is out of the way
    assert (run_dir / "checkpoints" / "step-00000200.pt.damaged").is_file()


def test_no_loadable_checkpoint_is_one_clear_error(tmp_path):
    run_dir = tmp_path / "run"
    _write_run(run_dir, {100: {"episodes": 1, "env_steps": 1}})
    _truncate(list_checkpoints(run_dir)[-1])
    with pytest.raises(ConfigError, match=r"no checkpoint in .*checkpoints loads; checkpoint .* cannot be loaded"):
        resolve(build_parser().parse_args(["--resume", str(run_dir)]))


def test_after_a_resume_the_env_step_episode_and_time_counters_continue_from_the_logs(tmp_path):
    """The killed session logged past its last checkpoint (741,616 env steps logged, 597,680 in the
    checkpoint): the resumed run continues from the logs, not from the checkpoint."""
    run_dir = tmp_path / "run"
    _write_run(run_dir, {100: {"episodes": 400, "env_steps": 597_680}})
    with open(run_dir / "metrics.jsonl", "w") as f:
        f.write(json.dumps({"time_s": 900.5, "env_steps": 741_616, "episodes": 510, "updates": 130}) + "\n")
        f.write('{"time_s": 901.0, "env_st')  # cut short by the kill
    with open(run_dir / "episodes.jsonl", "w") as f:
        f.write(json.dumps({"episode": 512, "time_s": 901.2, "env_steps": 741_700}) + "\n")
    dqn, progress, schedule, safest = _parts(run_dir)
    resume(list_checkpoints(run_dir)[-1], dqn, progress, schedule, safest, LAYOUT)
    assert progress.env_steps == 741_700 and progress.episodes == 512 and progress.elapsed_s >= 901.2
    progress.close()


def test_counters_past_the_logs_keep_the_checkpoints(tmp_path):
    run_dir = tmp_path / "run"
    _write_run(run_dir, {100: {"episodes": 400, "env_steps": 597_680}})
    (run_dir / "metrics.jsonl").write_text('{"env_steps": 10, "episodes": "x", "time_s": NaN}\nnot json\n')
    dqn, progress, schedule, safest = _parts(run_dir)
    resume(list_checkpoints(run_dir)[-1], dqn, progress, schedule, safest, LAYOUT)
    assert progress.env_steps == 597_680 and progress.episodes == 400
    progress.close()


def test_the_learner_command_resumes_past_a_damaged_checkpoint_and_its_counters_go_on(tmp_path):
    """`python -m learner --resume` as a process (--no-spawn: no children; it stops on --max-minutes)."""
    run_dir = tmp_path / "run"
    _write_run(run_dir, {100: {"episodes": 400, "env_steps": 597_680}, 200: {"episodes": 450, "env_steps": 650_000}})
    _truncate(list_checkpoints(run_dir)[-1])
    (run_dir / "metrics.jsonl").write_text(json.dumps({"time_s": 30.0, "env_steps": 741_616, "episodes": 510}) + "\n")
    done = subprocess.run([sys.executable, "-m", "learner", "--resume", str(run_dir), "--no-spawn",
                           "--max-minutes", "0.6"], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert done.returncode == 0, done.stdout + done.stderr
    assert "resuming from the older checkpoint step-00000100.pt, the newest that loads" in done.stdout
    assert "set aside as step-00000200.pt.damaged" in done.stderr and "Traceback" not in done.stderr
    assert f"resumed from {run_dir / 'checkpoints' / 'step-00000100.pt'}" in done.stdout
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(records) > 1
    assert all(b["env_steps"] >= a["env_steps"] and b["episodes"] >= a["episodes"] and b["time_s"] >= a["time_s"]
               for a, b in zip(records, records[1:], strict=False))



def test_a_resume_from_another_working_directory_keeps_the_runs_own_credentials(tmp_path, monkeypatch):
    """The run folder's config names its credentials relative to where the run was started; a resume
    given the folder by another path uses the folder's own file (orphans log back in with it)."""
    monkeypatch.chdir(tmp_path)
    _write_run(Path("runs/a"), {100: {"episodes": 10, "env_steps": 5000}})
    config = Config()
    config.learner.run_dir, config.zenoh.credentials = "runs/a", "runs/a/credentials.json"  # as the first start wrote
    Path("runs/a/config.toml").write_text(config.to_toml())
    monkeypatch.chdir(tmp_path / "runs")
    setup = resolve(build_parser().parse_args(["--resume", "a"]))
    assert setup.config.zenoh.credentials == str(Path("a") / "credentials.json")
