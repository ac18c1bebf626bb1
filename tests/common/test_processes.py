"""`common.processes`: a child logs into its file with its environment and niceness; stopping asks,
signals, then kills whatever ignores the signal, and reaps every child."""

import os
import signal
import sys
import time

from common.processes import start_child, stop_children


def _python(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_a_child_writes_into_its_log_with_the_given_environment_and_niceness(tmp_path):
    log_path = tmp_path / "child.log"
    with open(log_path, "wb") as log_file:
        p = start_child(_python("import os, sys; print(os.environ['ARENAZ_X'], os.environ['PYTHONUNBUFFERED'], "
                                "os.nice(0)); print('err', file=sys.stderr)"),
                        log_file, env={"ARENAZ_X": "x1"}, niceness=3)
        assert p.wait(30) == 0
    out = log_path.read_text().split()
    assert out[:2] == ["x1", "1"]
    assert int(out[2]) >= os.nice(0) + 3 or int(out[2]) == 19
    assert "err" in out


def test_stop_signals_then_kills_what_ignores_the_signal(tmp_path):
    with open(tmp_path / "a.log", "wb") as log_file:
        polite = start_child(_python("import time\ntime.sleep(60)"), log_file)
        stubborn = start_child(_python("import signal, sys, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                                       "print('ready', flush=True)\ntime.sleep(60)"), log_file)
        deadline = time.monotonic() + 20
        while "ready" not in (tmp_path / "a.log").read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        started = time.monotonic()
        stop_children([polite, stubborn], [(signal.SIGTERM, 1.0)])
    assert polite.returncode == -signal.SIGTERM
    assert stubborn.returncode == -signal.SIGKILL
    assert time.monotonic() - started < 10


def test_a_step_without_signal_waits_for_children_already_asked(tmp_path):
    with open(tmp_path / "b.log", "wb") as log_file:
        p = start_child(_python("import time\ntime.sleep(0.3)"), log_file)
        stop_children([p], [(None, 20.0), (signal.SIGTERM, 1.0)])
    assert p.returncode == 0  # it finished on its own within the first step: never signalled


def test_stopping_finished_children_is_a_no_op(tmp_path):
    with open(tmp_path / "c.log", "wb") as log_file:
        p = start_child(_python("pass"), log_file)
        p.wait(30)
        stop_children([p], [(signal.SIGTERM, 0.1)])
    assert p.returncode == 0
