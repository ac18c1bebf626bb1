"""`python -m learner`: one training run, wired from its parts.

`train(args)`:

1. resolve the config and the run (learner/setup.py): defaults < --config < --set < the learner's
   flags, the run folder and run id, the schedule of phases (learner/schedule.py); write
   `<run_dir>/config.toml` first (children read exactly that file);
2. with `--view` (`--save FILE.rrd`, `--web`) open the Rerun view: the training dashboards go there,
   and actor 0 logs its env 0 into the same recording (it gets the viewer's URL and recording id);
3. make the run's credentials (`<run_dir>/credentials.json`, kept by --resume; common/trust.py) and
   open the run's zenoh router listening on a loopback endpoint (a free port unless --listen is given):
   only the replay and actors logging in with them get in, each allowed its role's keys (the learner
   holds `alive/learner/0/<zid>`, naming this incarnation); build the training (learner/loop.py),
   start `python -m replay` and N x `python -m actors` connected to it (unless --no-spawn: then
   replay and actors started elsewhere attach);
4. run the loop until the schedule's last phase is done, --max-env-steps / --max-minutes, or
   SIGINT/SIGTERM; then stop the children and write a final checkpoint and `model.pt` (the safest
   weights of the safety phase where it ran, learner/selection.py).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time

from common.cli import view_requested
from common.config import ConfigError
from common.transport import close_session, install_signal_handlers, open_run_session
from common.trust import ensure_credentials
from learner.checkpoint import CheckpointError
from learner.loop import Training
from learner.setup import Children, resolve, write_run_config


def train(args: argparse.Namespace) -> int:
    """Run `python -m learner` with parsed arguments; returns the exit code."""
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        setup = resolve(args)
        if setup.config.zenoh.auth:
            ensure_credentials(setup.config.zenoh.credentials)
        write_run_config(setup)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"run {setup.run_id} in {setup.run_dir} ({' -> '.join(setup.stages)}), listening on "
          f"{', '.join(setup.listen)}", flush=True)
    stop_event = threading.Event()
    install_signal_handlers(stop_event)
    started = time.monotonic()
    view = None
    if view_requested(args):
        from common.view import ViewError, view_from_args

        try:  # shared: a viewer process writes the file, so actor 0 can log into the same recording
            view = view_from_args(args, setup.config.view, f"{setup.run_dir}/view.rrd", name=setup.run_id, shared=True)
        except ViewError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"view: {_view_where(view)}", flush=True)
    try:
        session = open_run_session(setup.config.zenoh, "learner", listen=setup.listen, connect=setup.connect)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        if view is not None:
            view.close()
        return 2
    training = children = None
    try:
        training = Training(setup, session, stop_event)
        children = Children(setup, session, training.keys, on_failure=training.fail)
        if view is not None:
            training.attach_view(view)
        if setup.spawn:
            children.start(training.stage, view)
        training.run()
        children.stop()
        model_path = training.finish(started)
        if training.failure:  # a run that could not go on: say why, exit non-zero
            written = f"; model written to {model_path}" if model_path else ""
            print(f"error: {training.failure}{written}", file=sys.stderr, flush=True)
            return 1
        print(f"stopped: {training.stop_reason}; model written to {model_path}", flush=True)
        return 0
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if children is not None:
            children.stop(clean=False)  # nothing left after a clean end
        if training is not None:
            training.close()
        close_session(session)
        if view is not None:
            view.close()  # after the children: actor 0 has stopped logging into the viewer


def _view_where(view) -> str:
    if view.mode == "web":
        return f"Rerun web viewer at {view.viewer.web_url}"
    if view.mode == "connect":
        return f"the running Rerun viewer at {view.url}"
    if view.mode == "save":
        return f"Rerun recording {view.path} (open it with `rerun {view.path}`)"
    return "a native Rerun viewer"
