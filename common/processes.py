"""Child processes: start one with its log file, environment and niceness; stop a set of them.

Every process arenaz runs as a child (the learner's replay service and actors, the evaluation's
bridge and planners) is started by `start_child` and stopped by `stop_children`, so the rules are
written once:

- a child is `subprocess.Popen` (fork + exec: no zenoh state is inherited), stdin closed, stdout and
  stderr into its log file, `PYTHONUNBUFFERED=1` so the log is current;
- a lower priority (`niceness` > 0) is set from the parent right after exec, so no Python code runs
  between fork and exec;
- stopping goes through `steps`: each step sends its signal (None = send nothing: the caller has
  asked the children some other way, e.g. a control message) to every child still running and waits
  up to its grace period for all of them; whatever still runs after the last step is SIGKILLed.
  Every child is reaped (no zombies left behind).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import IO

log = logging.getLogger(__name__)

# (signal or None, grace period [s]): send the signal (None: send nothing), then wait up to the grace period.
StopStep = tuple[signal.Signals | None, float]


def start_child(argv: Sequence[str], log_file: IO[bytes] | IO[str], *, env: Mapping[str, str] | None = None,
                cwd: str | os.PathLike | None = None, niceness: int = 0) -> subprocess.Popen:
    """Start `argv` with stdout and stderr into `log_file` (the caller keeps and closes it).

    Args:
        argv: the command line, e.g. `[sys.executable, "-m", "replay", ...]`.
        log_file: an open file; the child writes both streams into it.
        env: extra environment variables on top of this process's (PYTHONUNBUFFERED=1 is always set).
        cwd: the child's working directory (default: this process's).
        niceness: added to this process's nice level (> 0 yields the CPU to the parent).
    """
    child_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    process = subprocess.Popen(list(argv), stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                               env=child_env, cwd=cwd)
    if niceness > 0:
        try:
            os.setpriority(os.PRIO_PROCESS, process.pid, os.getpriority(os.PRIO_PROCESS, 0) + niceness)
        except OSError as e:
            log.warning("could not lower the priority of pid %d: %s", process.pid, e)
    return process


def stop_children(processes: Iterable[subprocess.Popen], steps: Sequence[StopStep]) -> None:
    """Stop every process: each step's signal and grace period in turn, then SIGKILL what is left.

    `[(None, 5.0), (signal.SIGTERM, 5.0)]` waits 5 s for children already asked to stop, then
    SIGTERMs the rest and waits 5 s more; `[(signal.SIGINT, 10.0)]` is Ctrl-C with 10 s of grace.
    """
    processes = list(processes)
    for sig, grace_s in steps:
        running = [p for p in processes if p.poll() is None]
        if not running:
            return
        if sig is not None:
            for p in running:
                p.send_signal(sig)
        _wait_all(running, grace_s)
    for p in processes:
        if p.poll() is None:
            log.warning("pid %d did not stop in time: SIGKILL", p.pid)
            p.kill()
            p.wait()


def _wait_all(processes: list[subprocess.Popen], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    for p in processes:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            return
