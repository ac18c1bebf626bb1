"""A full disk: the replay refuses to start on too little space, and a run that fills its disk stops cleanly.

The run folder is a real small tmpfs, mounted in a user and mount namespace (`unshare -rm`) that the
test's command runs in; nothing stands in for the file system. Skipped where no namespace is allowed.
Before the replay reserved its storage, a 16 MB run folder killed it with SIGBUS while it filled its
memory maps, and the learner died on ENOSPC writing metrics.jsonl with a traceback.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import pytest

from learner.checkpoint import CHECKPOINT_PATTERN, load_checkpoint
from tests.faults.harness import SMALL


def _namespaces_allowed() -> bool:
    return shutil.which("unshare") is not None and subprocess.run(
        ["unshare", "-rm", "true"], capture_output=True, timeout=30).returncode == 0


pytestmark = pytest.mark.skipif(not _namespaces_allowed(), reason="no user and mount namespace allowed here")

# 33.3 MB of storage at the static stage's 362 inputs: twice what a 16 MB run folder holds
TOO_BIG = ["--set", "replay.capacity=20000"]


def _in_tmpfs(tmp_path, size: str, script: str, timeout_s: float) -> subprocess.CompletedProcess:
    """Run the shell `script` with a fresh tmpfs of `size` mounted at $M (tmp_path/mnt); $OUT is tmp_path."""
    mount = tmp_path / "mnt"
    mount.mkdir()
    line = f'M={mount}; OUT={tmp_path}; PY={sys.executable}; mount -t tmpfs -o size={size} tmpfs "$M" && {script}'
    return subprocess.run(["unshare", "-rm", "sh", "-c", line], capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, "PYTHONPATH": os.getcwd()})


@pytest.mark.timeout(120)
def test_the_replay_refuses_a_run_folder_too_small_for_its_storage(tmp_path):
    done = _in_tmpfs(tmp_path, "16m", f'$PY -m replay --run-id disk --run-dir "$M/run" {" ".join(TOO_BIG)}; '
                     'rc=$?; ls -A "$M/run/replay" > "$OUT/left.txt"; exit $rc', 100)
    assert done.returncode == 2, done.stderr  # not 135 (SIGBUS)
    error = done.stderr.strip().splitlines()[-1]
    needed = re.fullmatch(rf"error: the replay storage in {re.escape(str(tmp_path))}/mnt/run/replay needs "
                          r"([\d.]+) MB, ([\d.]+) MB are free: lower replay.capacity or free space", error)
    assert needed and float(needed[1]) > 16.8 >= float(needed[2]), error
    assert "Traceback" not in done.stderr
    assert (tmp_path / "left.txt").read_text() == ""  # the half-made storage is removed


@pytest.mark.timeout(120)
def test_the_learner_on_a_16_mb_run_folder_stops_with_the_replays_reason(tmp_path):
    done = _in_tmpfs(tmp_path, "16m", f'$PY -m learner --stage static --num-actors 1 --run-dir "$M/run" '
                     f'{" ".join([*SMALL, *TOO_BIG])} --max-minutes 2', 110)
    assert done.returncode == 1, done.stdout + done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    assert errors[0].startswith("error: replay exited with code 2 (a setting or storage it cannot use")
    assert re.search(r"needs [\d.]+ MB, [\d.]+ MB are free: lower replay.capacity or free space", errors[0]), errors[0]


@pytest.mark.timeout(200)
def test_a_disk_that_fills_during_the_run_stops_it_cleanly_keeping_the_last_good_checkpoint(tmp_path):
    settings = " ".join([*SMALL, "--set", "replay.capacity=5000", "--set", "replay.min_size=64",
                         "--set", "learner.checkpoint_every_s=1"])
    script = (
        f'$PY -m learner --stage static --num-actors 1 --run-dir "$M/run" {settings} --max-minutes 3 '
        '> "$OUT/learner.out" 2> "$OUT/learner.err" & pid=$!; '
        # poll (with a deadline) for a checkpoint after some updates, then fill the disk
        'for i in $(seq 600); do ls "$M/run/checkpoints" | grep -q "^step-" '
        '&& grep -q "\\"updates\\": [1-9]" "$M/run/metrics.jsonl" 2>/dev/null && break; sleep 0.2; done; '
        'dd if=/dev/zero of="$M/fill" bs=64k 2> "$OUT/dd.err"; '
        'wait $pid; echo $? > "$OUT/rc"; cp -r "$M/run/checkpoints" "$OUT/checkpoints"; ls -A "$M/run" > "$OUT/run.txt"'
    )
    _in_tmpfs(tmp_path, "48m", script, 190)
    out, err = (tmp_path / "learner.out").read_text(), (tmp_path / "learner.err").read_text()
    assert "No space left on device" in (tmp_path / "dd.err").read_text()  # the disk was full
    assert (tmp_path / "rc").read_text().strip() == "1", out + err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in err, err
    assert errors[0].startswith("error: out of disk space writing ") and "(No space left on device)" in errors[0]
    assert "the last good checkpoint is " in errors[0]
    kept = sorted(p for p in (tmp_path / "checkpoints").iterdir())
    assert kept and all(CHECKPOINT_PATTERN.match(p.name) for p in kept), kept  # no partial temporary file
    for path in kept:
        assert load_checkpoint(path)["counters"]["updates"] >= 0  # every kept checkpoint loads whole
    assert kept[-1].name in errors[0]
    assert "model.pt.tmp" not in (tmp_path / "run.txt").read_text()
